"""Logs that survive faults: bit flips in every chunk, cuts at many offsets, damaged chunk
headers and opcodes, salvage onto its own input, non-MCAP input, ``mcap info`` on bad files.

Each case asserts the share of messages recovered against what the damage can have cost:
a flip costs at most the chunk it lands in, a cut at most what follows it."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk as ChunkRecord
from mcap.records import Message as MessageRecord
from mcap.stream_reader import StreamReader, breakup_chunk

from granbeam.analysis.cli import main as granbeam
from granbeam.fmu_model.errors import ParameterError
from granbeam.shaker_bridge.direct_log import write_direct_log
from granbeam.shaker_bridge.rig_log import read_run, salvage
from granbeam.shaker_bridge.rig_log.mcap_file import Scanner
from granbeam.shaker_bridge.scene import parse_scene
from scene_text import route_scene

SCENE = route_scene("faults", [0.6707, 0.7379], [0.1, 0.1], """
[daq]
sample_rate = 20000.0
block_size = 500
[force_sensor]
[gauges]
""")


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """A finished log of ~17 small chunks, with the messages of each chunk and the chunk spans."""
    path = write_direct_log(parse_scene(SCENE), tmp_path_factory.mktemp("faults") / "log.mcap", chunk_size=12 * 1024)
    with open(path, "rb") as stream:
        chunks = sorted(make_reader(stream).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    with open(path, "rb") as stream:
        per_chunk = [sum(isinstance(r, MessageRecord) for r in breakup_chunk(record))
                     for record in StreamReader(stream, emit_chunks=True).records if isinstance(record, ChunkRecord)]
    assert len(chunks) == len(per_chunk) >= 12
    return path, chunks, per_chunk


def _messages(path: Path) -> int:
    scanner = Scanner(path)
    return sum(1 for _ in scanner.messages())


def _salvaged(source: Path, tmp_path: Path, name: str):
    target = tmp_path / f"{name}.out.mcap"
    result = salvage(source, target)
    assert result.messages == _messages(target)  # a finished file holding what it says
    return result


def _damaged(log_path: Path, tmp_path: Path, name: str, edit) -> Path:
    data = bytearray(log_path.read_bytes())
    edit(data)
    out = tmp_path / f"{name}.mcap"
    out.write_bytes(bytes(data))
    return out


def test_a_bit_flip_in_any_chunk_costs_that_chunk_only(log, tmp_path):
    """One flipped bit in the middle of each chunk in turn (the first chunk too: version 2
    repeats the channel definitions in every chunk): every other chunk is recovered, and
    the replay still reads the log."""
    path, chunks, per_chunk = log
    total = sum(per_chunk)
    for k, chunk in enumerate(chunks):
        position = chunk.chunk_start_offset + chunk.chunk_length // 2

        def flip(data, position=position):
            data[position] ^= 0x10

        damaged = _damaged(path, tmp_path, f"flip{k}", flip)
        result = _salvaged(damaged, tmp_path, f"flip{k}")
        assert result.messages >= total - per_chunk[k], k
        assert result.bad_chunks <= 1
        read = read_run(damaged)
        assert read.channels["gauge/1"].samples.size > 0


def test_random_bit_flips_over_the_whole_file(log, tmp_path):
    """60 flips at random offsets (seeded) anywhere, headers, indexes and summary included:
    salvage never fails and loses at most the one chunk hit."""
    path, chunks, per_chunk = log
    total = sum(per_chunk)
    size = path.stat().st_size
    rng = np.random.default_rng(16)
    for n, position in enumerate(rng.integers(8, size, 60)):
        def flip(data, position=int(position)):
            data[position] ^= 1 << int(rng.integers(0, 8))

        damaged = _damaged(path, tmp_path, "random", flip)
        result = _salvaged(damaged, tmp_path, "random")
        assert result.messages >= total - max(per_chunk), (n, position)


def test_a_long_message_index_length_costs_no_chunk(log, tmp_path):
    """A message index record whose length is damaged so that it reaches into the middle of a
    later chunk (a flipped high bit does that: the walk took 64 KiB for 22 bytes and lost the
    chunks in between, about half the file). Only chunks check their own length, so the walk
    resynchronises from the end of the last chunk that held: every message is recovered."""
    path, chunks, per_chunk = log
    index_start = min(chunks[3].message_index_offsets.values())
    target = chunks[7].chunk_start_offset + 1  # inside chunk 8's header: never a record start

    def edit(data):
        data[index_start + 1:index_start + 9] = (target - index_start - 9).to_bytes(8, "little")

    damaged = _damaged(path, tmp_path, "index", edit)
    result = _salvaged(damaged, tmp_path, "index")
    assert result.messages == sum(per_chunk)
    assert result.bad_chunks == 0 and result.bad_records >= 1 and result.resyncs >= 1


@pytest.mark.parametrize("fraction", np.linspace(0.02, 0.999, 25))
def test_a_cut_file_keeps_every_chunk_before_the_cut(log, tmp_path, fraction):
    path, chunks, per_chunk = log
    size = path.stat().st_size
    cut = int(size * fraction)
    whole = sum(n for c, n in zip(chunks, per_chunk) if c.chunk_start_offset + c.chunk_length <= cut)
    damaged = _damaged(path, tmp_path, "cut", lambda data: data.__delitem__(slice(cut, None)))
    result = _salvaged(damaged, tmp_path, "cut")
    assert result.metadata >= 1  # the records before the cut: log_format, scene ...
    assert result.messages >= whole
    assert result.bad_chunks == 0


def test_a_file_missing_its_last_40_bytes(log, tmp_path):
    path, _, per_chunk = log
    damaged = _damaged(path, tmp_path, "short", lambda data: data.__delitem__(slice(-40, None)))
    result = _salvaged(damaged, tmp_path, "short")
    assert result.messages == sum(per_chunk) and result.bad_chunks == 0
    assert read_run(damaged).channels["gauge/0"].ended


@pytest.mark.parametrize("field", ["length", "compression", "opcode"])
def test_a_damaged_chunk_header_loses_that_chunk_only(log, tmp_path, field):
    """Chunk 9's record length, compression name or opcode damaged: the walk resynchronises
    on the next chunk, so chunks 10 .. end are recovered, and the loss is counted."""
    path, chunks, per_chunk = log
    chunk = chunks[8]
    start = chunk.chunk_start_offset

    def edit(data):
        if field == "length":
            data[start + 1:start + 9] = (chunk.chunk_length * 7 + 12345).to_bytes(8, "little")
        elif field == "compression":
            data[start + 9 + 28 + 4:start + 9 + 28 + 8] = b"zstq"
        else:
            data[start] = 0x7F

    damaged = _damaged(path, tmp_path, field, edit)
    result = _salvaged(damaged, tmp_path, field)
    assert result.messages == sum(per_chunk) - per_chunk[8]
    assert result.lost_something and (result.bad_chunks + result.bad_records) >= 1
    run = read_run(damaged)
    assert run.damaged and run.channels["gauge/2"].ended  # the chunks after it were read


@pytest.mark.parametrize("how", ["same path", "hard link", "symbolic link"])
def test_salvage_never_writes_onto_its_input(log, tmp_path, how):
    path, _, _ = log
    source = tmp_path / "keep.mcap"
    source.write_bytes(path.read_bytes())
    before = source.read_bytes()
    alias = tmp_path / "alias.mcap"
    if how == "same path":
        alias = source
    elif how == "hard link":
        os.link(source, alias)
    else:
        alias.symlink_to(source)
    with pytest.raises(ParameterError, match="other than IN"):
        salvage(source, alias)
    assert source.read_bytes() == before


def _cli(capsys, *argv: str) -> tuple[int, str]:
    """The CLI in this process: (exit status, stderr); any exception but SystemExit fails the test."""
    capsys.readouterr()
    try:
        code = granbeam(list(argv))
    except SystemExit as exit_:
        code = exit_.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("content", [b"", b"\x89MCAP0\r\n", bytes(np.random.default_rng(1).integers(0, 256, 4096,
                                                                                                      dtype=np.uint8)),
                                     b"not an mcap file\n" * 50])
def test_bad_input_is_refused_with_one_line(tmp_path, capsys, content):
    """salvage and info on empty, 8-byte, random or text input: exit 2, one line, no output."""
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    out = tmp_path / "out.mcap"
    for argv in (("mcap", "salvage", str(bad), str(out)), ("mcap", "info", str(bad))):
        code, err = _cli(capsys, *argv)
        assert code == 2, err
        assert len(err.strip().splitlines()) == 1
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]  # no temporary left behind


def test_info_on_a_damaged_file_is_one_line(log, tmp_path, capsys):
    path, chunks, _ = log
    damaged = _damaged(path, tmp_path, "tail", lambda data: data.__delitem__(slice(-40, None)))
    code, err = _cli(capsys, "mcap", "info", str(damaged))
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "salvage" in err
