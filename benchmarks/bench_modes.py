"""What extra Galerkin modes buy: midspan response of N = 1, 2, 3, 5 modes against the cost.

Experiment preset (H = 45 mm), 350 Hz, centre drive and an off-centre drive (xi = 70 mm),
at two force amplitudes, 0.1 s from rest (35 forcing periods), fast memory, step 0.005/omega_1.
Difference: max |w(L/2, t) - w_5(L/2, t)| over the last 10 periods, relative to max |w_5(L/2)|.
Cost: CPU time (time.process_time, so that other work on a shared machine counts less),
best of ``--repeats`` rounds, each round timing the single-mode ``Solver`` and every N once in
turn (so a burst of load on the shared machine falls on all rows alike) (issue 17 targets: <= 3 x at N = 3, <= 6 x at N = 5). Lyapunov rows: the largest exponent
(one tangent vector with the memory) over the same 0.1 s, N modes against the single-mode
``Solver`` (target: <= 4 x at N = 3).

Page faults: a run records every step, and a 3-mode run's four record arrays (out_x, out_v and
their scaled copies, about 1 MB each) are freed at its end; glibc may then hand the top of the
heap back to the kernel (trimming), and the next run faults it in again (in a loop of 1-mode and
3-mode runs alone: 1086 minor faults, about 4 ms a 3-mode run on the shared VM, none for the
1-mode Solver's 0.3 MB arrays). That is the allocator, not the solver, so by default the script
keeps freed memory in the heap (``mallopt``, glibc only); ``--default-malloc`` measures without.
The faults of each row's last run are reported.

    .venv/bin/python benchmarks/bench_modes.py [--out benchmarks] [--repeats 9] [--default-malloc]
"""

from __future__ import annotations

import argparse
import ctypes
import math
import platform
import resource
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from granbeam.analysis.lyapunov import lyapunov_exponents
from granbeam.fmu_model import HarmonicDrive, Solver, SolverOptions, get_preset
from granbeam.fmu_model.modes import ModalSystemSolver, beam_modal_system

FREQUENCY = 350.0
DURATION = 0.1
MODES = (1, 2, 3, 5)


def best_cpu(functions, repeats):
    """(best CPU seconds of each of ``functions``, their last results, the minor page faults of
    their last calls): each round calls every function once, in turn, so that a neighbour's burst
    of load falls on all rows alike."""
    best, results, faults = [math.inf] * len(functions), [None] * len(functions), [0] * len(functions)
    for _ in range(repeats):
        for k, function in enumerate(functions):
            before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            start = time.process_time()
            results[k] = function()
            best[k] = min(best[k], time.process_time() - start)
            faults[k] = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    return best, results, faults


def keep_freed_memory() -> bool:
    """Stop glibc from returning freed heap memory to the kernel (module docstring); False where
    it is not glibc."""
    if platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(None)
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(libc.mallopt(m_trim_threshold, 1 << 30)) and bool(libc.mallopt(m_mmap_threshold, 1 << 30))


def midspan_run(system, n_modes, force):
    """A compiled call: the N-mode run over DURATION from rest."""
    modal = beam_modal_system(system, n_modes)
    solver = ModalSystemSolver(modal, SolverOptions(step=0.005 / modal.natural_frequencies[0]))
    drive = HarmonicDrive(force, 2 * math.pi * FREQUENCY)
    solver.run(solver.initial_state(), 20 * solver.options.step, drive)  # compile
    return lambda: solver.run(solver.initial_state(), DURATION, drive)


def single_mode_run(system, force):
    """A compiled call: the single-mode ``Solver`` over DURATION from rest."""
    oscillator = system.modal()
    solver = Solver(oscillator, SolverOptions(step=0.005 / oscillator.natural_frequency))
    drive = system.modal_drive(force, FREQUENCY)
    solver.run(solver.initial_state(), 20 * solver.options.step, drive)
    return lambda: solver.run(solver.initial_state(), DURATION, drive)


def lyapunov_run(solver, drive):
    """A compiled call: the largest exponent over DURATION from the state after 0.02 s."""
    state = solver.run(solver.initial_state(), 0.02, drive, record_every=None).state
    lyapunov_exponents(solver, state, 200 * solver.options.step, drive=drive)  # compile
    return lambda: lyapunov_exponents(solver, state, DURATION, drive=drive)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks"))
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--default-malloc", action="store_true",
                        help="leave glibc's trimming of freed memory on (module docstring)")
    args = parser.parse_args()
    kept = not args.default_malloc and keep_freed_memory()
    base = get_preset("experiment-h45").beam_system
    lines = ["| drive position (mm) | F0 (N) | modes | CPU (s) | CPU / 1-mode solver | "
             "max midspan (um) | difference to 5 modes | status | page faults / run |",
             "|---|---|---|---|---|---|---|---|---|"]
    for position in (0.110, 0.070):
        system = replace(base, drive_position=position)
        for force in (2.0, 10.0):
            calls = [single_mode_run(system, force)] + [midspan_run(system, n, force) for n in MODES]
            costs, results, faults = best_cpu(calls, args.repeats)
            one = costs[0]
            runs = dict(zip(MODES, zip(costs[1:], results[1:], faults[1:])))
            shapes = {n: np.sin(np.arange(1, n + 1) * math.pi / 2) for n in MODES}
            reference = runs[5][1]
            t = reference.time
            late = t > t[-1] - 10 / FREQUENCY
            w5 = reference.displacement @ shapes[5]
            scale = np.abs(w5[late]).max()
            for n in MODES:
                cpu, trajectory, faulted = runs[n]
                w = trajectory.displacement @ shapes[n]
                difference = np.abs(w[late] - w5[late]).max() / scale
                lines.append(f"| {position * 1e3:.0f} | {force:g} | {n} | {cpu:.4f} | {cpu / one:.2f} | "
                             f"{np.abs(w[late]).max() * 1e6:.3f} | {difference:.2e} | {trajectory.status.value} | "
                             f"{faulted} |")
                print(lines[-1], flush=True)
    system = replace(base, drive_position=0.070)
    single = Solver(system.modal(), SolverOptions(step=0.005 / system.modal().natural_frequency))
    calls = [lyapunov_run(single, system.modal_drive(10.0, FREQUENCY))]
    for n in MODES:
        modal = beam_modal_system(system, n)
        solver = ModalSystemSolver(modal, SolverOptions(step=0.005 / modal.natural_frequencies[0]))
        calls.append(lyapunov_run(solver, HarmonicDrive(10.0, 2 * math.pi * FREQUENCY)))
    costs, results, _ = best_cpu(calls, args.repeats)
    one, reference = costs[0], results[0]
    lyapunov = ["| modes | CPU (s) | CPU / 1-mode solver | largest exponent (1/s) | dimension |",
                "|---|---|---|---|---|", f"| 1 (Solver) | {one:.4f} | 1.00 | {reference.largest:.2f} | "
                f"{reference.dimension} |"]
    for n, cost, result in zip(MODES, costs[1:], results[1:]):
        lyapunov.append(f"| {n} | {cost:.4f} | {cost / one:.2f} | {result.largest:.2f} | {result.dimension} |")
        print(lyapunov[-1], flush=True)
    text = "\n".join(lines)
    (args.out / "RESULTS-modes.md").write_text(
        "## Several modes: what they buy and cost\n\nCommand: `.venv/bin/python benchmarks/bench_modes.py"
        + (" --default-malloc" if args.default_malloc else "") + "`\n\n"
        f"Experiment preset at {FREQUENCY:g} Hz, {DURATION:g} s from rest, fast memory, step 0.005/omega_1; "
        "difference = max |w(L/2) - w_5(L/2)| over the last 10 periods / max |w_5(L/2)|; CPU = "
        f"process time, best of {args.repeats} rounds, each round timing the 1-mode Solver and every N once in turn; "
        + ("freed memory kept in the heap (glibc's trimming off, see the script's docstring); " if kept else
           "glibc's default trimming of freed memory; ")
        + "page faults: minor faults of the row's last run.\n\n"
        + text + "\n\nLyapunov exponent (one tangent vector with the memory) over the same 0.1 s, "
        "off-centre drive (70 mm), F0 = 10 N, from the state after 0.02 s:\n\n" + "\n".join(lyapunov) + "\n")
    print(text)
    print("\n".join(lyapunov))


if __name__ == "__main__":
    main()
