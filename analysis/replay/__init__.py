"""Offline replay of granbeam rig logs (MCAP): read, classify each level, compare thresholds.

``read_log`` (``log``) turns a log into per-channel arrays with gaps reported;
``analyse_run`` (``levels``) analyses each amplitude level; ``report`` writes the
page with the figures of ``granbeam.analysis.figures.replay``; ``granbeam analyze`` is the command
(``granbeam.analysis.replay_cli``). See docs/replay.md.
"""

from granbeam.fmu_model.lazy import lazy_exports

# loaded on first use: reading a log (``log``) does not pay for the analysis's scipy imports, so a
# file that is not a log is refused before them
_EXPORTS = {
    **dict.fromkeys(("GaugeCoherence", "Level", "LevelAnalysis", "ReplayOptions", "ReplayResult", "analyse_level",
                     "analyse_run", "find_levels", "melnikov_threshold"), "levels"),
    **dict.fromkeys(("ChannelData", "Gap", "LogError", "RunLog", "read_log"), "log"),
}
__all__ = [*sorted(_EXPORTS)]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
