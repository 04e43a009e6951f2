"""What arrived on each channel, and what was refused: the recorder's bookkeeping.

Every data block is checked against what its producer can have sent (the scene
fixes the channels, units, sample interval and block size: a data block ``seq``
starts at DAQ sample ``seq x block_size`` and holds 1 .. block_size samples; an
end of stream at index n has seq = ceil(n / block_size)). A block that fails is
dropped and counted by reason; the first of each reason is kept as a note.
Sequence numbers are checked per channel: gaps are reported, never filled, and a
block after a channel's end of stream withdraws that end (a forged end of stream
is contradicted by the producer's next block).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .codec import RawBlock

DROP_REASONS = ("undecodable", "unexpected_channel", "mismatched_channel", "inconsistent", "duplicate",
                "withdrawn_eos", "bad_status", "error")


@dataclass
class ChannelLog:
    """What arrived on one channel."""

    messages: int = 0
    samples: int = 0
    next_seq: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (first missing seq, count)
    out_of_order: int = 0
    eos_seq: int | None = None
    eos_withdrawn: int = 0
    dt: float | None = None
    received: set[int] = field(default_factory=set)

    @property
    def complete(self) -> bool:
        return self.eos_seq is not None and self.next_seq >= self.eos_seq + 1

    @property
    def missing(self) -> int:
        return sum(n for _, n in self.gaps)


class Accounts:
    """Per-channel logs of the expected channels and the drop counters (see the module docstring)."""

    def __init__(self, channels: dict[str, str], sample_interval: float, block_size: int) -> None:
        self.units = dict(channels)  # name -> unit
        self.dt = sample_interval
        self.block_size = block_size
        self.logs = {name: ChannelLog() for name in channels}
        self.dropped = dict.fromkeys(DROP_REASONS, 0)
        self.notes: list[str] = []
        self._noted: set[str] = set()

    def drop(self, reason: str, detail: str) -> None:
        self.dropped[reason] += 1
        if reason not in self._noted:  # log once per reason
            self._noted.add(reason)
            self.notes.append(f"dropped ({reason}): {detail}"[:300])

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def check(self, key_channel: str, raw: RawBlock) -> str | None:
        """None if ``raw`` may be recorded on ``key_channel``, else the reason to drop it."""
        if key_channel not in self.logs:
            return "unexpected_channel"
        if raw.channel != key_channel:
            return "mismatched_channel"
        if abs(raw.dt - self.dt) > 1e-9 * self.dt:
            return "inconsistent"
        b = self.block_size
        if raw.eos:
            if raw.count or raw.seq != -(-raw.index // b):
                return "inconsistent"
        elif raw.unit != self.units[key_channel] or not 0 < raw.count <= b or raw.index != raw.seq * b:
            return "inconsistent"
        log = self.logs[key_channel]
        if (raw.seq in log.received and not raw.eos) or (raw.eos and log.eos_seq is not None):
            return "duplicate"
        return None

    def record(self, channel: str, raw: RawBlock) -> None:
        """Book a block that passed ``check``."""
        log = self.logs[channel]
        seq = raw.seq
        if log.eos_seq is not None and not raw.eos and seq >= log.eos_seq:
            log.eos_seq = None  # the producer is still sending: that end of stream was not its own
            log.eos_withdrawn += 1
            self.drop("withdrawn_eos", f"{channel}: block {seq} arrived after an end of stream; "
                                       "that end of stream is withdrawn")
        if seq > log.next_seq:
            log.gaps.append((log.next_seq, seq - log.next_seq))
        elif seq < log.next_seq:
            log.out_of_order += 1
            self._fill(log, seq)
        log.next_seq = max(log.next_seq, seq + 1)
        log.messages += 1
        log.dt = raw.dt
        if raw.eos:
            log.eos_seq = seq
        else:
            log.received.add(seq)
            log.samples += raw.count

    @staticmethod
    def _fill(log: ChannelLog, seq: int) -> None:
        """A late block fills (part of) a gap reported earlier."""
        for k, (first, count) in enumerate(log.gaps):
            if first <= seq < first + count:
                pieces = [(first, seq - first), (seq + 1, first + count - seq - 1)]
                log.gaps[k:k + 1] = [(a, n) for a, n in pieces if n > 0]
                return

    def written(self) -> int:
        """Blocks of every expected channel written (the generator's credit)."""
        return min((log.next_seq for log in self.logs.values()), default=0)

    @property
    def complete(self) -> bool:
        return all(log.complete for log in self.logs.values())

    @property
    def gaps(self) -> int:
        return sum(log.missing for log in self.logs.values())
