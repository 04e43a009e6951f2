"""What extra Galerkin modes buy: midspan response of N = 1, 2, 3, 5 modes against the cost.

Experiment preset (H = 45 mm), 350 Hz, centre drive and an off-centre drive (xi = 70 mm),
at two force amplitudes, 0.1 s from rest (35 forcing periods), fast memory, step 0.005/omega_1.
Difference: max |w(L/2, t) - w_5(L/2, t)| over the last 10 periods, relative to max |w_5(L/2)|.

    .venv/bin/python benchmarks/bench_modes.py [--out benchmarks]
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from fmu_model import HarmonicDrive, Solver, SolverOptions, get_preset
from fmu_model.modes import ModalSystemSolver, beam_modal_system

FREQUENCY = 350.0
DURATION = 0.1
MODES = (1, 2, 3, 5)


def midspan(system, n_modes, force, repeats=3):
    modal = beam_modal_system(system, n_modes)
    solver = ModalSystemSolver(modal, SolverOptions(step=0.005 / modal.natural_frequencies[0]))
    drive = HarmonicDrive(force, 2 * math.pi * FREQUENCY)
    solver.run(solver.initial_state(), 20 * solver.options.step, drive)  # compile
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        trajectory = solver.run(solver.initial_state(), DURATION, drive)
        best = min(best, time.perf_counter() - start)
    shapes = np.sin(np.arange(1, n_modes + 1) * math.pi / 2)
    return trajectory.time, trajectory.displacement @ shapes, best, trajectory.status.value


def single_mode_wall(system, force):
    oscillator = system.modal()
    solver = Solver(oscillator, SolverOptions(step=0.005 / oscillator.natural_frequency))
    drive = system.modal_drive(force, FREQUENCY)
    solver.run(solver.initial_state(), 20 * solver.options.step, drive)
    start = time.perf_counter()
    solver.run(solver.initial_state(), DURATION, drive)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks"))
    args = parser.parse_args()
    base = get_preset("experiment-h45").beam_system
    lines = ["| drive position (mm) | F0 (N) | modes | wall (s) | wall / 1-mode solver | "
             "max midspan (um) | difference to 5 modes | status |", "|---|---|---|---|---|---|---|---|"]
    for position in (0.110, 0.070):
        system = replace(base, drive_position=position)
        for force in (2.0, 10.0):
            one = single_mode_wall(system, force)
            runs = {n: midspan(system, n, force) for n in MODES}
            t, reference, _, _ = runs[5]
            late = t > t[-1] - 10 / FREQUENCY
            scale = np.abs(reference[late]).max()
            for n in MODES:
                _, w, wall, status = runs[n]
                difference = np.abs(w[late] - reference[late]).max() / scale
                lines.append(f"| {position * 1e3:.0f} | {force:g} | {n} | {wall:.4f} | {wall / one:.1f} | "
                             f"{np.abs(w[late]).max() * 1e6:.3f} | {difference:.2e} | {status} |")
                print(lines[-1], flush=True)
    text = "\n".join(lines)
    (args.out / "RESULTS-modes.md").write_text(
        "## Several modes: what they buy and cost\n\nCommand: `.venv/bin/python benchmarks/bench_modes.py`\n\n"
        f"Experiment preset at {FREQUENCY:g} Hz, {DURATION:g} s from rest, fast memory, step 0.005/omega_1; "
        "difference = max |w(L/2) - w_5(L/2)| over the last 10 periods / max |w_5(L/2)|.\n\n" + text + "\n")
    print(text)


if __name__ == "__main__":
    main()
