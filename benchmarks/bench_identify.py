"""Identification (docs/identify.md): time and error of both stages against the truth on synthetic
logs, the coverage of the 95 % intervals over noise seeds, and how the time scales with the number
of levels and of modes.

Every log is scenes/identify-sweep.toml played by the in-process runner
(``granbeam.shaker_bridge.direct_log``: the rig's chain and plant without Zenoh) and read back by
the replay's reader; the truth is the preset's load (k_L = 2.3e6, k_N = -1.6e15, q = 1.493,
beta_0 = 47.78, c = 5.10912) unless a row says otherwise.

    .venv/bin/python benchmarks/bench_identify.py [--seeds 20] [--out benchmarks/RESULTS-identify.md]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from granbeam.analysis import identification as ident
from granbeam.analysis.replay import read_log
from granbeam.fmu_model.parameter_file import LoadParameters
from granbeam.shaker_bridge.direct_log import write_direct_log
from granbeam.shaker_bridge.scene import parse_scene

HERE = Path(__file__).resolve().parent
SWEEP = HERE.parent / "scenes" / "identify-sweep.toml"
TRUTH = {"load.linear_stiffness": 2.3e6, "load.cubic_stiffness": -1.6e15, "load.order": 1.493,
         "load.viscous_coefficient": 47.78, "damping.modal": 5.10912}
SHORT = {"load.linear_stiffness": "k_L", "load.cubic_stiffness": "k_N", "load.order": "q",
         "load.viscous_coefficient": "beta_0", "damping.modal": "c"}
FIX_C = LoadParameters(modal_damping=5.10912)


def scene_text(noise: float | None = None, seed: int = 1, modes: int = 1, repeat: int = 1) -> str:
    text = SWEEP.read_text().replace("seed = 1", f"seed = {seed}")
    if noise is not None:
        text = text.replace("noise = 2e-7", f"noise = {noise!r}")
    if modes != 1:
        text = text.replace("\nstep = 1e-5\n", f"\nstep = 1e-5\nmodes = {modes}\n")
    if repeat != 1:  # the program played `repeat` times over: more levels of the same kind
        lines = text.splitlines()
        for i, line in enumerate(lines):
            for key in ("frequencies", "amplitudes", "holds"):
                if line.startswith(f"{key} = ["):
                    values = line.split("=", 1)[1].strip()[1:-1]
                    lines[i] = f"{key} = [{', '.join([values] * repeat)}]"
        text = "\n".join(lines) + "\n"
    return text


def make_log(folder: Path, name: str, text: str):
    path = write_direct_log(parse_scene(text, f"{name}.toml"), folder / f"{name}.mcap")
    return read_log(path)


def errors(estimates) -> dict[str, float]:
    return {n: (e.value - TRUTH[n]) / abs(TRUTH[n]) for n, e in estimates.items() if e.free}


def run(log, fixed=LoadParameters()):
    result = ident.identify([log], fixed=fixed)
    return result


def fmt_errors(errs: dict[str, float]) -> str:
    return ", ".join(f"{SHORT[n]} {v:+.1e}" for n, v in errs.items())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--out", type=Path, default=HERE / "RESULTS-identify.md")
    args = parser.parse_args()
    lines = ["## Identification (`granbeam identify`)", "", "Command:", "",
             f"    .venv/bin/python benchmarks/bench_identify.py --seeds {args.seeds}", "",
             "Logs: scenes/identify-sweep.toml (14 levels, 2.3 s at 20 kHz, 5 solver steps a sample) played "
             "by the in-process runner and read back by the replay's reader; truth = the preset's load. "
             "Errors are relative to the truth. Machine: 2 cores shared with other jobs.", ""]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        # warm the numba cache and the imports
        make_log(folder, "warm", scene_text(noise=0.0).replace("holds = [0.15", "holds = [0.05"))
        lines += ["### Both stages against the truth", "",
                  "| log | free | stage 1 (s) | stage 1 error | stage 2 (s) | simulations | stage 2 error |",
                  "|---|---|---|---|---|---|---|"]
        for label, noise in (("gauge noise 0", 0.0), ("gauge noise 2e-7 V (default)", None)):
            log = make_log(folder, f"sweep-{noise}", scene_text(noise=noise))
            for free_label, fixed in (("all five", LoadParameters()), ("c fixed", FIX_C)):
                result = run(log, fixed)
                lines.append(f"| {label} | {free_label} | {result.stage1.wall_s:.3f} | "
                             f"{fmt_errors(errors(result.stage1.estimates))} | {result.stage2_wall_s:.1f} | "
                             f"{result.evaluations} | {fmt_errors(errors(result.estimates))} |")
                print(lines[-1], file=sys.stderr)
        lines += ["", "### Coverage of the 95 % intervals", "",
                  f"Default gauge noise, {args.seeds} noise seeds (`rig.seed` 1 .. {args.seeds}), c fixed at "
                  "its true value as the study did (with c free its standard error is of the size of c, "
                  "docs/identify.md). A parameter's count is the runs whose interval holds the truth.", ""]
        hits = {n: 0 for n in TRUTH if n != "damping.modal"}
        hits1 = dict.fromkeys(hits, 0)
        widths = {n: [] for n in hits}
        stage2_times = []
        for seed in range(1, args.seeds + 1):
            log = make_log(folder, f"seed-{seed}", scene_text(seed=seed))
            result = run(log, FIX_C)
            stage2_times.append(result.stage2_wall_s)
            for n in hits:
                low, high = result.estimates[n].interval95
                hits[n] += low <= TRUTH[n] <= high
                low1, high1 = result.stage1.estimates[n].interval95
                hits1[n] += low1 <= TRUTH[n] <= high1
                widths[n].append((high - low) / abs(TRUTH[n]))
            print(f"seed {seed}: {hits}", file=sys.stderr)
        lines += ["| parameter | stage 2: truth inside (of %d) | median width / truth | stage 1: truth inside |"
                  % args.seeds, "|---|---|---|---|"]
        for n in hits:
            w = sorted(widths[n])[len(widths[n]) // 2]
            lines.append(f"| {SHORT[n]} | {hits[n]} | {w:.2e} | {hits1[n]} |")
        lines += ["", f"Stage 2 on these logs: median {sorted(stage2_times)[len(stage2_times) // 2]:.1f} s, "
                  f"longest {max(stage2_times):.1f} s.", ""]
        lines += ["### Scaling with levels and modes", "",
                  "Default noise, c fixed. More levels: the sweep's program played 2 x over (28 levels). "
                  "More modes: `plant.modes` = 2 or 3 in the scene that makes the log and is played again (mode 2 "
                  "has a node at the midspan drive and stays at rest: its row shows the solver's cost only).", "",
                  "| log | levels | modes | signal (s) | stage 1 (s) | stage 2 (s) | simulations | s a simulation "
                  "| stage 1 error | stage 2 error |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for repeat, modes in ((1, 1), (2, 1), (1, 2), (1, 3)):
            log = make_log(folder, f"scale-{repeat}-{modes}", scene_text(modes=modes, repeat=repeat))
            start = time.perf_counter()
            result = run(log, FIX_C)
            levels = len(result.levels_used) + len(result.levels_left_out)
            signal = log.channels["gauge/0"].samples.size / 20000.0
            lines.append(f"| sweep x{repeat} | {levels} | {modes} | {signal:.2f} | {result.stage1.wall_s:.3f} | "
                         f"{result.stage2_wall_s:.1f} | {result.evaluations} | "
                         f"{result.stage2_wall_s / max(1, result.evaluations):.3f} | "
                         f"{fmt_errors(errors(result.stage1.estimates))} | {fmt_errors(errors(result.estimates))} |")
            print(lines[-1], time.perf_counter() - start, file=sys.stderr)
    lines += ["", "Targets: stage 1 under 2 s (it takes 0.03-0.4 s: one linear least squares per trial q), stage 2 "
              "on the identify-sweep log under 60 s (one simulation of the 2.3 s program is 0.07 s on an idle machine, 0.3 s under load; a fit "
              "takes 30-150 of them, the most when c is free and runs into its bound). Stage 2's time grows "
              "with the signal played (levels x hold) times the simulations, and with the modes as the N-mode "
              "solver's step cost; stage 1's with the levels only.", "",
              "Notes. With c free and the default noise, c ends on its bound 0 (its standard error is the size "
              "of c: the beads do about 96 % of the damping) and identify says so; fix it, as the study did. With "
              "three modes stage 1 is off by 2-18 % (mode 1 is separated from mode 3 at three gauges near "
              "midspan, which amplifies the noise 13-fold) and stage 2 still reaches the noise. From a poor "
              "stage-1 start near q = 1.2 (tests/test_identify.py's light load, noise-free, where beta_0 and c "
              "nearly coincide) stage 2 needed 556 simulations (35-120 s on this shared machine) from stage 1 "
              "itself and needs 86 plus 12 from the calibrated start (stage 1's bias removed by harmonic balance "
              "of the model's own simulation, docs/identify.md); the simulations counted in the tables are the "
              "least-squares ones, the 1-12 calibration steps come on top.", ""]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
