"""Reading rig logs back: signals, metadata, summary; and salvage after a crash."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer
from zstandard import ZstdError

from fmu_model.errors import GranbeamError, ParameterError

from .messages import Block


@dataclass(frozen=True, eq=False)
class Signal:
    """One channel read back: ``time`` (s, virtual), ``samples``, ``unit``, the
    block ``seq`` list, the command channel's ``settings`` and channel metadata."""

    name: str
    time: np.ndarray
    samples: np.ndarray
    unit: str
    dt: float
    seqs: list
    settings: list
    metadata: dict

    @property
    def sample_rate(self) -> float:
        return 1.0 / self.dt


def _open(path: str | Path):
    path = Path(path)
    if not path.is_file():
        raise ParameterError("file", str(path), "an existing MCAP file")
    return path.open("rb")


def read_signals(path: str | Path, prefix: str = "granbeam/rig") -> dict[str, Signal]:
    """Every data channel of a log, concatenated in sequence order."""
    parts: dict[str, list[Block]] = {}
    meta: dict[str, dict] = {}
    with _open(path) as stream:
        reader = make_reader(stream)
        for _, channel, message in reader.iter_messages():
            if not channel.topic.startswith(f"{prefix}/data/"):
                continue
            block = Block.decode(message.data)
            parts.setdefault(block.channel, []).append(block)
            meta[block.channel] = dict(channel.metadata)
    out = {}
    for name, blocks in parts.items():
        blocks.sort(key=lambda b: b.seq)
        data = [b for b in blocks if not b.eos]
        samples = np.concatenate([b.samples for b in data]) if data else np.zeros(0)
        index = np.concatenate([b.index + np.arange(b.count) for b in data]) if data else np.zeros(0, int)
        dt = data[0].dt if data else float("nan")
        settings = [s for b in data for s in b.settings]
        out[name] = Signal(name, index * dt, samples, data[0].unit if data else "", dt,
                           [b.seq for b in blocks], settings, meta[name])
    return out


def read_metadata(path: str | Path) -> dict[str, dict]:
    with _open(path) as stream:
        return {record.name: dict(record.metadata) for record in make_reader(stream).iter_metadata()}


def read_attachments(path: str | Path) -> dict[str, bytes]:
    with _open(path) as stream:
        return {a.name: bytes(a.data) for a in make_reader(stream).iter_attachments()}


def info(path: str | Path) -> dict:
    """Channels with counts and rates, metadata names, attachments, the recorder's summary."""
    with _open(path) as stream:
        reader = make_reader(stream)
        try:
            summary = reader.get_summary()
        except (McapError, ValueError, EOFError) as error:
            raise GranbeamError(f"{path}: unreadable summary ({type(error).__name__}): unfinished file? "
                                "try 'granbeam mcap salvage'") from None
        if summary is None:
            raise GranbeamError(f"{path}: no summary (unfinished file?): try 'granbeam mcap salvage'")
        stats = summary.statistics
        channels = {}
        for cid, channel in summary.channels.items():
            channels[channel.topic] = {"messages": stats.channel_message_counts.get(cid, 0),
                                       "schema": summary.schemas[channel.schema_id].name
                                       if channel.schema_id in summary.schemas else "",
                                       **dict(channel.metadata)}
        metadata = {record.name: dict(record.metadata) for record in reader.iter_metadata()}
        attachments = [a.name for a in reader.iter_attachments()]
    recorded = metadata.get("summary", {})
    return {"file": str(path), "messages": stats.message_count, "chunks": stats.chunk_count,
            "start_s": stats.message_start_time / 1e9, "end_s": stats.message_end_time / 1e9,
            "channels": channels, "metadata": sorted(metadata), "attachments": attachments,
            "recorder": {k: json.loads(v) for k, v in recorded.items()}}


@dataclass(frozen=True)
class SalvageResult:
    messages: int
    chunks: int
    bad_chunks: int
    channels: int
    metadata: int
    attachments: int
    stopped_by: str

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def salvage(source: str | Path, target: str | Path) -> SalvageResult:
    """Copy every complete, CRC-valid record of a truncated MCAP file into a new,
    finished file: schemas, channels, messages of whole chunks, metadata, attachments."""
    source, target = Path(source), Path(target)
    if source.resolve() == target.resolve():
        raise ParameterError("OUT", str(target), "a path other than IN")
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    counts = dict(messages=0, chunks=0, bad_chunks=0, metadata=0, attachments=0)
    stopped_by = "end of file"
    with _open(source) as stream, target.open("wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="granbeam-rig", library="granbeam mcap salvage")
        reader = StreamReader(stream, emit_chunks=True, validate_crcs=False)

        def take(record) -> None:
            if isinstance(record, Schema) and record.id not in schemas:
                schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channels:
                channels[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                              schemas.get(record.schema_id, 0),
                                                              dict(record.metadata))
            elif isinstance(record, Message) and record.channel_id in channels:
                writer.add_message(channels[record.channel_id], record.log_time, record.data,
                                   record.publish_time, record.sequence)
                counts["messages"] += 1
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
                counts["metadata"] += 1
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name,
                                      record.media_type, record.data)
                counts["attachments"] += 1

        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except (CRCValidationError, McapError, ValueError, ZstdError) as error:
                        # a damaged zstd frame raises ZstdError before any CRC is checked
                        counts["bad_chunks"] += 1
                        stopped_by = f"bad chunk ({type(error).__name__})"
                        continue
                    counts["chunks"] += 1
                    for item in inner:
                        take(item)
                else:
                    take(record)
        except (McapError, EOFError, ValueError, OSError, IndexError) as error:
            stopped_by = f"truncated record ({type(error).__name__})"
        writer.add_metadata("salvage", {"source": str(source), "stopped_by": stopped_by,
                                        "messages": str(counts["messages"])})
        writer.finish()
    return SalvageResult(channels=len(channels), stopped_by=stopped_by, **counts)
