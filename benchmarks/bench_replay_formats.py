"""Replay speed and log size: a 60 s log at 20 kHz in format v2 (protobuf) and v1 (JSON), read and analysed.

The log is made once by ``granbeam.shaker_bridge.direct_log`` (the bridge's signal models
and plant played in process, written by the log's one writer): 12 amplitude
levels of 5 s at 260.4 Hz on the scaled beam of the default scene, ideal chain,
force sensor and three gauges: six channels (command, force sensor, beam
deflection, three gauges), 7.2 million samples. A v1 copy of the same blocks
(JSON, as the rig wrote before format 2) is made beside it, and both are read in
the same run by the one reader (``read_log``). Timed, in one process: reading
each (the record walk and the decoding apart for v2), the per-level analysis,
the figures and the report page. Then bytes a sample of the default scene
(8 channels, 2.55 s) by channel coding.

    .venv/bin/python benchmarks/bench_replay_formats.py [--log PATH] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import orjson
import zstandard

from granbeam.analysis.replay import analyse_run, read_log
from granbeam.analysis.replay.report import write_report
from granbeam.shaker_bridge.direct_log import write_direct_log
from granbeam.shaker_bridge.rig_log.codec import decode_many, decode_raw, decode_samples
from granbeam.shaker_bridge.rig_log.mcap_file import ZSTD_LEVEL, McapWriter, Scanner
from granbeam.shaker_bridge.rig_log.schemas import BLOCK_SCHEMA_NAME, PROFILE_NAME, V1_BLOCK_SCHEMA_NAME
from granbeam.shaker_bridge.scene import default_scene, parse_scene

AMPLITUDES = [6.0, 6.5, 7.0, 7.2, 7.3, 7.4, 7.45, 7.5, 7.53, 7.56, 7.58, 7.6]
SCENE = f"""
[scene]
name = "bench-replay"
description = "60 s, 12 levels of 5 s at 260.4 Hz"
[plant]
order = 1.1
damping_ratio = 0.2
fractional = 0.1
[program]
frequency = 260.4
amplitudes = {AMPLITUDES}
holds = {[5.0] * len(AMPLITUDES)}
[daq]
sample_rate = 20000.0
block_size = 1000
[force_sensor]
[gauges]
"""


def timed(function, repeat: int):
    times, value = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        value = function()
        times.append(time.perf_counter() - start)
    return statistics.median(times), value


def write_v1_copy(source: Path, target: Path) -> None:
    """The same log with every block as a version 1 JSON message (profile granbeam-rig, the
    JSON schema name, orjson of the header and the float64 samples: what the rig wrote
    before format 2), the other records as they are."""
    scanner = Scanner(source)
    out = McapWriter(target, PROFILE_NAME, "bench_replay v1 copy", replace=True).open()
    ids: dict[int, int] = {}
    for message in scanner.messages():
        channel = scanner.channels[message.channel_id]
        schema = scanner.schemas[channel.schema_id]
        if channel.id not in ids:
            if schema.name == BLOCK_SCHEMA_NAME:
                sid, encoding = out.register_schema(V1_BLOCK_SCHEMA_NAME, "jsonschema", b"{}"), "json"
            else:
                sid, encoding = out.register_schema(schema.name, schema.encoding, schema.data), channel.message_encoding
            ids[channel.id] = out.register_channel(channel.topic, encoding, sid, dict(channel.metadata))
        data = bytes(message.data)
        if schema.name == BLOCK_SCHEMA_NAME:
            raw = decode_raw(data)
            block = {"channel": raw.channel, "seq": raw.seq, "index": raw.index, "t0": raw.index * raw.dt,
                     "dt": raw.dt, "count": raw.count, "unit": raw.unit, "eos": raw.eos, "wall_time": raw.wall_time,
                     "origin_time": raw.origin_time, "samples": decode_samples([raw])}
            if raw.settings:
                block["settings"] = list(raw.settings)
            data = orjson.dumps(block, option=orjson.OPT_SERIALIZE_NUMPY)
        out.add_message(ids[channel.id], message.log_time, data, message.publish_time, message.sequence)
    for record in scanner.metadata:
        out.add_metadata(record.name, dict(record.metadata))
    out.finish()
    out.close()


def read_v1_as_before(path: Path) -> dict[str, np.ndarray]:
    """The reading pass of the reader before format 2, on a v1 log: the mcap library's
    StreamReader (chunk CRCs checked), orjson per block, arrays concatenated in seq order
    (what ``granbeam.analysis.replay.log.read_log`` spent its time on; gaps and checks left out)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channels, parts = {}, {}
    with open(path, "rb") as stream:
        for record in StreamReader(stream, validate_crcs=True).records:
            if isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message) and "/data/" in channels[record.channel_id].topic:
                m = orjson.loads(record.data)
                parts.setdefault(m["channel"], []).append((m["seq"], np.asarray(m["samples"], dtype=float)))
    return {name: np.concatenate([a for _, a in sorted(blocks, key=lambda b: b[0])])
            for name, blocks in parts.items()}


def walk(path: Path) -> list:
    scanner = Scanner(path)
    def skip(cid):
        channel = scanner.channels.get(cid)
        return channel is not None and "/preview/" in channel.topic

    return [m.data for m in scanner.messages(skip) if "/data/" in scanner.channels[m.channel_id].topic]


def decode_channels(payloads: list) -> dict[str, np.ndarray]:
    blocks: dict[str, list] = {}
    for block in decode_many(payloads):
        blocks.setdefault(block.channel, []).append(block)
    return {name: decode_samples([b for b in items if not b.eos]) for name, items in blocks.items()}


def sizes(path: Path) -> dict[str, tuple[int, int]]:
    """Per topic: (samples, bytes of its payloads compressed alone at the writer's zstd level)."""
    scanner = Scanner(path)
    payloads: dict[str, list[bytes]] = {}
    for message in scanner.messages():
        payloads.setdefault(scanner.channels[message.channel_id].topic, []).append(bytes(message.data))
    out = {}
    compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
    for topic, items in payloads.items():
        samples = sum(decode_raw(p).count for p in items) if "/data/" in topic else 0
        out[topic] = (samples, len(compressor.compress(b"".join(items))))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, default=Path(tempfile.gettempdir()) / "granbeam-bench-replay-v2.mcap")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if not args.log.exists():
        start = time.perf_counter()
        write_direct_log(parse_scene(SCENE), args.log)
        print(f"wrote {args.log} in {time.perf_counter() - start:.1f} s")
    v1 = args.log.with_name(args.log.stem + "-as-v1.mcap")
    if not v1.exists():
        write_v1_copy(args.log, v1)
    rows = {}
    rows["v1 JSON log, the reading pass as before format 2"], before = timed(lambda: read_v1_as_before(v1),
                                                                           args.repeat)
    rows["read_log, v1 JSON log"], log_v1 = timed(lambda: read_log(v1), args.repeat)
    rows["read_log, v2 protobuf log"], log = timed(lambda: read_log(args.log), args.repeat)
    rows["  of which: MCAP walk (zstd, CRC, records; previews skipped)"], payloads = timed(lambda: walk(args.log),
                                                                                          args.repeat)
    rows["  of which: decoding every block (headers in one numba pass, samples per channel)"], _ = timed(
        lambda: decode_channels(payloads), args.repeat)
    samples = sum(c.samples.size for c in log.channels.values())
    for name in log.channels:
        a, b = log.channels[name].samples, log_v1.channels[name].samples
        assert a.size == b.size and np.array_equal(a, b, equal_nan=True), name  # same samples both ways
    rows["analyse 12 levels"], result = timed(lambda: analyse_run(log), args.repeat)
    with tempfile.TemporaryDirectory() as tmp:
        rows["figures + report page, 1 process"], _ = timed(lambda: write_report(result, tmp, 1), 1)
    print(f"log v2: {args.log.stat().st_size / 1e6:.1f} MB = {args.log.stat().st_size / samples:.2f} B/sample; "
          f"v1 copy: {v1.stat().st_size / 1e6:.1f} MB = {v1.stat().st_size / samples:.2f} B/sample; "
          f"{len(log.channels)} channels, {samples / 1e6:.2f} M samples, {len(result.levels)} levels")
    print("| step | s (median) | M samples/s |")
    print("|---|---|---|")
    for name, seconds in rows.items():
        rate = f"{samples / seconds / 1e6:.1f}" if "read" in name or "decod" in name or "walk" in name else "-"
        print(f"| {name} | {seconds:.3f} | {rate} |")
    for name in before:
        assert np.array_equal(before[name], log_v1.channels[name].samples, equal_nan=True), name
    print(f"read v1 as before / read_log v2: "
          f"{rows['v1 JSON log, the reading pass as before format 2'] / rows['read_log, v2 protobuf log']:.1f} x; "
          f"read_log v1 / v2: {rows['read_log, v1 JSON log'] / rows['read_log, v2 protobuf log']:.1f} x")
    print("classes:", json.dumps([item.label for item in result.levels]))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "default.mcap"
        write_direct_log(default_scene(), path)
        table = sizes(path)
        total = path.stat().st_size
        n = sum(s for s, _ in table.values())
        print(f"default scene: {total / 1e6:.2f} MB, {n} samples: {total / n:.2f} B/sample for the whole file")
        print("| topic | coding | B/sample (payloads alone) |")
        print("|---|---|---|")
        run = read_log(path)
        for topic, (count, size) in sorted(table.items()):
            name = topic.split("/data/")[-1]
            meta = run.channels[name].metadata if name in run.channels else {}
            coding = meta.get("sample_coding", "-")
            if coding == "counts":
                coding = (f"fixed point, step {float(meta['adc_scale']):.3g}" if "quantised" in meta
                          else f"ADC counts, step {float(meta['adc_scale']):.3g}")
            per = f"{size / count:.2f}" if count else f"{size / 1e3:.1f} kB"
            print(f"| {topic} | {coding} | {per} |")
    with open("/proc/loadavg") as handle:
        print("load average at the end:", handle.read().split()[:3])


if __name__ == "__main__":
    main()
