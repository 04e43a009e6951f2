"""MCAP records written and scanned by granbeam (the byte level, apart from what the messages mean).

``McapWriter`` writes a chunked, indexed MCAP file straight to a file
descriptor (no user-space buffer: after a SIGKILL every finished chunk is on
disk). Messages go into *lanes* (here: sample data, and the previews), each
with its own chunks, and every chunk starts with the schema and channel
records of its lane, so any chunk stands alone if the rest of the file is
lost. Files are created exclusively (O_EXCL) unless ``replace`` is asked for.

``scan`` walks a file's records in order and survives damage: a chunk whose
CRC, compression or length is wrong is counted and skipped, a damaged record
is passed by resynchronising on the next record that parses, a cut end stops
the walk; schemas and channels come from any chunk and from the summary.
"""

from __future__ import annotations

import errno
import functools
import mmap
import os
import struct
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from granbeam.fmu_model.errors import GranbeamError, ParameterError

from .block_kernels import chunk_records

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
KNOWN_OPCODES = frozenset(range(0x01, 0x10))
# What one chunk may inflate to: a granbeam chunk is written when its records pass the writer's
# chunk size (512 KiB), so it holds at most that plus one message (a block of at most 100,000
# float64 samples, 0.8 MB) or one batch of previews: about 1.4 MB. 32 MiB leaves room for other
# writers' chunk sizes; a chunk claiming more is damage (a forged size field or a bomb).
MAX_CHUNK_BYTES = 32 << 20
# Records one chunk may hold: a granbeam chunk holds at most about 14,000 (512 KiB of 40-byte
# previews); more is a record bomb, treated as a damaged chunk.
MAX_CHUNK_RECORDS = 1 << 18
INFLATE_STEP = 1 << 20  # bytes inflated a step (the whole body is never allocated from a claim)
RELEASE_STEP = 64 << 20  # bytes of the mapped file a walk reads before it lets their pages go
ZSTD_LEVEL = 1  # on the delta-coded counts: 1 % larger than level 3 at half its CPU (6 vs 11 ms a default-scene log), 0.4 % larger at 3 than at 9
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time
_RECORD_HEAD = struct.Struct("<BQ")


class DiskFullError(GranbeamError):
    """The file system refused a write (no space or over a size limit): the file is cut there."""


class NotMcapError(GranbeamError):
    """The input is not an MCAP file (empty, no magic, nothing readable)."""


def _record(record) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def message_record(channel_id: int, sequence: int, log_time: int, publish_time: int, data: bytes) -> bytes:
    return _MESSAGE_HEAD.pack(OP_MESSAGE, 22 + len(data), channel_id, sequence & 0xFFFFFFFF, log_time,
                              publish_time) + data


@functools.lru_cache(maxsize=8)
def _fixed_records(width: int) -> np.dtype:
    """Message records whose data is ``width`` bytes, as a packed numpy record type."""
    return np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("seq", "<u4"), ("log", "<u8"),
                     ("publish", "<u8"), ("data", "u1", (width,))])


class _OutFile:
    """os-level writes; ENOSPC / EFBIG / SIGXFSZ become ``DiskFullError`` at once."""

    def __init__(self, path: Path, replace: bool) -> None:
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if replace else os.O_EXCL)
        try:
            self.fd = os.open(path, flags, 0o644)
        except FileExistsError:
            raise ParameterError("out", str(path), "a file that does not exist yet (or ask to replace it: "
                                 "--force)") from None
        except OSError as error:
            raise ParameterError("out", str(path), f"a writable path ({error.strerror})") from None
        self.path = path
        self.position = 0

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        try:
            while view:
                written = os.write(self.fd, view)
                view = view[written:]
                self.position += written
        except OSError as error:
            if error.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
                raise DiskFullError(f"{self.path}: {error.strerror} after {self.position} bytes: the file "
                                    "is cut there ('granbeam mcap salvage' recovers the chunks before)") from None
            raise

    def close(self) -> None:
        os.close(self.fd)


def _index_pairs(entries: list) -> bytes:
    """A message index's (log time, offset) pairs, uint64 little-endian, in the order added."""
    if not any(isinstance(e, np.ndarray) for e in entries):
        return np.asarray(entries, dtype="<u8").tobytes()
    return np.concatenate([e if isinstance(e, np.ndarray) else np.array([e], dtype="<u8") for e in entries]).tobytes()


@dataclass
class _Lane:
    channels: list[int] = field(default_factory=list)
    records: list[bytes] = field(default_factory=list)
    size: int = 0
    start: int | None = None
    end: int = 0
    # per channel, in order: (log time, offset) of a message or a (n, 2) uint64 array of a batch
    index: dict[int, list[tuple[int, int] | np.ndarray]] = field(default_factory=dict)
    messages: int = 0


class McapWriter:
    """A chunked MCAP file (see the module docstring). Use as a context manager, or
    ``open()`` then ``finish()`` (``close()`` alone leaves an unfinished, salvageable file)."""

    def __init__(self, path: str | Path, profile: str, library: str, chunk_size: int = 512 * 1024,
                 replace: bool = False) -> None:
        self.path = Path(path)
        self.profile, self.library = profile, library
        self.chunk_size = chunk_size
        self.replace = replace
        self._out: _OutFile | None = None
        self._compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._schema_records: dict[int, bytes] = {}  # each definition serialised once (every chunk repeats it)
        self._channel_records: dict[int, bytes] = {}
        self._channel_lane: dict[int, str] = {}
        self._lanes: dict[str, _Lane] = defaultdict(_Lane)
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self.message_counts: dict[int, int] = defaultdict(int)
        self.message_count = 0
        self.start_time: int | None = None
        self.end_time = 0
        self.finished = False
        self._held: list[bytes] | None = None

    # -- life cycle ------------------------------------------------------------
    def open(self) -> McapWriter:
        self._out = _OutFile(self.path, self.replace)
        self.hold()  # the header goes out with what follows it (``release``)
        self._write(MAGIC + _record(Header(profile=self.profile, library=self.library)))
        return self

    def __enter__(self) -> McapWriter:
        return self.open()

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.finish()
        self.close()

    def close(self) -> None:
        if self._out is not None:
            self._out.close()
            self._out = None

    @property
    def position(self) -> int:
        return (self._out.position if self._out else 0) + sum(len(d) for d in self._held or ())

    def _write(self, data: bytes) -> None:
        if self._held is not None:
            self._held.append(data)
        else:
            self._out.write(data)

    def hold(self) -> None:
        """Keep what is written until ``release`` (so a file's preamble appears in one write)."""
        if self._held is None:
            self._held = []

    def release(self) -> None:
        held, self._held = self._held, None
        if held:
            self._out.write(b"".join(held))

    # -- definitions -------------------------------------------------------------
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        for sid, schema in self.schemas.items():
            if (schema.name, schema.encoding, schema.data) == (name, encoding, data):
                return sid
        sid = len(self.schemas) + 1
        self.schemas[sid] = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._schema_records[sid] = _record(self.schemas[sid])
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str],
                         lane: str = "data") -> int:
        cid = len(self.channels) + 1
        channel = Channel(id=cid, topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata))
        self.channels[cid] = channel
        self._channel_records[cid] = _record(channel)
        self._channel_lane[cid] = lane
        state = self._lanes[lane]
        state.channels.append(cid)
        if state.records:  # a chunk of this lane is open: define the channel inside it
            self._append(state, self._definitions([cid]))
        return cid

    def _definitions(self, channel_ids: list[int]) -> bytes:
        schemas = sorted({self.channels[c].schema_id for c in channel_ids} - {0})
        return b"".join([self._schema_records[s] for s in schemas] + [self._channel_records[c] for c in channel_ids])

    # -- messages ----------------------------------------------------------------
    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        lane = self._lanes[self._channel_lane[channel_id]]
        if not lane.records:
            self._append(lane, self._definitions(lane.channels))
        lane.index.setdefault(channel_id, []).append((log_time, lane.size))
        self._append(lane, message_record(channel_id, sequence, log_time, publish_time, data))
        lane.start = log_time if lane.start is None else min(lane.start, log_time)
        lane.end = max(lane.end, log_time)
        lane.messages += 1
        self.message_counts[channel_id] += 1
        self.message_count += 1
        self.start_time = log_time if self.start_time is None else min(self.start_time, log_time)
        self.end_time = max(self.end_time, log_time)
        if lane.size >= self.chunk_size:
            self._write_chunk(lane)

    def add_fixed_messages(self, channel_id: int, log_times: np.ndarray, sequences: np.ndarray,
                           payloads: np.ndarray) -> None:
        """Many messages of one channel whose payloads all have the same size (rows of the
        uint8 array ``payloads``), packed at once; log time = publish time."""
        n = len(log_times)
        if n == 0:
            return
        lane = self._lanes[self._channel_lane[channel_id]]
        if not lane.records:
            self._append(lane, self._definitions(lane.channels))
        width = payloads.shape[1]
        records = np.empty(n, dtype=_fixed_records(width))  # every byte is a field: all set below
        records["op"], records["length"], records["channel"] = OP_MESSAGE, 22 + width, channel_id
        records["seq"] = np.asarray(sequences, dtype=np.uint64) & 0xFFFFFFFF
        records["log"] = records["publish"] = log_times
        records["data"] = payloads
        entries = np.empty((n, 2), dtype="<u8")
        entries[:, 0] = log_times
        entries[:, 1] = np.arange(lane.size, lane.size + n * records.itemsize, records.itemsize)
        lane.index.setdefault(channel_id, []).append(entries)
        self._append(lane, records.tobytes())
        first, last = int(log_times.min()), int(log_times.max())
        lane.start = first if lane.start is None else min(lane.start, first)
        lane.end = max(lane.end, last)
        lane.messages += n
        self.message_counts[channel_id] += n
        self.message_count += n
        self.start_time = first if self.start_time is None else min(self.start_time, first)
        self.end_time = max(self.end_time, last)
        if lane.size >= self.chunk_size:
            self._write_chunk(lane)

    @staticmethod
    def _append(lane: _Lane, data: bytes) -> None:
        lane.records.append(data)
        lane.size += len(data)

    def _write_chunk(self, lane: _Lane) -> None:
        if not lane.messages:
            return
        body = b"".join(lane.records)
        compressed = self._compressor.compress(body)
        start = lane.start or 0
        head = struct.pack("<QQQI", start, lane.end, len(body), zlib.crc32(body)) + struct.pack("<I", 4) + b"zstd"
        content = head + struct.pack("<Q", len(compressed)) + compressed
        chunk = _RECORD_HEAD.pack(OP_CHUNK, len(content)) + content
        offset = self.position
        indexes = b""
        offsets = {}
        for cid, entries in lane.index.items():
            offsets[cid] = offset + len(chunk) + len(indexes)
            pairs = _index_pairs(entries)
            indexes += _RECORD_HEAD.pack(OP_MESSAGE_INDEX, 2 + 4 + len(pairs)) + struct.pack("<HI", cid, len(pairs)) + pairs
        self._write(chunk + indexes)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=lane.end, chunk_start_offset=offset,
            chunk_length=len(chunk), message_index_offsets=offsets, message_index_length=len(indexes),
            compression="zstd", compressed_size=len(compressed), uncompressed_size=len(body)))
        lane.records, lane.size, lane.start, lane.end, lane.index, lane.messages = [], 0, None, 0, {}, 0

    def flush(self) -> None:
        """Write every open chunk (so what was added so far survives a crash)."""
        self.release()
        for lane in self._lanes.values():
            self._write_chunk(lane)

    # -- other records -------------------------------------------------------------
    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        offset = self.position
        data = _record(Metadata(name=name, metadata=dict(metadata)))
        self._write(data)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(data), name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        offset = self.position
        record = _record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                    media_type=media_type, data=data))
        self._write(record)
        self._attachment_indexes.append(AttachmentIndex(
            offset=offset, length=len(record), create_time=create_time, log_time=log_time,
            data_size=len(data), name=name, media_type=media_type))

    def finish(self) -> None:
        """Write the open chunks, the summary (definitions, statistics, indexes) and the footer."""
        if self.finished:
            return
        self.flush()
        self._write(_record(DataEnd(data_section_crc=0)))
        summary_start = self.position
        groups: list[tuple[int, bytes]] = [
            (OP_SCHEMA, b"".join(_record(s) for s in self.schemas.values())),
            (OP_CHANNEL, b"".join(_record(c) for c in self.channels.values())),
            (OP_STATISTICS, _record(Statistics(
                message_count=self.message_count, schema_count=len(self.schemas),
                channel_count=len(self.channels), attachment_count=len(self._attachment_indexes),
                metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
                message_start_time=self.start_time or 0, message_end_time=self.end_time,
                channel_message_counts=dict(self.message_counts)))),
            (OP_CHUNK_INDEX, b"".join(_record(i) for i in self._chunk_indexes)),
            (OP_ATTACHMENT_INDEX, b"".join(_record(i) for i in self._attachment_indexes)),
            (OP_METADATA_INDEX, b"".join(_record(i) for i in self._metadata_indexes)),
        ]
        summary, offsets, position = b"", b"", summary_start
        for opcode, data in groups:
            if data:
                offsets += _record(SummaryOffset(group_opcode=opcode, group_start=position, group_length=len(data)))
                summary += data
                position += len(data)
        summary_offset_start = summary_start + len(summary)
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(summary + offsets + footer_head)
        self._write(summary + offsets + footer_head + struct.pack("<I", crc) + MAGIC)
        self.finished = True


# ----------------------------------------------------------------------------- scanning


@dataclass
class ScanReport:
    """What ``scan`` met: chunks read and damaged, bytes passed over, why it stopped."""

    chunks: int = 0
    bad_chunks: int = 0
    bad_records: int = 0
    skipped_bytes: int = 0
    resyncs: int = 0
    summary_read: bool = False
    footer: bool = False
    stopped_by: str = "end of file"
    problems: list[str] = field(default_factory=list)
    profile: str = ""

    def note(self, text: str) -> None:
        if len(self.problems) < 20:
            self.problems.append(text)


class ScannedMessage(NamedTuple):
    """One message as the walk found it (``data`` a view into the inflated chunk)."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: memoryview


def _parse(record_cls, body) -> object:
    from mcap.data_stream import ReadDataStream
    import io

    stream = ReadDataStream(io.BytesIO(bytes(body)))
    return record_cls.read(stream)


def _str(buf, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise ValueError("truncated string")
    (n,) = struct.unpack_from("<I", buf, pos)
    if pos + 4 + n > end:
        raise ValueError("string past the record")
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


class ChunkFramingError(ValueError):
    """A chunk whose own fields do not add up to its record length: that length, and so where the
    next record starts, cannot be trusted."""


def _chunk_body(buf, start: int, end: int) -> bytes:
    """The records of the chunk whose content is buf[start:end]; ValueError if damaged,
    ``ChunkFramingError`` if its fields do not fill buf[start:end] exactly."""
    if end - start < 28 + 4 + 8:
        raise ChunkFramingError("chunk too short")
    _, _, size, crc = struct.unpack_from("<QQQI", buf, start)
    try:
        compression, pos = _str(buf, start + 28, end)
    except ValueError as error:
        raise ChunkFramingError(f"compression name: {error}") from None
    if pos + 8 > end:
        raise ChunkFramingError("chunk records length missing")
    (length,) = struct.unpack_from("<Q", buf, pos)
    pos += 8
    if pos + length != end:
        raise ChunkFramingError(f"chunk records length {length} does not fit the record")
    if size > MAX_CHUNK_BYTES:
        raise ValueError(f"chunk claims {size} bytes uncompressed (a granbeam chunk holds at most "
                         f"{MAX_CHUNK_BYTES})")
    data = buf[pos:end]
    if compression == "zstd":
        body = _inflate_zstd(data, size)
    elif compression == "":
        body = bytes(data)
    elif compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise ValueError("lz4 chunk (lz4 not installed)") from None
        try:
            body = lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=size + 1)
        except RuntimeError as error:
            raise ValueError(f"lz4: {error}") from None
    else:
        raise ValueError(f"compression {compression[:20]!r}")
    if len(body) != size:
        raise ValueError(f"chunk inflates to {len(body)} bytes, its header says {size}")
    if crc and zlib.crc32(body) != crc:
        raise ValueError("chunk CRC mismatch")
    return body


def _inflate_zstd(data, size: int) -> bytes:
    """The zstd frame(s) in ``data`` inflated as a stream, never to more than ``size`` + 1 bytes
    whatever the frame header claims (a bomb stops at the cap); ValueError if damaged."""
    parts, total = [], 0
    try:
        with zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True) as reader:
            while total <= size:
                part = reader.read(min(INFLATE_STEP, size + 1 - total))
                if not part:
                    break
                parts.append(part)
                total += len(part)
    except zstandard.ZstdError as error:
        raise ValueError(f"zstd: {error}") from None
    if total > size:
        raise ValueError(f"chunk inflates to more than the {size} bytes its header says")
    return parts[0] if len(parts) == 1 else b"".join(parts)


def _plausible(buf, pos: int, size: int) -> bool:
    """A record that starts at ``pos`` and is followed by another record or the end."""
    if pos + 9 > size or buf[pos] not in KNOWN_OPCODES:
        return False
    (length,) = struct.unpack_from("<Q", buf, pos + 1)
    after = pos + 9 + length
    if after > size:
        return False
    return after == size or (after + 9 <= size and buf[after] in KNOWN_OPCODES) or buf[pos:pos + 9 + length][-8:] == MAGIC


def _read_summary(buf, size: int, report: ScanReport) -> tuple[dict, dict]:
    """Schemas and channels of the summary section, if the footer is intact."""
    schemas, channels = {}, {}
    if size < 8 + 29 + 8 or bytes(buf[size - 8:size]) != MAGIC:
        return schemas, channels
    foot = size - 8 - 29
    if buf[foot] != OP_FOOTER:
        return schemas, channels
    summary_start, _, _ = struct.unpack_from("<QQI", buf, foot + 9)
    report.footer = True
    if not 8 < summary_start < foot:
        return schemas, channels
    pos = summary_start
    try:
        while pos + 9 <= foot:
            opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
            if pos + 9 + length > foot:
                break
            body = buf[pos + 9:pos + 9 + length]
            if opcode == OP_SCHEMA:
                schema = _parse(Schema, body)
                schemas[schema.id] = schema
            elif opcode == OP_CHANNEL:
                channel = _parse(Channel, body)
                channels[channel.id] = channel
            pos += 9 + length
        report.summary_read = bool(schemas or channels)
    except Exception as error:  # noqa: BLE001 - any damage in the summary: keep what parsed
        report.note(f"summary damaged ({type(error).__name__})")
    return schemas, channels


class Scanner:
    """Walks one file (see ``scan``); ``schemas``/``channels`` fill as they are found."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.report = ScanReport()
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[Metadata] = []
        self.attachments: list[Attachment] = []
        self._seen: set[bytes] = set()
        self._spans: tuple | None = None
        self._skip_chunks: frozenset = frozenset()
        self._map, self._released = None, 0  # the mapped file, and where its pages were let go up to
        # (file position of the chunk record, offset of the message's data in its inflated
        # body) of the last message yielded from a chunk; (-1, -1) for one outside chunks
        self.where: tuple[int, int] = (-1, -1)

    def messages(self, skip_chunk=None, skip_chunks: frozenset = frozenset()):
        """Every intact message, in file order. ``skip_chunk(channel_id)``: called with the
        first message of a chunk; True leaves the rest of that chunk undecoded.
        ``skip_chunks``: (file position, record length) of chunks not to inflate at all (the
        chunk index says what they hold); a chunk record found there is passed over."""
        self._skip_chunks = skip_chunks
        try:
            handle = open(self.path, "rb")
        except OSError as error:
            raise ParameterError("file", str(self.path), f"a readable file ({error.strerror})") from None
        with handle:
            size = os.fstat(handle.fileno()).st_size
            if size == 0:
                raise NotMcapError(f"{self.path}: empty file, not an MCAP log")
            buf = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
            self._map, self._released = buf, 0
            try:
                yield from self._walk(memoryview(buf), size, skip_chunk)
            finally:
                try:
                    buf.close()
                except BufferError:  # a caller still holds a view of a message: the GC frees it
                    pass

    def _walk(self, buf, size: int, skip_chunk):
        report = self.report
        if size < 8 or bytes(buf[:8]) != MAGIC:
            raise NotMcapError(f"{self.path}: no MCAP magic at the start ({size} bytes): not an MCAP log")
        schemas, channels = _read_summary(buf, size, report)
        self.schemas.update(schemas)
        self.channels.update(channels)
        # A record's length is checked only for chunks (their own fields must fill it); any other
        # record's length is taken as it reads. So a resync starts at ``anchor``, the end of the
        # last chunk whose framing held (or of a message read outside chunks), not at the damage
        # found: a flipped length bit in a message index can throw the walk 64 KiB ahead, over
        # chunks that are intact. ``handled``: the metadata and attachments read, which a resync
        # passes over.
        pos = anchor = 8
        handled: set[int] = set()
        while pos < size:
            if size - pos < 9:
                report.stopped_by = f"truncated record at byte {pos}"
                return
            opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
            end = pos + 9 + length
            if opcode not in KNOWN_OPCODES or end > size:
                found = self._find(buf, anchor, size, handled)
                if opcode in KNOWN_OPCODES and found is None:
                    report.stopped_by = f"truncated record at byte {pos} (opcode 0x{opcode:02x})"
                    return
                report.bad_records += 1
                report.note(f"damaged record at byte {pos}")
                pos = self._resync(found, anchor, size)
                if pos is None:
                    return
                continue
            if opcode == OP_FOOTER:
                report.stopped_by = "end of file"
                return
            try:
                if opcode == OP_CHUNK and (pos, end - pos) in self._skip_chunks:
                    report.chunks += 1
                    anchor = pos = end
                    self.release(end)  # even a record head maps the pages around it
                    continue
                if opcode == OP_CHUNK:
                    try:
                        body = _chunk_body(buf, pos + 9, end)
                    except ChunkFramingError as error:
                        report.bad_chunks += 1
                        report.note(f"bad chunk at byte {pos}: {error}")
                        pos = self._resync(self._find(buf, pos + 1, size, handled), pos, size)
                        if pos is None:
                            return
                        continue
                    except ValueError as error:  # framed, its content damaged: the next record is at end
                        report.bad_chunks += 1
                        report.note(f"bad chunk at byte {pos}: {error}")
                    else:
                        report.chunks += 1
                        yield from self._chunk(memoryview(body), skip_chunk, pos)
                    anchor = end
                    self.release(end)
                elif opcode == OP_HEADER:
                    profile, _ = _str(buf, pos + 9, end)
                    report.profile = profile
                elif opcode == OP_SCHEMA:
                    schema = _parse(Schema, buf[pos + 9:end])
                    self.schemas[schema.id] = schema
                elif opcode == OP_CHANNEL:
                    channel = _parse(Channel, buf[pos + 9:end])
                    self.channels[channel.id] = channel
                elif opcode == OP_MESSAGE:  # outside chunks (not granbeam's): kept, never read twice
                    if length < 22:
                        raise ValueError("message record shorter than its fields")
                    self.where = (-1, -1)
                    yield self._message(buf, pos, end)
                    anchor = end
                elif opcode == OP_METADATA:
                    self.metadata.append(_parse(Metadata, buf[pos + 9:end]))
                    handled.add(pos)
                elif opcode == OP_ATTACHMENT:
                    self.attachments.append(_parse(Attachment, buf[pos + 9:end]))
                    handled.add(pos)
                elif opcode == OP_DATA_END:
                    report.stopped_by = "end of file"
                    return
            except Exception as error:  # noqa: BLE001 - the damage of a record; anything else propagates
                self.note_damage(opcode, pos, error)
            pos = end
        report.stopped_by = "end of file (no footer)"

    def note_damage(self, opcode: int, pos: int, error: Exception) -> None:
        """Count and note a record at byte ``pos`` that does not parse: the errors a damaged or
        crafted record raises (a bad length, field or string, and mcap's own); any other error
        is a bug and propagates."""
        if not isinstance(error, (ValueError, struct.error, UnicodeDecodeError, EOFError)) \
                and type(error).__module__.split(".")[0] != "mcap":
            raise error
        self.report.bad_records += 1
        self.report.note(f"damaged record 0x{opcode:02x} at byte {pos} ({type(error).__name__})")

    def release(self, stop: int) -> None:
        """Let the file's pages before byte ``stop`` go from this process (every ``RELEASE_STEP``
        bytes): a mapped file's pages count as resident once read, so a walk would otherwise
        hold the whole file. They are read again from the page cache if touched (a resync)."""
        if self._map is None or stop - self._released < RELEASE_STEP:
            return
        stop -= stop % mmap.PAGESIZE
        try:
            self._map.madvise(mmap.MADV_DONTNEED, self._released, stop - self._released)
        except (AttributeError, OSError, ValueError):  # no madvise here: the pages stay
            self._map = None
            return
        self._released = stop

    def _message(self, buf, pos: int, end: int) -> ScannedMessage:
        _, _, cid, seq, log_time, publish_time = _MESSAGE_HEAD.unpack_from(buf, pos)
        return ScannedMessage(cid, seq, log_time, publish_time, buf[pos + 31:end])

    def _records(self, body, chunk_pos: int) -> int | None:
        """The records of an inflated chunk into ``self._spans`` (``chunk_records``): their
        number, or None for a record bomb (counted as a damaged chunk)."""
        if self._spans is None:
            self._spans = (np.empty(MAX_CHUNK_RECORDS, dtype=np.uint8), np.empty(MAX_CHUNK_RECORDS, dtype=np.int64),
                           np.empty(MAX_CHUNK_RECORDS, dtype=np.int64))
        opcodes, starts, ends = self._spans
        n = chunk_records(np.frombuffer(body, dtype=np.uint8), MAX_CHUNK_RECORDS, opcodes, starts, ends)
        if n == -(MAX_CHUNK_RECORDS + 2):
            self.report.bad_chunks += 1
            self.report.note(f"bad chunk at byte {chunk_pos}: more than {MAX_CHUNK_RECORDS} records "
                             "(a granbeam chunk holds far fewer)")
            return None
        if n < 0:
            self.report.bad_records += 1
            self.report.note(f"record past the end of the chunk at byte {chunk_pos}")
            n = -n - 1
        return n

    def _chunk(self, body, skip_chunk, chunk_pos: int):
        n = self._records(body, chunk_pos)
        if not n:
            return
        if skip_chunk is not None:  # decided on the first message, before listing the records
            messages = np.flatnonzero(self._spans[0][:n] == OP_MESSAGE)
            if messages.size:
                start = int(self._spans[1][messages[0]])
                if self._spans[2][messages[0]] - start >= 22 and skip_chunk(_MESSAGE_HEAD.unpack_from(body, start - 9)[2]):
                    n = int(messages[0])  # the definitions before it are still read
        opcodes, starts, ends = (a[:n].tolist() for a in self._spans)
        first = True
        head = _MESSAGE_HEAD.unpack_from
        for opcode, start, end in zip(opcodes, starts, ends):
            if opcode == OP_MESSAGE:
                if end - start < 22:
                    self.report.bad_records += 1
                    self.report.note(f"message record shorter than its fields in the chunk at byte {chunk_pos}")
                    continue
                _, _, cid, seq, log_time, publish_time = head(body, start - 9)
                if first and skip_chunk is not None and skip_chunk(cid):
                    return
                first = False
                self.where = (chunk_pos, start + 22)
                yield ScannedMessage(cid, seq, log_time, publish_time, body[start + 22:end])
            elif opcode in (OP_SCHEMA, OP_CHANNEL):
                raw = bytes(body[start - 9:end])
                if raw not in self._seen:  # version 2 repeats the definitions in every chunk
                    self._seen.add(raw)
                    if opcode == OP_SCHEMA:
                        schema = _parse(Schema, body[start:end])
                        self.schemas[schema.id] = schema
                    else:
                        channel = _parse(Channel, body[start:end])
                        self.channels[channel.id] = channel

    def _find(self, buf, start: int, size: int, handled: set[int]) -> int | None:
        """The first record at or after ``start`` that parses, other than those ``handled``."""
        raw = buf.obj if hasattr(buf, "obj") else buf
        pos = start
        while pos < size:
            candidates = [p for p in (raw.find(bytes([op]), pos, size) for op in (OP_CHUNK, OP_METADATA,
                                                                                   OP_ATTACHMENT, OP_DATA_END))
                          if p >= 0]
            if not candidates:
                return None
            p = min(candidates)
            if p not in handled and _plausible(buf, p, size) and self._parses(buf, p, size):
                return p
            pos = p + 1
        return None

    @staticmethod
    def _parses(buf, pos: int, size: int) -> bool:
        opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
        end = pos + 9 + length
        try:
            if opcode == OP_CHUNK:
                _chunk_body(buf, pos + 9, end)
            elif opcode == OP_METADATA:
                _parse(Metadata, buf[pos + 9:end])
            elif opcode == OP_ATTACHMENT:
                _parse(Attachment, buf[pos + 9:end])
            elif opcode == OP_DATA_END:
                return length == 4
            return True
        except Exception:  # noqa: BLE001 - a candidate that does not parse is not a record
            return False

    def _resync(self, found: int | None, start: int, size: int) -> int | None:
        """Go on at ``found``, the next record ``_find`` found, counting the bytes from ``start``
        (the damage, or the end of the last chunk that held) passed over; None (the walk ends)
        when nothing was found."""
        report = self.report
        if found is None:
            report.skipped_bytes += size - start
            report.stopped_by = f"no intact record from byte {start}"
            return None
        report.resyncs += 1
        report.skipped_bytes += max(found - start, 0)
        return found


def scan(path: str | Path) -> Scanner:
    return Scanner(path)


# ----------------------------------------------------------------------------- the summary alone

SUMMARY_OPCODES = frozenset({OP_SCHEMA, OP_CHANNEL, OP_STATISTICS, OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX,
                             OP_METADATA_INDEX})
MAX_SUMMARY_RECORD = 64 << 20  # one summary, metadata or index record: far above any granbeam log's


class SummaryError(GranbeamError):
    """The footer or the summary section is missing or does not hold up (the message says which)."""


@dataclass
class Summary:
    """What a file's summary section says, read without inflating anything: definitions,
    statistics, index records, and the metadata records its index points at."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    statistics: Statistics | None = None
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    attachment_indexes: list[AttachmentIndex] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)


def read_summary(path: str | Path, chunk_indexes: bool = False) -> Summary:
    """The summary section of ``path`` (``Summary``), in bounded time and memory: the footer's
    offsets must point after the data section and before the footer, every record there must be
    a summary record that fits it, and a metadata index entry must point at a metadata record
    inside the data section; anything else raises ``SummaryError``. Nothing is inflated, so a
    footer pointing at the chunks cannot make this walk them. ``chunk_indexes``: keep those too."""
    with open(path, "rb") as handle:
        size = os.fstat(handle.fileno()).st_size
        if size < 8 + 9 + 20 + 8:
            raise SummaryError(f"{path}: too short for a footer ({size} bytes)")
        buf = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            return _summary(memoryview(buf), size, path, chunk_indexes)
        finally:
            try:
                buf.close()
            except BufferError:
                pass


def _summary(buf, size: int, path, keep_chunk_indexes: bool) -> Summary:
    foot = size - 8 - 29
    if bytes(buf[size - 8:size]) != MAGIC or buf[foot] != OP_FOOTER:
        raise SummaryError(f"{path}: no footer (unfinished file?)")
    opcode, length, summary_start, offsets_start = struct.unpack_from("<BQQQ", buf, foot)
    if length != 20:
        raise SummaryError(f"{path}: damaged footer (length {length})")
    if summary_start == 0:
        raise SummaryError(f"{path}: no summary (unfinished file?)")
    stop = offsets_start if offsets_start else foot
    if not (8 < summary_start <= stop <= foot):
        raise SummaryError(f"{path}: the footer points its summary at byte {summary_start} .. {stop}, "
                           f"outside the summary's place (after the data, before byte {foot})")
    out = Summary()
    metadata_indexes: list[MetadataIndex] = []
    pos = summary_start
    parsers = {OP_SCHEMA: Schema, OP_CHANNEL: Channel, OP_STATISTICS: Statistics, OP_CHUNK_INDEX: ChunkIndex,
               OP_ATTACHMENT_INDEX: AttachmentIndex, OP_METADATA_INDEX: MetadataIndex}
    try:
        while pos < stop:
            if stop - pos < 9:
                raise SummaryError(f"{path}: a cut record at byte {pos} of the summary")
            opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
            end = pos + 9 + length
            if opcode not in SUMMARY_OPCODES:
                raise SummaryError(f"{path}: a record of opcode 0x{opcode:02x} at byte {pos}, inside what the "
                                   "footer calls the summary (which holds only definitions, statistics, indexes)")
            if end > stop or length > MAX_SUMMARY_RECORD:
                raise SummaryError(f"{path}: a summary record at byte {pos} runs past the summary")
            if opcode != OP_CHUNK_INDEX or keep_chunk_indexes:
                record = _parse(parsers[opcode], buf[pos + 9:end])
                if opcode == OP_SCHEMA:
                    out.schemas[record.id] = record
                elif opcode == OP_CHANNEL:
                    out.channels[record.id] = record
                elif opcode == OP_STATISTICS:
                    out.statistics = record
                elif opcode == OP_CHUNK_INDEX:
                    out.chunk_indexes.append(record)
                elif opcode == OP_ATTACHMENT_INDEX:
                    out.attachment_indexes.append(record)
                else:
                    metadata_indexes.append(record)
            pos = end
        for index in metadata_indexes:
            if not (8 <= index.offset and index.offset + index.length <= summary_start
                    and 9 <= index.length <= MAX_SUMMARY_RECORD and buf[index.offset] == OP_METADATA):
                raise SummaryError(f"{path}: a metadata index entry points at byte {index.offset} "
                                   f"({index.length} bytes), not at a metadata record")
            opcode, length = _RECORD_HEAD.unpack_from(buf, index.offset)
            if 9 + length != index.length:
                raise SummaryError(f"{path}: the metadata record at byte {index.offset} is not the "
                                   f"{index.length} bytes its index says")
            out.metadata.append(_parse(Metadata, buf[index.offset + 9:index.offset + index.length]))
    except SummaryError:
        raise
    except Exception as error:  # noqa: BLE001 - mcap's own errors, struct, decoding: a damaged summary
        raise SummaryError(f"{path}: damaged summary ({type(error).__name__}: {str(error)[:80]})") from None
    return out
