"""Replay of long logs: wall time, samples a second and peak memory of `granbeam analyze` and
`granbeam mcap info` (with --identify, `granbeam identify --stage1-only` too) on full-chain logs
of 60 s, 600 s (and 3600 s), beside the code before.

Each log is the default scene's full chain (11 channels at 20 kHz, previews included) written
from synthetic signals by ``granbeam.shaker_bridge.rig_log.synthetic`` through the log's one
writer (10 levels, blocks of 1000 samples, as the rig writes them); it is kept in --dir and
reused. Each command runs in a child process (``python -m granbeam``), timed by the wall clock,
its peak RSS from ``os.wait4``; the code before runs from a checkout given with --before
(``git worktree add /tmp/replay-before <commit>``, put first on PYTHONPATH), skipped on logs
past --before-max seconds (it holds every decoded sample: about 21 bytes each). The levels'
classes and F0 of both are compared. The machine is shared: the load average (``uptime``) is
printed beside each row.

    .venv/bin/python benchmarks/bench_replay.py --durations 60 600 --before /tmp/replay-before
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from granbeam.shaker_bridge.rig_log.synthetic import write_synthetic_log

CHANNELS, RATE_HZ = 11, 20_000.0


def load() -> str:
    return "%.1f %.1f %.1f" % os.getloadavg()


def run(argv: list[str], before: Path | None = None) -> tuple[float, float, str, int, float]:
    """(wall s, peak RSS MB, stdout, exit status, CPU s) of ``python -m granbeam ARGV`` in a
    child (its CPU time and peak RSS include the workers it forks)."""
    env = dict(os.environ)
    if before is not None:
        env["PYTHONPATH"] = str(before) + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryFile() as out:
        start = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "granbeam", *argv], stdout=out, stderr=subprocess.DEVNULL,
                                env=env, cwd=tempfile.gettempdir())
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        text = out.read().decode()
    return wall, usage.ru_maxrss / 1024.0, text, proc.returncode, usage.ru_utime + usage.ru_stime


def compare(new: dict, old: dict) -> str:
    """The levels' classes equal? and the largest relative F0 difference."""
    a, b = new["levels"], old["levels"]
    same = [x["label"] for x in a] == [y["label"] for y in b]
    diffs = [abs(x["F0"] - y["F0"]) / abs(y["F0"]) for x, y in zip(a, b) if x["F0"] and y["F0"]]
    return f"classes {'the same' if same else 'DIFFER'}, F0 within {max(diffs, default=0.0):.1e}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", type=float, nargs="+", default=[60.0, 600.0])
    parser.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()))
    parser.add_argument("--before", type=Path, help="a checkout of the code before (run from PYTHONPATH)")
    parser.add_argument("--before-max", type=float, default=600.0, help="longest log the code before reads (s)")
    parser.add_argument("--identify", action="store_true",
                        help="also time identify --stage1-only (it holds the whole record of the force and the gauges)")
    args = parser.parse_args()
    run(["mcap", "info", "--help"])  # warm the imports' file cache
    rows = []
    for duration in args.durations:
        path = args.dir / f"granbeam-bench-replay-{duration:g}s.mcap"
        written = ""
        if not path.exists():
            start = time.perf_counter()
            write_synthetic_log(path, duration)
            written = f" (written in {time.perf_counter() - start:.0f} s)"
        samples = CHANNELS * RATE_HZ * duration
        print(f"{path.name}: {path.stat().st_size / 1e6:.0f} MB, {samples / 1e6:.1f} M samples{written}", flush=True)
        results = {}
        jobs = [("analyze", ["analyze", str(path), "--json"], None), ("mcap info", ["mcap", "info", str(path)], None)]
        if args.identify:
            jobs.append(("identify --stage1-only", ["identify", str(path), "--stage1-only", "--json"], None))
        if args.before is not None and duration <= args.before_max:
            jobs += [("analyze, before", ["analyze", str(path), "--json"], args.before),
                     ("mcap info, before", ["mcap", "info", str(path)], args.before)]
        for name, argv, before in jobs:
            before_load = load()
            wall, rss, out, code, cpu = run(argv, before)
            results[name] = out
            rows.append((f"{duration:g}", name, wall, samples / wall / 1e6, cpu, rss, code, before_load, load()))
            print(f"  {name:18s} {wall:7.2f} s {samples / wall / 1e6:6.2f} M samples/s  CPU {cpu:6.2f} s "
                  f"{rss:7.0f} MB  exit {code}  load {before_load} -> {load()}", flush=True)
        if "analyze, before" in results:
            print("  " + compare(json.loads(results["analyze"]), json.loads(results["analyze, before"])), flush=True)
    print("\n| log (s) | command | wall (s) | M samples/s | CPU (s) | peak RSS (MB) | exit | load before -> after |")
    print("|---|---|---|---|---|---|---|---|")
    for duration, name, wall, rate, cpu, rss, code, l0, l1 in rows:
        print(f"| {duration} | {name} | {wall:.2f} | {rate:.2f} | {cpu:.2f} | {rss:.0f} | {code} | {l0} -> {l1} |")


if __name__ == "__main__":
    main()
