"""What the drive chain did to the force: samples the amplifier clipped and the exciter
limited in a span of the run (from the recorded channels and the scene's limits), and the
chain's own counters from the last status each node sent (``RunLog.statuses``)."""

from __future__ import annotations

import numpy as np

from granbeam.shaker_bridge.rig_log.reader import StreamedChannel

from .log import RunLog

CURRENT = "amplifier/current"
FORCE = "exciter/force"
COUNTERS = ("clipped", "limited", "saturated", "escaped", "dropped", "watchdog")


PIECE = 1 << 20  # samples read at a time (a level of any length is counted in bounded memory)


def _at_limit(log: RunLog, name: str, limit: float | None, lo: int, hi: int) -> int | None:
    channel = log.channels.get(name)
    if channel is None or limit is None:
        return None
    if isinstance(channel, StreamedChannel):  # reads only the blocks whose peak reaches the limit
        return channel.count_at_least(limit, lo, hi)
    total = 0
    for p in range(lo, hi, PIECE):
        x = channel.span(p, min(hi, p + PIECE))
        total += int(np.count_nonzero(np.abs(x[np.isfinite(x)]) >= limit))
    return total


def chain_counts(log: RunLog, lo: int, hi: int) -> dict:
    """Samples lo..hi at the amplifier's clip (``amplifier_clipped``) and at the exciter's
    force limit (``exciter_limited``); a key is absent when the log has no such part."""
    scene = log.scene
    if scene is None:
        return {}
    out = {}
    if scene.amplifier is not None:
        out["amplifier_clipped"] = _at_limit(log, CURRENT, scene.amplifier.clip, lo, hi)
    if scene.exciter is not None:
        out["exciter_limited"] = _at_limit(log, FORCE, scene.exciter.force_limit, lo, hi)
    return {k: v for k, v in out.items() if v is not None}


def chain_status(log: RunLog) -> dict:
    """node -> its counters (``COUNTERS``) in the last status it sent that the log holds."""
    last: dict[str, dict] = {}
    for status in log.statuses:
        node = status.get("node")
        if isinstance(node, str) and isinstance(status.get("detail"), dict):
            last[node] = status
    return {node: {k: v for k, v in status["detail"].items() if k in COUNTERS}
            for node, status in last.items()}
