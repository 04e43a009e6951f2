"""The modelDescription.xml of both FMUs (native and pythonfmu), written from ``interface``.

One function writes the whole file from the variable table, so the two runtimes
offer a master the same interface: variables in table order with value
reference = position, the same names, units, ranges, causalities,
variabilities, start values (the build's), DefaultExperiment, log categories
and capability flags. Only what a master needs to know about the binary
differs: ``needsExecutionTool`` (the pythonfmu FMU needs a Python with granbeam),
``generationTool`` and, for the native FMU, the ``SourceFiles`` that
``sources/`` compiles from.

- ``ModelStructure/Outputs`` with ``dependencies=""``: the outputs at the end of
  a step are states of the beam, with no direct feedthrough from F_d (which is
  held over the step), so connecting an output back to an input forms no
  algebraic loop;
- ``ModelStructure/InitialUnknowns``: the outputs (zero at rest, whatever the
  parameters) and ``solver.min_step`` (internal step / escape refinement).
"""

from __future__ import annotations

import datetime
from collections.abc import Mapping, Sequence
from typing import Any
from xml.dom.minidom import parseString
from xml.etree import ElementTree

from .interface import (
    DEFAULT_COMMUNICATION_STEP,
    DEFAULT_STOP_TIME,
    MODEL_NAME,
    UNITS,
    VARIABLES,
    Kind,
    Role,
)

DESCRIPTION = ("Steel beam buried in granular media: fractional softening Duffing model (Caputo order q) "
               "on one or several Galerkin modes, driven by a point force; fast-memory solver of granbeam")
AUTHOR = "granbeam"
# the categories fmi2SetDebugLogging accepts (pythonfmu's own set, which the native FMU repeats)
LOG_CATEGORIES = (
    ("logStatusWarning", "Log messages with fmi2Warning status."),
    ("logStatusDiscard", "Log messages with fmi2Discard status."),
    ("logStatusError", "Log messages with fmi2Error status."),
    ("logStatusFatal", "Log messages with fmi2Fatal status."),
    ("logAll", "Log all messages."),
)
CAPABILITIES = {
    "canHandleVariableCommunicationStepSize": "true",
    "canInterpolateInputs": "false",
    "canBeInstantiatedOnlyOncePerProcess": "false",
    "canNotUseMemoryManagementFunctions": "true",
    "canGetAndSetFMUstate": "true",
    "canSerializeFMUstate": "true",
    "providesDirectionalDerivative": "false",
}
_MIN_STEP_DEPENDS_ON = ("solver.internal_step", "solver.escape_refinement")


def format_value(kind: Kind, value: Any) -> str:
    """A start value as modelDescription.xml spells it (Real: shortest round-trip repr)."""
    if kind is Kind.BOOLEAN:
        return "true" if value else "false"
    if kind is Kind.INTEGER:
        return str(int(value))
    return repr(float(value))


def model_description(*, guid: str, version: str, generation_tool: str, start_values: Mapping[str, Any],
                      needs_execution_tool: bool, source_files: Sequence[str] = ()) -> bytes:
    """modelDescription.xml (UTF-8 bytes) of an FMU whose settable variables start at
    ``start_values`` (every FIXED, TUNABLE and INPUT variable, by name)."""
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    root = ElementTree.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": MODEL_NAME, "guid": guid, "description": DESCRIPTION,
        "author": AUTHOR, "version": version, "generationTool": generation_tool,
        "generationDateAndTime": now, "variableNamingConvention": "structured",
        "numberOfEventIndicators": "0"})
    cosim = ElementTree.SubElement(root, "CoSimulation", {
        "modelIdentifier": MODEL_NAME, "needsExecutionTool": "true" if needs_execution_tool else "false",
        **CAPABILITIES})
    if source_files:
        files = ElementTree.SubElement(cosim, "SourceFiles")
        for name in source_files:
            ElementTree.SubElement(files, "File", name=name)
    root.append(_unit_definitions())
    categories = ElementTree.SubElement(root, "LogCategories")
    for name, text in LOG_CATEGORIES:
        ElementTree.SubElement(categories, "Category", name=name, description=text)
    ElementTree.SubElement(root, "DefaultExperiment", startTime="0.0", stopTime=repr(DEFAULT_STOP_TIME),
                           stepSize=repr(DEFAULT_COMMUNICATION_STEP))
    variables = ElementTree.SubElement(root, "ModelVariables")
    for reference, variable in enumerate(VARIABLES):
        causality, variability, initial = variable.role.value
        attributes = {"name": variable.name, "valueReference": str(reference),
                      "description": variable.description, "causality": causality,
                      "variability": variability}
        if initial is not None:
            attributes["initial"] = initial
        element = ElementTree.SubElement(variables, "ScalarVariable", attributes)
        typed = ElementTree.SubElement(element, variable.kind.value)
        if variable.role in (Role.FIXED, Role.TUNABLE, Role.INPUT):
            typed.set("start", format_value(variable.kind, start_values[variable.name]))
        if variable.unit is not None:
            typed.set("unit", variable.unit)
        for attribute, value in (("min", variable.minimum), ("max", variable.maximum)):
            if value is not None:
                typed.set(attribute, format_value(variable.kind, value))
    root.append(_model_structure())
    text = ElementTree.tostring(root, encoding="unicode")
    return parseString(text).toprettyxml(indent="  ", encoding="UTF-8")


def _unit_definitions() -> ElementTree.Element:
    definitions = ElementTree.Element("UnitDefinitions")
    used = []
    for variable in VARIABLES:
        if variable.unit is not None and variable.unit not in used:
            used.append(variable.unit)
    for name in used:
        unit = ElementTree.SubElement(definitions, "Unit", name=name)
        exponents = UNITS[name]
        if exponents is not None:
            ElementTree.SubElement(unit, "BaseUnit", {k: str(v) for k, v in exponents.items()})
    return definitions


def _model_structure() -> ElementTree.Element:
    index = {v.name: i for i, v in enumerate(VARIABLES, start=1)}  # 1-based, as FMI counts
    structure = ElementTree.Element("ModelStructure")
    outputs = ElementTree.SubElement(structure, "Outputs")
    initial = ElementTree.SubElement(structure, "InitialUnknowns")
    for variable in VARIABLES:
        i = str(index[variable.name])
        if variable.role in (Role.OUTPUT, Role.OUTPUT_FLAG):
            ElementTree.SubElement(outputs, "Unknown", index=i, dependencies="")
            ElementTree.SubElement(initial, "Unknown", index=i, dependencies="")
        elif variable.role is Role.CALCULATED:
            depends = " ".join(str(index[n]) for n in _MIN_STEP_DEPENDS_ON)
            ElementTree.SubElement(initial, "Unknown", index=i, dependencies=depends)
    return structure
