"""What the FMU computes, in Python: the beam, solver and output projection a set of
FMU variable values describes (the pythonfmu FMU's model and ``granbeam fmu check``'s reference).

Each communication step is one ``Solver.run`` with the drive force held
(docs/model.md sections 3-4). The solver of ``modes`` modes (mode ``mode`` alone, or modes
1..N) and the force gain it takes come from ``modes.point_force_solver``, the outputs from
``ModalProjection``: nothing here depends on the mode count.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..errors import ParameterError, check_non_negative
from ..memory import MemoryMethod
from ..modes import ModalProjection, point_force_solver
from ..parameters import Beam, BeamSystem, Damping, GranularLoad, HarmonicDrive
from ..solver import BaseSolver, SolverOptions, SolverState
from .interface import GAUGE_COUNT, MAX_MODES, VARIABLES, Role

NO_RECORDING = None  # Solver.run keeps only the final state
TWO_PI = 2.0 * np.pi

# parameter groups: FMU variable "<prefix>.<field>" for every field of the dataclass
GROUPS: dict[str, type] = {"beam": Beam, "load": GranularLoad}
_SOLVER_NAMES = {"step": "solver.internal_step", "tolerance": "solver.tolerance",
                 "escape_refinement": "solver.escape_refinement",
                 "memory_horizon_steps": "solver.memory_horizon_steps",
                 "min_lag": "solver.internal_step"}


def fmu_name(model_name: str) -> str:
    """FMU variable name of a model parameter named in a ParameterError."""
    if model_name.startswith("gauge_positions["):
        return f"gauge_positions[{int(model_name[16:-1]) + 1}]"
    return _SOLVER_NAMES.get(model_name, model_name)


def group(prefix: str, values: dict[str, Any]):
    """The dataclass of group ``prefix`` (``GROUPS``) built from the FMU values."""
    cls = GROUPS[prefix]
    return cls(**{f.name: values[f"{prefix}.{f.name}"] for f in fields(cls)})


def damping(values: dict[str, Any]) -> Damping:
    return Damping(modal=values["damping.modal"] if values["damping.measured"] else None,
                   kelvin_voigt=values["damping.kelvin_voigt"])


def solver_options(values: dict[str, Any]) -> SolverOptions:
    return SolverOptions(step=values["solver.internal_step"], memory=MemoryMethod.FAST,
                         tolerance=values["solver.tolerance"],
                         memory_horizon_steps=values["solver.memory_horizon_steps"],
                         escape_refinement=int(values["solver.escape_refinement"]))


def check_modes(n_modes: int) -> int:
    """``modes`` if in 1 .. MAX_MODES (with ``mode`` it is checked by ``modes.point_force_solver``)."""
    if not 1 <= n_modes <= MAX_MODES:
        raise ParameterError("modes", n_modes, f"an integer 1 .. {MAX_MODES}")
    return n_modes


def fixed_key(values: dict[str, Any]) -> tuple:
    """The values of the fixed parameters: equal keys build equal models."""
    return tuple(values[v.name] for v in VARIABLES if v.role is Role.FIXED)


_OBSERVED = ("midspan.deflection", "midspan.velocity") + tuple(f"strain[{i + 1}]" for i in range(GAUGE_COUNT))


@dataclass(frozen=True)
class FmuComputation:
    """What exitInitializationMode builds from the parameters: system, solver, output
    projection, and ``force_gain``: the solver's forcing per newton of point force at the drive."""

    system: BeamSystem
    solver: BaseSolver
    projection: ModalProjection
    force_gain: float
    key: tuple = field(repr=False)

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> FmuComputation:
        try:
            system = BeamSystem(beam=group("beam", values), load=group("load", values), damping=damping(values),
                                mode=int(values["mode"]), drive_position=values["drive_position"],
                                gauge_positions=tuple(values[f"gauge_positions[{i + 1}]"]
                                                      for i in range(GAUGE_COUNT)))
            n_modes = check_modes(int(values["modes"]))
            solver, gain = point_force_solver(system, n_modes, solver_options(values))
            projection = ModalProjection.of(system, n_modes)
        except ParameterError as error:
            raise ParameterError(fmu_name(error.name), error.value, error.allowed) from None
        return cls(system=system, solver=solver, projection=projection, force_gain=gain, key=fixed_key(values))

    @property
    def n_modes(self) -> int:
        return self.projection.n_modes

    def drive(self, force_amplitude: float, frequency: float) -> HarmonicDrive:
        """The solver's drive for the sine source F0 (N) at f (Hz) at the drive point."""
        check_non_negative("source.F0", force_amplitude)
        check_non_negative("source.frequency", frequency)
        return HarmonicDrive(force_amplitude * self.force_gain, TWO_PI * frequency)

    def held_force(self, force: float) -> float:
        """The solver's constant force for the point force F_d (N) at the drive point."""
        return force * self.force_gain

    def outputs(self, state: SolverState, bead_force: float | np.ndarray) -> dict[str, float]:
        """The FMU's real outputs of a solver state and the run's ``Trajectory.bead_force``."""
        u = self.solver.displacement(state)
        values = dict(zip(_OBSERVED, self.projection.observe(u, self.solver.velocity(state))))
        values["modal.displacement"] = float(np.atleast_1d(u)[0])
        values["bead_force"] = self.projection.bead_point_force(bead_force)
        return values
