"""Cost of the co-simulation FMU against the native solver, measured side by side.

For the experiment-h45 preset (2 N at 350 Hz, delivered as F_d set by the
master before every step), over ``--duration`` s of simulated time:

- native: one ``Solver.run`` over the whole span (the floor), and one
  ``Solver.run`` per communication step (what the FMU does inside);
- fmpy (FMU2Slave: setReal, doStep, getReal each step) and libcosim (override
  manipulator + last-value observer) at 1 kHz and 20 kHz communication;
- per-doStep overhead = (importer wall - native single-run wall) / steps;
  real-time factor = simulated time / wall time (> 1: faster than real time);
- instantiation (instantiate .. first doStep) in fresh processes with an empty
  numba cache (cold: the kernels compile) and with that cache filled (warm);
- the same native and fmpy runs with ``modes`` = 3 (issue 8: three coupled
  Galerkin modes, ``ModalSystemSolver``), against the one-mode runs of the same run.

    .venv/bin/python benchmarks/bench_fmu.py [--duration 0.1] [--write benchmarks/RESULTS-fmu.md]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fmu_model import HarmonicDrive, Solver, SolverOptions, get_preset
from fmu_model.fmu import build_fmu
from fmu_model.fmu.checks import REAL_OUTPUTS, default_values, native_outputs
from fmu_model.fmu.model import NO_RECORDING
from fmu_model.modes import ModalSystemSolver, beam_modal_system

MODES = 3  # the several-mode rows

RATES = (1_000.0, 20_000.0)  # Hz
REPEATS = 3  # best of: the machine is shared, so the minimum is the least disturbed run
F0 = 2.0  # N
FREQUENCY = 350.0  # Hz


def force_at(t: float) -> float:
    return F0 * math.sin(2.0 * math.pi * FREQUENCY * t)


def native_single(duration: float, n_modes: int = 1) -> float:
    preset = get_preset("experiment-h45")
    if n_modes == 1:
        solver = Solver(preset.oscillator, SolverOptions(step=preset.step))
        drive = preset.beam_system.modal_drive(F0, FREQUENCY)
    else:  # the point force itself drives the modes
        solver = ModalSystemSolver(beam_modal_system(preset.beam_system, n_modes), SolverOptions(step=preset.step))
        drive = HarmonicDrive(F0, 2.0 * math.pi * FREQUENCY)
    solver.run(solver.initial_state(), preset.step * 10, drive=drive)  # kernels loaded
    start = time.perf_counter()
    solver.run(solver.initial_state(), duration, drive=drive, record_every=NO_RECORDING)
    return time.perf_counter() - start


def native_per_step(duration: float, dt: float, n_modes: int = 1) -> float:
    n = round(duration / dt)
    forces = [force_at(k * dt) for k in range(n)]
    start = time.perf_counter()
    native_outputs(default_values({"modes": n_modes}), [dt] * n, forces)
    return time.perf_counter() - start


def fmpy_run(path: Path, duration: float, dt: float, n_modes: int = 1) -> float:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    description = read_model_description(str(path))
    refs = {v.name: v.valueReference for v in description.modelVariables}
    unzipped = extract(str(path))
    fmu = FMU2Slave(guid=description.guid, unzipDirectory=unzipped, modelIdentifier="GranularBeam",
                    instanceName="bench")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setInteger([refs["modes"]], [n_modes])
    fmu.exitInitializationMode()
    out = [refs[n] for n in REAL_OUTPUTS]
    n = round(duration / dt)
    start = time.perf_counter()
    t = 0.0
    for k in range(n):
        fmu.setReal([refs["F_d"]], [force_at(t)])
        fmu.doStep(t, dt)
        t += dt
        fmu.getReal(out)
    wall = time.perf_counter() - start
    fmu.terminate()
    fmu.freeInstance()
    return wall


def libcosim_run(path: Path, duration: float, dt: float) -> float:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(step_size=round(dt * 1e9))
    beam = execution.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="bench"))
    refs = {v.name.decode(): v.reference for v in execution.slave_variables(beam)}
    manipulator = CosimManipulator.create_override()
    execution.add_manipulator(manipulator)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    out = [refs[n] for n in REAL_OUTPUTS]
    n = round(duration / dt)
    manipulator.slave_real_values(beam, [refs["F_d"]], [0.0])
    execution.step()  # initialization happens in the first step: keep it out of the timing
    start = time.perf_counter()
    for k in range(1, n + 1):
        manipulator.slave_real_values(beam, [refs["F_d"]], [force_at(k * dt)])
        execution.step()
        observer.last_real_values(beam, out)
    wall = time.perf_counter() - start
    return wall


INSTANTIATE = """
import json, sys, time
t0 = time.perf_counter()
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
path = sys.argv[1]
description = read_model_description(path)
unzipped = extract(path)
times = []
for name in ("first", "second"):
    start = time.perf_counter()
    fmu = FMU2Slave(guid=description.guid, unzipDirectory=unzipped, modelIdentifier="GranularBeam",
                    instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 5e-5)
    times.append(time.perf_counter() - start)
    fmu.terminate()
    fmu.freeInstance()
print(json.dumps(times))
"""


IMPORT_ONLY = """
import time
start = time.perf_counter()
import fmu_model.fmu.slave
print(time.perf_counter() - start)
"""


def instantiation(path: Path) -> dict[str, float]:
    """Seconds from instantiate to the end of the first doStep in fresh processes,
    and the import of the slave's modules alone."""
    with tempfile.TemporaryDirectory(prefix="numba_cache_") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        runs = []
        for _ in range(2):
            done = subprocess.run([sys.executable, "-c", INSTANTIATE, str(path)], env=env, capture_output=True,
                                  text=True, timeout=600, check=True)
            runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
        imports = subprocess.run([sys.executable, "-c", IMPORT_ONLY], env=env, capture_output=True, text=True,
                                 timeout=600, check=True)
    return {"cold": runs[0][0], "warm": runs[1][0], "second_in_process": runs[1][1],
            "imports": float(imports.stdout.strip().splitlines()[-1])}


def step_weights_cost() -> tuple[float, float]:
    """Microseconds per Solver.run over one 20 kHz step, and per computation of
    the memory's step weights (what each call would pay without the solver's cache per step)."""
    from fmu_model.fmu.slave import BeamModel

    model = BeamModel.from_values(default_values())
    solver = model.solver
    drive = model.system.modal_drive(F0, FREQUENCY)
    state = solver.initial_state()
    n = 500
    best_run = best_weights = math.inf
    for _ in range(REPEATS):
        start = time.perf_counter()
        for _ in range(n):
            state = solver.run(state, 5e-5, drive=drive, record_every=NO_RECORDING).state
        best_run = min(best_run, (time.perf_counter() - start) / n)
        start = time.perf_counter()
        for k in range(n):
            solver.memory_quadrature.step_weights(2.4e-6 + k * 1e-12)  # distinct h: not cached
        best_weights = min(best_weights, (time.perf_counter() - start) / n)
    return best_run * 1e6, best_weights * 1e6


def best(function, *args) -> float:
    return min(function(*args) for _ in range(REPEATS))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=0.1, help="simulated time per run (s)")
    parser.add_argument("--write", type=Path, help="write the Markdown section to this file")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = build_fmu(Path(tmp) / "GranularBeam.fmu")
        floor = best(native_single, args.duration)
        steps_total = round(args.duration / get_preset("experiment-h45").step)
        rows = []
        for rate in RATES:
            dt = 1.0 / rate
            n = round(args.duration / dt)
            walls = {"native, one run per step": best(native_per_step, args.duration, dt),
                     "fmpy": best(fmpy_run, path, args.duration, dt),
                     "libcosim": best(libcosim_run, path, args.duration, dt)}
            for name, wall in walls.items():
                rows.append((rate, name, n, wall, (wall - floor) / n * 1e6, args.duration / wall, wall / floor))
        floor_modes = best(native_single, args.duration, MODES)
        mode_rows = []
        for rate in RATES:
            dt = 1.0 / rate
            n = round(args.duration / dt)
            one = {"native, one run per step": next(r[3] for r in rows if r[:2] == (rate, "native, one run per step")),
                   "fmpy": next(r[3] for r in rows if r[:2] == (rate, "fmpy"))}
            for name, wall in (("native, one run per step", best(native_per_step, args.duration, dt, MODES)),
                               ("fmpy", best(fmpy_run, path, args.duration, dt, MODES))):
                mode_rows.append((rate, name, n, wall, args.duration / wall, wall / one[name]))
        cache = instantiation(path)
        run_us, weights_us = step_weights_cost()
    lines = [
        "## FMU (issue 5): doStep overhead and real-time factor",
        "",
        f"Command: `.venv/bin/python benchmarks/bench_fmu.py --duration {args.duration:g}` "
        f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores, shared machine).",
        "",
        f"experiment-h45, 2 N at 350 Hz as F_d set by the master each step, {args.duration:g} s simulated, "
        f"best of {REPEATS}; "
        f"native single run (floor): {floor * 1e3:.1f} ms for {steps_total} internal steps "
        f"(real-time factor {args.duration / floor:.1f}).",
        "",
        "| comm. rate | host | doSteps | wall (ms) | overhead per doStep (us) | real-time factor | wall / native run |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for rate, name, n, wall, overhead, rtf, ratio in rows:
        lines.append(f"| {rate / 1000:g} kHz | {name} | {n} | {wall * 1e3:.1f} | {overhead:.0f} | {rtf:.2f} | "
                     f"{ratio:.1f} |")
    lines += [
        "",
        "Overhead per doStep is measured from the native single run, so it includes what one `Solver.run` "
        "call costs by itself (the 'native, one run per step' rows); the FMU's own share (fmpy's ctypes "
        "calls, the pythonfmu wrapper, the slave) is the difference between the fmpy and native rows. "
        "libcosim adds its own per-step work (manipulator, observer, its slave wrapper). Real-time factor "
        "> 1 is faster than real time.",
        "",
        "Instantiation to the end of the first doStep, fresh processes (fmpy):",
        "",
        "| numba cache | time (s) |",
        "|---|---:|",
        f"| cold (empty NUMBA_CACHE_DIR: kernels compile) | {cache['cold']:.2f} |",
        f"| warm (same cache, new process) | {cache['warm']:.2f} |",
        f"| second instance in the same process | {cache['second_in_process']:.3f} |",
        f"| (import of numpy, scipy, numba and granbeam alone, warm) | {cache['imports']:.2f} |",
        "",
        f"One `Solver.run` over a 20 kHz step: {run_us:.0f} us, with the step weights cached per step "
        f"size by the solver; computing them for a new step size costs {weights_us:.0f} us.",
        "",
        f"### modes = {MODES} (issue 8)",
        "",
        f"The same FMU with `modes = {MODES}` (`ModalSystemSolver`, {MODES} coupled modes), same drive and "
        f"duration; native single run (floor): {floor_modes * 1e3:.1f} ms = {floor_modes / floor:.1f} x the "
        "one-mode floor.",
        "",
        "| comm. rate | host | doSteps | wall (ms) | real-time factor | wall / same row with modes = 1 |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    for rate, name, n, wall, rtf, ratio in mode_rows:
        lines.append(f"| {rate / 1000:g} kHz | {name} | {n} | {wall * 1e3:.1f} | {rtf:.2f} | {ratio:.2f} |")
    lines.append("")
    text = "\n".join(lines)
    print(text)
    if args.write is not None:
        args.write.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
