"""granbeam model core: parameters, presets and the fractional solver (docs/model.md sections 2-4).

The public names load on first use (PEP 562), so ``import granbeam.fmu_model.cli_options`` or
``granbeam.fmu_model.errors`` does not import numba and scipy: the command line starts at once.
"""

from __future__ import annotations

from .lazy import lazy_exports

__version__ = "0.2.0"

_EXPORTS = {
    "GranbeamError": "errors", "ParameterError": "errors", "SolverError": "errors",
    "MemoryMethod": "memory", "SumOfExponentials": "memory", "sum_of_exponentials": "memory",
    "Beam": "parameters", "BeamSystem": "parameters", "Damping": "parameters",
    "GranularLoad": "parameters", "HarmonicDrive": "parameters", "ModalOscillator": "parameters",
    "ScaledOscillator": "parameters",
    "PRESETS": "presets", "Preset": "presets", "get_preset": "presets",
    "RunStatus": "solver", "Solver": "solver", "SolverOptions": "solver", "SolverState": "solver",
    "Trajectory": "solver",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
