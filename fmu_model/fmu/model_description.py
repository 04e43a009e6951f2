"""The modelDescription.xml of the FMUs (native FMI 2.0 and 3.0, pythonfmu), written from ``interface``.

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

FMI 3.0 (``model_description_fmi3``, the native FMU only): the same table, with the
variables ``name[1] .. name[n]`` as one array ``name`` (``<Dimension start="n"/>``) at the
value reference of its first element (``gauge_positions``, ``strain``); the references of
the other elements are not FMI 3.0 references. Types Float64, Int32, Boolean.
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
    REFERENCE as REFERENCE_OF,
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
    _shared_elements(root)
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


def _shared_elements(root: ElementTree.Element) -> None:
    """The elements both FMI versions write between the co-simulation element and the variables,
    in the order both schemas want: unit definitions, log categories, the default experiment."""
    root.append(_unit_definitions())
    categories = ElementTree.SubElement(root, "LogCategories")
    for name, text in LOG_CATEGORIES:
        ElementTree.SubElement(categories, "Category", name=name, description=text)
    ElementTree.SubElement(root, "DefaultExperiment", startTime="0.0", stopTime=repr(DEFAULT_STOP_TIME),
                           stepSize=repr(DEFAULT_COMMUNICATION_STEP))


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


# -- FMI 3.0 -------------------------------------------------------------------------------------
FMI3_TIME_REFERENCE = len(VARIABLES)  # the independent variable `time` (VR_TIME of fmi3_cosimulation.c)
FMI3_TYPES = {Kind.REAL: "Float64", Kind.INTEGER: "Int32", Kind.BOOLEAN: "Boolean"}
CAPABILITIES_FMI3 = {
    "canHandleVariableCommunicationStepSize": "true",
    "canBeInstantiatedOnlyOncePerProcess": "false",
    "canGetAndSetFMUState": "true",
    "canSerializeFMUState": "true",
    "providesDirectionalDerivatives": "false",
    "providesAdjointDerivatives": "false",
    "maxOutputDerivativeOrder": "0",
    "providesIntermediateUpdate": "false",
    "mightReturnEarlyFromDoStep": "true",  # at an escape, where the importer allows early return
    "canReturnEarlyAfterIntermediateUpdate": "false",
    "hasEventMode": "false",
}


def fmi3_variables() -> list[tuple[int, Any, tuple[str, ...]]]:
    """(value reference, first Variable, element names) of each FMI 3.0 variable: the table's
    ``name[1] .. name[n]`` as one array named ``name``, the other variables alone."""
    result: list[tuple[int, Any, tuple[str, ...]]] = []
    for reference, variable in enumerate(VARIABLES):
        base, bracket, _ = variable.name.partition("[")
        if bracket and result and result[-1][1].name.partition("[")[0] == base:
            reference0, first, names = result[-1]
            result[-1] = (reference0, first, names + (variable.name,))
        else:
            result.append((reference, variable, (variable.name,)))
    return result


def fmi3_name(variable) -> str:
    """The FMI 3.0 name of the variable of ``variable`` (the array's name for an element)."""
    return variable.name.partition("[")[0]


def model_description_fmi3(*, token: str, version: str, generation_tool: str,
                           start_values: Mapping[str, Any]) -> bytes:
    """FMI 3.0 modelDescription.xml (UTF-8 bytes) of the native co-simulation FMU."""
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    root = ElementTree.Element("fmiModelDescription", {
        "fmiVersion": "3.0", "modelName": MODEL_NAME, "instantiationToken": token, "description": DESCRIPTION,
        "author": AUTHOR, "version": version, "generationTool": generation_tool,
        "generationDateAndTime": now, "variableNamingConvention": "structured"})
    ElementTree.SubElement(root, "CoSimulation", {"modelIdentifier": MODEL_NAME, "needsExecutionTool": "false",
                                                  **CAPABILITIES_FMI3})
    _shared_elements(root)
    variables = ElementTree.SubElement(root, "ModelVariables")
    ElementTree.SubElement(variables, "Float64", name="time", valueReference=str(FMI3_TIME_REFERENCE),
                           causality="independent", variability="continuous", unit="s",
                           description="simulation time (read only)")
    structure = ElementTree.Element("ModelStructure")
    outputs, unknowns = [], []
    for reference, variable, names in fmi3_variables():
        causality, variability, initial = variable.role.value
        attributes = {"name": fmi3_name(variable) if len(names) > 1 else variable.name,
                      "valueReference": str(reference), "description": variable.description,
                      "causality": causality, "variability": variability}
        if len(names) > 1:
            attributes["description"] = variable.description.replace(" 1 ", " i ").replace("1 on", "i on")
        if initial is not None:
            attributes["initial"] = initial
        if variable.role in (Role.FIXED, Role.TUNABLE, Role.INPUT):
            attributes["start"] = " ".join(format_value(variable.kind, start_values[n]) for n in names)
        if variable.unit is not None:
            attributes["unit"] = variable.unit
        for attribute, value in (("min", variable.minimum), ("max", variable.maximum)):
            if value is not None:
                attributes[attribute] = format_value(variable.kind, value)
        element = ElementTree.SubElement(variables, FMI3_TYPES[variable.kind], attributes)
        if len(names) > 1:
            ElementTree.SubElement(element, "Dimension", start=str(len(names)))
        if variable.role in (Role.OUTPUT, Role.OUTPUT_FLAG):
            outputs.append(reference)
            unknowns.append((reference, ""))
        elif variable.role is Role.CALCULATED:
            depends = " ".join(str(REFERENCE_OF[n]) for n in _MIN_STEP_DEPENDS_ON)
            unknowns.append((reference, depends))
    for reference in outputs:
        ElementTree.SubElement(structure, "Output", valueReference=str(reference), dependencies="")
    for reference, depends in unknowns:
        ElementTree.SubElement(structure, "InitialUnknown", valueReference=str(reference), dependencies=depends)
    root.append(structure)
    text = ElementTree.tostring(root, encoding="unicode")
    return parseString(text).toprettyxml(indent="  ", encoding="UTF-8")


def build_description_fmi3(source_files: Sequence[str]) -> bytes:
    """sources/buildDescription.xml of the FMI 3.0 FMU: C99 files to compile, nothing else needed."""
    root = ElementTree.Element("fmiBuildDescription", fmiVersion="3.0")
    configuration = ElementTree.SubElement(root, "BuildConfiguration", modelIdentifier=MODEL_NAME)
    file_set = ElementTree.SubElement(configuration, "SourceFileSet", language="C99")
    for name in source_files:
        ElementTree.SubElement(file_set, "SourceFile", name=name)
    ElementTree.SubElement(configuration, "Library", name="m")
    text = ElementTree.tostring(root, encoding="unicode")
    return parseString(text).toprettyxml(indent="  ", encoding="UTF-8")
