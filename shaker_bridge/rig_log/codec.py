"""The protobuf wire form of ``granbeam.rig.SampleBlock`` (schemas/granbeam_rig.proto), by hand.

The protobuf library would build a Python object per sample; this writes and
reads the same bytes with numpy: packed doubles and floats are the raw
little-endian arrays, ADC counts are zigzag varints of the differences
between successive counts, encoded and decoded vectorised. Any protobuf
decoder reads what ``encode_block`` writes (tests/test_log_format.py checks
it against the protobuf library itself).
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

import numpy as np

from granbeam.fmu_model.errors import ParameterError

from .block_kernels import (
    N_FIELDS,
    counts_from_deltas,
    deltas_to_varints,
    parse_fields,
    parse_many,
    recode_f64_to_counts,
    samples_to_counts,
)

# field numbers of SampleBlock (schemas/granbeam_rig.proto)
F_CHANNEL, F_SEQ, F_INDEX, F_DT, F_UNIT, F_COUNT, F_EOS, F_WALL, F_ORIGIN = range(1, 10)
F_SETTINGS, F_F64, F_F32, F_COUNTS, F_SCALE, F_OFFSET, F_MISSING = range(10, 17)
SETTING_FIELDS = ("start", "amplitude", "frequency", "sweep_rate", "source")
MAX_COUNT = 10_000_000  # samples in one block: far above any DAQ block (the scene allows 1 .. 65536)
MAX_INDEX = 2**53  # DAQ sample numbers, exact as float64 times too


class SampleCoding(Enum):
    """How a channel's samples are stored: float64, float32 or integer ADC counts."""

    F64 = "f64"
    F32 = "f32"
    COUNTS = "counts"


@dataclass(frozen=True)
class Coding:
    """``kind`` with, for ADC counts, value = ``offset`` + ``scale`` x count (in the channel's unit).
    ``quantise``: counts of a model channel, its values rounded to the nearest count (fixed
    point, at most scale/2 off); without it samples off the count grid fall back to float64."""

    kind: SampleCoding = SampleCoding.F64
    scale: float = 0.0
    offset: float = 0.0
    quantise: bool = False

    def __post_init__(self) -> None:
        if self.kind is SampleCoding.COUNTS and not (np.isfinite(self.scale) and self.scale > 0.0):
            raise ParameterError("coding.scale", self.scale, "> 0 (unit per ADC count)")
        if not np.isfinite(self.offset):
            raise ParameterError("coding.offset", self.offset, "a finite value")

    def as_metadata(self) -> dict[str, str]:
        out = {"sample_coding": self.kind.value}
        if self.kind is SampleCoding.COUNTS:
            out |= {"adc_scale": repr(self.scale), "adc_offset": repr(self.offset)}
            if self.quantise:
                out["quantised"] = "fixed point: model values rounded to adc_scale (at most half of it off)"
        return out


F64, F32 = Coding(SampleCoding.F64), Coding(SampleCoding.F32)


class DecodeError(ValueError):
    """A payload that is not a well-formed SampleBlock."""


# ----------------------------------------------------------------------------- varints


_ONE_BYTE = tuple(bytes((v,)) for v in range(0x80))  # the varints of 0 .. 127


def _varint(value: int) -> bytes:
    if value < 0x80:
        return _ONE_BYTE[value]
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


@functools.lru_cache(maxsize=None)
def _tag(field: int, wire: int) -> bytes:
    return _varint((field << 3) | wire)


def encode_varints(values: np.ndarray) -> bytes:
    """Unsigned varints of a uint64 array, vectorised."""
    v = np.ascontiguousarray(values, dtype=np.uint64)
    if v.size == 0:
        return b""
    sizes = np.ones(v.size, dtype=np.int64)
    for k in range(1, 10):
        more = v >= np.uint64(1 << (7 * k))
        if not more.any():
            break
        sizes += more
    starts = np.cumsum(sizes) - sizes
    out = np.empty(int(sizes.sum()), dtype=np.uint8)
    for j in range(int(sizes.max())):
        mask = sizes > j
        byte = (v[mask] >> np.uint64(7 * j)) & np.uint64(0x7F)
        cont = (sizes[mask] - 1 > j).astype(np.uint64) << np.uint64(7)
        out[starts[mask] + j] = (byte | cont).astype(np.uint8)
    return out.tobytes()


def decode_varints(data) -> np.ndarray:
    """uint64 values of a run of varints, vectorised."""
    b = np.frombuffer(data, dtype=np.uint8)
    if b.size == 0:
        return np.zeros(0, dtype=np.uint64)
    ends = b < 0x80
    if not ends[-1]:
        raise DecodeError("a varint runs past the end of its field")
    starts = np.flatnonzero(np.concatenate(([True], ends[:-1])))
    position = np.arange(b.size) - np.repeat(starts, np.diff(np.append(starts, b.size)))
    if position.max() > 9:
        raise DecodeError("a varint longer than 10 bytes")
    parts = (b & 0x7F).astype(np.uint64) << (7 * position).astype(np.uint64)
    return np.add.reduceat(parts, starts)


def zigzag(values: np.ndarray) -> np.ndarray:
    v = values.astype(np.int64)
    return ((v << 1) ^ (v >> 63)).astype(np.uint64)


def unzigzag(values: np.ndarray) -> np.ndarray:
    v = values.astype(np.uint64)
    return (v >> np.uint64(1)).astype(np.int64) ^ -(v & np.uint64(1)).astype(np.int64)


# ----------------------------------------------------------------------------- encode


@functools.lru_cache(maxsize=1024)  # channel names and units: a few, in every block
def _string(field: int, text: str) -> bytes:
    data = text.encode()
    return _tag(field, 2) + _varint(len(data)) + data if data else b""


_TAG_DOUBLE = struct.Struct("<Bd")  # a one-byte tag (fields 1 .. 15) and a fixed64


def _double(field: int, value: float) -> bytes:
    return _TAG_DOUBLE.pack(field << 3 | 1, value) if value != 0.0 else b""


def _uint(field: int, value: int) -> bytes:
    return _tag(field, 0) + _varint(int(value)) if value else b""


def _packed(field: int, data: bytes) -> bytes:
    return _tag(field, 2) + _varint(len(data)) + data if data else b""


def encode_setting(setting: dict) -> bytes:
    return (_uint(1, int(setting["start"])) + _double(2, float(setting["amplitude"]))
            + _double(3, float(setting["frequency"])) + _double(4, float(setting.get("sweep_rate", 0.0)))
            + _string(5, str(setting.get("source", "program"))))


def to_counts(samples: np.ndarray, coding: Coding) -> tuple[np.ndarray, np.ndarray] | None:
    """(int64 counts, positions without a value) if every finite sample lies on the ADC
    grid of ``coding`` (to 1e-6 of a count) or ``coding.quantise`` rounds them onto it,
    else None."""
    x = np.ascontiguousarray(samples, dtype=np.float64)
    counts = np.empty(x.size, dtype=np.int64)
    missing = np.empty(x.size, dtype=np.int64)
    n_missing = samples_to_counts(x, float(coding.offset), float(coding.scale), bool(coding.quantise), counts, missing)
    if n_missing < 0:
        return None
    return counts, missing[:n_missing]


def encode_block(header: dict, samples: np.ndarray, coding: Coding = F64) -> bytes:
    """SampleBlock bytes of ``header`` (the fields of ``messages.Block.header``) and
    ``samples``; ADC counts fall back to float64 for samples off the ADC grid (unless the
    coding quantises) or beyond 2**62 counts."""
    return _encode(header, np.asarray(samples, dtype=np.float64), coding)[0]


def recode(raw: RawBlock, coding: Coding, payload: bytes | None = None) -> tuple[bytes, RawBlock, np.ndarray]:
    """``raw``'s block with its samples in ``coding`` (as ``encode_block``): the payload, its
    ``RawBlock`` (what ``decode_raw`` of the payload gives, without parsing it) and its
    samples as a reader decodes them (float64). Given ``payload`` (the bytes ``raw`` was
    decoded from), float64 samples go to ADC counts in one kernel call that keeps the other
    fields' bytes as they are (the same bytes as ``encode_block`` for blocks it wrote)."""
    if payload is not None and raw.count and raw.kind is SampleCoding.F64 and coding.kind is SampleCoding.COUNTS:
        buf = np.frombuffer(payload, dtype=np.uint8)
        out = np.empty(buf.size + 10 * raw.count + 32, dtype=np.uint8)
        values = np.empty(raw.count)
        spans = np.zeros(2, dtype=np.int64)
        scale, offset = float(coding.scale), float(coding.offset)
        size = recode_f64_to_counts(buf, offset, scale, bool(coding.quantise), out, values, spans)
        if size >= 0:
            recoded = out[:size].tobytes()
            start, stop = spans.tolist()
            return recoded, raw._replace(kind=SampleCoding.COUNTS, data=memoryview(recoded)[start:stop], scale=scale,
                                         offset=offset, missing=b""), values
    header = {"channel": raw.channel, "seq": raw.seq, "index": raw.index, "dt": raw.dt, "unit": raw.unit,
              "eos": raw.eos, "wall_time": raw.wall_time, "origin_time": raw.origin_time,
              "settings": raw.settings}
    payload, kind, data, scale, offset, missing, values = _encode(header, decode_samples([raw]), coding)
    if kind is None:
        return payload, decode_raw(payload), values
    return payload, raw._replace(kind=kind, data=data, scale=scale, offset=offset, missing=missing), values


def _encode(header: dict, samples: np.ndarray, coding: Coding) -> tuple:
    """``encode_block``: (payload, the samples' kind, data, scale, offset and missing fields as
    ``decode_raw`` reads them, the samples as it decodes them); kind None without samples."""
    parts = [_string(F_CHANNEL, header["channel"]), _uint(F_SEQ, header["seq"]), _uint(F_INDEX, header["index"]),
             _double(F_DT, float(header["dt"])), _string(F_UNIT, header.get("unit", "")),
             _uint(F_COUNT, samples.size), _uint(F_EOS, 1 if header.get("eos") else 0),
             _double(F_WALL, float(header.get("wall_time", 0.0))),
             _double(F_ORIGIN, float(header.get("origin_time", 0.0)))]
    for setting in header.get("settings", ()):
        data = encode_setting(setting)
        parts.append(_tag(F_SETTINGS, 2) + _varint(len(data)) + data)
    counts = to_counts(samples, coding) if coding.kind is SampleCoding.COUNTS else None
    scale = offset = 0.0
    missing = b""
    if counts is not None:
        values, where = counts
        packed = np.empty(10 * values.size, dtype=np.uint8)
        data = packed[:deltas_to_varints(values, packed)].tobytes()
        kind, scale, offset = SampleCoding.COUNTS, float(coding.scale), float(coding.offset)
        missing = encode_varints(where.astype(np.uint64))
        parts += [_packed(F_COUNTS, data), _double(F_SCALE, scale), _double(F_OFFSET, offset),
                  _packed(F_MISSING, missing)]
        decoded = offset + scale * values.astype(np.float64)  # as decode_samples reads them
        decoded[where] = np.nan
    elif coding.kind is SampleCoding.F32:
        kind, data = SampleCoding.F32, samples.astype("<f4").tobytes()
        parts.append(_packed(F_F32, data))
        decoded = np.frombuffer(data, dtype="<f4").astype(np.float64)
    else:
        kind, data = SampleCoding.F64, samples.astype("<f8", copy=False).tobytes()
        parts.append(_packed(F_F64, data))
        decoded = samples
    return b"".join(parts), kind if data else None, data, scale, offset, missing, decoded


# ----------------------------------------------------------------------------- decode


class RawBlock(NamedTuple):
    """A SampleBlock's fields with its samples still coded (``kind``, ``data``: the packed
    bytes), so a reader can decode a whole channel's samples in one numpy call (a named
    tuple: a reader makes one per block, and a frozen dataclass costs 5x more to build)."""

    channel: str
    seq: int
    index: int
    dt: float
    unit: str
    count: int
    eos: bool
    wall_time: float
    origin_time: float
    settings: tuple[dict, ...]
    kind: SampleCoding | None
    data: bytes
    scale: float
    offset: float
    missing: bytes

    def samples(self) -> np.ndarray:
        return decode_samples([self])


def _read_varint(buf, pos: int, end: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= end:
            raise DecodeError("truncated varint")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if byte < 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise DecodeError("varint longer than 10 bytes")


def _fields(buf, pos: int, end: int):
    """(field number, wire type, value or (start, stop)) of each field in buf[pos:end]."""
    while pos < end:
        key, pos = _read_varint(buf, pos, end)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _read_varint(buf, pos, end)
            yield field, wire, value
        elif wire == 1:
            if pos + 8 > end:
                raise DecodeError("truncated fixed64")
            yield field, wire, struct.unpack_from("<d", buf, pos)[0]
            pos += 8
        elif wire == 2:
            length, pos = _read_varint(buf, pos, end)
            if pos + length > end:
                raise DecodeError("a length-delimited field runs past the message")
            yield field, wire, (pos, pos + length)
            pos += length
        elif wire == 5:
            if pos + 4 > end:
                raise DecodeError("truncated fixed32")
            yield field, wire, struct.unpack_from("<f", buf, pos)[0]
            pos += 4
        else:
            raise DecodeError(f"wire type {wire} of field {field}")


def _decode_setting(buf, start: int, stop: int) -> dict:
    setting = {"start": 0, "amplitude": 0.0, "frequency": 0.0, "sweep_rate": 0.0, "source": "program"}
    for field, wire, value in _fields(buf, start, stop):
        if field == 1 and wire == 0:
            setting["start"] = value
        elif field in (2, 3, 4) and wire == 1:
            setting[SETTING_FIELDS[field - 1]] = value
        elif field == 5 and wire == 2:
            setting["source"] = bytes(buf[value[0]:value[1]]).decode()
    return setting


_KINDS = {F_F64: SampleCoding.F64, F_F32: SampleCoding.F32, F_COUNTS: SampleCoding.COUNTS}
_SIZES = {SampleCoding.F64: 8, SampleCoding.F32: 4}


_ERRORS = {1: "truncated field", 2: "unknown wire type", 3: "varint longer than 10 bytes"}


def decode_raw(payload: bytes) -> RawBlock:
    """The fields of a SampleBlock payload; raises DecodeError for anything malformed.
    (``decode_many`` of one payload, without its arrays for many: one message is what a node
    and the recorder decode at a time.)"""
    joined = bytes(payload)
    ints, floats, starts, stops = _ROW_INTS.copy(), _ROW_FLOATS.copy(), _ROW_STARTS.copy(), _ROW_INTS.copy()
    error = parse_fields(np.frombuffer(joined, dtype=np.uint8), 0, len(joined), ints, floats, starts, stops)
    a = starts.tolist()
    present = [field for field in _KINDS if a[field] >= 0]
    block = _Rows(joined).block(error, len(present), ints.tolist(), floats.tolist(), a, stops.tolist(), False,
                                present[0] if present else 0, 0, len(joined))
    if isinstance(block, DecodeError):
        raise block
    return block


_ROW_INTS = np.zeros(N_FIELDS, dtype=np.int64)
_ROW_FLOATS = np.zeros(N_FIELDS)
_ROW_STARTS = np.full(N_FIELDS, -1, dtype=np.int64)


def decode_many(payloads: list) -> list[RawBlock | DecodeError]:
    """``decode_raw`` of many payloads in one pass (a DecodeError in place of each bad one)."""
    n = len(payloads)
    lengths = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=n)
    offsets = np.cumsum(lengths) - lengths
    joined = b"".join(payloads)
    buf = np.frombuffer(joined, dtype=np.uint8)
    ints = np.zeros((n, N_FIELDS), dtype=np.int64)
    floats = np.zeros((n, N_FIELDS))
    starts = np.full((n, N_FIELDS), -1, dtype=np.int64)
    stops = np.zeros((n, N_FIELDS), dtype=np.int64)
    errors = np.zeros(n, dtype=np.int64)
    parse_many(buf, offsets, lengths, ints, floats, starts, stops, errors)
    good, n_kinds, row_field = _vector_checks(ints, floats, starts, stops, errors) if n > 16 else _row_checks(starts)
    return _blocks(joined, offsets, lengths, ints, floats, starts, stops, errors, good, n_kinds, row_field)


def _row_checks(starts: np.ndarray) -> tuple[list, list, list]:
    """For a few messages: no vectorised checks (``_check`` runs on each), the coding field of each."""
    rows = starts.tolist()
    present = [[field for field in _KINDS if row[field] >= 0] for row in rows]
    return [False] * len(rows), [len(p) for p in present], [p[0] if p else 0 for p in present]


def _vector_checks(ints, floats, starts, stops, errors) -> tuple[list, list, list]:
    """The checks of ``_check`` on every row at once (rows that fail go through ``_check`` for
    the reason), the number of sample fields and the coding field of each row."""
    i64 = np.int64
    n_kinds = sum((starts[:, field] >= 0).astype(i64) for field in _KINDS)
    sizes = np.where(starts[:, F_F64] >= 0, 8, np.where(starts[:, F_F32] >= 0, 4, 0))
    data_len = sum(np.where(starts[:, field] >= 0, stops[:, field] - starts[:, field], 0) for field in _KINDS)
    dt = floats[:, F_DT]
    good = ((errors == 0) & (n_kinds <= 1) & (starts[:, F_CHANNEL] >= 0) & np.isfinite(dt) & (dt > 0)
            & (ints[:, F_COUNT] >= 0) & (ints[:, F_COUNT] <= MAX_COUNT) & (ints[:, F_INDEX] >= 0)
            & (ints[:, F_INDEX] <= MAX_INDEX) & (ints[:, F_SEQ] >= 0) & (ints[:, F_SEQ] <= MAX_INDEX)
            & ((sizes == 0) | (data_len == sizes * ints[:, F_COUNT])) & ((n_kinds == 1) | (ints[:, F_COUNT] == 0))
            & ((starts[:, F_COUNTS] < 0) | (np.isfinite(floats[:, F_SCALE]) & (floats[:, F_SCALE] > 0))))
    fields = np.array(list(_KINDS))
    which = np.argmax(starts[:, fields] >= 0, axis=1)
    row_field = np.where(n_kinds > 0, fields[which], 0)
    return good.tolist(), n_kinds.tolist(), row_field.tolist()


def _blocks(joined: bytes, offsets, lengths, ints, floats, starts, stops, errors, good, n_kinds,
            row_field) -> list[RawBlock | DecodeError]:
    rows = _Rows(joined)
    return [rows.block(int(errors[m]), count, i, f, a, b, ok, field, int(offsets[m]), int(lengths[m]))
            for m, (i, f, a, b, ok, field, count) in enumerate(zip(ints.tolist(), floats.tolist(), starts.tolist(),
                                                                    stops.tolist(), good, row_field, n_kinds))]


class _Rows:
    """Builds the ``RawBlock`` of each parsed row of the messages in ``joined`` (names and the
    usual single setting decoded once for all rows)."""

    def __init__(self, joined: bytes) -> None:
        self.joined = joined
        self.view = memoryview(joined)
        self.names: dict[bytes, str] = {}
        self.settings: dict[bytes, tuple] = {}

    def text(self, a: int, b: int) -> str:
        raw = self.joined[a:b]
        name = self.names.get(raw)
        if name is None:
            name = self.names[raw] = raw.decode()
        return name

    def block(self, error: int, count: int, i: list, f: list, a: list, b: list, ok: bool, field: int,
              offset: int, length: int) -> RawBlock | DecodeError:
        """Row (ints i, floats f, field spans a:b) of the message at ``offset``; ``ok``: the
        vectorised checks passed (else ``_check`` runs); ``count``: its sample fields."""
        if error:
            return DecodeError(_ERRORS.get(error, f"error {error}"))
        if count > 1:
            return DecodeError("samples in two codings")
        kind = _KIND_BY_FIELD[field]
        view = self.view
        try:
            settings = ()
            if i[0] == 1:  # one setting (the command channel's usual case): the same in most blocks
                key = self.joined[a[F_SETTINGS]:b[F_SETTINGS]]
                settings = self.settings.get(key)
                if settings is None:
                    settings = self.settings[key] = (_decode_setting(view, a[F_SETTINGS], b[F_SETTINGS]),)
                settings = tuple(dict(x) for x in settings)
            elif i[0]:
                settings = tuple(_decode_setting(view, *span) for fld, w, span
                                 in _fields(view, offset, offset + length) if fld == F_SETTINGS and w == 2)
            block = RawBlock(
                self.text(a[F_CHANNEL], b[F_CHANNEL]) if a[F_CHANNEL] >= 0 else "", i[F_SEQ], i[F_INDEX], f[F_DT],
                self.text(a[F_UNIT], b[F_UNIT]) if a[F_UNIT] >= 0 else "", i[F_COUNT], bool(i[F_EOS]), f[F_WALL],
                f[F_ORIGIN], settings, kind, view[a[field]:b[field]] if kind is not None else b"", f[F_SCALE],
                f[F_OFFSET], view[a[F_MISSING]:b[F_MISSING]] if a[F_MISSING] >= 0 else b"")
            if not ok:
                _check(block)
        except UnicodeDecodeError as error:
            return DecodeError(f"a string field is not UTF-8 ({error.reason})")
        except DecodeError as error:
            return error
        return block


_KIND_BY_FIELD = dict(_KINDS) | {0: None}


def _check(block: RawBlock) -> None:
    if not block.channel:
        raise DecodeError("no channel name")
    if not (math.isfinite(block.dt) and block.dt > 0.0):
        raise DecodeError(f"sample interval dt = {block.dt!r} s (must be > 0)")
    if not (0 <= block.count <= MAX_COUNT and 0 <= block.index <= MAX_INDEX and 0 <= block.seq <= MAX_INDEX):
        raise DecodeError(f"count {block.count}, index {block.index} or seq {block.seq} out of range")
    if block.kind in _SIZES and len(block.data) != _SIZES[block.kind] * block.count:
        raise DecodeError(f"{len(block.data)} sample bytes for {block.count} {block.kind.value} samples")
    if block.kind is None and block.count:
        raise DecodeError(f"count {block.count} without samples")
    if block.kind is SampleCoding.COUNTS and not (math.isfinite(block.scale) and block.scale > 0.0):
        raise DecodeError(f"ADC scale {block.scale!r} (must be > 0)")


def decode_samples(blocks: list[RawBlock]) -> np.ndarray:
    """The samples of ``blocks`` (one coding kind or several) concatenated, float64."""
    if not blocks:
        return np.zeros(0)
    kinds = {b.kind for b in blocks if b.count}
    if len(kinds) > 1:
        return np.concatenate([decode_samples([b]) for b in blocks])
    kind = kinds.pop() if kinds else None
    if kind is None:
        return np.zeros(0)
    if kind in _SIZES:  # one block (what a node decodes): its bytes as they are, copied once by astype
        data = blocks[0].data if len(blocks) == 1 else b"".join(b.data for b in blocks)
        return np.frombuffer(data, dtype="<f8" if kind is SampleCoding.F64 else "<f4").astype(np.float64)
    counts = np.array([b.count for b in blocks], dtype=np.int64)
    decoded = np.empty(int(counts.sum()), dtype=np.int64)
    data = blocks[0].data if len(blocks) == 1 else b"".join(b.data for b in blocks)
    done = counts_from_deltas(np.frombuffer(data, dtype=np.uint8), counts, decoded)
    if done != decoded.size:
        raise DecodeError(f"ADC counts do not match the blocks' sample counts ({done} of {decoded.size})")
    values = decoded.astype(np.float64)
    if len(blocks) == 1:  # what a node or the recorder decodes: one block, one scale
        values = blocks[0].offset + blocks[0].scale * values
        starts = (0,)
    else:
        starts = np.cumsum(counts) - counts
        scales = np.array([b.scale for b in blocks])
        offsets = np.array([b.offset for b in blocks])
        if np.all(scales == scales[0]) and np.all(offsets == offsets[0]):
            values = offsets[0] + scales[0] * values
        else:
            values = np.repeat(offsets, counts) + np.repeat(scales, counts) * values
    for b, start in zip(blocks, starts):
        if b.missing:
            where = decode_varints(b.missing).astype(np.int64)
            if where.size and (where.max() >= b.count):
                raise DecodeError("a missing-sample position past the block")
            values[start + where] = np.nan
    return values


def block_stats(blocks: list[RawBlock]) -> tuple[np.ndarray, np.ndarray]:
    """Decode-check ``blocks`` (``decode_samples``'s checks: the ADC counts fill each block's
    count exactly, missing positions inside the block; DecodeError if not) and give, per
    block, an upper bound of its largest |sample| over the finite ones (``peaks``, in its
    unit) and the position of its first sample that is not finite (``first_bad``, -1 if
    none), without keeping the float64 values of ADC counts."""
    n = len(blocks)
    peaks, first_bad = np.zeros(n), np.full(n, -1, dtype=np.int64)
    coded = [k for k, b in enumerate(blocks) if b.count and b.kind is SampleCoding.COUNTS]
    if coded:
        counts = np.array([blocks[k].count for k in coded], dtype=np.int64)
        scratch = np.empty(int(counts.sum()), dtype=np.int64)
        data = blocks[coded[0]].data if len(coded) == 1 else b"".join(blocks[k].data for k in coded)
        done = counts_from_deltas(np.frombuffer(data, dtype=np.uint8), counts, scratch)
        if done != scratch.size:
            raise DecodeError(f"ADC counts do not match the blocks' sample counts ({done} of {scratch.size})")
        starts = np.cumsum(counts) - counts
        low, high = np.minimum.reduceat(scratch, starts), np.maximum.reduceat(scratch, starts)
        scales = np.array([blocks[k].scale for k in coded])
        offsets = np.array([blocks[k].offset for k in coded])
        peaks[coded] = np.maximum(np.abs(offsets + scales * low), np.abs(offsets + scales * high))
    for k, b in enumerate(blocks):
        if not b.count:
            continue
        if b.kind in _SIZES:
            x = np.frombuffer(b.data, dtype="<f8" if b.kind is SampleCoding.F64 else "<f4")
            good = np.isfinite(x)
            peaks[k] = float(np.max(np.abs(x[good]))) if good.any() else 0.0
            if not good.all():
                first_bad[k] = int(np.argmin(good))
        if b.missing:
            where = decode_varints(b.missing)
            if where.size and int(where.max()) >= b.count:
                raise DecodeError("a missing-sample position past the block")
            if where.size:
                first_bad[k] = int(where.min()) if first_bad[k] < 0 else min(first_bad[k], int(where.min()))
    return peaks, first_bad


def warm_up() -> None:
    """Load (or compile) the numba kernels now, before a run, not at its first block."""
    counts = Coding(SampleCoding.COUNTS, scale=1.0)
    block = encode_block({"channel": "warm/up", "seq": 0, "index": 0, "dt": 1.0}, np.arange(3.0), counts)
    decode_samples([decode_raw(block)])
    wire = encode_block({"channel": "warm/up", "seq": 0, "index": 0, "dt": 1.0}, np.arange(3.0))
    recode(decode_raw(wire), counts, wire)
