"""Reading a granbeam MCAP log back into arrays (the offline half of the rig, docs/replay.md).

A log holds, per channel, ``granbeam.SampleBlock`` JSON messages
(``shaker_bridge.messages``): block ``seq`` from 0, the first sample's DAQ
index, the sample interval dt (s) and the unit, ending with an end-of-stream
message. ``read_log`` reads the file in one sequential pass with the mcap
``StreamReader`` (chunk CRCs checked), so a file cut short or damaged part way
is read up to the last intact record: the result is then marked ``salvaged``
and carries a warning; a file with nothing readable raises ``LogError``. The
pass reads each record once and never waits on anything, so it cannot hang.

Each channel becomes one uniform array on its DAQ clock (t = index * dt);
missing blocks are reported as ``Gap`` records and filled with NaN, so a
sample's position in the array is always its time.
"""

from __future__ import annotations

import json
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from fmu_model.errors import GranbeamError, ParameterError
from shaker_bridge.chain import Setting
from shaker_bridge.mcap_tools import salvage
from shaker_bridge.messages import BLOCK_SCHEMA_NAME, STATUS_SCHEMA_NAME, Block
from shaker_bridge.scene import Scene, parse_scene

PARALLEL_MIN_MESSAGES = 4000  # below this, decoding in one process is faster than starting workers
DECODE_BATCH = 200  # messages per worker task


class LogError(GranbeamError):
    """The MCAP file cannot be read as a granbeam log (the message says why and what was found)."""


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
        return {"channel": self.channel, "first_seq": self.first_seq,
                "missing_blocks": self.missing_blocks, "start_index": self.start_index,
                "missing_samples": self.missing_samples, "start_time": self.start_time,
                "duration": self.duration}


@dataclass(frozen=True, eq=False)
class ChannelData:
    """One channel as a uniform array: ``samples[k]`` at t = (first_index + k) * dt (s),
    NaN where a block is missing. ``ended``: its end-of-stream message was read."""

    name: str
    unit: str
    sample_interval: float
    first_index: int
    samples: np.ndarray
    blocks: int
    ended: bool

    @property
    def sample_rate(self) -> float:
        return 1.0 / self.sample_interval

    @property
    def start_time(self) -> float:
        return self.first_index * self.sample_interval

    @property
    def time(self) -> np.ndarray:
        """Sample times (s from the start of the run)."""
        return (self.first_index + np.arange(self.samples.size)) * self.sample_interval

    def span(self, start_index: int, stop_index: int) -> np.ndarray:
        """Samples with DAQ indices in [start_index, stop_index) (clipped to the channel)."""
        lo = max(0, start_index - self.first_index)
        hi = max(lo, min(self.samples.size, stop_index - self.first_index))
        return self.samples[lo:hi]


@dataclass(frozen=True, eq=False)
class RunLog:
    """A granbeam log read back.

    ``channels`` by name (``gauge/1`` ...); ``scene`` rebuilt from the metadata (None if
    the log has none); ``metadata`` every metadata record (name -> its string map);
    ``settings`` the generator settings from the command channel, in sample order;
    ``gaps`` missing blocks; ``statuses`` the node status messages; ``salvaged`` True
    when the file ended early or was damaged and only its intact part was read.
    """

    path: str
    channels: dict[str, ChannelData]
    scene: Scene | None
    metadata: dict[str, dict[str, str]]
    settings: tuple[Setting, ...]
    gaps: tuple[Gap, ...]
    statuses: tuple[dict, ...]
    warnings: tuple[str, ...]
    salvaged: bool
    command_channel: str | None = None
    force_channel: str | None = None
    gauge_channels: tuple[str, ...] = field(default=())

    def channel(self, name: str) -> ChannelData:
        try:
            return self.channels[name]
        except KeyError:
            raise ParameterError("channel", name, ", ".join(sorted(self.channels)) or "(none in the log)") from None


# ----------------------------------------------------------------------------- raw pass


@dataclass
class _RawLog:
    payloads: dict[str, list[bytes]] = field(default_factory=dict)  # by channel topic
    statuses: list[bytes] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    error: str | None = None
    records: int = 0


def _read_records(path: Path) -> _RawLog:
    """Every record of the file in order; stops at the first damaged or missing byte."""
    raw = _RawLog()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        stream = open(path, "rb")
    except OSError as error:
        raise ParameterError("FILE", str(path), f"a readable MCAP file ({error.strerror})") from None
    with stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                raw.records += 1
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        continue
                    schema = schemas.get(channel.schema_id)
                    name = schema.name if schema is not None else ""
                    if name == STATUS_SCHEMA_NAME:
                        raw.statuses.append(record.data)
                    elif name == BLOCK_SCHEMA_NAME or (not name and channel.message_encoding == "json"):
                        raw.payloads.setdefault(channel.topic, []).append(record.data)
                elif isinstance(record, Metadata):
                    raw.metadata[record.name] = dict(record.metadata)
        except (McapError, EOFError, ValueError, OSError, MemoryError) as error:
            # EndOfFile is an McapError; a damaged length field can surface as ValueError
            raw.error = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
        except Exception as error:  # zstd/lz4 raise their own error types on a damaged chunk
            if type(error).__module__.split(".")[0] not in ("zstandard", "lz4", "_zstd", "struct"):
                raise
            raw.error = f"{type(error).__name__}: {error}"
    return raw


def _salvaged(path: Path) -> tuple[_RawLog | None, str]:
    """The records ``shaker_bridge.mcap_tools.salvage`` recovers (it skips damaged chunks
    and keeps going), read back from a temporary copy; (None, why) if it cannot."""
    with tempfile.TemporaryDirectory(prefix="granbeam-replay-") as tmp:
        target = Path(tmp) / "salvaged.mcap"
        try:
            result = salvage(path, target)
        except Exception as error:  # noqa: BLE001 - e.g. zstandard.ZstdError on a damaged chunk
            return None, (f"the bridge's salvage failed ({type(error).__name__}: {error}), "
                          "kept the records before the damage")
        raw = _read_records(target)
        if raw.error is not None:
            return None, f"the salvaged copy is unreadable too ({raw.error})"
        return raw, (f"salvage kept {result.messages} messages of {result.chunks} whole chunks, "
                     f"{result.bad_chunks} damaged chunk(s) skipped, stopped by {result.stopped_by}")


def _decode_batch(payloads: list[bytes]) -> list[Block | str]:
    """Blocks of ``payloads``; a message that does not decode becomes its error text."""
    out: list[Block | str] = []
    for payload in payloads:
        try:
            out.append(Block.decode(payload))
        except ParameterError as error:
            out.append(str(error))
    return out


def _decode_all(payloads: list[bytes], workers: int | None) -> list[Block | str]:
    workers = 1 if workers is None else workers
    if workers <= 1 or len(payloads) < PARALLEL_MIN_MESSAGES:
        return _decode_batch(payloads)
    batches = [payloads[i:i + DECODE_BATCH] for i in range(0, len(payloads), DECODE_BATCH)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return [block for batch in pool.map(_decode_batch, batches) for block in batch]


# ----------------------------------------------------------------------------- assembly


def _assemble(name: str, blocks: list[Block], warnings: list[str]) -> tuple[ChannelData, list[Gap]]:
    """One channel's blocks (any order) as a uniform array with its gaps."""
    ended = any(b.eos for b in blocks)
    data = sorted((b for b in blocks if not b.eos), key=lambda b: b.seq)
    eos = [b for b in blocks if b.eos]
    units = {b.unit for b in data} or {b.unit for b in eos}
    intervals = {b.dt for b in data} or {b.dt for b in eos}
    if len(units) > 1:
        raise LogError(f"channel {name}: blocks in several units {sorted(units)}")
    if len(intervals) > 1 and (max(intervals) - min(intervals)) > 1e-9 * max(intervals):
        raise LogError(f"channel {name}: blocks with several sample intervals {sorted(intervals)} s")
    unit, dt = units.pop(), max(intervals)
    unique: list[Block] = []
    for block in data:
        if unique and block.seq == unique[-1].seq:
            if block.index != unique[-1].index or not np.array_equal(block.samples, unique[-1].samples,
                                                                     equal_nan=True):
                warnings.append(f"channel {name}: two different blocks with seq {block.seq}; kept the first")
            continue
        unique.append(block)
    gaps: list[Gap] = []
    if not unique:
        return ChannelData(name, unit, dt, eos[0].index if eos else 0, np.zeros(0), 0, ended), gaps
    first = unique[0]
    if first.seq != 0:
        gaps.append(Gap(name, 0, first.seq, 0, first.index, 0.0, first.index * dt))
    # blocks missing just before the end of stream are a gap too (the EOS seq is one past the last)
    last_seq = eos[0].seq if eos else unique[-1].seq + 1
    tail = last_seq - (unique[-1].seq + 1)
    block_size = max(b.count for b in unique)
    stop_index = unique[-1].index + unique[-1].count
    if tail > 0:  # how many samples they held: up to the EOS index, else whole blocks
        eos_index = eos[0].index if eos else stop_index
        stop_index = eos_index if eos_index > stop_index else stop_index + tail * block_size
    samples = np.full(stop_index - first.index, np.nan)
    expected_seq, expected_index = first.seq, first.index
    for block in unique:
        if block.index < expected_index:
            raise LogError(f"channel {name}: block seq {block.seq} starts at sample {block.index}, "
                           f"inside the previous block (which ends at {expected_index})")
        if block.seq != expected_seq or block.index != expected_index:
            gaps.append(Gap(name, expected_seq, block.seq - expected_seq, expected_index,
                            block.index - expected_index, expected_index * dt,
                            (block.index - expected_index) * dt))
        lo = block.index - first.index
        samples[lo:lo + block.count] = block.samples
        expected_seq, expected_index = block.seq + 1, block.index + block.count
    if tail > 0:
        gaps.append(Gap(name, expected_seq, tail, expected_index, stop_index - expected_index,
                        expected_index * dt, (stop_index - expected_index) * dt))
    elif eos and eos[0].index > expected_index:
        warnings.append(f"channel {name} ends at t = {expected_index * dt:.6g} s, before the run "
                        f"(its end-of-stream marks t = {eos[0].index * dt:.6g} s)")
    return ChannelData(name, unit, dt, first.index, samples, len(unique), ended), gaps


def _scene_from_metadata(metadata: dict[str, dict[str, str]], warnings: list[str]) -> Scene | None:
    """The scene of the run: the TOML text recorded in the metadata, else its plain-data form."""
    candidates = []
    for record, values in metadata.items():
        for key, text in values.items():
            if "scene" in record.lower() or "scene" in key.lower():
                candidates.append((record, key, text))
    for record, key, text in candidates:  # TOML first: it is what the run was started with
        if "[" in text and "=" in text and not text.lstrip().startswith("{"):
            try:
                return parse_scene(text, f"metadata {record}.{key}")
            except ParameterError as error:
                warnings.append(f"metadata {record}.{key} does not parse as a scene: {error}")
    for record, key, text in candidates:
        if text.lstrip().startswith("{"):
            try:
                return scene_from_dict(json.loads(text))
            except (ValueError, TypeError, ParameterError) as error:
                warnings.append(f"metadata {record}.{key} does not rebuild a scene: {error}")
    warnings.append("the log carries no scene in its metadata: levels stay in volts, "
                    "no strain conversion, no Melnikov threshold")
    return None


def scene_from_dict(data: dict) -> Scene:
    """A ``Scene`` from ``Scene.to_dict()`` output (the inverse, checked by the scene's own validation)."""
    from shaker_bridge import scene as scenes

    sections = {"plant": scenes.PlantSpec, "program": scenes.ProgramSpec, "daq": scenes.DaqSpec,
                "amplifier": scenes.AmplifierSpec, "exciter": scenes.ExciterSpec,
                "force_sensor": scenes.ForceSensorSpec, "gauges": scenes.GaugeSpec, "rig": scenes.RigSpec}
    parts = {}
    for name, cls in sections.items():
        value = data.get(name)
        if value is None:
            continue
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
        parts[name] = cls(**values)
    return Scene(name=data.get("name", "scene"), description=data.get("description", ""), **parts)


def _check_recorder_summary(metadata: dict[str, dict[str, str]], gaps: list[Gap],
                            warnings: list[str]) -> None:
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


def _settings(blocks: list[Block]) -> tuple[Setting, ...]:
    """Generator settings named by the command blocks, one per start sample, in order."""
    found: dict[int, Setting] = {}
    for block in blocks:
        for s in block.settings:
            try:
                setting = Setting(int(s["start"]), float(s["amplitude"]), float(s["frequency"]),
                                  float(s.get("sweep_rate", 0.0)), str(s.get("source", "program")))
            except (KeyError, TypeError, ValueError):
                raise LogError(f"channel {block.channel}: block seq {block.seq} has a malformed "
                               f"setting {s!r}") from None
            found.setdefault(setting.start, setting)
    return tuple(found[k] for k in sorted(found))


def _gauge_key(name: str) -> tuple:
    digits = "".join(c for c in name if c.isdigit())
    return (int(digits) if digits else 0, name)


def read_log(path: str | Path, workers: int | None = None) -> RunLog:
    """Read a granbeam MCAP log (see the module docstring); ``workers`` processes decode
    the JSON blocks (default 1: in this process; handing the arrays back from worker
    processes costs about what it saves, benchmarks/RESULTS-replay.md)."""
    path = Path(path)
    raw = _read_records(path)
    warnings: list[str] = []
    total = sum(len(v) for v in raw.payloads.values())
    if raw.error is not None:
        salvaged, note = _salvaged(path)
        if salvaged is not None and sum(len(v) for v in salvaged.payloads.values()) >= total:
            raw.payloads, raw.statuses, raw.metadata = salvaged.payloads, salvaged.statuses, salvaged.metadata
            total = sum(len(v) for v in raw.payloads.values())
        if total == 0:
            raise LogError(f"{path}: not a readable granbeam MCAP log ({raw.error}; "
                           f"{raw.records} records read, no sample block among them)")
        warnings.append(f"{path.name}: the file ends early or is damaged ({raw.error}); {note}; "
                        f"analysed the {total} intact sample blocks (later blocks and the "
                        f"recorder's summary are lost)")
    elif total == 0:
        raise LogError(f"{path}: an MCAP file without {BLOCK_SCHEMA_NAME} messages "
                       f"({raw.records} records)")
    topics = list(raw.payloads)
    flat = [p for t in topics for p in raw.payloads[t]]
    decoded = _decode_all(flat, workers)
    by_channel: dict[str, list[Block]] = {}
    bad = 0
    for item in decoded:
        if isinstance(item, str):
            bad += 1
            if bad <= 3:
                warnings.append(f"skipped a message that is not a sample block: {item}")
            continue
        by_channel.setdefault(item.channel, []).append(item)
    if bad > 3:
        warnings.append(f"skipped {bad} undecodable messages in all")
    channels: dict[str, ChannelData] = {}
    gaps: list[Gap] = []
    for name in sorted(by_channel):
        data, channel_gaps = _assemble(name, by_channel[name], warnings)
        channels[name] = data
        gaps.extend(channel_gaps)
        if not data.ended and raw.error is None:
            warnings.append(f"channel {name} has no end-of-stream message: the run stopped early")
    _check_recorder_summary(raw.metadata, gaps, warnings)
    for gap in gaps:
        warnings.append(f"gap in {gap.channel}: {gap.missing_blocks} block(s) from seq {gap.first_seq}, "
                        f"{gap.missing_samples} samples ({gap.duration:.6g} s) from t = {gap.start_time:.6g} s")
    command = next((n for n in channels if any(b.settings for b in by_channel[n])), None)
    if command is None:
        command = next((n for n in channels if "command" in n or "generator" in n), None)
    force = next((n for n in channels if "force" in n), None)
    gauge_names = tuple(sorted((n for n in channels if n.startswith("gauge") or "/gauge" in n),
                               key=_gauge_key))
    statuses = []
    for payload in raw.statuses:
        try:
            statuses.append(json.loads(payload))
        except ValueError:
            warnings.append("skipped an undecodable status message")
    scene = _scene_from_metadata(raw.metadata, warnings)
    settings = _settings(by_channel[command]) if command is not None else ()
    for status in statuses:
        if status.get("state") == "failed":
            warnings.append(f"node {status.get('node')} reported failure: {status.get('detail')}")
    return RunLog(path=str(path), channels=channels, scene=scene, metadata=raw.metadata,
                  settings=settings, gaps=tuple(gaps), statuses=tuple(statuses),
                  warnings=tuple(warnings), salvaged=raw.error is not None,
                  command_channel=command, force_channel=force, gauge_channels=gauge_names)


