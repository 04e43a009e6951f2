"""The FMU's variables: one table that the slave registers and the builder
annotates (units, dependencies). SI units throughout.

Parameter defaults come from the ``experiment-h45`` preset (docs/model.md section 1),
so the FMU and ``granbeam simulate --preset experiment-h45`` start from the same
beam. The drive is the point force F_d at ``drive_position`` plus the internal sine
source, which by default plays the preset's drive (``source.F0`` = 2 N at 350 Hz, a periodic
response from rest), so an FMU run with no input moves the beam; a master that drives
through ``F_d`` alone sets ``source.F0`` = 0.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

from ..presets import EXPERIMENT_FORCE, EXPERIMENT_FREQUENCY, experiment_h45
from ..solver import SolverOptions

MODEL_NAME = "GranularBeam"  # modelName and modelIdentifier of both FMUs
GAUGE_COUNT = 3
MAX_MODES = 5  # Galerkin modes the FMU may carry


class Kind(enum.Enum):
    """FMI base type of a variable."""

    REAL = "Real"
    INTEGER = "Integer"
    BOOLEAN = "Boolean"


class Role(enum.Enum):
    """What a variable is to the master: (causality, variability, initial)."""

    FIXED = ("parameter", "fixed", None)  # set before initialization only
    TUNABLE = ("parameter", "tunable", None)  # may change between steps
    CALCULATED = ("calculatedParameter", "fixed", "calculated")
    INPUT = ("input", "continuous", None)
    OUTPUT = ("output", "continuous", "calculated")
    OUTPUT_FLAG = ("output", "discrete", "calculated")

    @property
    def causality(self) -> str:
        return self.value[0]

    @property
    def variability(self) -> str:
        return self.value[1]

    @property
    def initial(self) -> str | None:
        return self.value[2]


# The solver step the FMU accepts (s): the scene's plant.step range; below it a communication
# step would need more internal steps than one call may take (MAX_INTERNAL_STEPS_PER_CALL).
MIN_INTERNAL_STEP = 1e-9
MAX_INTERNAL_STEP = 1e-3


@dataclass(frozen=True)
class Variable:
    """One FMU variable: ``unit`` is a name from ``UNITS`` (None = no unit)."""

    name: str
    kind: Kind
    role: Role
    unit: str | None
    description: str
    start: float | int | bool | None = None
    minimum: float | int | None = None
    maximum: float | int | None = None


# unit name -> SI base-unit exponents (kg, m, s) and factor; None = no base units
# (beta_0 carries s^q with a fractional q, which FMI base units cannot spell)
UNITS: dict[str, dict[str, int] | None] = {
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "s": {"s": 1},
    "Hz": {"s": -1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "Pa.s": {"kg": 1, "m": -1, "s": -1},
    "kg/m3": {"kg": 1, "m": -3},
    "N/m2": {"kg": 1, "m": -1, "s": -2},
    "N/m4": {"kg": 1, "m": -3, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N.s^q/m2": None,
    "m/m": {},
}


def _variables() -> tuple[Variable, ...]:
    preset = experiment_h45()
    system = preset.beam_system
    beam, load, damping = system.beam, system.load, system.damping
    options = SolverOptions(step=preset.step)
    R, I, B = Kind.REAL, Kind.INTEGER, Kind.BOOLEAN
    F, T = Role.FIXED, Role.TUNABLE
    table = [
        Variable("beam.length", R, F, "m", "beam length L between the supports", beam.length),
        Variable("beam.width", R, F, "m", "beam width b", beam.width),
        Variable("beam.thickness", R, F, "m", "beam thickness T_h", beam.thickness),
        Variable("beam.youngs_modulus", R, F, "Pa", "Young's modulus E of the beam", beam.youngs_modulus),
        Variable("beam.density", R, F, "kg/m3", "density rho of the beam", beam.density),
        Variable("load.linear_stiffness", R, F, "N/m2",
                 "k_L: linear stiffness of the beads per unit beam length", load.linear_stiffness),
        Variable("load.cubic_stiffness", R, F, "N/m4",
                 "k_N: cubic stiffness of the beads per unit length (negative = softening)",
                 load.cubic_stiffness),
        Variable("load.order", R, F, None,
                 "q: order of the Caputo derivative of the bead inertia-viscous load, 1 < q < 2",
                 load.order),
        Variable("load.viscous_coefficient", R, F, "N.s^q/m2",
                 "beta_0: inertia-viscous coefficient of the beads per unit length (N s^q / m^2)",
                 load.viscous_coefficient),
        Variable("load.depth", R, F, "m", "burial depth H at which the load was identified (informative)",
                 load.depth),
        Variable("damping.measured", B, F, None,
                 "true: use damping.modal (for every mode); false: project damping.kelvin_voigt on each mode",
                 True),
        Variable("damping.modal", R, F, "N.s/m", "measured modal damping c of the mode", damping.modal),
        Variable("damping.kelvin_voigt", R, F, "Pa.s", "Kelvin-Voigt structural damping eta",
                 damping.kelvin_voigt),
        Variable("mode", I, F, None, "Galerkin mode n the beam is projected on (1 = first); "
                 "must be 1 when modes > 1", system.mode, minimum=1),
        Variable("modes", I, F, None, f"number N of Galerkin modes, 1 .. {MAX_MODES}: 1 = mode alone, "
                 "N > 1 = modes 1 .. N coupled by the cubic load", 1, minimum=1, maximum=MAX_MODES),
        Variable("drive_position", R, F, "m", "xi: where the exciter's force acts, from the left support",
                 system.drive_position),
    ]
    for i, x in enumerate(system.gauge_positions):
        table.append(Variable(f"gauge_positions[{i + 1}]", R, F, "m",
                              f"position of strain gauge {i + 1} on the bottom surface, from the left support",
                              x))
    table += [
        Variable("solver.internal_step", R, F, "s",
                 f"time step of the fractional solver (shrunk to fit each communication step), "
                 f"{MIN_INTERNAL_STEP:g} .. {MAX_INTERNAL_STEP:g}",
                 options.step, minimum=MIN_INTERNAL_STEP, maximum=MAX_INTERNAL_STEP),
        Variable("solver.tolerance", R, F, None,
                 "relative error of the sum-of-exponentials memory kernel, 1e-15 .. 1e-2",
                 options.tolerance, minimum=1e-15, maximum=1e-2),
        Variable("solver.escape_refinement", I, F, None,
                 "an escape is confirmed at internal_step / this; also sets the smallest communication step",
                 options.escape_refinement, minimum=1, maximum=64),
        Variable("solver.memory_horizon_steps", R, F, None,
                 "lags (in internal steps) over which the memory tolerance is guaranteed, 10 .. 1e15",
                 options.memory_horizon_steps, minimum=10.0, maximum=1e15),
        Variable("solver.min_step", R, Role.CALCULATED, "s",
                 "smallest communication step accepted = internal_step / escape_refinement"),
        Variable("source.F0", R, T, "N",
                 "amplitude F0 of the internal sine source at the drive point (the experiment preset's "
                 "periodic drive by default; 0 = off, to drive through F_d alone; adds to F_d)",
                 EXPERIMENT_FORCE),
        Variable("source.frequency", R, T, "Hz", "frequency f of the internal sine source",
                 EXPERIMENT_FREQUENCY),
        Variable("F_d", R, Role.INPUT, "N",
                 "drive force the exciter applies at drive_position, positive upwards (held over each step)",
                 0.0),
        Variable("midspan.deflection", R, Role.OUTPUT, "m",
                 "deflection w(L/2) of the beam centre, positive along the drive force"),
        Variable("midspan.velocity", R, Role.OUTPUT, "m/s", "velocity of the beam centre"),
        Variable("modal.displacement", R, Role.OUTPUT, "m",
                 "modal amplitude U_n of the Galerkin mode (U_1 of the first mode when modes > 1)"),
    ]
    for i in range(GAUGE_COUNT):
        table.append(Variable(f"strain[{i + 1}]", R, Role.OUTPUT, "m/m",
                              f"bending strain at gauge {i + 1} on the bottom surface "
                              "(negative when the beam bends upwards)"))
    table += [
        Variable("bead_force", R, Role.OUTPUT, "N",
                 "inertia-viscous force of the beads on the beam (beta_0 D^q w term), as the point force "
                 "at drive_position doing the same modal work (several modes: closest in least squares), "
                 "positive along F_d; mean over the last internal step"),
        Variable("escaped", B, Role.OUTPUT_FLAG, None,
                 "true once the beam has left the potential well (the run stops with fmi2Discard)"),
    ]
    return tuple(_bounded(v) for v in table)


# Open bounds as FMI min/max, which are inclusive: the nearest double inside the bound
_ABOVE_ZERO = math.nextafter(0.0, 1.0)  # x > 0: 5e-324, the smallest positive double
# The range of each value the model refuses outside of (validation.check_value, value_range in
# native/beam_model.c; tests/test_native_model.py holds the two to these numbers), as min/max in
# modelDescription.xml. Positions also lie on the beam (<= beam.length), checked at initialization.
_BOUNDS: dict[str, tuple[float | None, float | None]] = {
    **{name: (_ABOVE_ZERO, None) for name in (
        "beam.length", "beam.width", "beam.thickness", "beam.youngs_modulus", "beam.density")},
    **{name: (0.0, None) for name in (
        "load.linear_stiffness", "load.viscous_coefficient", "load.depth", "damping.modal",
        "damping.kelvin_voigt", "drive_position", "gauge_positions[1]", "gauge_positions[2]",
        "gauge_positions[3]", "source.F0", "source.frequency")},
    "load.order": (math.nextafter(1.0, 2.0), math.nextafter(2.0, 1.0)),  # 1 < q < 2
}


def _bounded(variable: Variable) -> Variable:
    if variable.name not in _BOUNDS:
        return variable
    minimum, maximum = _BOUNDS[variable.name]
    return dataclasses.replace(variable, minimum=minimum, maximum=maximum)


VARIABLES: tuple[Variable, ...] = _variables()
BY_NAME: dict[str, Variable] = {v.name: v for v in VARIABLES}
REFERENCE: dict[str, int] = {v.name: i for i, v in enumerate(VARIABLES)}  # value reference = position
SETTABLE = tuple(v.name for v in VARIABLES if v.role in (Role.FIXED, Role.TUNABLE, Role.INPUT))
OUTPUTS = tuple(v.name for v in VARIABLES if v.role in (Role.OUTPUT, Role.OUTPUT_FLAG))
DEFAULT_STOP_TIME = experiment_h45().t_final  # s
DEFAULT_COMMUNICATION_STEP = 5e-5  # s: 20 kHz, the rate of a strain-gauge analyser
# Internal solver steps one fmi2DoStep may take: at the solver's 1-10 M steps/s a call stays
# under about a second; a longer communication step is refused at once (the master splits it).
MAX_INTERNAL_STEPS_PER_CALL = 1_000_000


def start_values() -> dict[str, float | int | bool]:
    """The interface's start value of every settable variable, by name (a new dict)."""
    return {v.name: v.start for v in VARIABLES if v.start is not None}
