"""Which change of ONE bead parameter gives the identified H = 45 mm model a period-doubling route
below escape at 350 Hz (docs/model.md section 10)?

For each of beta_0 (N s^q/m^2), q and c (N s/m), the others at the identified values, the chaos
threshold search of ``granbeam threshold --frequency 350 --stop 45`` (``find_threshold``: continuation
from rest with a ramp, coarse levels of 1/25 of the Melnikov F0 up to the exciter's 45 N or the escape,
then the bracket before the first chaotic or escaped level refined in 1/250) is run at a grid of
values, in parallel. A value "gives a route"
when a period-2 level and then a period-4 or chaotic one appear before the escape. A second, finer grid inside the first bracket
(last value with a route, first without) locates the edge. Each point is one ``find_threshold``, so
it can be checked with ``granbeam threshold --preset experiment-h45 --frequency 350 --stop 45
--parameters P.toml`` (at the preset's step: see ``--step-scale``).

Run:  .venv/bin/python benchmarks/bench_study_scan.py [--workers 2] [--hold 100] [--step-scale 4]
Prints a Markdown section (benchmarks/RESULTS-study-scan.md keeps the latest, with its command).
``--step-scale S`` runs at S times the preset's step (default 1: about 1170 steps a drive period;
at 4 the step fails next to the saddle for the weakly damped loads); with S != 1 the edge values
found are re-run at the preset's step (``--no-check`` skips that).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from dataclasses import dataclass

from granbeam.analysis.classify import ResponseClass
from granbeam.analysis.sweep import SweepConfig, map_parallel
from granbeam.analysis.thresholds import ThresholdOptions, find_threshold, search_range
from granbeam.fmu_model import get_preset
from granbeam.fmu_model.parameter_file import LoadParameters

FREQUENCY = 350.0  # Hz
EXCITER_LIMIT = 45.0  # N: the rig's exciter, the last level searched
IDENTIFIED = {"viscous_coefficient": 47.78, "order": 1.493, "modal_damping": 5.10912}
GRIDS = {  # coarse grids, each around and below the identified value (one parameter at a time)
    "viscous_coefficient": (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 47.78),
    "order": (1.05, 1.1, 1.15, 1.2, 1.3, 1.4, 1.493),
    "modal_damping": (0.0, 1.0, 2.5, 5.10912),
}
SYMBOL = {"viscous_coefficient": "beta_0", "order": "q", "modal_damping": "c"}
UNIT = {"viscous_coefficient": "N s^q/m^2", "order": "", "modal_damping": "N s/m"}


@dataclass(frozen=True)
class Point:
    """One value of one parameter: the route read from its threshold search (F0, N)."""

    field: str
    value: float
    melnikov: float
    first_p2: float | None
    first_p4: float | None
    chaos: float | None
    escape: float | None
    labels: str
    wall: float
    step_failed: float | None = None  # F0 where the step failed and the sweep stopped (N)

    @property
    def route(self) -> bool:
        """Period doubling below escape: a period-2 level, then (at a higher F0, still in the
        well) a period-4 or a chaotic one, as on the study's route."""
        if self.first_p2 is None:
            return False
        return any(x is not None and x > self.first_p2 for x in (self.first_p4, self.chaos))


def run_point(task) -> Point:
    field, value, hold, step_scale = task
    load = LoadParameters(**{field: value})
    preset = get_preset("experiment-h45").with_load(load)
    omega = 2.0 * math.pi * FREQUENCY
    start, _, coarse, fine = search_range(preset, omega)
    stop = EXCITER_LIMIT  # a weakly damped load escapes far above 4 x its Melnikov F0 (the default stop)
    template = SweepConfig(preset="experiment-h45", values=(0.0,), hold_periods=hold, analysis_periods=64,
                           step=preset.step * step_scale, load=load)
    options = ThresholdOptions(start=start, stop=stop, coarse_step=coarse, fine_step=fine, template=template)
    began = time.perf_counter()
    result = find_threshold("experiment-h45", preset.oscillator.order, options, omega)
    wall = time.perf_counter() - began
    bounded = [lv for lv in result.all_levels() if lv.state is not None]

    def first(period):
        return next((lv.amplitude for lv in bounded if lv.response.kind is ResponseClass.PERIODIC
                     and lv.response.period == period), None)

    compact = []
    for lv in result.all_levels():
        if not compact or compact[-1] != lv.response.label:
            compact.append(lv.response.label)
    from granbeam.analysis.melnikov import preset_threshold

    failed = next((lv.amplitude for lv in result.all_levels() if lv.state is None
                   and lv.response.kind is not ResponseClass.ESCAPED), None)
    return Point(field, value, preset_threshold(preset, omega).drive_force, first(2), first(4),
                 result.threshold_F1, result.escape_F1, " > ".join(compact), wall, failed)


def fine_grid(points: list[Point], count: int = 4) -> tuple[float, ...]:
    """``count`` values strictly inside the first bracket (route, no route) of a coarse grid."""
    ordered = sorted(points, key=lambda p: p.value)
    for a, b in zip(ordered, ordered[1:]):
        if a.route != b.route:
            return tuple(a.value + (b.value - a.value) * k / (count + 1) for k in range(1, count + 1))
    return ()


def fmt(x) -> str:
    return "-" if x is None else f"{x:.3g}"


def table(points: list[Point]) -> list[str]:
    lines = ["| parameter | value | Melnikov F0 (N) | first P2 F0 | first P4 F0 | first chaos F0 | escape F0 | "
             "step failed at F0 | route (classes in order) | wall (s) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for p in sorted(points, key=lambda p: (p.field, p.value)):
        lines.append(f"| {SYMBOL[p.field]} | {p.value:.4g} | {p.melnikov:.3g} | {fmt(p.first_p2)} | {fmt(p.first_p4)} | "
                     f"{fmt(p.chaos)} | {fmt(p.escape)} | {fmt(p.step_failed)} | {p.labels} | {p.wall:.1f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--hold", type=int, default=100, help="forcing periods a level (> 64)")
    parser.add_argument("--step-scale", type=float, default=1.0, help="times the preset's step")
    parser.add_argument("--no-check", action="store_true", help="skip the re-run at the preset's step")
    args = parser.parse_args()

    began = time.perf_counter()
    coarse = map_parallel(run_point, [(f, v, args.hold, args.step_scale) for f, grid in GRIDS.items() for v in grid],
                          args.workers)
    by_field = {f: [p for p in coarse if p.field == f] for f in GRIDS}
    fine_tasks = [(f, v, args.hold, args.step_scale) for f in GRIDS for v in fine_grid(by_field[f])]
    fine = map_parallel(run_point, fine_tasks, args.workers) if fine_tasks else []
    points = coarse + fine
    edges = {}
    for f in GRIDS:
        mine = sorted((p for p in points if p.field == f), key=lambda p: p.value)
        with_route = [p for p in mine if p.route]
        without = [p for p in mine if not p.route]
        edges[f] = (max((p.value for p in with_route), default=None),
                    min((p.value for p in without if with_route and p.value > max(q.value for q in with_route)),
                        default=None))
    checks = []
    if not args.no_check and args.step_scale != 1.0:
        check_tasks = [(f, edges[f][0], args.hold, 1.0) for f in GRIDS if edges[f][0] is not None]
        checks = map_parallel(run_point, check_tasks, args.workers) if check_tasks else []
    wall = time.perf_counter() - began

    print("## One-parameter scan of the H = 45 mm load at 350 Hz (bench_study_scan.py)\n")
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, workers = {args.workers}; "
          f"{args.hold} periods a level (64 classified), step {args.step_scale:g} x the preset's; "
          f"{len(points)} searches + {len(checks)} checks in {wall:.0f} s.\n")
    print("Edges (largest value with P2 then P4 or chaos before escape, smallest value above it without):\n")
    for f in GRIDS:
        lo, hi = edges[f]
        unit = f" {UNIT[f]}" if UNIT[f] else ""
        if lo is None:
            print(f"- {SYMBOL[f]}: no value scanned gives a route ({', '.join(f'{v:g}' for v in sorted({p.value for p in points if p.field == f}))}{unit})")
        else:
            print(f"- {SYMBOL[f]}: route up to {lo:.4g}{unit}, none from {fmt(hi)}{unit} (identified {IDENTIFIED[f]:g}{unit})")
    print()
    print("\n".join(table(points)))
    if checks:
        print("\nThe edge values at the preset's own step (the step of `granbeam threshold`):\n")
        print("\n".join(table(checks)))


if __name__ == "__main__":
    main()
