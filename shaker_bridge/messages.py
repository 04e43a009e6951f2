"""Messages of the rig: blocks of samples, status, end of stream.

A ``Block`` carries ``count`` samples of one channel taken at
``t0 + k * dt`` (k = 0 .. count-1) on the virtual DAQ clock (s from the start
of the run), with ``seq`` counting the channel's blocks from 0 and ``index``
the first sample's number on the clock. The last message of a channel has
``eos = true`` and no samples; its ``seq`` is one past the last block.

On the wire a block is a protobuf ``granbeam.rig.SampleBlock``
(``shaker_bridge/rig_log/schemas/granbeam_rig.proto``), the bytes the log
stores, so the recorder writes payloads through. Its samples are float64
unless the block's ``coding`` says float32 or ADC counts
(``rig_log.codec.Coding``; ``rig_log.channels.codings`` gives each channel's).
Statuses stay JSON (``STATUS_SCHEMA``). The Zenoh attachment of a block is its
``header()`` as JSON, so a subscriber can check sequence numbers cheaply.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from granbeam.fmu_model.errors import ParameterError

from .rig_log.codec import F64, Coding, DecodeError, decode_raw, decode_samples, encode_block
from .rig_log.schemas import BLOCK_SCHEMA_NAME, STATUS_SCHEMA, STATUS_SCHEMA_NAME, schema_bytes

__all__ = ["BLOCK_SCHEMA_NAME", "STATUS_SCHEMA", "STATUS_SCHEMA_NAME", "Block", "Coding", "end_of_stream",
           "schema_bytes"]


@dataclass(frozen=True, eq=False)
class Block:
    """One message of samples (see the module docstring)."""

    channel: str
    seq: int
    index: int
    dt: float
    unit: str
    samples: np.ndarray
    settings: tuple[dict, ...] = ()
    eos: bool = False
    wall_time: float = field(default=0.0)
    origin_time: float = 0.0
    coding: Coding = F64

    @property
    def t0(self) -> float:
        return self.index * self.dt

    @property
    def count(self) -> int:
        return int(self.samples.size)

    def header(self) -> dict:
        """Every field but the samples (sent as the Zenoh attachment, so a recorder
        need not parse the samples to check sequence numbers)."""
        header = {"channel": self.channel, "seq": self.seq, "index": self.index, "t0": self.t0,
                  "dt": self.dt, "count": self.count, "unit": self.unit, "eos": self.eos,
                  "wall_time": self.wall_time or time.time(), "origin_time": self.origin_time}
        if self.settings:
            header["settings"] = list(self.settings)
        return header

    def encode(self, header: dict | None = None) -> bytes:
        """SampleBlock protobuf bytes (the samples in ``coding``)."""
        return encode_block(header or self.header(), self.samples, self.coding)

    @classmethod
    def decode(cls, payload: bytes) -> Block:
        try:
            raw = decode_raw(payload)
            block = cls.__new__(cls)  # frozen: fields set once, without __init__'s cost (a node decodes every block)
            object.__setattr__(block, "__dict__", {
                "channel": raw.channel, "seq": raw.seq, "index": raw.index, "dt": raw.dt, "unit": raw.unit,
                "samples": decode_samples([raw]), "settings": raw.settings, "eos": raw.eos,
                "wall_time": raw.wall_time, "origin_time": raw.origin_time, "coding": F64})
            return block
        except (DecodeError, ValueError, TypeError) as error:
            raise ParameterError("message", bytes(payload[:80]),
                                 f"a {BLOCK_SCHEMA_NAME} protobuf message ({error})") from None


def end_of_stream(channel: str, seq: int, index: int, dt: float, unit: str) -> Block:
    return Block(channel, seq, index, dt, unit, np.zeros(0), eos=True)
