"""Checks of one FMU variable value where it enters (fmi2Set*, ``--set``): each value
is checked by the constructor that owns it (Beam, GranularLoad, Damping, SolverOptions),
positions against the beam at initialization (``fmu_computation.FmuComputation.from_values``)."""

from __future__ import annotations

from typing import Any

from ..errors import ParameterError, check_finite, check_non_negative
from .interface import BY_NAME, Kind
from .fmu_computation import GROUPS, check_modes, damping, group, solver_options


def check_value(name: str, value: Any, values: dict[str, Any]) -> Any:
    """``value`` for variable ``name`` if valid given the other ``values``, else
    ParameterError naming the FMU variable and the allowed range."""
    variable = BY_NAME[name]
    if variable.kind is Kind.BOOLEAN:
        return bool(value)
    if variable.kind is Kind.INTEGER:
        value = int(value)
    else:
        value = check_finite(name, value)
    trial = {**values, name: value}
    prefix = name.split(".")[0]
    try:
        if prefix in GROUPS:
            group(prefix, trial)
        elif prefix == "damping":
            damping({**trial, "damping.measured": True})
        elif prefix == "solver":
            solver_options(trial)
        elif name == "mode" and value < 1:
            raise ParameterError(name, value, "an integer >= 1")
        elif name == "modes":
            check_modes(value)  # the range here; mode = 1 is checked at initialization
        elif name == "drive_position" or name.startswith("gauge_positions[") or prefix == "source":
            check_non_negative(name, value)
    except ParameterError as error:
        raise ParameterError(name, value, error.allowed) from None
    low, high = variable.minimum, variable.maximum  # the range modelDescription.xml declares
    if (low is not None and value < low) or (high is not None and value > high):
        kind = "an integer " if variable.kind is Kind.INTEGER else ""
        if low is not None and high is not None:
            allowed = f"{kind}{low:g} .. {high:g}"
        else:
            allowed = f"{kind}>= {low:g}" if high is None else f"{kind}<= {high:g}"
        raise ParameterError(name, value, allowed)
    return value


def resolve(overrides: dict[str, Any] | None) -> dict[str, Any]:
    """Every settable variable's value: the interface's start values with ``overrides``
    applied and checked one by one, then together (ParameterError naming the variable)."""
    from .interface import SETTABLE, start_values
    from .fmu_computation import FmuComputation

    values = start_values()
    for name, value in (overrides or {}).items():
        if name not in SETTABLE:
            raise ParameterError("default", name, f"one of {', '.join(SETTABLE)}")
        values[name] = check_value(name, value, values)
    FmuComputation.from_values(values)  # the checks across parameters
    return values
