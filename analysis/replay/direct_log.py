"""Moved to ``shaker_bridge.direct_log`` (the in-process runner belongs to the rig); kept so
existing imports keep working."""

from shaker_bridge.direct_log import write_direct_log

__all__ = ["write_direct_log"]
