"""Crafted logs against the log commands: decompression and record bombs, footers pointing
anywhere, forged sample blocks. Each input is built from a real short log of the in-process
runner; each command runs in a child process under ``RLIMIT_AS`` with its peak RSS measured
(``os.wait4``), and must end with exit 0 and the damage reported (analyze, salvage) or exit 2
and one line (info on a footer that lies), no traceback, no "internal error", in bounded
time and memory.

The bounds: the address-space limit (1 GiB) is half of what the smallest bomb asks for (2 GiB
inflated), so holding a bomb whole cannot pass; the RSS bound (600 MB) is about three times
what each command takes on the clean log (about 100-220 MB, mostly the imports)."""

from __future__ import annotations

import struct
import subprocess
import sys
import tempfile
import zlib
from pathlib import Path

import pytest
import zstandard

from granbeam.shaker_bridge.direct_log import write_direct_log
from granbeam.shaker_bridge.rig_log import codec
from granbeam.shaker_bridge.rig_log.mcap_file import MAGIC, McapWriter, Scanner, read_summary
from granbeam.shaker_bridge.rig_log.schemas import PROFILE
from granbeam.shaker_bridge.scene import parse_scene
import hostile_run
from hostile_run import Outcome
from scene_text import route_scene

SCENE = route_scene("bombs", [0.6707, 0.7379], [0.25, 0.25], """
[daq]
sample_rate = 20000.0
block_size = 500
[force_sensor]
[gauges]
""")

ADDRESS_LIMIT = 1 << 30  # bytes of address space a command may map
RSS_LIMIT_MB = 600
TIME_LIMIT_S = 60.0


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    return write_direct_log(parse_scene(SCENE), tmp_path_factory.mktemp("bombs") / "log.mcap")


def run_bounded(*argv: str) -> Outcome:
    """``granbeam ARGV`` in a child under ``ADDRESS_LIMIT`` (``hostile_run.run_bounded``),
    killed past ``TIME_LIMIT_S`` (then the status is -9)."""
    return hostile_run.run_bounded(list(argv), tempfile.gettempdir(), limit=ADDRESS_LIMIT, timeout=TIME_LIMIT_S)


def assert_bounded(outcome: Outcome, expect: int) -> None:
    err = outcome.stderr
    assert outcome.status == expect, err[-2000:]
    assert "Traceback" not in err and "internal error" not in err, err[-2000:]
    assert outcome.peak_rss / 2**20 < RSS_LIMIT_MB and outcome.wall_s < TIME_LIMIT_S
    if expect == 2:
        assert len(err.strip().splitlines()) == 1 and len(err) < 600, err


# ----------------------------------------------------------------------------- crafting


def top_records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of the records outside chunks, up to the data end."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        out.append((opcode, pos, pos + 9 + length))
        if opcode == 0x0F:
            break
        pos += 9 + length
    return out


def insert_before_data_end(data: bytes, extra: bytes) -> bytes:
    """``extra`` records put in just before the data end record, the footer's offsets moved
    (its CRC set to 0: not checked), so the summary still reads."""
    data_end = next(start for op, start, _ in top_records(data) if op == 0x0F)
    out = bytearray(data[:data_end] + extra + data[data_end:])
    foot = len(out) - 8 - 29
    _, _, summary_start, offsets_start = struct.unpack_from("<BQQQ", out, foot)
    struct.pack_into("<BQQQI", out, foot, 0x02, 20, summary_start + len(extra), offsets_start + len(extra), 0)
    return bytes(out)


def chunk_record(body_compressed: bytes, claimed_size: int, compression: str = "zstd", crc: int = 0) -> bytes:
    content = (struct.pack("<QQQI", 0, 0, claimed_size, crc) + struct.pack("<I", len(compression))
               + compression.encode() + struct.pack("<Q", len(body_compressed)) + body_compressed)
    return struct.pack("<BQ", 0x06, len(content)) + content


def zeros_frame(size: int) -> bytes:
    """A zstd frame of ``size`` zero bytes (its header says so), made in pieces."""
    out = zstandard.ZstdCompressor(level=1).compressobj(size=size)
    piece = bytes(1 << 24)
    parts = [out.compress(piece) for _ in range(size // len(piece))]
    parts.append(out.compress(bytes(size % len(piece))))
    return b"".join(parts) + out.flush()


def block_channel_id(path: Path) -> int:
    summary = read_summary(path)
    return next(c.id for c in summary.channels.values() if c.topic.endswith("/data/gauge/1"))


def empty_messages(channel_id: int, n: int) -> bytes:
    record = struct.pack("<BQHIQQ", 0x05, 22, channel_id, 0, 0, 0)
    return record * n


@pytest.fixture(scope="module")
def bombs(log, tmp_path_factory) -> dict[str, Path]:
    """Each bomb inserted into the real log (one file each)."""
    folder = tmp_path_factory.mktemp("crafted")
    data = log.read_bytes()
    cid = block_channel_id(log)
    two_gib = zeros_frame(2 << 30)
    records = zstandard.ZstdCompressor(level=3).compress(empty_messages(cid, 1_000_000))
    under_cap = zstandard.ZstdCompressor(level=3).compress(empty_messages(cid, 200_000))
    crafted = {
        # a chunk whose header claims 2 GiB and whose frame inflates to it
        "claims-2GiB": insert_before_data_end(data, chunk_record(two_gib, 2 << 30)),
        # a chunk that claims 400 KB but whose frame inflates to 2 GiB
        "inflates-past-its-claim": insert_before_data_end(data, chunk_record(two_gib, 400_000)),
        # one million empty message records in one chunk (31 MB inflated)
        "record-bomb": insert_before_data_end(data, chunk_record(records, 31_000_000)),
        # 200,000 empty block messages: under the record cap, each an undecodable block
        "empty-blocks": insert_before_data_end(data, chunk_record(under_cap, 200_000 * 31)),
    }
    paths = {}
    for name, content in crafted.items():
        paths[name] = folder / f"{name}.mcap"
        paths[name].write_bytes(content)
    assert max(len(c) for c in crafted.values()) < 4 * len(data)  # small files
    return paths


@pytest.mark.parametrize("name", ["claims-2GiB", "inflates-past-its-claim", "record-bomb", "empty-blocks"])
def test_bombs_are_damage_not_memory(bombs, tmp_path, name):
    path = bombs[name]
    done = run_bounded("analyze", str(path), "--json")
    assert_bounded(done, 0)
    err = done.stderr
    if name == "empty-blocks":  # every record was read: each is an undecodable block, counted
        assert "skipped 200000 undecodable messages" in err
    else:
        assert "1 damaged chunk(s)" in err
    assert_bounded(run_bounded("mcap", "salvage", str(path), str(tmp_path / "out.mcap"), "--json"), 0)
    assert_bounded(run_bounded("mcap", "info", str(path)), 0)


def patched_footer(data: bytes, summary_start: int) -> bytes:
    out = bytearray(data)
    foot = len(out) - 8 - 29
    _, _, _, offsets_start = struct.unpack_from("<BQQQ", out, foot)
    struct.pack_into("<BQQQI", out, foot, 0x02, 20, summary_start, offsets_start, 0)
    return bytes(out)


def test_a_footer_pointing_anywhere_is_one_line(bombs, log, tmp_path):
    """The footer's summary at byte 8 (the header, then every chunk), inside a chunk, past
    the footer: info refuses in one line without inflating anything, even with a bomb inside."""
    bomb = bombs["claims-2GiB"].read_bytes()
    first_chunk = next(start for op, start, _ in top_records(bomb) if op == 0x06)
    for k, (data, start) in enumerate([(bomb, 8), (bomb, first_chunk), (bomb, first_chunk + 100),
                                       (log.read_bytes(), len(log.read_bytes()) + 5)]):
        path = tmp_path / f"footer-{k}.mcap"
        path.write_bytes(patched_footer(data, start))
        assert_bounded(run_bounded("mcap", "info", str(path)), 2)
        assert_bounded(run_bounded("analyze", str(path), "--json"), 0)  # the data section is still read


# ----------------------------------------------------------------------------- forged blocks


def rewrite(source: Path, target: Path, forge) -> Path:
    """``source`` copied message by message through the McapWriter; ``forge(topic, log_time,
    data)`` returns the (log time, data) messages to write in place of each sample block."""
    scanner = Scanner(source)
    messages = [(m.channel_id, m.log_time, bytes(m.data), m.sequence) for m in scanner.messages()]
    with McapWriter(target, PROFILE, "tests/test_log_bombs.py") as out:
        out.release()
        for record in scanner.metadata:
            out.add_metadata(record.name, dict(record.metadata))
        ids, schemas = {}, {}
        for cid, log_time, data, sequence in messages:
            channel = scanner.channels[cid]
            if cid not in ids:
                schema = scanner.schemas[channel.schema_id]
                if schema.id not in schemas:
                    schemas[schema.id] = out.register_schema(schema.name, schema.encoding, schema.data)
                ids[cid] = out.register_channel(channel.topic, channel.message_encoding, schemas[schema.id],
                                                dict(channel.metadata),
                                                lane="preview" if "/preview/" in channel.topic else "data")
            forged = forge(channel.topic, log_time, data) if "/data/" in channel.topic else [(log_time, data)]
            for t, payload in forged:
                out.add_message(ids[cid], t, payload, t, sequence)
    return target


def field(number: int, value: int) -> bytes:
    """A varint field appended to a block: the last occurrence of a field is the one read."""
    return codec._tag(number, 0) + codec._varint(value)


def forgeries():
    """name -> forge function (topic, log time, payload) -> messages; each on gauge/1 or all."""
    def on(channel: str, seqs, change):
        def forge(topic, t, data):
            raw = codec.decode_raw(data)
            if topic.endswith("/" + channel) and (raw.seq in seqs or (raw.eos and "eos" in seqs)):
                return change(raw, t, data)
            return [(t, data)]
        return forge

    return {
        # a count larger than its bytes hold
        "count-past-data": on("gauge/1", {3}, lambda raw, t, d: [(t, d + field(codec.F_COUNT, 4 * raw.count))]),
        # counts summing to 2e9: every gauge/1 block claims the most a block may
        "counts-2e9": on("gauge/1", set(range(1000)),
                         lambda raw, t, d: [(t, d + field(codec.F_COUNT, codec.MAX_COUNT))] if raw.count else [(t, d)]),
        # a block index 2^31 past the last
        "index-2^31": on("gauge/1", {5}, lambda raw, t, d: [(t, d + field(codec.F_INDEX, raw.index + 2**31))]),
        # the same with its log time forged to agree
        "index-2^31-timed": on("gauge/1", {5}, lambda raw, t, d: [(int(round((raw.index + 2**31) * raw.dt * 1e9)),
                                                                   d + field(codec.F_INDEX, raw.index + 2**31))]),
        # an end-of-stream block claiming 2^40 blocks (seq, and seq with index and log time)
        "eos-2^40": on("gauge/1", {"eos"}, lambda raw, t, d: [(t, d + field(codec.F_SEQ, 2**40))]),
        # (2^30 blocks with its index and log time agreeing: 2^40 would pass a log time's 64 bits)
        "eos-2^30-timed": on("gauge/1", {"eos"}, lambda raw, t, d: [
            (int(round(2**30 * 500 * raw.dt * 1e9)), d + field(codec.F_SEQ, 2**30) + field(codec.F_INDEX, 2**30 * 500))]),
        # a count smaller than its ADC counts: the samples do not decode
        "count-short": on("gauge/1", {4}, lambda raw, t, d: [(t, d + field(codec.F_COUNT, raw.count - 1))]),
    }


@pytest.fixture(scope="module")
def forged(log, tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("forged")
    return {name: rewrite(log, folder / f"{name}.mcap", forge) for name, forge in forgeries().items()}


@pytest.fixture(scope="module")
def clean_summary(log) -> dict:
    import json

    return json.loads(subprocess.run([sys.executable, "-m", "granbeam", "analyze", str(log), "--json"],
                                     capture_output=True, timeout=TIME_LIMIT_S, check=True).stdout)


@pytest.mark.parametrize("name", sorted(forgeries()))
def test_forged_blocks_are_dropped_and_reported(forged, clean_summary, tmp_path, name):
    import json

    path = forged[name]
    done = run_bounded("analyze", str(path), "--json")
    assert_bounded(done, 0)
    assert "dropped" in done.stderr and "fail their checks" in done.stderr
    summary = json.loads(done.stdout)
    assert summary["salvaged"] is True
    # the other channels read as they are; the forged one lost at most its forged blocks
    for channel, info in clean_summary["channels"].items():
        if channel != "gauge/1":
            assert summary["channels"][channel] == info
    forged_channel, clean = summary["channels"]["gauge/1"], clean_summary["channels"]["gauge/1"]
    if name == "counts-2e9":  # every data block of gauge/1 is forged: only its end of stream stands
        assert forged_channel["samples"] == forged_channel["blocks"] == 0
    else:  # one forged block: dropped (a gap), or an end of stream dropped
        assert forged_channel["samples"] == clean["samples"] and forged_channel["first_index"] == 0
        assert clean["blocks"] - forged_channel["blocks"] <= 1
    # salvage copies blocks without reading their samples (info reads only the summary)
    assert_bounded(run_bounded("mcap", "salvage", str(path), str(tmp_path / "out.mcap")), 0)


def test_the_crafting_is_real(log, forged):
    """The forgeries change what a plain protobuf reader sees (so the checks are what drops them)."""
    from granbeam.shaker_bridge.rig_log.schemas import BLOCK_SCHEMA_NAME, message_class

    Block = message_class(BLOCK_SCHEMA_NAME)
    scanner = Scanner(forged["index-2^31"])
    indices = [Block.FromString(bytes(m.data)).index for m in scanner.messages()
               if scanner.channels[m.channel_id].topic.endswith("/data/gauge/1")]
    assert max(indices) >= 2**31
    assert zlib.crc32(forged["eos-2^40"].read_bytes()) != zlib.crc32(log.read_bytes())
    assert MAGIC == log.read_bytes()[:8]
