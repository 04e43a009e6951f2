"""Replay speed: a 60 s log at 20 kHz read and analysed (``granbeam analyze``).

The log is made once by ``analysis.replay.direct_log`` (the bridge's signal models
and plant played in process, recorded in the recorder's layout): 12 amplitude
levels of 5 s at 260.4 Hz on the scaled beam of the default scene, ideal chain,
force sensor and three gauges: six channels (command, force sensor, modal
displacement, three gauges), 7.2 million samples. Timed, in one process:
reading (the MCAP record pass and the block decoding, ``Block.decode`` with
orjson, apart; decoding in 1 and 2 processes), the per-level analysis, the
figures and the report page (1 and 2 drawing processes).

    .venv/bin/python benchmarks/bench_replay.py [--log PATH] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from analysis.replay import analyse_run, read_log
from analysis.replay import log as replay_log
from analysis.replay.direct_log import write_direct_log
from analysis.replay.report import write_report
from shaker_bridge.scene import parse_scene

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, default=Path(tempfile.gettempdir()) / "granbeam-bench-replay.mcap")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if not args.log.exists():
        start = time.perf_counter()
        write_direct_log(parse_scene(SCENE), args.log)
        print(f"wrote {args.log} in {time.perf_counter() - start:.1f} s")
    size = args.log.stat().st_size
    rows = {}
    rows["read_log, 1 process"], log = timed(lambda: read_log(args.log, workers=1), args.repeat)
    rows["read_log, 2 processes"], _ = timed(lambda: read_log(args.log, workers=2), args.repeat)
    rows["  of which: MCAP record pass"], raw = timed(lambda: replay_log._read_records(args.log), args.repeat)
    payloads = [p for v in raw.payloads.values() for p in v]
    rows["  of which: Block.decode of every block"], _ = timed(lambda: replay_log._decode_all(payloads, 1),
                                                             args.repeat)
    samples = sum(c.samples.size for c in log.channels.values())
    rows["analyse 12 levels"], result = timed(lambda: analyse_run(log), args.repeat)
    with tempfile.TemporaryDirectory() as tmp:
        rows["figures + report page, 1 process"], _ = timed(lambda: write_report(result, tmp, 1), 1)
        rows["figures + report page, 2 processes"], _ = timed(lambda: write_report(result, tmp, 2), 1)
    analysis = rows["read_log, 1 process"] + rows["analyse 12 levels"]
    total = analysis + min(rows["figures + report page, 1 process"], rows["figures + report page, 2 processes"])
    print(f"log: {size / 1e6:.1f} MB, {len(log.channels)} channels, {samples / 1e6:.2f} M samples, "
          f"{len(result.levels)} levels")
    print("| step | s (median) | M samples/s |")
    print("|---|---|---|")
    for name, seconds in rows.items():
        rate = f"{samples / seconds / 1e6:.2f}" if "read" in name or "decode" in name else "-"
        print(f"| {name} | {seconds:.3f} | {rate} |")
    print(f"| **read + analyse (JSON result)** | **{analysis:.2f}** | - |")
    print(f"| **read + analyse + report** | **{total:.2f}** | - |")
    print(f"read_log 1 process / 2 processes: {rows['read_log, 1 process'] / rows['read_log, 2 processes']:.2f} x;"
          f" report 1 process / 2 processes: {rows['figures + report page, 1 process'] / rows['figures + report page, 2 processes']:.2f} x;"
          f" decoding is {rows['  of which: Block.decode of every block'] / rows['read_log, 1 process']:.0%} of read_log")
    print("classes:", json.dumps([item.label for item in result.levels]))
    with open("/proc/loadavg") as handle:
        print("load average at the end:", handle.read().split()[:3])


if __name__ == "__main__":
    main()
