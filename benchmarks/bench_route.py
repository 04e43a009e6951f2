"""Benchmark of the route-to-chaos study (docs/model.md section 6; docs/route-to-chaos.md).

1. The q = 1.1 continuation sweep F1 = 0.40 .. 0.456 in steps of 0.0005, 200 forcing
   periods a level (after the ramp from rest), with and without the Lyapunov exponent.
2. One chaos threshold (q = 1.1) in this process, then the whole figure-6 table
   (q = 1.1 .. 1.9) on ``--workers`` processes; their ratio is the parallel speed-up.

Run:  .venv/bin/python benchmarks/bench_route.py [--workers 2] [--out DIR]
Prints a Markdown section (paste into benchmarks/RESULTS-route.md).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from pathlib import Path

from granbeam.analysis.sweep import SweepConfig, build_solver, levels, run_sweep
from granbeam.analysis.figures.route import write_route_outputs
from granbeam.analysis.thresholds import STUDY_ORDERS, find_threshold, threshold_table


def timed(function, *args, **kwargs):
    start = time.perf_counter()
    value = function(*args, **kwargs)
    return value, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, help="write figures 3-6 and their data here")
    args = parser.parse_args()

    values = levels(0.40, 0.456, 0.0005)
    config = SweepConfig(order=1.1, values=values, hold_periods=200)
    solver = build_solver(config)
    period_steps = round(2 * math.pi / 0.8 / solver.options.step)
    run_sweep(SweepConfig(order=1.1, values=(0.3,), hold_periods=65, ramp_levels=0))  # compile/load
    plain, t_plain = timed(run_sweep, SweepConfig(order=1.1, values=values, hold_periods=200,
                                                  lyapunov=False))
    full, t_full = timed(run_sweep, config)
    steps = (len(values) * 200 + config.ramp_levels * config.ramp_periods) * period_steps
    single, t_single = timed(find_threshold, "validation", 1.1)
    table, t_table = timed(threshold_table, "validation", STUDY_ORDERS, workers=args.workers)

    print("## Route to chaos (bench_route.py)\n")
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"workers = {args.workers}. Shared with other engineers while measured: timings are noisy.\n")
    print("| run | levels | wall (s) | note |")
    print("|---|---|---|---|")
    print(f"| q = 1.1 sweep 0.40:0.456:0.0005, 200 periods a level, no LE | {len(plain.levels)} | "
          f"{t_plain:.1f} | {steps / t_plain / 1e6:.1f} M steps/s |")
    print(f"| same sweep with the largest LE over the 64-period window | {len(full.levels)} | "
          f"{t_full:.1f} | LE costs x{t_full / t_plain:.2f}; target 30 s |")
    print(f"| one threshold, q = 1.1 (coarse 0.002 + fine 0.0002), 1 process | "
          f"{len(single.coarse.levels) + len(single.fine.levels if single.fine else ())} | {t_single:.1f} | |")
    print(f"| figure-6 table, q = 1.1 .. 1.9, {args.workers} processes | "
          f"{sum(len(r.all_levels()) for r in table)} | {t_table:.1f} | "
          f"speed-up vs 9 x one threshold: x{9 * t_single / t_table:.2f}; target 300 s |")
    print()
    labels = [lv.response.label for lv in full.levels]
    changes = [(lv.amplitude, lv.response.label) for i, lv in enumerate(full.levels)
               if i == 0 or labels[i] != labels[i - 1]]
    print("q = 1.1 sweep, first level of each class: "
          + ", ".join(f"{label} at {f:.4f}" for f, label in changes))
    print(f"(chaos threshold {full.chaos_threshold}, escape {full.escape_value})\n")
    print("| q | numerical threshold F1 | Melnikov F1 | ratio | escape F1 |")
    print("|---|---|---|---|---|")
    for r in table:
        s = r.summary()
        ratio = s["ratio_numerical_to_melnikov"]
        print(f"| {r.order:.1f} | {s['threshold_F1']} | "
              f"{'-' if s['melnikov_F1'] is None else format(s['melnikov_F1'], '.4f')} | "
              f"{'-' if ratio is None else format(ratio, '.3f')} | {s['escape_F1']} |")
    if args.out is not None:
        files = write_route_outputs(table, args.out)
        print(f"\nfigures and data: {len(files)} files in {args.out}")


if __name__ == "__main__":
    main()
