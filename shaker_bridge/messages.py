"""Messages of the rig: blocks of samples, status, end of stream (JSON on the wire and in MCAP).

A ``Block`` carries ``count`` samples of one channel taken at
``t0 + k * dt`` (k = 0 .. count-1) on the virtual DAQ clock (s from the start
of the run), with ``seq`` counting the channel's blocks from 0 and ``index``
the first sample's number on the clock. The last message of a channel has
``eos = true`` and no samples; its ``seq`` is one past the last block.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import numpy as np
import orjson

from fmu_model.errors import ParameterError

SCHEMA_VERSION = 1
BLOCK_SCHEMA_NAME = "granbeam.SampleBlock"
STATUS_SCHEMA_NAME = "granbeam.NodeStatus"

BLOCK_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": BLOCK_SCHEMA_NAME,
    "description": "A block of uniformly sampled values of one channel of the virtual shaker rig",
    "type": "object",
    "properties": {
        "channel": {"type": "string", "description": "channel name, e.g. gauge/1"},
        "seq": {"type": "integer", "minimum": 0, "description": "block number on this channel, from 0"},
        "index": {"type": "integer", "minimum": 0, "description": "DAQ sample number of samples[0]"},
        "t0": {"type": "number", "description": "virtual time of samples[0] (s from run start)"},
        "dt": {"type": "number", "exclusiveMinimum": 0, "description": "sample interval (s)"},
        "count": {"type": "integer", "minimum": 0, "description": "len(samples)"},
        "unit": {"type": "string", "description": "unit of the samples (SI)"},
        "samples": {"type": "array", "items": {"type": ["number", "null"]},
                    "description": "values in unit; null after the beam escaped over the saddle"},
        "settings": {
            "type": "array",
            "description": "command channel only: generator settings in force in this block",
            "items": {"type": "object", "properties": {
                "start": {"type": "integer", "description": "first DAQ sample of the setting"},
                "amplitude": {"type": "number", "description": "V peak"},
                "frequency": {"type": "number", "description": "Hz at start"},
                "sweep_rate": {"type": "number", "description": "Hz/s"},
                "source": {"type": "string", "enum": ["program", "control"]}}},
        },
        "eos": {"type": "boolean", "description": "end of stream: no samples follow"},
        "wall_time": {"type": "number", "description": "publisher's wall clock at sending (s, Unix)"},
        "origin_time": {"type": "number",
                        "description": "wall clock (s, Unix) when the generator released this block index"},
    },
    "required": ["channel", "seq", "index", "t0", "dt", "count", "unit", "samples"],
}

STATUS_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": STATUS_SCHEMA_NAME,
    "description": "Low-rate status of one node of the virtual shaker rig",
    "type": "object",
    "properties": {
        "node": {"type": "string"},
        "seq": {"type": "integer"},
        "state": {"type": "string", "enum": ["starting", "running", "finished", "failed"]},
        "virtual_time": {"type": "number", "description": "s of signal processed"},
        "blocks": {"type": "integer"},
        "overruns": {"type": "integer", "description": "blocks finished later than one block after real time"},
        "detail": {"type": "object"},
        "wall_time": {"type": "number"},
    },
    "required": ["node", "seq", "state", "virtual_time", "blocks"],
}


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
        """JSON bytes (orjson: shortest round-trip floats, NaN as null)."""
        message = dict(header or self.header())
        message["samples"] = np.ascontiguousarray(self.samples, dtype=np.float64)
        return orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)

    @classmethod
    def decode(cls, payload: bytes) -> Block:
        try:
            m = orjson.loads(payload)
            return cls(channel=m["channel"], seq=int(m["seq"]), index=int(m["index"]),
                       dt=float(m["dt"]), unit=m["unit"], samples=_samples_array(m["samples"]),
                       settings=tuple(m.get("settings", ())), eos=bool(m.get("eos", False)),
                       wall_time=float(m.get("wall_time", 0.0)),
                       origin_time=float(m.get("origin_time", 0.0)))
        except (orjson.JSONDecodeError, ValueError, KeyError, TypeError) as error:
            raise ParameterError("message", payload[:80], f"a {BLOCK_SCHEMA_NAME} JSON object ({error})") from None


def _samples_array(values: list) -> np.ndarray:
    try:
        return np.asarray(values, dtype=float)
    except TypeError:  # nulls after an escape
        return np.asarray([np.nan if v is None else v for v in values], dtype=float)


def end_of_stream(channel: str, seq: int, index: int, dt: float, unit: str) -> Block:
    return Block(channel, seq, index, dt, unit, np.zeros(0), eos=True)


def schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, indent=1).encode()
