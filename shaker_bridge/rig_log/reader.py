"""The one reader of rig logs: profile granbeam-rig/2 (protobuf blocks) and version 1 (JSON blocks).

``read_run(path)`` walks the file once (``mcap_file.Scanner``: damaged chunks
and records are skipped and counted, a cut end stops the walk) and returns
``RunContents``: each channel on its DAQ clock (t = index * dt; missing blocks
reported as ``Gap`` and read as NaN, so a sample's position is its time), the
node statuses, the level changes, every metadata record, the scene
(``Scene.from_dict`` of the structured record, else the TOML) and what the walk
met. Previews are left in their chunks undecoded.

The walk keeps no samples: it checks every block (its header, its count against
its bytes, its index against its sequence number and log time, then its samples
decoded once and let go) and keeps, per channel, where each block lies (the
chunk's file position and the block's place in it). A channel's ``span(a, b)``
inflates only the chunks holding samples a .. b (an LRU of inflated chunks, at
most ``CHUNK_CACHE_BYTES``), so what a reader holds is what it asks for;
``samples`` (the whole channel) is built on first use. A block that fails a check
is dropped, counted (``RunContents.dropped_blocks``) and named in a warning; the
rest of the log is read. Blocks outside chunks and version 1 JSON blocks are kept
in memory as read (no granbeam writer puts them there in long logs).
"""

from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import orjson

from granbeam.fmu_model.errors import GranbeamError, ParameterError

from ..scene import Scene, parse_scene
from .codec import DecodeError, RawBlock, SampleCoding, block_stats, decode_many, decode_samples
from .mcap_file import MAGIC, OP_CHUNK, NotMcapError, ScanReport, Scanner, SummaryError, read_summary
from .schemas import (
    BLOCK_SCHEMA_NAME,
    LEVEL_SCHEMA_NAME,
    PREVIEW_SCHEMA_NAME,
    PROFILE,
    STATUS_SCHEMA_NAME,
    V1_BLOCK_SCHEMA_NAME,
    message_class,
)

MAX_SAMPLES = 2**31  # one channel's array (16 GiB): a larger claim is a damaged or forged index


class LogError(GranbeamError):
    """The file cannot be read as a granbeam log (the message says why and what was found)."""


@dataclass(frozen=True)
class Gap:
    """Blocks missing from one channel: ``missing_blocks`` blocks from ``first_seq`` on,
    ``missing_samples`` samples from DAQ index ``start_index`` (time ``start_time`` s,
    span ``duration`` s)."""

    channel: str
    first_seq: int
    missing_blocks: int
    start_index: int
    missing_samples: int
    start_time: float
    duration: float

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True, eq=False)
class ChannelData:
    """One channel as a uniform array: ``samples[k]`` at t = (first_index + k) * dt (s),
    NaN where a block is missing. ``ended``: its end-of-stream message was read;
    ``seqs`` the block numbers read; ``settings`` the generator settings its blocks name;
    ``metadata`` the channel's metadata (unit, coding, calibration)."""

    name: str
    unit: str
    sample_interval: float
    first_index: int
    samples: np.ndarray
    blocks: int
    ended: bool
    seqs: tuple[int, ...] = ()
    settings: tuple[dict, ...] = ()
    metadata: dict = field(default_factory=dict)

    @property
    def sample_rate(self) -> float:
        return 1.0 / self.sample_interval

    @property
    def dt(self) -> float:
        return self.sample_interval

    @property
    def start_time(self) -> float:
        return self.first_index * self.sample_interval

    @property
    def size(self) -> int:
        """Samples the channel spans (gaps included)."""
        return int(self.samples.size)

    @property
    def stop_index(self) -> int:
        return self.first_index + self.size

    @property
    def time(self) -> np.ndarray:
        """Sample times (s from the start of the run)."""
        return (self.first_index + np.arange(self.size)) * self.sample_interval

    def span(self, start_index: int, stop_index: int) -> np.ndarray:
        """Samples with DAQ indices in [start_index, stop_index) (clipped to the channel)."""
        lo = max(0, start_index - self.first_index)
        hi = max(lo, min(self.samples.size, stop_index - self.first_index))
        return self.samples[lo:hi]


CHUNK_CACHE_BYTES = 48 << 20  # inflated chunks kept for span reads: a level window (2^20 samples) of 11 channels, about 26 MB, fits


class ChunkCache:
    """Inflated chunks of one file by file position, least recently used let go past
    ``budget`` bytes. Opened on first use (so a forked worker opens its own view)."""

    def __init__(self, path: str | Path, budget: int = CHUNK_CACHE_BYTES) -> None:
        self.path, self.budget = Path(path), budget
        self._bodies: dict[int, bytes] = {}
        self._size = 0
        self._file = None
        self._pid = None

    def body(self, position: int) -> bytes:
        body = self._bodies.pop(position, None)
        if body is None:
            body = self._inflate(position)
            self._size += len(body)
            while self._bodies and self._size > self.budget:
                oldest = next(iter(self._bodies))
                self._size -= len(self._bodies.pop(oldest))
        self._bodies[position] = body  # most recent last
        return body

    def _inflate(self, position: int) -> bytes:
        import os
        import struct

        from .mcap_file import _chunk_body

        if self._file is None or self._pid != os.getpid():
            self._file, self._pid = open(self.path, "rb"), os.getpid()
        self._file.seek(position)
        head = self._file.read(9)
        if len(head) != 9:
            raise LogError(f"{self.path}: the file changed while it was read (chunk at byte {position} is gone)")
        _, length = struct.unpack("<BQ", head)
        content = self._file.read(length)
        try:
            return _chunk_body(content, 0, len(content))
        except ValueError as error:
            raise LogError(f"{self.path}: the file changed while it was read (chunk at byte {position}: "
                           f"{error})") from None


class Blocks(NamedTuple):
    """Where a channel's kept blocks lie, in sequence order: ``index``, ``count``, ``chunk``
    (file position of the chunk record, -1 for a block held in ``held``), ``offset`` and
    ``length`` of the payload in the inflated chunk (or the position in ``held``)."""

    index: np.ndarray
    count: np.ndarray
    stop: np.ndarray
    chunk: np.ndarray
    offset: np.ndarray
    length: np.ndarray
    held: tuple
    peak: np.ndarray  # an upper bound of each block's largest |sample|
    bad: np.ndarray  # each block's first non-finite sample (-1: none)


class StreamedChannel(ChannelData):
    """A ``ChannelData`` whose samples stay in the file: ``span`` decodes the blocks it
    covers (from chunks inflated through ``cache``), ``samples`` the whole channel (built
    on first use and kept)."""

    def __init__(self, name: str, unit: str, sample_interval: float, first_index: int, size: int, blocks: int,
                 ended: bool, seqs: tuple, settings: tuple, metadata: dict, located: Blocks,
                 cache: ChunkCache) -> None:
        for key, value in (("name", name), ("unit", unit), ("sample_interval", sample_interval),
                           ("first_index", first_index), ("blocks", blocks), ("ended", ended), ("seqs", seqs),
                           ("settings", settings), ("metadata", metadata), ("_size", int(size)),
                           ("_located", located), ("_cache", cache), ("_whole", None)):
            object.__setattr__(self, key, value)

    def __repr__(self) -> str:
        return f"StreamedChannel({self.name!r}, {self._size} samples, {self.blocks} blocks)"

    @property
    def size(self) -> int:
        return self._size

    @property
    def samples(self) -> np.ndarray:
        if self._whole is None:
            if self._size > MAX_SAMPLES:
                raise LogError(f"channel {self.name}: {self._size} samples, too many to hold at once "
                               "(a damaged or forged block index, or a log to read by spans)")
            object.__setattr__(self, "_whole", self._read(self.first_index, self.first_index + self._size))
        return self._whole

    def span(self, start_index: int, stop_index: int) -> np.ndarray:
        if self._whole is not None:
            return ChannelData.span(self, start_index, stop_index)
        return self._read(max(start_index, self.first_index), min(stop_index, self.first_index + self._size))

    def _blocks_in(self, lo: int, hi: int) -> tuple[int, int]:
        b = self._located
        return int(np.searchsorted(b.stop, lo, side="right")), int(np.searchsorted(b.index, hi, side="left"))

    def first_nonfinite(self, lo: int, hi: int) -> int | None:
        """The first sample in lo .. hi that a block holds and that is not finite (from what the
        walk noted of each block: nothing is read); None if there is none."""
        first, last = self._blocks_in(lo, hi)
        b = self._located
        for k in np.flatnonzero(b.bad[first:last] >= 0).tolist():
            start, count = int(b.index[first + k]), int(b.count[first + k])
            if start + int(b.bad[first + k]) >= lo:
                return start + int(b.bad[first + k])
            x = self._read(max(lo, start), min(hi, start + count))  # the first bad one is before lo
            bad = ~np.isfinite(x)
            if bad.any():
                return max(lo, start) + int(np.argmax(bad))
        return None

    def count_at_least(self, limit: float, lo: int, hi: int) -> int:
        """Finite samples in lo .. hi with |x| >= ``limit``: only the blocks whose peak reaches
        it are read."""
        first, last = self._blocks_in(lo, hi)
        b = self._located
        total = 0
        for k in (first + np.flatnonzero(b.peak[first:last] >= limit)).tolist():
            x = self._read(max(lo, int(b.index[k])), min(hi, int(b.stop[k])))
            total += int(np.count_nonzero(np.abs(x[np.isfinite(x)]) >= limit))
        return total

    def _read(self, lo: int, hi: int) -> np.ndarray:
        """Samples lo .. hi (inside the channel): NaN, then every block that overlaps."""
        out = np.full(max(0, hi - lo), np.nan)
        if hi <= lo:
            return out
        b = self._located
        first = int(np.searchsorted(b.stop, lo, side="right"))
        last = int(np.searchsorted(b.index, hi, side="left"))
        if last <= first:
            return out
        chunks, offsets, lengths = (x[first:last].tolist() for x in (b.chunk, b.offset, b.length))
        payloads, bodies = [], {}
        for chunk, offset, length in zip(chunks, offsets, lengths):
            if chunk >= 0:
                body = bodies.get(chunk)
                if body is None:
                    body = bodies[chunk] = memoryview(self._cache.body(chunk))
                payloads.append(body[offset:offset + length])
        parsed = iter(decode_many(payloads)) if payloads else iter(())
        raws = [next(parsed) if chunk >= 0 else b.held[offset] for chunk, offset in zip(chunks, offsets)]
        for raw in raws:
            if isinstance(raw, DecodeError):
                raise LogError(f"channel {self.name}: a block that read well read badly the second time "
                               f"(the file changed while it was read?): {raw}")
        values = decode_samples(raws)
        starts = b.index[first:last]
        if starts[0] >= lo and b.stop[last - 1] <= hi and values.size == hi - lo \
                and np.all(starts == lo + np.cumsum(b.count[first:last]) - b.count[first:last]):
            return values  # contiguous blocks filling lo .. hi exactly
        offset = 0
        for start, raw in zip(starts.tolist(), raws):
            a, z = max(start, lo), min(start + raw.count, hi)
            if z > a:
                out[a - lo:z - lo] = values[offset + a - start:offset + z - start]
            offset += raw.count
        return out


@dataclass(frozen=True, eq=False)
class RunContents:
    """A rig log read back (see the module docstring). ``version``: 1 (JSON) or 2."""

    path: str
    version: int
    channels: dict[str, ChannelData]
    gaps: tuple[Gap, ...]
    statuses: tuple[dict, ...]
    levels: tuple[dict, ...]
    metadata: dict[str, dict[str, str]]
    scene: Scene | None
    warnings: tuple[str, ...]
    scan: ScanReport
    undecodable: int
    dropped_blocks: int = 0  # sample blocks that failed their checks (named in ``warnings``)

    @property
    def damaged(self) -> bool:
        """True when the walk skipped a damaged part, dropped a block, or the file has no proper end."""
        s = self.scan
        return bool(s.bad_chunks or s.bad_records or s.skipped_bytes or self.dropped_blocks) \
            or not s.stopped_by.startswith("end of file")

    @property
    def plant(self) -> dict:
        """The recorded plant parameters (strain factors, gauge and drive positions ...)."""
        try:
            return json.loads(self.metadata.get("parameters", {}).get("plant", "{}"))
        except ValueError:
            return {}


# ----------------------------------------------------------------------------- blocks


def _v1_block(payload) -> RawBlock:
    """A version 1 JSON block as a RawBlock (float64 samples; null -> NaN)."""
    try:
        m = orjson.loads(payload)
        values = m["samples"]
        try:
            samples = np.asarray(values, dtype=np.float64)
        except TypeError:
            samples = np.asarray([np.nan if v is None else v for v in values], dtype=np.float64)
        block = RawBlock(channel=str(m["channel"]), seq=int(m["seq"]), index=int(m["index"]),
                         dt=float(m["dt"]), unit=str(m["unit"]), count=int(samples.size),
                         eos=bool(m.get("eos", False)), wall_time=float(m.get("wall_time", 0.0)),
                         origin_time=float(m.get("origin_time", 0.0)),
                         settings=tuple(m.get("settings", ())), kind=SampleCoding.F64 if samples.size else None,
                         data=samples.astype("<f8").tobytes(), scale=0.0, offset=0.0, missing=b"")
    except (orjson.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise DecodeError(f"not a version 1 JSON block ({type(error).__name__}: {error})") from None
    if not (np.isfinite(block.dt) and block.dt > 0) or block.index < 0 or block.seq < 0:
        raise DecodeError(f"dt {block.dt}, index {block.index}, seq {block.seq} out of range")
    return block


LOG_TIME_SLACK_NS = 1_000_000  # a version 2 block's log time is ns(index x dt): 1 ms of slack
BATCH = 16384  # block payloads parsed together (bounds the parser's tables whatever a chunk holds)


class _Columns:
    """What the walk keeps of one channel's blocks, in file order (8 int64 a block)."""

    def __init__(self) -> None:
        from array import array

        self.seq, self.index, self.count, self.eos = array("q"), array("q"), array("q"), array("q")
        self.chunk, self.offset, self.length = array("q"), array("q"), array("q")
        self.peak, self.bad = array("d"), array("q")  # largest |sample| (a bound), first non-finite (-1)
        self.units: tuple[set[str], set[str]] = (set(), set())  # of data blocks, of end-of-stream blocks
        self.intervals: tuple[set[float], set[float]] = (set(), set())
        self.settings: dict = {}  # each distinct setting -> the first seq naming it
        self.held: list[RawBlock] = []

    def extend(self, other: _Columns) -> None:
        """Append ``other``'s blocks (read after these)."""
        base = len(self.held)
        self.held += other.held
        for name in ("seq", "index", "count", "eos", "chunk", "length", "peak", "bad"):
            getattr(self, name).extend(getattr(other, name))
        for chunk, offset in zip(other.chunk, other.offset):
            self.offset.append(offset + base if chunk < 0 else offset)
        for mine, theirs in zip(self.units + self.intervals, other.units + other.intervals):
            mine |= theirs
        for key, value in other.settings.items():
            if key not in self.settings or value[0] < self.settings[key][0]:
                self.settings[key] = value

    def add_many(self, rows: list[tuple]) -> None:
        """``add`` of each (raw, chunk, offset, length, peak, bad), the columns extended once."""
        if any(row[1] < 0 or row[0].settings for row in rows):
            for row in rows:
                self.add(*row)
            return
        self.seq.extend([row[0].seq for row in rows])
        self.index.extend([row[0].index for row in rows])
        self.count.extend([row[0].count for row in rows])
        self.eos.extend([int(row[0].eos) for row in rows])
        self.chunk.extend([row[1] for row in rows])
        self.offset.extend([row[2] for row in rows])
        self.length.extend([row[3] for row in rows])
        self.peak.extend([row[4] for row in rows])
        self.bad.extend([row[5] for row in rows])
        for raw, *_ in rows:
            self.units[raw.eos].add(raw.unit)
            self.intervals[raw.eos].add(raw.dt)

    def add(self, raw: RawBlock, chunk: int, offset: int, length: int, peak: float = np.inf,
            bad: int = -1) -> None:
        if chunk < 0:
            offset, length = len(self.held), 0
            self.held.append(raw._replace(data=bytes(raw.data), missing=bytes(raw.missing)))
        for column, value in ((self.seq, raw.seq), (self.index, raw.index), (self.count, raw.count),
                              (self.eos, int(raw.eos)), (self.chunk, chunk), (self.offset, offset),
                              (self.length, length), (self.peak, peak), (self.bad, bad)):
            column.append(value)
        self.units[raw.eos].add(raw.unit)
        self.intervals[raw.eos].add(raw.dt)
        for setting in raw.settings:
            key = tuple(sorted(setting.items()))
            if key not in self.settings or raw.seq < self.settings[key][0]:
                self.settings[key] = (raw.seq, setting)


def _block_problem(raw: RawBlock, log_time: int | None) -> str | None:
    """Why a parsed block cannot be what it says (None if it can): a count its bytes cannot
    hold (a count is at least one byte), or a log time that is not its first sample's time."""
    if raw.kind is SampleCoding.COUNTS and not raw.count <= len(raw.data) <= 10 * raw.count:
        return f"{len(raw.data)} bytes of ADC counts cannot hold {raw.count} samples"
    if log_time is not None and abs(log_time - raw.index * raw.dt * 1e9) > LOG_TIME_SLACK_NS:
        return (f"block index {raw.index} (t = {raw.index * raw.dt:.6g} s) against its log time "
                f"{log_time / 1e9:.6g} s")
    return None


class _Drops:
    """Blocks dropped by the checks, by reason (a few examples of each kept)."""

    def __init__(self) -> None:
        self.count = 0
        self.reasons: dict[str, int] = {}
        self.examples: list[str] = []

    def add(self, channel: str, kind: str, detail: str) -> None:
        self.count += 1
        self.reasons[kind] = self.reasons.get(kind, 0) + 1
        if len(self.examples) < 3:
            self.examples.append(f"{channel[:60]}: {detail[:160]}")

    def merge(self, other: _Drops) -> None:
        self.count += other.count
        for kind, n in other.reasons.items():
            self.reasons[kind] = self.reasons.get(kind, 0) + n
        self.examples = (self.examples + other.examples)[:3]

    def warning(self) -> str | None:
        if not self.count:
            return None
        kinds = ", ".join(f"{n} {k}" for k, n in sorted(self.reasons.items()))
        return (f"dropped {self.count} sample block(s) that fail their checks ({kinds}), the rest read; "
                f"e.g. {'; '.join(self.examples)}")


def _check_samples(blocks: list[tuple], drops: _Drops) -> list[tuple]:
    """The (raw, ...) entries whose samples decode (all at once; one by one if that fails),
    each with its ``block_stats`` (peak, first bad sample) appended."""
    try:
        peaks, bad = block_stats([entry[0] for entry in blocks])
        return [entry + (p, q) for entry, p, q in zip(blocks, peaks.tolist(), bad.tolist())]
    except DecodeError:
        pass
    kept = []
    for entry in blocks:
        try:
            peaks, bad = block_stats([entry[0]])
            kept.append(entry + (float(peaks[0]), int(bad[0])))
        except DecodeError as error:
            drops.add(entry[0].channel, "with samples that do not decode", str(error))
    return kept


def _layout(name: str, columns: _Columns, metadata: dict, warnings: list[str], drops: _Drops, run_end: int | None,
            cache: ChunkCache) -> tuple[ChannelData, list[Gap]]:
    """One channel's blocks as a ``StreamedChannel`` with its gaps: duplicates (the same seq)
    and blocks whose index does not follow from their seq, or that start inside the block
    before them, are dropped; an end-of-stream block that claims more than the run holds is
    dropped (``run_end``: the last sample index any channel's data reaches)."""
    c = columns
    seq, index, count = (np.frombuffer(x, dtype=np.int64) if len(x) else np.zeros(0, np.int64)
                         for x in (c.seq, c.index, c.count))
    eos = np.frombuffer(c.eos, dtype=np.int64).astype(bool) if len(c.eos) else np.zeros(0, bool)
    chunk, offset, length, bad = (np.frombuffer(x, dtype=np.int64) if len(x) else np.zeros(0, np.int64)
                                  for x in (c.chunk, c.offset, c.length, c.bad))
    peak = np.frombuffer(c.peak, dtype=np.float64) if len(c.peak) else np.zeros(0)
    units = c.units[0] or c.units[1]
    intervals = c.intervals[0] or c.intervals[1]
    if len(units) > 1:
        raise LogError(f"channel {name}: blocks in several units {sorted(units)[:4]}")
    if len(intervals) > 1 and (max(intervals) - min(intervals)) > 1e-9 * max(intervals):
        raise LogError(f"channel {name}: blocks with several sample intervals {sorted(intervals)[:4]} s")
    unit, dt = next(iter(units)), max(intervals)
    data = np.flatnonzero(~eos)
    data = data[np.argsort(seq[data], kind="stable")]
    # duplicates: the first in file order stands
    keep = np.ones(data.size, dtype=bool)
    ordered = seq[data]
    same = np.flatnonzero(ordered[1:] == ordered[:-1]) + 1
    if same.size:  # a run of equal seq: each compared with the first of its run, in one pass
        starts = np.r_[True, ordered[1:] != ordered[:-1]]
        first_of_run = np.maximum.accumulate(np.where(starts, np.arange(ordered.size), 0))
        a, z = data[first_of_run[same]], data[same]
        differ = (index[a] != index[z]) | (count[a] != count[z]) | (length[a] != length[z])
        if differ.any():
            warnings.append(f"channel {name}: {int(differ.sum())} block(s) with the seq of an earlier, different "
                            f"block (the first at seq {seq[z[differ][0]]}); kept the first of each")
        keep[same] = False
        data = data[keep]
    sizes = count[data][count[data] > 0]
    if data.size and sizes.size:
        low, high = int(sizes.min()), int(sizes.max())
        s, i = seq[data], index[data]
        plausible = (i >= s * low - high) & (i <= s * high + high)
        for k in data[~plausible]:
            drops.add(name, "with an index its seq cannot reach", f"seq {seq[k]} at index {index[k]} "
                      f"(blocks of {low} .. {high} samples)")
        data = data[plausible]
    if data.size:  # a forged index far past the first block would make the channel too long to read
        beyond = index[data] + count[data] - index[data[0]] > MAX_SAMPLES
        for k in data[beyond]:
            drops.add(name, "past what one channel can hold", f"seq {seq[k]} at index {index[k]} "
                      f"(more than {MAX_SAMPLES} samples after the first block)")
        data = data[~beyond]
    kept, expected = [], None
    for k in data.tolist():  # a block starting inside the one before it cannot be right
        if expected is not None and index[k] < expected:
            drops.add(name, "inside the block before", f"seq {seq[k]} starts at sample {index[k]}, "
                      f"inside the previous block (which ends at {expected})")
            continue
        kept.append(k)
        expected = index[k] + count[k]
    data = np.asarray(kept, dtype=np.int64)
    ends = np.flatnonzero(eos)
    ends = ends[np.argsort(-seq[ends], kind="stable")]
    if ends.size:
        last_seq = seq[data[-1]] if data.size else -1
        last_end = index[data[-1]] + count[data[-1]] if data.size else 0
        low = int(sizes.min()) if sizes.size else 1
        high = int(sizes.max()) if sizes.size else 1
        good = []
        for k in ends.tolist():
            tail = seq[k] - (last_seq + 1)
            if (run_end is not None and index[k] > max(run_end, last_end) + high) or tail < 0 \
                    or tail > max(0, index[k] - last_end) // max(low, 1) + 1:
                drops.add(name, "end-of-stream claiming more than the run holds",
                          f"seq {seq[k]} at index {index[k]} (the data end at seq {last_seq}, index {last_end})")
            else:
                good.append(k)
        ends = np.asarray(good, dtype=np.int64)
    ended = bool(ends.size)
    settings = tuple(setting for _, setting in sorted(c.settings.values(), key=lambda v: v[0]))
    seqs = tuple(seq[data].tolist()) + tuple(seq[ends[:1]].tolist())
    gaps: list[Gap] = []

    def located(rows) -> Blocks:
        return Blocks(index[rows].copy(), count[rows].copy(), index[rows] + count[rows], chunk[rows].copy(),
                      offset[rows].copy(), length[rows].copy(), tuple(c.held), peak[rows].copy(), bad[rows].copy())

    if not data.size:
        first_index = int(index[ends[0]]) if ends.size else 0
        return StreamedChannel(name, unit, dt, first_index, 0, 0, ended, seqs, settings, metadata,
                               located(data), cache), gaps
    first, last = int(data[0]), int(data[-1])
    if seq[first] != 0:
        gaps.append(Gap(name, 0, int(seq[first]), 0, int(index[first]), 0.0, int(index[first]) * dt))
    last_seq = int(seq[ends[0]]) if ends.size else int(seq[last]) + 1  # the EOS seq is one past the last block
    tail = last_seq - (int(seq[last]) + 1)
    block_size = int(count[data].max())
    stop_index = int(index[last] + count[last])
    if tail > 0:  # blocks missing just before the end: up to the EOS index, else whole blocks
        eos_index = int(index[ends[0]]) if ends.size else stop_index
        stop_index = eos_index if eos_index > stop_index else stop_index + tail * block_size
    s, i, n = seq[data], index[data], count[data]
    jumps = np.flatnonzero((s[1:] != s[:-1] + 1) | (i[1:] != i[:-1] + n[:-1])) + 1
    for k in jumps.tolist():
        exp_seq, exp_index = int(s[k - 1] + 1), int(i[k - 1] + n[k - 1])
        gaps.append(Gap(name, exp_seq, int(s[k]) - exp_seq, exp_index, int(i[k]) - exp_index, exp_index * dt,
                        (int(i[k]) - exp_index) * dt))
    expected_seq, expected_index = int(seq[last]) + 1, int(index[last] + count[last])
    if tail > 0:
        gaps.append(Gap(name, expected_seq, tail, expected_index, stop_index - expected_index,
                        expected_index * dt, (stop_index - expected_index) * dt))
    elif ends.size and index[ends[0]] > expected_index:
        warnings.append(f"channel {name} ends at t = {expected_index * dt:.6g} s, before the run "
                        f"(its end-of-stream marks t = {int(index[ends[0]]) * dt:.6g} s)")
    return StreamedChannel(name, unit, dt, int(index[first]), stop_index - int(index[first]), int(data.size), ended,
                           seqs, settings, metadata, located(data), cache), gaps


# ----------------------------------------------------------------------------- the scene


def scene_from_dict(data: dict) -> Scene:
    """A ``Scene`` from ``Scene.to_dict()`` output (``Scene.from_dict`` where the scene
    module has it; the scene's own validation checks either way)."""
    from_dict = getattr(Scene, "from_dict", None)
    if from_dict is not None:
        return from_dict(data)
    from .. import scene as scenes

    sections = {"plant": scenes.PlantSpec, "program": scenes.ProgramSpec, "daq": scenes.DaqSpec,
                "amplifier": scenes.AmplifierSpec, "exciter": scenes.ExciterSpec,
                "force_sensor": scenes.ForceSensorSpec, "gauges": scenes.GaugeSpec, "rig": scenes.RigSpec}
    parts = {}
    for name, cls in sections.items():
        value = data.get(name)
        if value is None:
            continue
        parts[name] = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
    return Scene(name=data.get("name", "scene"), description=data.get("description", ""), **parts)


def scene_from_metadata(metadata: dict[str, dict[str, str]], warnings: list[str]) -> Scene | None:
    """The run's scene: the structured record ``scene.data`` through ``Scene.from_dict`` where
    the scene module has it, else the TOML the run was started with, else the plain-data
    form (``parameters.scene`` of version 1 logs)."""
    record = metadata.get("scene", {})
    if record.get("data") and hasattr(Scene, "from_dict"):
        try:
            return Scene.from_dict(json.loads(record["data"]))
        except (ValueError, TypeError, GranbeamError) as error:
            warnings.append(f"metadata scene.data does not rebuild a scene: {error}")
    if record.get("toml"):
        try:
            return parse_scene(record["toml"], "metadata scene.toml")
        except GranbeamError as error:
            warnings.append(f"metadata scene.toml does not parse as a scene: {error}")
    for text in (record.get("data"), metadata.get("parameters", {}).get("scene")):
        if text:
            try:
                return scene_from_dict(json.loads(text))
            except (ValueError, TypeError, GranbeamError) as error:
                warnings.append(f"the recorded scene does not rebuild: {error}")
    warnings.append("the log carries no scene in its metadata: levels stay in volts, "
                    "no strain conversion, no Melnikov threshold")
    return None


# ----------------------------------------------------------------------------- reading


class _Collector:
    """What the walk keeps of the messages it is given: each block checked and located
    (``_Columns``), statuses, level changes, warnings, drops. One per process of the walk;
    ``merge`` joins another's (a worker's) in file order."""

    def __init__(self, scanner: Scanner, prefix: str | None) -> None:
        self.scanner, self.prefix = scanner, prefix
        self.kinds: dict[int, str] = {}
        self.columns: dict[str, _Columns] = {}
        self.topics: dict[str, int] = {}
        self.statuses: list = []
        self.level_payloads: list[bytes] = []
        self.warnings: list[str] = []
        self.undecodable = 0
        self.drops = _Drops()
        self.pending: list = []  # (channel id, payload, chunk position, offset in it, log time) of protobuf blocks

    def kind_of(self, cid: int) -> str:
        kind = self.kinds.get(cid)
        if kind is None:
            channel = self.scanner.channels.get(cid)
            if channel is None:
                return "unknown"  # not defined yet: do not cache
            schema = self.scanner.schemas.get(channel.schema_id)
            name = schema.name if schema is not None else ""
            if self.prefix is not None and not channel.topic.startswith(f"{self.prefix}/"):
                kind = "other"
            elif name == BLOCK_SCHEMA_NAME:
                kind = "block"
            elif name == V1_BLOCK_SCHEMA_NAME or (not name and channel.message_encoding == "json"
                                                  and "/data/" in channel.topic):
                kind = "v1"
            elif name == STATUS_SCHEMA_NAME:
                kind = "status"
            elif name == LEVEL_SCHEMA_NAME:
                kind = "level"
            elif name == PREVIEW_SCHEMA_NAME:
                kind = "preview"
            else:
                kind = "other"
            self.kinds[cid] = kind
        return kind

    def skip_chunk(self, cid: int) -> bool:  # version 2 writes previews in chunks of their own
        return self.scanner.report.profile == PROFILE and self.kind_of(cid) == "preview"

    def undecoded(self, error: DecodeError) -> None:
        self.undecodable += 1
        if self.undecodable <= 3:
            self.warnings.append(f"skipped a message that is not a sample block: {error}")

    def keep(self, entries: list[tuple]) -> None:
        rows: dict[str, list[tuple]] = {}
        for raw, cid, chunk, offset, length, peak, bad in _check_samples(entries, self.drops):
            if raw.channel not in self.columns:
                self.columns[raw.channel] = _Columns()
                self.topics[raw.channel] = cid
            rows.setdefault(raw.channel, []).append((raw, chunk, offset, length, peak, bad))
        for name, found in rows.items():
            self.columns[name].add_many(found)

    def flush(self) -> None:
        version2 = self.scanner.report.profile == PROFILE
        entries = []
        pending = self.pending
        for (cid, payload, chunk, offset, log_time), raw in zip(pending, decode_many([p[1] for p in pending])):
            if isinstance(raw, DecodeError):
                self.undecoded(raw)
                continue
            problem = _block_problem(raw, log_time if version2 else None)
            if problem is not None:
                self.drops.add(raw.channel, "whose fields disagree", problem)
                continue
            entries.append((raw, cid, chunk, offset, len(payload)))
        pending.clear()
        self.keep(entries)

    def take(self, message) -> None:
        kind = self.kind_of(message.channel_id)
        if kind == "block":
            chunk, offset = self.scanner.where
            pending = self.pending
            if pending and (chunk != pending[-1][2] or len(pending) >= BATCH):
                self.flush()
            pending.append((message.channel_id, message.data, chunk, offset, message.log_time))
            if chunk < 0:
                self.flush()
        elif kind == "v1":
            try:
                raw = _v1_block(message.data)
            except DecodeError as error:
                self.undecoded(error)
                return
            self.keep([(raw, message.channel_id, -1, 0, 0)])
        elif kind == "status":
            try:
                self.statuses.append(orjson.loads(message.data))
            except orjson.JSONDecodeError:
                self.warnings.append("skipped an undecodable status message")
        elif kind == "level":
            self.level_payloads.append(bytes(message.data))

    def finish(self) -> None:
        if self.pending:
            self.flush()

    def result(self) -> tuple:
        """What a worker sends back (picklable), for ``merge``."""
        r = self.scanner.report
        return (self.columns, self.topics, self.statuses, self.level_payloads, self.warnings, self.undecodable,
                self.drops, (r.chunks, r.bad_chunks, r.bad_records, list(r.problems)),
                dict(self.scanner.channels), dict(self.scanner.schemas))

    def merge(self, part: tuple) -> None:
        columns, topics, statuses, levels, warnings, undecodable, drops, scan, channels, schemas = part
        for name, theirs in columns.items():
            mine = self.columns.get(name)
            if mine is None:
                self.columns[name] = theirs
                self.topics[name] = topics[name]
            else:
                mine.extend(theirs)
        self.statuses += statuses
        self.level_payloads += levels
        self.warnings += warnings
        self.undecodable += undecodable
        self.drops.merge(drops)
        r = self.scanner.report
        r.chunks += scan[0] - scan[1]  # the walk that passed over a worker's chunks counted each as read
        r.bad_chunks += scan[1]
        r.bad_records += scan[2]
        for problem in scan[3]:
            r.note(problem)
        for cid, channel in channels.items():
            self.scanner.channels.setdefault(cid, channel)
        for sid, schema in schemas.items():
            self.scanner.schemas.setdefault(sid, schema)


_SHARED: dict = {}  # the file a forked walk worker reads (inherited, never pickled)


def _walk_chunks(chunks: list[tuple[int, int]]) -> tuple:
    """A worker's part of the walk: the chunks at (file position, record length), each
    inflated and its messages collected as the serial walk does; returns ``_Collector.result``."""
    import mmap as _mmap

    from .mcap_file import _chunk_body

    path, prefix, profile, schemas, channels = _SHARED["walk"]
    scanner = Scanner(path)
    scanner.schemas.update(schemas)
    scanner.channels.update(channels)
    scanner.report.profile = profile
    collector = _Collector(scanner, prefix)
    with open(path, "rb") as handle:
        buf = _mmap.mmap(handle.fileno(), 0, access=_mmap.ACCESS_READ)
        view = memoryview(buf)
        scanner._map, scanner._released = buf, chunks[0][0] - chunks[0][0] % _mmap.PAGESIZE if chunks else 0
        for position, length in chunks:
            try:
                body = _chunk_body(view, position + 9, position + length)
            except ValueError as error:
                scanner.report.bad_chunks += 1
                scanner.report.note(f"bad chunk at byte {position}: {error}")
                continue
            try:  # as the serial walk: a record of the chunk that does not parse is damage, counted
                for message in scanner._chunk(memoryview(body), collector.skip_chunk, position):
                    collector.take(message)
            except Exception as error:  # noqa: BLE001 - note_damage re-raises what is not damage
                scanner.note_damage(OP_CHUNK, position, error)
            collector.finish()
            scanner.release(position + length)
        collector.finish()
        del view
    return collector.result()


def _profile(path: Path) -> str:
    """The profile in the header record (empty if it does not read)."""
    import struct

    with open(path, "rb") as handle:
        head = handle.read(8 + 9 + 4 + 64)
    if len(head) < 21 or head[:8] != MAGIC or head[8] != 0x01:
        return ""
    (n,) = struct.unpack_from("<I", head, 17)
    return head[21:21 + n].decode(errors="replace") if n <= 64 else ""


def _chunk_plan(path: Path, workers: int) -> tuple[frozenset, list[list[tuple[int, int]]]]:
    """(chunks the walk need not inflate, the data chunks split into ``workers`` parts of
    about equal bytes, in file order) from the summary's chunk index, each entry checked
    against the record it points at; no parts (a serial walk) if any entry does not check
    or the log is not version 2."""
    import struct

    try:
        summary = read_summary(path, chunk_indexes=True)
    except (SummaryError, OSError):
        return frozenset(), []
    previews = {cid for cid, c in summary.channels.items()
                if summary.schemas.get(c.schema_id) is not None
                and summary.schemas[c.schema_id].name == PREVIEW_SCHEMA_NAME}
    indexes = sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset)
    preview_chunks = frozenset((i.chunk_start_offset, i.chunk_length) for i in indexes
                               if i.message_index_offsets and set(i.message_index_offsets) <= previews)
    data = [(i.chunk_start_offset, i.chunk_length) for i in indexes
            if (i.chunk_start_offset, i.chunk_length) not in preview_chunks]
    if workers <= 1 or len(data) < 4 * workers or _profile(path) != PROFILE:
        return preview_chunks, []
    size = path.stat().st_size
    with open(path, "rb") as handle:
        for position, length in data:
            handle.seek(position)
            head = handle.read(9)
            if len(head) != 9 or head[0] != 0x06 or 9 + struct.unpack_from("<Q", head, 1)[0] != length \
                    or position + length > size:
                return preview_chunks, []
    total = sum(length for _, length in data)
    parts, part, filled = [], [], 0
    for chunk in data:
        part.append(chunk)
        filled += chunk[1]
        if filled >= total * (len(parts) + 1) / workers and len(parts) < workers - 1:
            parts.append(part)
            part = []
    parts.append(part)
    return preview_chunks, [p for p in parts if p]


def default_workers() -> int:
    """The cores this process may run on (the default of every ``workers``)."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def read_run(path: str | Path, prefix: str | None = None, workers: int | None = 1) -> RunContents:
    """Read a rig log (see the module docstring); ``prefix`` keeps only channels under it.
    ``workers`` > 1 (None: the cores): a finished version 2 log's data chunks are walked by
    that many forked processes, split by the summary's chunk index (checked entry by entry;
    the rest of the file, and any log whose index does not check, by this process)."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError("FILE", str(path), "an existing MCAP file")
    if workers is None:
        workers = default_workers()
    scanner = Scanner(path)
    collector = _Collector(scanner, prefix)
    skip, parts = _chunk_plan(path, workers)
    try:
        if parts and "fork" in multiprocessing.get_all_start_methods():
            summary = read_summary(path)
            _SHARED["walk"] = (path, prefix, PROFILE, summary.schemas, summary.channels)
            try:
                with ProcessPoolExecutor(len(parts), mp_context=multiprocessing.get_context("fork")) as pool:
                    futures = [pool.submit(_walk_chunks, part) for part in parts]
                    walked = skip | {chunk for part in parts for chunk in part}
                    for message in scanner.messages(collector.skip_chunk, walked):
                        collector.take(message)
                    collector.finish()
                    for future in futures:
                        collector.merge(future.result())
            finally:
                _SHARED.clear()
        else:
            for message in scanner.messages(collector.skip_chunk, skip):
                collector.take(message)
            collector.finish()
    except NotMcapError as error:
        raise LogError(f"{path}: not a readable granbeam MCAP log ({str(error).split(': ', 1)[-1]})") from None
    columns, topics, drops, warnings = collector.columns, collector.topics, collector.drops, collector.warnings
    statuses, level_payloads, undecodable = collector.statuses, collector.level_payloads, collector.undecodable
    report = scanner.report
    if undecodable > 3:
        warnings.append(f"skipped {undecodable} undecodable messages in all")
    metadata = {record.name: dict(record.metadata) for record in scanner.metadata}
    version = 2 if report.profile == PROFILE else 1
    total = sum(len(v.seq) for v in columns.values())
    if total == 0:
        raise LogError(f"{path}: not a readable granbeam MCAP log (no sample blocks: {report.chunks} chunks "
                       f"read, {report.bad_chunks} damaged, stopped by {report.stopped_by})")
    damaged = bool(report.bad_chunks or report.bad_records or report.skipped_bytes) \
        or not report.stopped_by.startswith("end of file")
    if damaged:
        warnings.append(f"{path.name}: the file ends early or is damaged ({report.stopped_by}; "
                        f"{report.bad_chunks} damaged chunk(s), {report.bad_records} damaged record(s), "
                        f"{report.skipped_bytes} bytes passed over); analysed the {total} intact sample blocks")
    channels: dict[str, ChannelData] = {}
    gaps: list[Gap] = []
    cache = ChunkCache(path)
    run_end = _run_end(columns)
    for name in sorted(columns):
        channel = scanner.channels.get(topics[name])
        data, channel_gaps = _layout(name, columns[name], dict(channel.metadata) if channel else {}, warnings,
                                     drops, run_end, cache)
        channels[name] = data
        gaps.extend(channel_gaps)
        if not data.ended and not damaged and not drops.count:
            warnings.append(f"channel {name} has no end-of-stream message: the run stopped early")
    if drops.count:
        warnings.append(drops.warning())
    _check_recorder_summary(metadata, gaps, warnings)
    for gap in gaps:
        warnings.append(f"gap in {gap.channel}: {gap.missing_blocks} block(s) from seq {gap.first_seq}, "
                        f"{gap.missing_samples} samples ({gap.duration:.6g} s) from t = {gap.start_time:.6g} s")
    for status in statuses:
        if isinstance(status, dict) and status.get("state") == "failed":
            warnings.append(f"node {status.get('node')} reported failure: {status.get('error') or status.get('detail')}")
    levels = tuple(_levels(level_payloads))
    scene = scene_from_metadata(metadata, warnings)
    return RunContents(path=str(path), version=version, channels=channels, gaps=tuple(gaps),
                       statuses=tuple(s for s in statuses if isinstance(s, dict)), levels=levels,
                       metadata=metadata, scene=scene, warnings=tuple(warnings), scan=report,
                       undecodable=undecodable, dropped_blocks=drops.count)


def _run_end(columns: dict[str, _Columns]) -> int | None:
    """The median over channels of the last sample index their data blocks reach (what an
    end-of-stream block is held to: one forged channel cannot move it)."""
    ends = []
    for c in columns.values():
        if len(c.index):
            index, count = np.frombuffer(c.index, dtype=np.int64), np.frombuffer(c.count, dtype=np.int64)
            eos = np.frombuffer(c.eos, dtype=np.int64).astype(bool)
            if np.any(~eos):
                ends.append(int(np.max((index + count)[~eos])))
    return int(np.median(ends)) if ends else None


def _levels(payloads: list[bytes]) -> list[dict]:
    LevelChange = message_class(LEVEL_SCHEMA_NAME)
    out = []
    for payload in payloads:
        message = LevelChange.FromString(payload)
        out.append({"level": message.level, "start": message.start, "time": message.time,
                    "amplitude": message.amplitude, "frequency": message.frequency,
                    "sweep_rate": message.sweep_rate, "source": message.source, "force": message.force})
    return sorted(out, key=lambda m: m["start"])


def _check_recorder_summary(metadata: dict[str, dict[str, str]], gaps: list[Gap], warnings: list[str]) -> None:
    """Compare the gaps found here with the recorder's own count (its ``summary`` record)."""
    summary = metadata.get("summary")
    if not summary or "gaps" not in summary:
        return
    try:
        recorded = int(json.loads(summary["gaps"]))
    except (ValueError, TypeError):
        return
    found = sum(g.missing_blocks for g in gaps)
    if recorded != found:
        warnings.append(f"the recorder counted {recorded} missing block(s), this file lacks {found}: "
                        "blocks were lost after recording (or the file was edited)")


def _scanned(path: str | Path) -> Scanner:
    """A scanner that has walked the whole file (its metadata and attachments collected)."""
    scanner = Scanner(path)
    try:
        for _ in scanner.messages(lambda cid: True):
            pass
    except NotMcapError as error:
        raise LogError(str(error)) from None
    return scanner


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    return {record.name: dict(record.metadata) for record in _scanned(path).metadata}


def read_attachments(path: str | Path) -> dict[str, bytes]:
    return {a.name: bytes(a.data) for a in _scanned(path).attachments}
