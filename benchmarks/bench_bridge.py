"""Benchmarks of the virtual shaker rig (shaker_bridge); not collected by pytest.

    .venv/bin/python benchmarks/bench_bridge.py [--quick] [--classify-only] [--long-s 120]
    .venv/bin/python benchmarks/bench_bridge.py --modes 1 3 [--append benchmarks/RESULTS-bridge.md]

1. fast mode: real-time factor of the default scene (route to chaos, 20 kHz, 8
   channels) next to the plant alone on the same force (the solver's share);
   the route to chaos read back from the log (Poincare section per level);
2. real time at 20 kHz with five instrument channels (bench-20k scene) for 10 s:
   gaps, overruns, lateness, end-to-end latency (generator release ->
   recorder reception);
3. recorder memory (RSS of the recorder process) over a long fast run;
4. ``--modes N ...`` (only this): fast mode of scenes/off-centre-modes.toml with
   ``plant.modes`` = N, the whole rig and the plant alone, same run;
5. ``--realtime-modes N`` (only this): the real-time run of 2. with ``plant.modes`` = N;
6. ``--against DIR`` (only this): the rows of ``ab_rows`` measured by this checkout and by
   the checkout in DIR (e.g. main), in alternating processes, best of all repeats.

Prints a Markdown section for benchmarks/RESULTS-bridge.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

# the checkout whose code is measured (``--against`` runs this script on another one)
ROOT = Path(os.environ.get("BENCH_BRIDGE_ROOT", Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(ROOT))

from granbeam.analysis.classify import section_period  # noqa: E402
from granbeam.shaker_bridge.chain import Amplifier, Exciter, Generator  # noqa: E402
from granbeam.shaker_bridge.mcap_tools import read_metadata, read_signals  # noqa: E402
from granbeam.shaker_bridge.pacing import Pacing  # noqa: E402
from granbeam.shaker_bridge.plant import NativePlant  # noqa: E402
from granbeam.shaker_bridge.rig import Rig, RunOptions, run_scene  # noqa: E402
from granbeam.shaker_bridge.scene import default_scene, load_scene, parse_scene  # noqa: E402


def route_from_log(path: Path, prefix: str, settle_fraction: float = 0.5) -> list[dict]:
    """Per generator level: the period of the stroboscopic section of the logged beam
    displacement over the level's second half (tolerance 2e-3 of the saddle)."""
    signals = read_signals(path, prefix)
    u, command = signals["beam/displacement"], signals["generator/command"]
    plant = json.loads(read_metadata(path)["parameters"]["plant"])
    saddle = plant["saddle_amplitude_m"]
    levels = sorted({(s["start"], s["amplitude"], s["frequency"]) for s in command.settings})
    ends = [start for start, _, _ in levels[1:]] + [u.samples.size]
    rows = []
    for (start, amplitude, frequency), end in zip(levels, ends):
        period = 1.0 / frequency
        t0, t1 = u.time[start], u.time[end - 1]
        times = np.arange(np.ceil((t0 + settle_fraction * (t1 - t0)) / period) * period, t1, period)
        section = np.interp(times, u.time, u.samples) / saddle
        n = section_period(section, 1.0, max_period=8, tolerance=2e-3) if section.size >= 16 else None
        rows.append({"amplitude_V": amplitude, "points": int(section.size),
                     "label": f"P{n}" if n else "no period <= 8 (chaos or not settled)",
                     "spread": float(np.ptp(section))})
    return rows


def plant_alone(scene, duration: float) -> float:
    """Wall seconds of the chain's signal models plus the plant over ``duration`` s,
    without Zenoh or recording."""
    fs, size = scene.daq.sample_rate, scene.daq.block_size
    gen = Generator(scene.program, fs, duration)
    amp, exc = Amplifier(scene.amplifier, fs), Exciter(scene.exciter)
    plant = NativePlant(scene.plant, fs, scene.gauges)
    plant.process(np.zeros(2))  # compile / load the kernels outside the timing
    plant = NativePlant(scene.plant, fs, scene.gauges)
    start = time.perf_counter()
    while not gen.finished:
        _, command, _ = gen.next_block(size)
        plant.process(exc.process(amp.process(command)))
    return time.perf_counter() - start


def bench_modes(workdir: Path, modes: list[int], seconds: float, repeats: int) -> list[dict]:
    """Fast mode of the off-centre scene with each mode count: rig and plant alone, best of
    ``repeats`` (the machine is shared: the best run is the least disturbed)."""
    base = (ROOT / "scenes" / "off-centre-modes.toml").read_text()
    hold = seconds / 3.0
    rows = []
    for n in modes:
        text = base.replace("modes = 3", f"modes = {n}").replace("holds = [0.3, 0.3, 0.3]",
                                                                 f"holds = [{hold}, {hold}, {hold}]")
        scene = parse_scene(text, f"modes-{n}.toml")
        rig_wall, alone_wall, channels = [], [], 0
        for k in range(repeats):
            result = run_scene(scene, workdir / f"modes-{n}-{k}.mcap", RunOptions(pacing=Pacing.FAST))
            assert result.complete and result.gaps == 0, result.errors
            rig_wall.append(result.wall_s)
            channels = len(result.recorder["channels"])
            alone_wall.append(plant_alone(scene, scene.program.duration))
        rows.append({"modes": n, "signal_s": scene.program.duration, "channels": channels,
                     "rig_wall_s": min(rig_wall), "rig_rtf": scene.program.duration / min(rig_wall),
                     "plant_wall_s": min(alone_wall), "plant_rtf": scene.program.duration / min(alone_wall)})
    return rows


def modes_markdown(rows: list[dict], command: str) -> str:
    first = rows[0]
    lines = ["### Several modes: fast mode with `plant.modes` = N (issue 8)", "",
             f"Command: `{command}` (2-core machine shared with other jobs). Scene "
             f"scenes/off-centre-modes.toml (xi = 65 mm, 20 kHz) with its holds stretched to "
             f"{first['signal_s']:.1f} s of signal; best of the repeats. Ratios are to N = {first['modes']} "
             "measured in the same run.", "",
             "| modes | channels | rig wall (s) | rig real-time factor | chain + plant alone (s) | "
             "plant real-time factor | plant cost / N = 1 |", "|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['modes']} | {row['channels']} | {row['rig_wall_s']:.2f} | {row['rig_rtf']:.2f} | "
                     f"{row['plant_wall_s']:.3f} | {row['plant_rtf']:.1f} | "
                     f"{row['plant_wall_s'] / first['plant_wall_s']:.2f} |")
    return "\n".join(lines) + "\n"


def ab_rows() -> dict:
    """Best of 3 (s): chain + plant alone on the default scene, the rig on the default scene and
    on it without gauges (the same channels for every layout), the plant alone on the
    off-centre scene (0.6 s) with N = 1, 3, 5."""
    scene = default_scene()
    base = scene.source
    no_gauges = parse_scene(base[:base.index("[gauges]")] + base[base.index("[rig]"):], "no-gauges.toml")
    off = (ROOT / "scenes" / "off-centre-modes.toml").read_text()
    rows: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-ab-") as tmp:
        for k in range(3):
            rows.setdefault("plant, default scene", []).append(plant_alone(scene, scene.program.duration))
            for i, (name, s) in enumerate((("rig, default scene", scene),
                                           ("rig, default scene without gauges", no_gauges))):
                result = run_scene(s, Path(tmp) / f"{k}-{i}.mcap", RunOptions(pacing=Pacing.FAST))
                rows.setdefault(name, []).append(result.wall_s)
            for n in (1, 3, 5):
                text = off.replace("modes = 3", f"modes = {n}").replace("holds = [0.3, 0.3, 0.3]",
                                                                         "holds = [0.2, 0.2, 0.2]")
                modal = parse_scene(text, f"modes-{n}.toml")
                rows.setdefault(f"plant, off-centre N = {n}", []).append(plant_alone(modal, 0.6))
    return {name: min(values) for name, values in rows.items()}


def against(other: Path, rounds: int) -> str:
    """``ab_rows`` of this checkout and of ``other`` in alternating processes; Markdown."""
    import subprocess

    best: dict[str, dict[str, float]] = {"this": {}, "other": {}}
    for _ in range(rounds):
        for label, root in (("other", other), ("this", ROOT)):
            done = subprocess.run([sys.executable, __file__, "--ab-rows"], capture_output=True, text=True,
                                  check=True, cwd=root,
                                  env={**os.environ, "PYTHONPATH": str(root), "BENCH_BRIDGE_ROOT": str(root)})
            for name, value in json.loads(done.stdout.strip().splitlines()[-1]).items():
                best[label][name] = min(value, best[label].get(name, float("inf")))
    lines = ["| row | other (s) | this (s) | this / other |", "|---|---|---|---|"]
    for name, value in best["this"].items():
        ref = best["other"][name]
        lines.append(f"| {name} | {ref:.3f} | {value:.3f} | {value / ref:.2f} |")
    return "\n".join(lines) + "\n"


def rss_of(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def bench_fast(workdir: Path) -> dict:
    scene = default_scene()
    out = workdir / "fast.mcap"
    result = run_scene(scene, out, RunOptions(pacing=Pacing.FAST))
    alone = plant_alone(scene, scene.program.duration)
    return {"scene": scene.name, "signal_s": result.duration_s, "wall_s": result.wall_s,
            "rtf": result.realtime_factor, "messages": result.messages, "samples": result.samples,
            "gaps": result.gaps, "complete": result.complete, "chain_and_plant_wall_s": alone,
            "channels": len(result.recorder["channels"]),
            "chain_and_plant_rtf": scene.program.duration / alone,
            "route": route_from_log(out, scene.rig.prefix), "mcap_bytes": out.stat().st_size}


def bench_fmu(workdir: Path, seconds: float = 0.5) -> dict:
    """The default scene with the FMU playing the beam (one FMI step per sample)."""
    base = default_scene()
    scene = parse_scene(base.source.replace('kind = "native"', 'kind = "fmu"'), "fmu.toml")
    out = workdir / "fmu.mcap"
    result = run_scene(scene, out, RunOptions(pacing=Pacing.FAST, duration=seconds))
    native = read_signals(workdir / "fast.mcap", base.rig.prefix)["beam/displacement"].samples
    fmu = read_signals(out, scene.rig.prefix)["beam/displacement"].samples
    level = round(base.program.holds[0] * base.daq.sample_rate)  # first level: period-1
    difference = float(np.max(np.abs(fmu[:level] - native[:level])) / np.max(np.abs(native[:level])))
    return {"signal_s": result.duration_s, "wall_s": result.wall_s, "rtf": result.realtime_factor,
            "gaps": result.gaps, "complete": result.complete, "first_level_max_rel_difference": difference}


def bench_realtime(workdir: Path, seconds: float, modes: int | None = None) -> dict:
    """The bench-20k scene in real time for ``seconds`` s (with ``plant.modes`` = ``modes``)."""
    scene = load_scene(ROOT / "scenes" / "bench-20k.toml")
    if modes is not None:
        scene = parse_scene(scene.source.replace("[plant]\n", f"[plant]\nmodes = {modes}\n", 1), f"bench-20k-{modes}.toml")
    out = workdir / f"realtime-{modes}.mcap"
    load_before = os.getloadavg()[0]
    result = run_scene(scene, out, RunOptions(pacing=Pacing.REALTIME, duration=seconds))
    latency = result.recorder.get("latency_s", {})
    return {"modes": scene.plant.modes, "signal_s": result.duration_s, "wall_s": result.wall_s,
            "rtf": result.realtime_factor, "channels": len(result.recorder["channels"]), "messages": result.messages,
            "samples": result.samples, "gaps": result.gaps, "inbox_peak": result.recorder.get("inbox_peak"),
            "overruns": result.overruns, "start_overruns": getattr(result, "start_overruns", None),  # first nodes.START_BLOCKS
            "overruns_by_node": {name: status["overruns"] for name, status in result.nodes.items()},
            "load_1min_before_after": [load_before, os.getloadavg()[0]], "max_lateness_s": result.max_lateness_s,
            "latency_median_ms": 1e3 * latency.get("median", float("nan")),
            "latency_p99_ms": 1e3 * latency.get("p99", float("nan")),
            "latency_max_ms": 1e3 * latency.get("max", float("nan")), "complete": result.complete}


def bench_memory(workdir: Path, seconds: float) -> dict:
    scene = load_scene(ROOT / "scenes" / "bench-20k.toml")
    out = workdir / "long.mcap"
    rig = Rig(scene, out, RunOptions(pacing=Pacing.FAST, duration=seconds, recorder_process=True))
    samples: list[tuple[float, int]] = []
    stop = threading.Event()

    def watch() -> None:
        while not stop.wait(1.0):
            if rig.recorder_pid:
                try:
                    samples.append((rig.progress(), rss_of(rig.recorder_pid)))
                except OSError:
                    return

    try:
        rig.start()
        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        result = rig.wait()
        stop.set()
        watcher.join(5)
    finally:
        rig.close()
    rss = np.array([r for _, r in samples if r > 0]) / 2**20
    quarter = max(1, rss.size // 4)
    return {"signal_s": result.duration_s, "wall_s": result.wall_s, "rtf": result.realtime_factor,
            "messages": result.messages, "gaps": result.gaps, "complete": result.complete,
            "rss_first_quarter_mib": float(np.median(rss[:quarter])) if rss.size else float("nan"),
            "rss_last_quarter_mib": float(np.median(rss[-quarter:])) if rss.size else float("nan"),
            "rss_peak_mib": float(rss.max()) if rss.size else float("nan"),
            "inbox_peak": result.recorder.get("inbox_peak"),
            "credit_wait_s": result.nodes["generator"]["detail"].get("credit_wait_s"),
            "mcap_mib": out.stat().st_size / 2**20, "warnings": result.warnings, "errors": result.errors,
            "recorder_finished_by": result.recorder.get("finished_by")}


def markdown(fast: dict, realtime: dict | None, memory: dict | None, command: str,
             fmu: dict | None = None) -> str:
    lines = ["## Shaker bridge (issue 6)", "", f"Command: `{command}` (2-core machine shared with other jobs).", ""]
    lines += [f"### Fast mode: default scene (route to chaos, 20 kHz, {fast['channels']} channels)", "",
              "| quantity | value |", "|---|---|",
              f"| signal | {fast['signal_s']:.2f} s |",
              f"| wall (whole rig: start-up, 7 Zenoh sessions, recorder) | {fast['wall_s']:.2f} s |",
              f"| real-time factor of the rig | {fast['rtf']:.2f} |",
              f"| chain models + native plant alone, same force | {fast['chain_and_plant_wall_s']:.3f} s "
              f"(real-time factor {fast['chain_and_plant_rtf']:.1f}) |",
              f"| rig / plant-alone wall ratio | {fast['wall_s'] / fast['chain_and_plant_wall_s']:.1f} |",
              f"| messages, samples, gaps | {fast['messages']}, {fast['samples']}, {fast['gaps']} |",
              f"| MCAP size (zstd chunks) | {fast['mcap_bytes'] / 2**20:.2f} MiB |", "",
              "Route to chaos read back from the log (stroboscopic section, second half of each level):", "",
              "| generator amplitude (V) | force (N) | section points | response | spread / saddle |",
              "|---|---|---|---|---|"]
    for row in fast["route"]:
        lines.append(f"| {row['amplitude_V']:.4f} | {10 * row['amplitude_V']:.3f} | {row['points']} | "
                     f"{row['label']} | {row['spread']:.3f} |")
    if fmu:
        lines += ["", f"FMU plant (`plant.kind = \"fmu\"`, fmpy, one FMI step per sample), default scene, "
                  f"{fmu['signal_s']:.2f} s: wall {fmu['wall_s']:.2f} s, real-time factor {fmu['rtf']:.2f}, "
                  f"{fmu['gaps']} gaps; its beam displacement over the first (period-1) level differs from "
                  f"the native plant's by {fmu['first_level_max_rel_difference']:.1e} of the peak "
                  "(mean-force hold vs linear hold of the same samples)."]
    if realtime:
        lines += ["", "### Real time: 20 kHz, five instrument channels (bench-20k), "
                  f"{realtime['signal_s']:.0f} s", "",
                  "| quantity | value |", "|---|---|",
                  f"| recorded channels (instruments, exciter force, beam displacement and strains) | "
                  f"{realtime['channels']} |",
                  f"| messages, samples | {realtime['messages']}, {realtime['samples']} |",
                  f"| gaps | {realtime['gaps']} |",
                  f"| most messages waiting in the recorder at once | {realtime['inbox_peak']} |",
                  f"| overruns (a node finished a block > 1 block = 50 ms late) | {realtime['overruns']} |",
                  f"| of them in the first 8 blocks (start-up) | {realtime['start_overruns']} |",
                  f"| max lateness over the block schedule | {1e3 * realtime['max_lateness_s']:.1f} ms |",
                  f"| end-to-end latency, generator release -> recorder: median / p99 / max | "
                  f"{realtime['latency_median_ms']:.1f} / {realtime['latency_p99_ms']:.1f} / "
                  f"{realtime['latency_max_ms']:.1f} ms |",
                  f"| wall / signal | {realtime['wall_s']:.2f} s / {realtime['signal_s']:.2f} s |"]
    if memory:
        lines += ["", f"### Recorder memory: separate process, fast run of {memory['signal_s']:.0f} s of signal", "",
                  "| quantity | value |", "|---|---|",
                  f"| wall, real-time factor | {memory['wall_s']:.1f} s, {memory['rtf']:.2f} |",
                  f"| messages, gaps | {memory['messages']}, {memory['gaps']} |",
                  f"| most messages waiting in the recorder at once | {memory['inbox_peak']} |",
                  f"| generator held back by the recorder's credit | {memory['credit_wait_s']:.1f} s |",
                  f"| recorder RSS, median of first / last quarter | {memory['rss_first_quarter_mib']:.1f} / "
                  f"{memory['rss_last_quarter_mib']:.1f} MiB |",
                  f"| recorder RSS peak | {memory['rss_peak_mib']:.1f} MiB |",
                  f"| MCAP size | {memory['mcap_mib']:.1f} MiB |"]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fast-mode part only")
    parser.add_argument("--realtime-s", type=float, default=10.0)
    parser.add_argument("--long-s", type=float, default=120.0, help="signal seconds of the memory run")
    parser.add_argument("--write", type=Path, help="write the Markdown section to this file")
    parser.add_argument("--modes", type=int, nargs="+", metavar="N",
                        help="only the several-modes table: fast mode with plant.modes = N (1 .. 5)")
    parser.add_argument("--modes-s", type=float, default=3.0, help="signal seconds of each --modes run")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each --modes scene (best kept)")
    parser.add_argument("--append", type=Path, help="append the --modes Markdown section to this file")
    parser.add_argument("--against", type=Path, help="compare ab_rows with the checkout in this folder")
    parser.add_argument("--rounds", type=int, default=3, help="alternations of --against")
    parser.add_argument("--ab-rows", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--realtime-modes", type=int, metavar="N",
                        help="only this: the real-time run (bench-20k, --realtime-s) with plant.modes = N")
    args = parser.parse_args()
    if args.realtime_modes:
        with tempfile.TemporaryDirectory(prefix="bench-bridge-") as tmp:
            print(json.dumps(bench_realtime(Path(tmp), args.realtime_s, args.realtime_modes), indent=1))
        return 0
    if args.ab_rows:
        print(json.dumps(ab_rows()))
        return 0
    if args.against:
        print(against(args.against.resolve(), args.rounds))
        return 0
    if args.modes:
        with tempfile.TemporaryDirectory(prefix="bench-bridge-") as tmp:
            rows = bench_modes(Path(tmp), args.modes, args.modes_s, args.repeats)
        print(json.dumps(rows, indent=1))
        text = modes_markdown(rows, " ".join([".venv/bin/python benchmarks/bench_bridge.py", *sys.argv[1:]]))
        print(text)
        if args.append:
            with args.append.open("a") as out:
                out.write("\n" + text)
        return 0

    with tempfile.TemporaryDirectory(prefix="bench-bridge-") as tmp:
        workdir = Path(tmp)
        fast = bench_fast(workdir)
        print(json.dumps(fast, indent=1))
        realtime = memory = fmu = None
        if not args.quick:
            fmu = bench_fmu(workdir)
            print(json.dumps(fmu, indent=1))
            realtime = bench_realtime(workdir, args.realtime_s)
            print(json.dumps(realtime, indent=1))
            memory = bench_memory(workdir, args.long_s)
            print(json.dumps(memory, indent=1))
    text = markdown(fast, realtime, memory, " ".join(["python benchmarks/bench_bridge.py", *sys.argv[1:]]), fmu)
    print(text)
    if args.write:
        args.write.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
