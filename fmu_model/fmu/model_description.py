"""Completes the modelDescription.xml that pythonfmu writes.

pythonfmu 0.7 writes no units, no InitialUnknowns (fmpy's validator then
rejects the ModelStructure) and no output dependencies (a master must then
assume direct feedthrough from every input). This adds, from ``interface``:

- ``unit`` (and min/max where the range is closed) on each Real variable, and
  the ``UnitDefinitions`` they name, with SI base units;
- ``ModelStructure/Outputs`` with ``dependencies=""``: the outputs at the end of
  a step are states of the beam, with no direct feedthrough from F_d (which is
  held over the step), so connecting an output back to an input forms no
  algebraic loop;
- ``ModelStructure/InitialUnknowns``: the outputs (zero at rest, whatever the
  parameters) and ``solver.min_step`` (depends on the internal step and the
  escape refinement).
"""

from __future__ import annotations

from xml.dom.minidom import parseString
from xml.etree import ElementTree

from .interface import BY_NAME, UNITS, Kind, Role

# children of fmiModelDescription in the order of the FMI 2.0 schema
_ORDER = ("ModelExchange", "CoSimulation", "UnitDefinitions", "TypeDefinitions", "LogCategories",
          "DefaultExperiment", "VendorAnnotations", "ModelVariables", "ModelStructure")
_MIN_STEP_DEPENDS_ON = ("solver.internal_step", "solver.escape_refinement")


def finish(xml: bytes, version: str) -> bytes:
    """The completed modelDescription.xml (UTF-8 bytes) of ``xml`` from pythonfmu."""
    root = ElementTree.fromstring(xml)
    for element in root.iter():  # drop pythonfmu's indentation before indenting again
        if element.text is not None and not element.text.strip():
            element.text = None
        if element.tail is not None and not element.tail.strip():
            element.tail = None
    root.set("version", version)
    variables = root.find("ModelVariables")
    index: dict[str, int] = {}
    used_units: list[str] = []
    for i, element in enumerate(variables.findall("ScalarVariable"), start=1):
        name = element.get("name")
        variable = BY_NAME[name]  # KeyError: the slave and the table disagree
        index[name] = i
        if not element.get("description"):
            raise ValueError(f"variable {name} has no description")
        if variable.kind is Kind.REAL:
            real = element.find("Real")
            if variable.unit is not None:
                real.set("unit", variable.unit)
                if variable.unit not in used_units:
                    used_units.append(variable.unit)
        typed = element.find(variable.kind.value)
        for attribute, value in (("min", variable.minimum), ("max", variable.maximum)):
            if value is not None:
                typed.set(attribute, repr(value) if variable.kind is Kind.REAL else str(value))
    _replace(root, "UnitDefinitions", _unit_definitions(used_units))
    _replace(root, "ModelStructure", _model_structure(index))
    text = ElementTree.tostring(root, encoding="unicode")
    return parseString(text).toprettyxml(indent="  ", encoding="UTF-8")


def _unit_definitions(names: list[str]) -> ElementTree.Element:
    definitions = ElementTree.Element("UnitDefinitions")
    for name in names:
        unit = ElementTree.SubElement(definitions, "Unit", name=name)
        exponents = UNITS[name]
        if exponents is not None:
            ElementTree.SubElement(unit, "BaseUnit", {k: str(v) for k, v in exponents.items()})
    return definitions


def _model_structure(index: dict[str, int]) -> ElementTree.Element:
    structure = ElementTree.Element("ModelStructure")
    outputs = ElementTree.SubElement(structure, "Outputs")
    initial = ElementTree.SubElement(structure, "InitialUnknowns")
    for name, i in index.items():
        role = BY_NAME[name].role
        if role in (Role.OUTPUT, Role.OUTPUT_FLAG):
            ElementTree.SubElement(outputs, "Unknown", index=str(i), dependencies="")
            ElementTree.SubElement(initial, "Unknown", index=str(i), dependencies="")
        elif role is Role.CALCULATED:
            depends = " ".join(str(index[n]) for n in _MIN_STEP_DEPENDS_ON)
            ElementTree.SubElement(initial, "Unknown", index=str(i), dependencies=depends)
    return structure


def _replace(root: ElementTree.Element, tag: str, element: ElementTree.Element) -> None:
    old = root.find(tag)
    if old is not None:
        root.remove(old)
    position = 0
    rank = _ORDER.index(tag)
    for i, child in enumerate(list(root)):
        if child.tag in _ORDER and _ORDER.index(child.tag) < rank:
            position = i + 1
    root.insert(position, element)
