"""granbeam virtual shaker rig: instruments as Zenoh nodes, recorded to MCAP (docs/shaker-bridge.md)."""

from .mcap_tools import info, read_signals, salvage
from .pacing import Pacing
from .rig import Rig, RunOptions, RunResult, run_scene
from .scene import Scene, default_scene, load_scene, parse_scene
from .zenoh_config import NetworkOptions

__all__ = ["NetworkOptions", "Pacing", "Rig", "RunOptions", "RunResult", "Scene", "default_scene", "info",
           "load_scene", "parse_scene", "read_signals", "run_scene", "salvage"]
