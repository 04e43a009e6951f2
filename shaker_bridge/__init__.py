"""granbeam virtual shaker rig: instruments as Zenoh nodes, recorded to MCAP (docs/shaker-bridge.md).

The public names load on first use (PEP 562), so the command line's parser does not
import zenoh, mcap and the solver.
"""

from __future__ import annotations

from granbeam.fmu_model.lazy import lazy_exports

_EXPORTS = {
    "info": "mcap_tools", "read_signals": "mcap_tools", "salvage": "mcap_tools",
    "Pacing": "pacing",
    "Rig": "rig", "RunOptions": "rig", "RunResult": "rig", "run_scene": "rig",
    "Scene": "scene", "default_scene": "scene", "load_scene": "scene", "parse_scene": "scene",
    "NetworkOptions": "zenoh_config",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
