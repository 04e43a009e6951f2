"""Speed-accuracy trade of the fractional solver, and a peer (pycaputo) on the same problem.

Validation preset (docs/model.md section 6), F1 = 0.35 from rest, t_final = 500, q in {1.1, 1.5, 1.9}.
Reference: Richardson extrapolation of two full-memory runs (h = 5e-4 and 2.5e-4).
Error: max |u - u_ref| over t = 1, 2, ..., 500. Wall time: best of three after compilation.

    .venv/bin/python benchmarks/bench_solver.py [--quick] [--overhead-only] [--rows] [--out benchmarks]

writes a Markdown table (stdout and OUT/RESULTS-solver.md) and OUT/speed_accuracy.png.

``--rows`` prints a few rows in CPU time (the solver, several modes, one Lyapunov window, 2000
short segments) through the public API only, so that the same file run against another
checkout (``PYTHONPATH=<checkout>``) compares two versions side by side on one machine.

Segment overhead (issue 17): the cost of one ``Solver.run`` call for a segment of 20 internal
steps at 20 kHz communication (experiment preset, step 1/(20 kHz * 20), no recording, the
state carried from call to call as the rig's plant and the Python FMU do), against the kernel
it calls (``oscillator_kernels.run_fast_segment`` through its compiled entry point, ``oscillator_kernels.SEGMENT``, and
through numba's dispatcher) alone on the same 20 steps in the same run; CPU time
(time.process_time) per call, best of 25 batches of 800 calls, so that other work on a shared machine
counts less (a batch is 7-10 ms: most batches run without a neighbour's burst).
"""

from __future__ import annotations

import argparse
import math
import platform
import time
from pathlib import Path

import numpy as np

from granbeam.fmu_model import HarmonicDrive, MemoryMethod, Solver, SolverOptions, get_preset

T_FINAL = 500.0
DRIVE = HarmonicDrive(0.35, 0.8)


def timed_run(oscillator, step, memory, tolerance=1e-10, repeats=3, duration=T_FINAL):
    solver = Solver(oscillator, SolverOptions(step=step, memory=memory, tolerance=tolerance))
    record = round(1.0 / step)
    solver.run(solver.initial_state(), 10 * step, DRIVE)  # compile outside the timing
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        trajectory = solver.run(solver.initial_state(), duration, DRIVE, record_every=record)
        best = min(best, time.perf_counter() - start)
    return trajectory, best, solver.memory_terms


def reference(oscillator):
    coarse, _, _ = timed_run(oscillator, 5e-4, MemoryMethod.FULL, repeats=1)
    fine, _, _ = timed_run(oscillator, 2.5e-4, MemoryMethod.FULL, repeats=1)
    return (4.0 * fine.displacement - coarse.displacement) / 3.0, np.max(
        np.abs(fine.displacement - coarse.displacement))


def pycaputo_peer(q, step, horizons, budget_s):
    """pycaputo's PECE on the multi-order form (orders 1, q-1, 2-q):
    y0' = y1, D^(q-1) y1 = y2, D^(2-q) y2 = F sin(omega t) - 2 zeta y1 - y0 + y0^3 - b y2.
    Runs growing horizons until one takes longer than ``budget_s``."""
    from pycaputo import fracevolve
    from pycaputo.controller import make_fixed_controller
    from pycaputo.derivatives import CaputoDerivative
    from pycaputo.fode import caputo

    scaled = get_preset("validation", q).oscillator.scaled()
    zeta, b = scaled.damping_ratio, scaled.fractional
    amplitude, omega = DRIVE.amplitude, DRIVE.angular_frequency

    def source(t, y):
        return np.array([y[1], y[2], amplitude * math.sin(omega * t) - 2 * zeta * y[1] - y[0]
                         + y[0] ** 3 - b * y[2]])

    results = []
    for horizon in horizons:
        control = make_fixed_controller(step, tstart=0.0, tfinal=horizon)
        stepper = caputo.PECE(ds=(CaputoDerivative(1.0), CaputoDerivative(q - 1.0),
                                  CaputoDerivative(2.0 - q)),
                              control=control, source=source, y0=(np.zeros(3),),
                              corrector_iterations=1)
        start = time.perf_counter()
        solution = fracevolve(stepper, dtinit=step)
        wall = time.perf_counter() - start
        results.append((horizon, wall, float(solution.y[0, -1])))
        if wall > budget_s:
            break
    return results


def segment_overhead(calls=800, batches=25):
    """(us a Solver.run call, us a kernel call as Solver.run makes it, us the same kernel call through
    numba's dispatcher) for 20-step segments at 20 kHz (module docstring)."""
    from granbeam.fmu_model import oscillator_kernels

    preset = get_preset("experiment-h45")
    step = 1.0 / 20000 / 20
    solver = Solver(preset.oscillator, SolverOptions(step=step))
    drive = HarmonicDrive(10.0, 2 * math.pi * 350.0)
    segment = 20 * step
    state = solver.initial_state()
    for _ in range(200):
        state = solver.run(state, segment, drive=drive, record_every=None).state
    best_run = math.inf
    for _ in range(batches):
        start = time.process_time()
        for _ in range(calls):
            state = solver.run(state, segment, drive=drive, record_every=None).state
        best_run = min(best_run, (time.process_time() - start) / calls)
    steps, h = solver.segment_steps(segment)
    forcing = solver.scaled_forcing(drive)
    coefficients = solver._kernel_arguments(h, solver.step_coefficients(h))[1]
    memory, empty = state.memory.copy(), np.zeros(0)
    kernel = []
    for call in (oscillator_kernels.SEGMENT.call, oscillator_kernels.run_fast_segment):
        best = math.inf
        for _ in range(batches):
            start = time.process_time()
            for _ in range(calls):
                call(state.x, state.v, state.p, 0.0, state.v0, memory, steps, forcing.amplitude, state.phase,
                     forcing.angular_frequency * h, 0.0, empty, coefficients, steps + 1, empty, empty)
            best = min(best, (time.process_time() - start) / calls)
        kernel.append(best * 1e6)
    return best_run * 1e6, kernel[0], kernel[1]


def comparison_rows() -> list[str]:
    """The ``--rows`` table (CPU seconds, best of 3-5), public API only."""
    from dataclasses import replace

    from granbeam.analysis.lyapunov import lyapunov_exponents
    from granbeam.fmu_model.modes import ModalSystemSolver, beam_modal_system

    def cpu(function, repeats=5):
        function()
        best = math.inf
        for _ in range(repeats):
            start = time.process_time()
            function()
            best = min(best, time.process_time() - start)
        return best

    rows = {}
    oscillator = get_preset("validation", 1.5).oscillator
    for memory in (MemoryMethod.FAST, MemoryMethod.FULL):
        solver = Solver(oscillator, SolverOptions(step=0.001, memory=memory, tolerance=1e-10))
        rows[f"validation q = 1.5, {memory.value}, 5e5 steps"] = cpu(
            lambda: solver.run(solver.initial_state(), 500.0, DRIVE, record_every=1000), 3)
    base = replace(get_preset("experiment-h45").beam_system, drive_position=0.07)
    one = Solver(base.modal(), SolverOptions(step=0.005 / base.modal().natural_frequency))
    rows["experiment, 1-mode Solver, 0.1 s"] = cpu(lambda: one.run(one.initial_state(), 0.1,
                                                                   base.modal_drive(10.0, 350)))
    for n in (1, 3, 5):
        modal = beam_modal_system(base, n)
        modes = ModalSystemSolver(modal, SolverOptions(step=0.005 / modal.natural_frequencies[0]))
        rows[f"experiment, {n} modes, 0.1 s"] = cpu(
            lambda: modes.run(modes.initial_state(), 0.1, HarmonicDrive(10.0, 2 * math.pi * 350)))
    drive = HarmonicDrive(0.34, 0.8)
    period = 2 * math.pi / 0.8
    solver = Solver(get_preset("validation", 1.1).oscillator, SolverOptions(step=period / 7840))
    state = solver.run(solver.initial_state(), 50.0, drive, record_every=None).state
    rows["validation q = 1.1, largest LE over 64 periods"] = cpu(
        lambda: lyapunov_exponents(solver, state, 64 * period, drive=drive, renorm_every=245), 3)
    short = Solver(get_preset("experiment-h45").oscillator, SolverOptions(step=1 / 20000 / 20))
    held = [short.initial_state()]

    def segments():
        current = held[0]
        for _ in range(2000):
            current = short.run(current, 20 * short.options.step,
                                drive=HarmonicDrive(10.0, 2 * math.pi * 350), record_every=None).state
        held[0] = current

    rows["2000 Solver.run calls of 20 steps"] = cpu(segments)
    return ["| row | CPU (s) |", "|---|---|"] + [f"| {name} | {value:.4f} |" for name, value in rows.items()]


def overhead_lines() -> list[str]:
    run_us, kernel_us, dispatched_us = segment_overhead()
    return ["", "Segment overhead (20 internal steps a call at 20 kHz communication, CPU time a call):", "",
            "| row | Solver.run (us) | kernel alone, as Solver.run calls it (us) | Python around the kernel (us) "
            "| kernel through numba's dispatcher (us) |",
            "|---|---|---|---|---|",
            f"| segment overhead | {run_us:.1f} | {kernel_us:.1f} | {run_us - kernel_us:.1f} | {dispatched_us:.1f} |"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer configurations, no peer")
    parser.add_argument("--out", type=Path, default=Path("benchmarks"))
    parser.add_argument("--peer-budget", type=float, default=60.0,
                        help="stop growing the pycaputo horizon after a run this long (s)")
    parser.add_argument("--overhead-only", action="store_true",
                        help="only the segment-overhead row (printed, RESULTS-solver.md untouched)")
    parser.add_argument("--rows", action="store_true",
                        help="only the side-by-side rows (printed, RESULTS-solver.md untouched)")
    args = parser.parse_args()
    if args.rows:
        print("\n".join(comparison_rows()))
        return
    if args.overhead_only:
        print("\n".join(overhead_lines()))
        return
    orders = (1.5,) if args.quick else (1.1, 1.5, 1.9)
    steps = (0.002, 0.001) if args.quick else (0.004, 0.002, 0.001, 0.0005)
    tolerances = (1e-6, 1e-10) if args.quick else (1e-6, 1e-8, 1e-10, 1e-12)
    lines = [f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}",
             "", "| q | memory | step | tolerance | terms | steps | wall (s) | max error vs reference |",
             "|---|---|---|---|---|---|---|---|"]
    points = {}
    headline = []
    for q in orders:
        oscillator = get_preset("validation", q).oscillator
        u_ref, spread = reference(oscillator)
        print(f"q = {q}: reference spread (h vs h/2) {spread:.2e}", flush=True)
        for step in steps:
            configs = [(MemoryMethod.FULL, None)] + [(MemoryMethod.FAST, t) for t in tolerances]
            full_u = None
            for memory, tolerance in configs:
                trajectory, wall, terms = timed_run(oscillator, step, memory, tolerance or 1e-10)
                error = float(np.max(np.abs(trajectory.displacement - u_ref)))
                points.setdefault((q, memory.value, tolerance), []).append((wall, error))
                lines.append(f"| {q} | {memory.value} | {step:g} | {tolerance or '-'} | "
                             f"{terms or 'N'} | {trajectory.steps} | {wall:.4f} | {error:.2e} |")
                print(lines[-1], flush=True)
                if memory is MemoryMethod.FULL:
                    full_u, full_wall = trajectory.displacement, wall
                elif step == 0.001 and tolerance == 1e-10:
                    headline.append((q, wall, full_wall, float(np.max(np.abs(trajectory.displacement
                                                                              - full_u)))))
    lines += ["", "Headline at 5e5 steps (h = 0.001, tolerance 1e-10):", "",
              "| q | fast wall (s) | full wall (s) | full / fast | max abs(fast - full) |",
              "|---|---|---|---|---|"]
    for q, fast_wall, full_wall, gap in headline:
        lines.append(f"| {q} | {fast_wall:.4f} | {full_wall:.3f} | {full_wall / fast_wall:.1f} | {gap:.1e} |")
    if not args.quick:
        lines += ["", "Peer: pycaputo PECE (multi-order form), h = 0.001, same problem and start:", "",
                  "| q | horizon | steps | pycaputo wall (s) | granbeam fast wall (s) | granbeam full wall (s) "
                  "| pycaputo / fast | pycaputo / full | abs(u_pycaputo - u_full) at end |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for q in (1.5,):
            oscillator = get_preset("validation", q).oscillator
            for horizon, wall, u_end in pycaputo_peer(q, 0.001, (2.0, 4.0, 8.0, 16.0, 32.0),
                                                      args.peer_budget):
                fast, fast_wall, _ = timed_run(oscillator, 0.001, MemoryMethod.FAST, duration=horizon)
                full, full_wall, _ = timed_run(oscillator, 0.001, MemoryMethod.FULL, duration=horizon)
                lines.append(f"| {q} | {horizon:g} | {round(horizon / 0.001)} | {wall:.2f} | "
                             f"{fast_wall:.5f} | {full_wall:.4f} | {wall / fast_wall:.0f} | "
                             f"{wall / full_wall:.0f} | {abs(u_end - full.displacement[-1]):.1e} |")
                print(lines[-1], flush=True)
    lines += overhead_lines()
    plot(points, args.out / "speed_accuracy.png")
    text = "\n".join(lines)
    print(text)
    (args.out / "RESULTS-solver.md").write_text(
        "## Solver: error against wall time\n\nCommand: `.venv/bin/python benchmarks/bench_solver.py"
        + (" --quick" if args.quick else "") + "`\n\n" + text + "\n\n![speed-accuracy](speed_accuracy.png)\n")


def plot(points, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len({k[0] for k in points}), figsize=(13, 4.2), squeeze=False)
    for ax, q in zip(axes[0], sorted({k[0] for k in points})):
        for (qq, memory, tolerance), values in sorted(points.items(), key=lambda kv: str(kv[0])):
            if qq != q:
                continue
            wall, error = np.array(values).T
            label = "full" if memory == "full" else f"fast, tol {tolerance:g}"
            ax.loglog(wall, np.maximum(error, 1e-16), "o-" if memory == "full" else "s--", label=label)
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel("max |u - u_ref| (scaled)")
        ax.set_title(f"q = {q}: steps 0.004 .. 0.0005")
        ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
