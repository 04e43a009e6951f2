"""Pacing of a run: a virtual clock tied to the wall clock, or as fast as possible.

The samples never depend on pacing: only when a block is released does.
"""

from __future__ import annotations

import enum
import threading
import time


class Pacing(enum.Enum):
    REALTIME = "realtime"  # block k is released when its last sample's time has passed
    FAST = "fast"  # as fast as the chain and the recorder allow


class VirtualClock:
    """Virtual time t (s) maps to wall time ``start + t``; ``wait_until`` blocks
    (interruptibly, on ``stop``) until then in real time and returns at once when fast."""

    def __init__(self, pacing: Pacing, stop: threading.Event) -> None:
        self.pacing = pacing
        self.stop = stop
        self.start = time.monotonic()
        self.overruns = 0  # blocks released later than one block after their time
        self.max_lateness = 0.0  # s

    def restart(self) -> None:
        self.start = time.monotonic()

    def wait_until(self, virtual_time: float, block_duration: float) -> None:
        if self.pacing is Pacing.FAST:
            return
        delay = self.start + virtual_time - time.monotonic()
        if delay > 0.0:
            self.stop.wait(delay)
        else:
            self.note_lateness(-delay, block_duration)

    def note_lateness(self, lateness: float, block_duration: float) -> None:
        self.max_lateness = max(self.max_lateness, lateness)
        if lateness > block_duration:
            self.overruns += 1

    def lateness(self, virtual_time: float) -> float:
        """How far the wall clock is past ``virtual_time`` (s; negative = early)."""
        return time.monotonic() - (self.start + virtual_time)
