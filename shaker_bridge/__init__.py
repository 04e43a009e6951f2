"""granbeam virtual shaker rig: instruments as Zenoh nodes, recorded to MCAP (docs/shaker-bridge.md).

The public names load on first use (PEP 562), so the command line's parser does not
import zenoh, mcap and the solver.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "info": "mcap_tools", "read_signals": "mcap_tools", "salvage": "mcap_tools",
    "Pacing": "pacing",
    "Rig": "rig", "RunOptions": "rig", "RunResult": "rig", "run_scene": "rig",
    "Scene": "scene", "default_scene": "scene", "load_scene": "scene", "parse_scene": "scene",
    "NetworkOptions": "zenoh_config",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'shaker_bridge' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
