"""granbeam: a steel beam in granular media as a fractional-order softening Duffing model, with its
solver, FMUs, virtual shaker rig and analysis (docs/model.md, docs/architecture.md).

The three parts are ``granbeam.fmu_model`` (model, solver, FMUs), ``granbeam.shaker_bridge`` (the
virtual rig and its logs) and ``granbeam.analysis`` (theory, sweeps, replay). The names below are
the main API, loaded on first use (PEP 562) so that ``import granbeam`` costs no numba or scipy.
"""

from __future__ import annotations

import os

# In a source checkout the three parts are folders beside this one (an install puts them inside it):
# searching the checkout as well lets a checkout on PYTHONPATH import as an install does (an
# embedded interpreter that reads no .pth file, such as a C master's, sees no editable install).
_CHECKOUT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if (os.path.isfile(os.path.join(_CHECKOUT, "pyproject.toml"))
        and not os.path.isdir(os.path.join(__path__[0], "fmu_model"))
        and all(os.path.isfile(os.path.join(_CHECKOUT, part, "__init__.py"))
                for part in ("fmu_model", "shaker_bridge", "analysis"))):
    __path__.append(_CHECKOUT)

from .fmu_model import __version__  # noqa: E402
from .fmu_model.lazy import lazy_exports  # noqa: E402

_EXPORTS = {
    **{name: "fmu_model" for name in (
        "GranbeamError", "ParameterError", "SolverError", "MemoryMethod", "Beam", "BeamSystem", "Damping",
        "GranularLoad", "HarmonicDrive", "ModalOscillator", "ScaledOscillator", "PRESETS", "Preset",
        "get_preset", "RunStatus", "Solver", "SolverOptions", "SolverState", "Trajectory")},
    "beam_modal_system": "fmu_model.modes", "ModalSystemSolver": "fmu_model.modes",
    "chaos_threshold": "analysis.melnikov",
    "Scene": "shaker_bridge", "load_scene": "shaker_bridge", "default_scene": "shaker_bridge",
    "run_scene": "shaker_bridge",
}

__all__ = ["__version__", *sorted(_EXPORTS)]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
