"""Offline replay of granbeam rig logs (MCAP): read, classify each level, compare thresholds.

``read_log`` (``log``) turns a log into per-channel arrays with gaps reported;
``analyse_run`` (``levels``) analyses each amplitude level; ``report`` writes the
page with the figures of ``granbeam.analysis.figures.replay``; ``granbeam analyze`` is the command
(``granbeam.analysis.replay_cli``). See docs/replay.md.
"""

from .levels import (
    GaugeCoherence,
    Level,
    LevelAnalysis,
    ReplayOptions,
    ReplayResult,
    analyse_level,
    analyse_run,
    find_levels,
    melnikov_threshold,
)
from .log import ChannelData, Gap, LogError, RunLog, read_log

__all__ = [
    "ChannelData", "Gap", "GaugeCoherence", "Level", "LevelAnalysis", "LogError", "ReplayOptions",
    "ReplayResult", "RunLog", "analyse_level", "analyse_run", "find_levels", "melnikov_threshold",
    "read_log",
]
