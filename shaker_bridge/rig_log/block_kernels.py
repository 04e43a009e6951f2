"""numba kernels of the SampleBlock codec: protobuf wire parsing and ADC count decoding.

Pure functions of uint8 arrays, so a reader decodes a block header in about a
microsecond and a channel's counts in one pass (the Python parser in ``codec``
costs ~20 us a block, the numpy varint decoder several passes over the bytes).
"""

from __future__ import annotations

import numpy as np
from numba import njit

N_FIELDS = 17  # field numbers 1 .. 16 of SampleBlock (schemas/granbeam_rig.proto), 0 unused
ERROR_NONE, ERROR_TRUNCATED, ERROR_WIRE, ERROR_VARINT = 0, 1, 2, 3


@njit(cache=True, inline="always")
def read_varint(buf, pos, n, max_shift):
    """(error code, value as uint64, position after it) of the varint at buf[pos], buf[:n]
    readable: ERROR_TRUNCATED when the bytes end first, ERROR_VARINT past ``max_shift`` bits."""
    value = np.uint64(0)
    shift = 0
    while True:
        if pos >= n:
            return ERROR_TRUNCATED, value, pos
        b = buf[pos]
        pos += 1
        value |= np.uint64(b & 0x7F) << np.uint64(shift)
        if b < 0x80:
            return ERROR_NONE, value, pos
        shift += 7
        if shift > max_shift:
            return ERROR_VARINT, value, pos


@njit(cache=True, inline="always")
def write_varint(out, pos, v):
    """Write the uint64 ``v`` as a varint at out[pos]; returns the position after it."""
    while v > 0x7F:
        out[pos] = np.uint8((v & np.uint64(0x7F)) | np.uint64(0x80))
        v >>= np.uint64(7)
        pos += 1
    out[pos] = np.uint8(v)
    return pos + 1


@njit(cache=True)
def parse_many(buf, offsets, lengths, ints, floats, starts, stops, errors):
    """``parse_fields`` of every message buf[offsets[m]:offsets[m] + lengths[m]] into row m."""
    for m in range(offsets.size):
        errors[m] = parse_fields(buf, offsets[m], offsets[m] + lengths[m], ints[m], floats[m], starts[m], stops[m])


@njit(cache=True)
def parse_fields(buf, begin, n, ints, floats, starts, stops):
    """Scan one SampleBlock in buf[begin:n]: for field f, ``ints[f]`` (varint), ``floats[f]``
    (fixed64 as float64) or ``starts[f]:stops[f]`` (length-delimited bytes, positions in buf;
    the last occurrence); ``ints[0]`` counts the Setting sub-messages (field 10). Returns an
    error code."""
    pos = begin
    settings = 0
    while pos < n:
        error, key, pos = read_varint(buf, pos, n, 63)
        if error:
            return error
        field = int(key >> np.uint64(3))
        wire = int(key & np.uint64(7))
        if wire == 0:
            error, value, pos = read_varint(buf, pos, n, 63)
            if error:
                return error
            if field < N_FIELDS:
                ints[field] = np.int64(value) if value < np.uint64(2**63) else -1
        elif wire == 1:
            if pos + 8 > n:
                return ERROR_TRUNCATED
            if field < N_FIELDS:
                floats[field] = buf[pos:pos + 8].view(np.float64)[0]
            pos += 8
        elif wire == 2:
            error, value, pos = read_varint(buf, pos, n, 35)
            if error:
                return error
            length = int(value)
            if pos + length > n:
                return ERROR_TRUNCATED
            if field < N_FIELDS:
                starts[field] = pos
                stops[field] = pos + length
            if field == 10:
                settings += 1
            pos += length
        elif wire == 5:
            if pos + 4 > n:
                return ERROR_TRUNCATED
            pos += 4
        else:
            return ERROR_WIRE
    ints[0] = settings
    return ERROR_NONE


@njit(cache=True)
def counts_from_deltas(buf, counts, out):
    """Zigzag varint differences (the blocks' bytes one after another) to integer counts;
    block b holds ``counts[b]`` values and restarts from 0. Returns the number decoded
    (less than ``out.size`` if the bytes run out, -1 on a malformed varint)."""
    pos = 0
    k = 0
    n = buf.size
    for b in range(counts.size):
        total = np.int64(0)
        for _ in range(counts[b]):
            # read_varint written out: called here it costs 22 ns a sample instead of 6 (measured)
            value = np.uint64(0)
            shift = 0
            while True:
                if pos >= n:
                    return k
                byte = buf[pos]
                pos += 1
                value |= np.uint64(byte & 0x7F) << np.uint64(shift)
                if byte < 0x80:
                    break
                shift += 7
                if shift > 63:
                    return -1
            delta = np.int64(value >> np.uint64(1)) ^ -np.int64(value & np.uint64(1))
            total += delta
            out[k] = total
            k += 1
    if pos != n:
        return -1
    return k


@njit(cache=True)
def deltas_to_varints(counts, out) -> int:
    """Zigzag varints of counts[0], counts[1] - counts[0], ... into ``out`` (at least
    10 bytes a count); returns the bytes written."""
    pos = 0
    previous = np.int64(0)
    for k in range(counts.size):
        delta = counts[k] - previous
        previous = counts[k]
        pos = write_varint(out, pos, np.uint64((delta << 1) ^ (delta >> 63)))
    return pos


@njit(cache=True)
def samples_to_counts(x, offset, scale, quantise, counts, missing) -> int:
    """counts[k] = rint((x[k] - offset) / scale) for the finite samples (0 for the others, whose
    positions go to ``missing``); returns how many are missing, -1 when a count passes 2**62,
    -2 when a sample is off the count grid by more than 1e-6 of a count and not ``quantise``."""
    n_missing = 0
    for k in range(x.size):
        value = x[k]
        if not np.isfinite(value):
            counts[k] = 0
            missing[n_missing] = k
            n_missing += 1
            continue
        exact = (value - offset) / scale
        if abs(exact) > 2.0**62:
            return -1
        rounded = np.rint(exact)
        if not quantise and abs(exact - rounded) > 1e-6:
            return -2
        counts[k] = np.int64(rounded)
    return n_missing


@njit(cache=True)
def fir_at(buffer, reversed_taps, ends, out):
    """out[j] = sum_t buffer[ends[j] + t] reversed_taps[t] (t = 0, 1, ... in this order): an FIR
    filter's outputs at the windows starting at ``ends`` (the preview's kept outputs only).
    Four outputs a pass: four independent sums instead of one chain of dependent additions
    (each sum in the same order, so the same values)."""
    width = reversed_taps.size
    m = ends.size
    j = 0
    while j + 4 <= m:
        a, b, c, d = ends[j], ends[j + 1], ends[j + 2], ends[j + 3]
        sa = sb = sc = sd = 0.0
        for t in range(width):
            w = reversed_taps[t]
            sa += buffer[a + t] * w
            sb += buffer[b + t] * w
            sc += buffer[c + t] * w
            sd += buffer[d + t] * w
        out[j], out[j + 1], out[j + 2], out[j + 3] = sa, sb, sc, sd
        j += 4
    for j in range(j, m):
        start = ends[j]
        total = 0.0
        for t in range(width):
            total += buffer[start + t] * reversed_taps[t]
        out[j] = total
    return out


@njit(cache=True)
def recode_f64_to_counts(buf, offset, scale, quantise, out, values, spans) -> int:
    """The SampleBlock in ``buf`` with its float64 samples (field 11) as ADC counts: every other
    field copied into ``out`` as it is, then the counts (field 13, as ``samples_to_counts`` and
    ``deltas_to_varints`` code them) and the nonzero ``scale`` and ``offset`` (fields 14, 15);
    ``values`` (one a sample) get offset + scale x count, what a reader decodes. Returns the
    bytes written, with the counts' bytes at out[spans[0]:spans[1]]; or -1 when this fast path
    does not apply (a malformed message, a sample field other than one float64 field, a
    non-finite sample, a count past 2**62, a sample off the grid without ``quantise``).
    ``out`` holds at least ``buf.size + 10 x samples + 32`` bytes. It scans the fields itself:
    it copies every occurrence (settings repeat), where ``parse_fields`` keeps the last."""
    n = buf.size
    pos = 0
    o = 0
    data_start = -1
    data_stop = -1
    while pos < n:
        field_start = pos
        error, key, pos = read_varint(buf, pos, n, 63)
        if error:
            return -1
        field = int(key >> np.uint64(3))
        wire = int(key & np.uint64(7))
        if wire == 0:
            error, value, pos = read_varint(buf, pos, n, 63)
            if error:
                return -1
        elif wire == 1:
            pos += 8
        elif wire == 2:
            error, value, pos = read_varint(buf, pos, n, 35)
            if error:
                return -1
            if field == 11:
                if data_start >= 0:
                    return -1
                data_start = pos
                data_stop = pos + int(value)
            pos += int(value)
        elif wire == 5:
            pos += 4
        else:
            return -1
        if pos > n:
            return -1
        if 11 <= field <= 16:
            if field != 11:
                return -1
        else:
            for k in range(field_start, pos):  # a loop: numba's slice assignment is ~1 ns a byte
                out[o] = buf[k]
                o += 1
    count = values.size
    if data_start < 0 or data_stop - data_start != 8 * count:
        return -1
    x = buf[data_start:data_stop].view(np.float64)
    counts = np.empty(count, dtype=np.int64)
    missing = np.empty(count, dtype=np.int64)
    if samples_to_counts(x, offset, scale, quantise, counts, missing) != 0:
        return -1  # off the grid, too large, or a missing sample: the general encoder handles it
    varints = np.empty(10 * count, dtype=np.uint8)
    length = deltas_to_varints(counts, varints)
    out[o] = np.uint8(13 << 3 | 2)
    o += 1
    o = write_varint(out, o, np.uint64(length))
    spans[0] = o
    for k in range(length):
        out[o + k] = varints[k]
    o += length
    spans[1] = o
    fixed = np.array([scale, offset])
    raw = fixed.view(np.uint8)
    for j in range(2):
        if fixed[j] != 0.0:
            out[o] = np.uint8((14 + j) << 3 | 1)
            out[o + 1:o + 9] = raw[8 * j:8 * j + 8]
            o += 9
    for k in range(count):
        values[k] = offset + scale * np.float64(counts[k])
    return o


@njit(cache=True)
def chunk_records(body, max_records, opcodes, starts, ends):
    """The records of an inflated chunk ``body``: record r has opcode ``opcodes[r]`` and its
    content at body[starts[r]:ends[r]]. Returns the number found, -(n + 1) when the record
    after the n-th runs past the body (the n before it stand), or ``-(max_records + 2)`` when
    the chunk holds more than ``max_records`` records (a record bomb: nothing stands). A
    trailing stub shorter than a record head ends the walk."""
    pos = 0
    n = 0
    size = body.size
    while size - pos >= 9:
        if n >= max_records:
            return -(max_records + 2)
        length = np.uint64(0)
        for k in range(8):
            length |= np.uint64(body[pos + 1 + k]) << np.uint64(8 * k)
        if length > np.uint64(size - pos - 9):
            return -(n + 1)
        opcodes[n] = body[pos]
        starts[n] = pos + 9
        ends[n] = pos + 9 + np.int64(length)
        pos = ends[n]
        n += 1
    return n
