"""The one reader of rig logs: profile granbeam-rig/2 (protobuf blocks) and version 1 (JSON blocks).

``read_run(path)`` walks the file once (``mcap_file.Scanner``: damaged chunks
and records are skipped and counted, a cut end stops the walk) and returns
``RunContents``: each channel as one uniform array on its DAQ clock (t = index
* dt; missing blocks reported as ``Gap`` and filled with NaN, so a sample's
position is its time), the node statuses, the level changes, every metadata
record, the scene (``Scene.from_dict`` of the structured record, else the
TOML) and what the walk met. Previews are left in their chunks undecoded.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import orjson

from granbeam.fmu_model.errors import GranbeamError, ParameterError

from ..scene import Scene, parse_scene
from .codec import DecodeError, RawBlock, SampleCoding, decode_many, decode_samples
from .mcap_file import NotMcapError, ScanReport, Scanner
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
    def time(self) -> np.ndarray:
        """Sample times (s from the start of the run)."""
        return (self.first_index + np.arange(self.samples.size)) * self.sample_interval

    def span(self, start_index: int, stop_index: int) -> np.ndarray:
        """Samples with DAQ indices in [start_index, stop_index) (clipped to the channel)."""
        lo = max(0, start_index - self.first_index)
        hi = max(lo, min(self.samples.size, stop_index - self.first_index))
        return self.samples[lo:hi]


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

    @property
    def damaged(self) -> bool:
        """True when the walk skipped a damaged part or the file has no proper end."""
        s = self.scan
        return bool(s.bad_chunks or s.bad_records or s.skipped_bytes) or not s.stopped_by.startswith("end of file")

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


def assemble(name: str, blocks: list[RawBlock], metadata: dict, warnings: list[str]) -> tuple[ChannelData, list[Gap]]:
    """One channel's blocks (any order) as a uniform array with its gaps."""
    ended = any(b.eos for b in blocks)
    data = sorted((b for b in blocks if not b.eos), key=lambda b: b.seq)
    eos = sorted((b for b in blocks if b.eos), key=lambda b: -b.seq)  # the last one stands
    units = {b.unit for b in data} or {b.unit for b in eos}
    intervals = {b.dt for b in data} or {b.dt for b in eos}
    if len(units) > 1:
        raise LogError(f"channel {name}: blocks in several units {sorted(units)}")
    if len(intervals) > 1 and (max(intervals) - min(intervals)) > 1e-9 * max(intervals):
        raise LogError(f"channel {name}: blocks with several sample intervals {sorted(intervals)} s")
    unit, dt = units.pop(), max(intervals)
    unique: list[RawBlock] = []
    for block in data:
        if unique and block.seq == unique[-1].seq:
            if block.index != unique[-1].index or block.data != unique[-1].data:
                warnings.append(f"channel {name}: two different blocks with seq {block.seq}; kept the first")
            continue
        unique.append(block)
    settings = tuple(s for b in unique for s in b.settings)
    seqs = tuple(b.seq for b in unique) + tuple(b.seq for b in eos[:1])
    gaps: list[Gap] = []
    if not unique:
        return ChannelData(name, unit, dt, eos[0].index if eos else 0, np.zeros(0), 0, ended, seqs,
                           settings, metadata), gaps
    first = unique[0]
    if first.seq != 0:
        gaps.append(Gap(name, 0, first.seq, 0, first.index, 0.0, first.index * dt))
    last_seq = eos[0].seq if eos else unique[-1].seq + 1  # the EOS seq is one past the last block
    tail = last_seq - (unique[-1].seq + 1)
    block_size = max(b.count for b in unique)
    stop_index = unique[-1].index + unique[-1].count
    if tail > 0:  # blocks missing just before the end: up to the EOS index, else whole blocks
        eos_index = eos[0].index if eos else stop_index
        stop_index = eos_index if eos_index > stop_index else stop_index + tail * block_size
    if stop_index - first.index > MAX_SAMPLES:
        raise LogError(f"channel {name}: blocks claim {stop_index - first.index} samples "
                       f"(index {first.index} .. {stop_index}): a damaged or forged block index")
    values = decode_samples(unique)
    contiguous = all(b.seq == a.seq + 1 and b.index == a.index + a.count for a, b in zip(unique, unique[1:]))
    if contiguous and tail <= 0:
        samples = values
    else:
        samples = np.full(stop_index - first.index, np.nan)
    expected_seq, expected_index, offset = first.seq, first.index, 0
    for block in unique:
        if block.index < expected_index:
            raise LogError(f"channel {name}: block seq {block.seq} starts at sample {block.index}, "
                           f"inside the previous block (which ends at {expected_index})")
        if block.seq != expected_seq or block.index != expected_index:
            gaps.append(Gap(name, expected_seq, block.seq - expected_seq, expected_index,
                            block.index - expected_index, expected_index * dt,
                            (block.index - expected_index) * dt))
        if samples is not values:
            lo = block.index - first.index
            samples[lo:lo + block.count] = values[offset:offset + block.count]
        offset += block.count
        expected_seq, expected_index = block.seq + 1, block.index + block.count
    if tail > 0:
        gaps.append(Gap(name, expected_seq, tail, expected_index, stop_index - expected_index,
                        expected_index * dt, (stop_index - expected_index) * dt))
    elif eos and eos[0].index > expected_index:
        warnings.append(f"channel {name} ends at t = {expected_index * dt:.6g} s, before the run "
                        f"(its end-of-stream marks t = {eos[0].index * dt:.6g} s)")
    return ChannelData(name, unit, dt, first.index, samples, len(unique), ended, seqs, settings, metadata), gaps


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


def read_run(path: str | Path, prefix: str | None = None) -> RunContents:
    """Read a rig log (see the module docstring); ``prefix`` keeps only channels under it."""
    path = Path(path)
    if not path.is_file():
        raise ParameterError("FILE", str(path), "an existing MCAP file")
    scanner = Scanner(path)
    kinds: dict[int, str] = {}

    def kind_of(cid: int) -> str:
        kind = kinds.get(cid)
        if kind is None:
            channel = scanner.channels.get(cid)
            if channel is None:
                return "unknown"  # not defined yet: do not cache
            schema = scanner.schemas.get(channel.schema_id)
            name = schema.name if schema is not None else ""
            if prefix is not None and not channel.topic.startswith(f"{prefix}/"):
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
            kinds[cid] = kind
        return kind

    def skip_chunk(cid: int) -> bool:  # version 2 writes previews in chunks of their own
        return scanner.report.profile == PROFILE and kind_of(cid) == "preview"

    blocks: dict[str, list[RawBlock]] = {}
    topics: dict[str, int] = {}
    statuses, level_payloads, warnings = [], [], []
    undecodable = 0
    pending: list = []  # (channel id, payload) of protobuf blocks, decoded together at the end

    def take(cid: int, block) -> None:
        nonlocal undecodable
        if isinstance(block, DecodeError):
            undecodable += 1
            if undecodable <= 3:
                warnings.append(f"skipped a message that is not a sample block: {block}")
            return
        blocks.setdefault(block.channel, []).append(block)
        topics.setdefault(block.channel, cid)

    try:
        for message in scanner.messages(skip_chunk):
            kind = kind_of(message.channel_id)
            if kind == "block":
                pending.append((message.channel_id, message.data))
            elif kind == "v1":
                try:
                    take(message.channel_id, _v1_block(message.data))
                except DecodeError as error:
                    take(message.channel_id, error)
            elif kind == "status":
                try:
                    statuses.append(orjson.loads(message.data))
                except orjson.JSONDecodeError:
                    warnings.append("skipped an undecodable status message")
            elif kind == "level":
                level_payloads.append(bytes(message.data))
    except NotMcapError as error:
        raise LogError(f"{path}: not a readable granbeam MCAP log ({str(error).split(': ', 1)[-1]})") from None
    if pending:
        for (cid, _), block in zip(pending, decode_many([data for _, data in pending])):
            take(cid, block)
    report = scanner.report
    if undecodable > 3:
        warnings.append(f"skipped {undecodable} undecodable messages in all")
    metadata = {record.name: dict(record.metadata) for record in scanner.metadata}
    version = 2 if report.profile == PROFILE else 1
    total = sum(len(v) for v in blocks.values())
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
    for name in sorted(blocks):
        channel = scanner.channels.get(topics[name])
        data, channel_gaps = assemble(name, blocks[name], dict(channel.metadata) if channel else {}, warnings)
        channels[name] = data
        gaps.extend(channel_gaps)
        if not data.ended and not damaged:
            warnings.append(f"channel {name} has no end-of-stream message: the run stopped early")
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
                       undecodable=undecodable)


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
