"""granbeam model core: parameters, presets and the fractional solver (MODEL.md sections 2-4)."""

from .errors import GranbeamError, ParameterError, SolverError
from .memory import MemoryMethod, SumOfExponentials, sum_of_exponentials
from .parameters import (
    Beam,
    BeamSystem,
    Damping,
    GranularLoad,
    HarmonicDrive,
    ModalOscillator,
    ScaledOscillator,
)
from .presets import PRESETS, Preset, get_preset
from .solver import RunStatus, Solver, SolverOptions, SolverState, Trajectory

__all__ = [
    "Beam", "BeamSystem", "Damping", "GranbeamError", "GranularLoad", "HarmonicDrive",
    "MemoryMethod", "ModalOscillator", "PRESETS", "ParameterError", "Preset", "RunStatus",
    "ScaledOscillator", "Solver", "SolverError", "SolverOptions", "SolverState",
    "SumOfExponentials", "Trajectory", "get_preset", "sum_of_exponentials",
]
