"""Cost of the native and the pythonfmu FMU against the solver alone, measured side by side.

For the experiment-h45 preset (2 N at 350 Hz, delivered as F_d set by the master before
every step), over ``--duration`` s of simulated time, one and three modes:

- the solver alone: one ``Solver.run`` over the whole span (the floor), and one run per
  communication step (what the pythonfmu FMU does inside);
- the native FMU and the pythonfmu FMU in fmpy (FMU2Slave: setReal, doStep, getReal of
  the seven real outputs each step), in libcosim (override manipulator + last-value
  observer), and the native FMU in the C master of tests/c_master (no Python in its process),
  at 1 kHz and 20 kHz communication;
- real-time factor = simulated time / wall time (> 1: faster than real time);
- one ``Solver.run`` call per 20 kHz step (issue 17) also as the best of 40 batches of 200 calls;
- instantiation (instantiate .. end of the first doStep): the native FMU in the C master and in
  a fresh fmpy process; the pythonfmu FMU in a fresh process with an empty and a filled numba cache.

Then the targets of issue 11 against these numbers (20 kHz, one mode unless said).

    .venv/bin/python benchmarks/bench_fmu.py [--duration 0.2] [--write benchmarks/RESULTS-fmu.md]

``--fmi3`` measures only the native FMUs' FMI 2.0 and FMI 3.0 builds side by side (the C
masters of tests/c_master and fmpy's FMU2Slave / FMU3Slave, 20 kHz) and the longest doStep the
FMUs accept without a stop time (GB_MAX_STEPS_PER_CALL internal steps), one and five modes:

    .venv/bin/python benchmarks/bench_fmu.py --fmi3 [--write-fmi3 FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from xml.etree import ElementTree

from granbeam.fmu_model.fmu import build_fmu
from granbeam.fmu_model.fmu.reference_check import REAL_OUTPUTS, default_values, native_outputs
from granbeam.fmu_model.fmu.fmu_computation import NO_RECORDING, FmuComputation

MODES = (1, 3)
RATES = (1_000.0, 20_000.0)  # Hz
REPEATS = 3  # best of: the machine is shared, so the minimum is the least disturbed run
F0 = 2.0  # N
FREQUENCY = 350.0  # Hz
RUN_CALLS = "Solver.run calls alone, one per step"
MASTER = Path(__file__).resolve().parent.parent / "tests" / "c_master" / "granbeam_master.c"
MASTER3 = MASTER.parent / "fmi3_master.c"
MAX_STEPS_PER_CALL = 1_000_000  # GB_MAX_STEPS_PER_CALL of native/beam_model.h


def clocks() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def since(start: tuple[float, float]) -> tuple[float, float]:
    """(wall, CPU) seconds since ``start``: on a shared machine the process's CPU time is
    what an idle machine's wall time would be; both are reported."""
    wall, cpu = clocks()
    return wall - start[0], cpu - start[1]


def force_at(t: float) -> float:
    return F0 * math.sin(2.0 * math.pi * FREQUENCY * t)


def solver_single(duration: float, n_modes: int) -> tuple[float, float]:
    """The solver the FMU runs (``FmuComputation``), alone, over the whole span with the sine drive."""
    model = FmuComputation.from_values(default_values({"modes": n_modes}))
    solver, drive = model.solver, model.drive(F0, FREQUENCY)
    solver.run(solver.initial_state(), solver.options.step * 10, drive=drive)  # kernels loaded
    start = clocks()
    solver.run(solver.initial_state(), duration, drive=drive, record_every=NO_RECORDING)
    return since(start)


def solver_run_calls(duration: float, dt: float, n_modes: int) -> tuple[float, float]:
    """``Solver.run`` alone, one call per communication step with the held force F_d of that
    step, as the pythonfmu FMU's doStep calls it (without the outputs it then projects)."""
    model = FmuComputation.from_values(default_values({"modes": n_modes}))
    solver, drive = model.solver, model.drive(0.0, FREQUENCY)
    n = round(duration / dt)
    held = [model.held_force(force_at(k * dt)) for k in range(n)]
    state = solver.run(solver.initial_state(), dt, drive=drive, record_every=NO_RECORDING).state  # loaded
    start = clocks()
    for force in held:
        state = solver.run(state, dt, drive=drive, constant_force=force, record_every=NO_RECORDING).state
    return since(start)


def solver_run_call_best(dt: float, n_modes: int, batches: int = 40, calls: int = 200) -> float:
    """CPU seconds of one ``Solver.run`` call as in ``solver_run_calls``, the best of ``batches``
    batches of ``calls`` calls in a row (a batch is a few ms: most run without a neighbour's burst
    on the shared machine, which a whole run rarely does)."""
    model = FmuComputation.from_values(default_values({"modes": n_modes}))
    solver, drive = model.solver, model.drive(0.0, FREQUENCY)
    held = [model.held_force(force_at(k * dt)) for k in range(batches * calls)]
    state = solver.run(solver.initial_state(), dt, drive=drive, record_every=NO_RECORDING).state  # loaded
    best_call = math.inf
    for b in range(batches):
        start = time.process_time()
        for force in held[b * calls:(b + 1) * calls]:
            state = solver.run(state, dt, drive=drive, constant_force=force, record_every=NO_RECORDING).state
        best_call = min(best_call, (time.process_time() - start) / calls)
    return best_call


def solver_per_step(duration: float, dt: float, n_modes: int) -> float:
    n = round(duration / dt)
    forces = [force_at(k * dt) for k in range(n)]
    start = clocks()
    native_outputs(default_values({"modes": n_modes}), [dt] * n, forces)
    return since(start)


def fmpy_run(path: Path, duration: float, dt: float, n_modes: int) -> float:
    from granbeam.fmu_model.fmu.host import FmuHost

    with FmuHost(path, "bench") as host:
        host.start({"modes": n_modes})
        fmu, f_d, out = host.fmu, [host.refs["F_d"]], [host.refs[n] for n in REAL_OUTPUTS]
        n = round(duration / dt)
        start = clocks()
        t = 0.0
        for _ in range(n):
            fmu.setReal(f_d, [force_at(t)])
            fmu.doStep(t, dt)
            t += dt
            fmu.getReal(out)
        return since(start)


def fmpy_lean_run(path: Path, duration: float, dt: float, n_modes: int) -> tuple[float, float]:
    """The same loop through ``FmuHost.stepper`` (fmpy's ctypes functions with arrays made
    once, as the rig's FMU plant steps): what is left is the ctypes calls and the FMU."""
    from granbeam.fmu_model.fmu.host import FmuHost

    with FmuHost(path, "bench") as host:
        host.start({"modes": n_modes})
        advance = host.stepper(["F_d"], REAL_OUTPUTS)
        n = round(duration / dt)
        start = clocks()
        for k in range(n):
            advance(dt, (force_at(k * dt),))
        return since(start)


def libcosim_run(path: Path, duration: float, dt: float, n_modes: int) -> float:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(step_size=round(dt * 1e9))
    beam = execution.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="bench"))
    refs = {v.name.decode(): v.reference for v in execution.slave_variables(beam)}
    execution.integer_initial_value(beam, refs["modes"], n_modes)
    manipulator = CosimManipulator.create_override()
    execution.add_manipulator(manipulator)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    out = [refs[n] for n in REAL_OUTPUTS]
    n = round(duration / dt)
    manipulator.slave_real_values(beam, [refs["F_d"]], [0.0])
    execution.step()  # initialization happens in the first step: keep it out of the timing
    start = clocks()
    for k in range(1, n + 1):
        manipulator.slave_real_values(beam, [refs["F_d"]], [force_at(k * dt)])
        execution.step()
        observer.last_real_values(beam, out)
    return since(start)


class CMaster:
    """The C master of the tests, compiled against the native FMU's own sources/."""

    def __init__(self, path: Path, folder: Path) -> None:
        with zipfile.ZipFile(path) as archive:
            archive.extractall(folder / "fmu")
        self.library = folder / "fmu" / "binaries" / "linux64" / "GranularBeam.so"
        self.guid = ElementTree.parse(folder / "fmu" / "modelDescription.xml").getroot().get("guid")
        self.exe = folder / "granbeam_master"
        compiler = shutil.which("cc") or shutil.which("gcc")
        subprocess.run([compiler, "-std=c99", "-O2", f"-I{folder / 'fmu' / 'sources'}", "-o", str(self.exe),
                        str(MASTER), "-ldl", "-lm"], check=True)

    def bench(self, duration: float, dt: float, n_modes: int) -> dict[str, float]:
        steps = round(duration / dt) + 1  # the first step is timed with the instantiation
        done = subprocess.run([str(self.exe), "bench", str(self.library), self.guid, str(steps), repr(dt),
                               str(n_modes)], env={}, capture_output=True, text=True, check=True, timeout=600)
        values = dict(line.split()[:2] for line in done.stdout.splitlines())
        return {"run": (float(values["run_s"]), float(values["run_cpu_s"])),
                "instantiate": float(values["instantiate_to_first_step_s"])}


class CMaster3:
    """The FMI 3.0 C master of the tests, compiled against the FMI 3.0 FMU's own sources/."""

    def __init__(self, path: Path, folder: Path) -> None:
        with zipfile.ZipFile(path) as archive:
            archive.extractall(folder / "fmu")
        self.library = next((folder / "fmu" / "binaries").glob("*/GranularBeam.so"))
        self.guid = ElementTree.parse(folder / "fmu" / "modelDescription.xml").getroot().get("instantiationToken")
        self.exe = folder / "fmi3_master"
        compiler = shutil.which("cc") or shutil.which("gcc")
        subprocess.run([compiler, "-std=c99", "-O2", f"-I{folder / 'fmu' / 'sources'}", "-o", str(self.exe),
                        str(MASTER3), "-ldl", "-lm"], check=True)

    bench = CMaster.bench


def fmpy3_run(path: Path, duration: float, dt: float, n_modes: int) -> tuple[float, float]:
    """fmpy's FMU3Slave: setFloat64 (F_d), doStep, getFloat64 of the seven real outputs each step."""
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    description = read_model_description(str(path))
    refs = {v.name: v.valueReference for v in description.modelVariables}
    folder = extract(str(path))
    fmu = FMU3Slave(guid=description.instantiationToken, unzipDirectory=folder, modelIdentifier="GranularBeam",
                    instanceName="bench")
    fmu.instantiate()
    fmu.enterInitializationMode(startTime=0.0)
    fmu.setInt32([refs["modes"]], [n_modes])
    fmu.exitInitializationMode()
    f_d = [refs["F_d"]]
    out = [refs[n] for n in ("midspan.deflection", "midspan.velocity", "modal.displacement", "strain", "bead_force")]
    n = round(duration / dt)
    start = clocks()
    t = 0.0
    for _ in range(n):
        fmu.setFloat64(f_d, [force_at(t)])
        fmu.doStep(t, dt)
        t += dt
        fmu.getFloat64(out, nValues=7)
    times = since(start)
    fmu.terminate()
    fmu.freeInstance()
    shutil.rmtree(folder, ignore_errors=True)
    return times


def fmi3_section(repeats: int) -> str:
    """The FMI 2.0 and FMI 3.0 native FMUs side by side, and the longest call without a stop time."""
    global REPEATS
    REPEATS = repeats
    duration, rate = 0.2, 20_000.0
    dt = 1.0 / rate
    load_before = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        two, three = build_fmu(tmp / "Two.fmu"), build_fmu(tmp / "Three.fmu", fmi=3)
        master2, master3 = CMaster(two, tmp / "m2"), CMaster3(three, tmp / "m3")
        for n_modes in MODES:
            for host, master in (("FMI 2.0, C master", master2), ("FMI 3.0, C master", master3)):
                runs = [master.bench(duration, dt, n_modes)["run"] for _ in range(REPEATS)]
                rows.append((n_modes, host, min(runs, key=lambda times: times[1])))
            rows.append((n_modes, "FMI 2.0, fmpy FMU2Slave", best(fmpy_run, two, duration, dt, n_modes)))
            rows.append((n_modes, "FMI 3.0, fmpy FMU3Slave", best(fmpy3_run, three, duration, dt, n_modes)))
        internal = default_values()["solver.internal_step"]
        longest = 0.999 * MAX_STEPS_PER_CALL * internal  # s: just inside the limit
        calls = {n: master2.bench(longest, longest, n)["instantiate"] for n in (1, 5)}
    lines = [
        "## FMU FMI 3.0: the native FMU as FMI 2.0 and FMI 3.0, and the longest call",
        "",
        f"Command: `.venv/bin/python benchmarks/bench_fmu.py --fmi3 --repeats {REPEATS}` "
        f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores, shared machine: load average "
        f"{load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at the end).",
        "",
        f"experiment-h45, 2 N at 350 Hz as F_d each step, the seven real outputs read each step, "
        f"{duration:g} s at {rate / 1e3:g} kHz ({round(duration * rate)} doSteps), the run with the least CPU "
        f"time of {REPEATS}.",
        "",
        "| modes | host | CPU (ms) | wall (ms) | CPU per doStep (us) |",
        "|---:|---|---:|---:|---:|",
    ]
    for n_modes, host, (wall, cpu) in rows:
        lines.append(f"| {n_modes} | {host} | {cpu * 1e3:.1f} | {wall * 1e3:.1f} | "
                     f"{cpu / round(duration * rate) * 1e6:.2f} |")
    lines += [
        "",
        f"The longest doStep accepted without a stop time ({MAX_STEPS_PER_CALL:.0e} internal steps, "
        f"{longest:.3g} s of model time), one call from rest in the FMI 2.0 C master, wall time with "
        f"instantiation: {calls[1]:.2f} s with one mode, {calls[5]:.2f} s with five. A longer step is refused at "
        "once (tests/c_master/fmi2_hostile.c, fmi3_master.c).",
        "",
    ]
    return "\n".join(lines)


INSTANTIATE = """
import json, sys, time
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


def instantiation(path: Path, cold_cache: bool) -> list[list[float]]:
    """[first, second instance] seconds from instantiate to the end of the first doStep, in two
    fresh processes (with an empty numba cache shared by the two when ``cold_cache``)."""
    with tempfile.TemporaryDirectory(prefix="numba_cache_") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache) if cold_cache else dict(os.environ)
        runs = []
        for _ in range(2):
            done = subprocess.run([sys.executable, "-c", INSTANTIATE, str(path)], env=env, capture_output=True,
                                  text=True, timeout=600, check=True)
            runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    return runs


def best(function, *args) -> tuple[float, float]:
    """(wall, CPU) of the run with the least CPU time of REPEATS."""
    return min((function(*args) for _ in range(REPEATS)), key=lambda times: times[1])


def main() -> int:
    global REPEATS
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=0.2, help="simulated time per run (s)")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each row; the least CPU time is kept")
    parser.add_argument("--write", type=Path, help="write the Markdown section to this file")
    parser.add_argument("--fmi3", action="store_true", help="only the FMI 2.0 / FMI 3.0 comparison and the longest call")
    parser.add_argument("--write-fmi3", type=Path, help="with --fmi3: write that section to this file")
    args = parser.parse_args()
    if args.fmi3:
        text = fmi3_section(args.repeats)
        print(text)
        if args.write_fmi3 is not None:
            args.write_fmi3.write_text(text)
        return 0
    REPEATS = args.repeats
    duration = args.duration
    load_before = os.getloadavg()[0]
    rows = []  # (modes, rate, host, wall)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        native = build_fmu(tmp / "Native.fmu")
        python = build_fmu(tmp / "Python.fmu", runtime="python")
        master = CMaster(native, tmp / "master")
        floors = {n: best(solver_single, duration, n) for n in MODES}
        best_calls = {n: solver_run_call_best(1.0 / RATES[-1], n) for n in MODES}
        master_instantiate = []
        for n_modes in MODES:
            for rate in RATES:
                dt = 1.0 / rate
                rows.append((n_modes, rate, "solver alone, one run per step", best(solver_per_step, duration, dt,
                                                                                   n_modes)))
                rows.append((n_modes, rate, RUN_CALLS, best(solver_run_calls, duration, dt, n_modes)))
                rows.append((n_modes, rate, "native FMU, fmpy", best(fmpy_run, native, duration, dt, n_modes)))
                rows.append((n_modes, rate, "native FMU, fmpy (arrays made once)",
                             best(fmpy_lean_run, native, duration, dt, n_modes)))
                rows.append((n_modes, rate, "pythonfmu FMU, fmpy", best(fmpy_run, python, duration, dt, n_modes)))
                rows.append((n_modes, rate, "native FMU, libcosim", best(libcosim_run, native, duration, dt,
                                                                         n_modes)))
                if n_modes == 1:
                    rows.append((n_modes, rate, "pythonfmu FMU, libcosim",
                                 best(libcosim_run, python, duration, dt, n_modes)))
                runs = [master.bench(duration, dt, n_modes) for _ in range(REPEATS)]
                rows.append((n_modes, rate, "native FMU, C master", min((r["run"] for r in runs),
                                                                        key=lambda times: times[1])))
                master_instantiate += [r["instantiate"] for r in runs if n_modes == 1]
        native_fresh = instantiation(native, cold_cache=False)
        python_cold = instantiation(python, cold_cache=True)
        python_warm = instantiation(python, cold_cache=False)

    def cpu(n_modes, rate, host):
        return next(r[3][1] for r in rows if r[:3] == (n_modes, rate, host))

    lines = [
        "## FMU (issues 5, 11): native FMU, pythonfmu FMU and the solver alone",
        "",
        f"Command: `.venv/bin/python benchmarks/bench_fmu.py --duration {duration:g} --repeats {REPEATS}` "
        f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores, shared machine: load average "
        f"{load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at the end), all rows in one run.",
        "",
        f"experiment-h45, 2 N at 350 Hz as F_d set by the master each step (the seven real outputs read "
        f"each step), {duration:g} s simulated, the run with the least CPU time of {REPEATS}. "
        "The machine is shared: the real-time factor is given from the process's CPU time (what an "
        "idle machine's wall time would be) and from the wall time. Solver alone, one run over the whole "
        f"span (the floor): {floors[1][1] * 1e3:.1f} ms CPU with one mode (real-time factor "
        f"{duration / floors[1][1]:.1f}), {floors[3][1] * 1e3:.1f} ms with three ({duration / floors[3][1]:.1f}).",
        "",
        "| modes | comm. rate | host | doSteps | CPU (ms) | wall (ms) | real-time factor (CPU) | (wall) "
        "| CPU / solver floor |",
        "|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for n_modes, rate, host, (w, c) in rows:
        lines.append(f"| {n_modes} | {rate / 1000:g} kHz | {host} | {round(duration * rate)} | {c * 1e3:.1f} | "
                     f"{w * 1e3:.1f} | {duration / c:.2f} | {duration / w:.2f} | {c / floors[n_modes][1]:.2f} |")
    inst_master = min(master_instantiate)
    lines += [
        "",
        "Real-time factor > 1 is faster than real time. 'fmpy' is FMU2Slave's setReal, doStep and getReal "
        "(each builds its ctypes arrays and checks the status in Python); 'arrays made once' is `FmuHost.stepper` "
        "(fmpy's ctypes functions with arrays built before the loop; the rig's FMU plant steps this way). The difference between a native fmpy row and "
        "the C master row is the Python host's own cost per step. The pythonfmu FMU's 'solver alone, one run per step' "
        "row is what it does inside (one `Solver.run` per doStep); the native FMU runs the same algorithm in C "
        "(tests/test_native_model.py holds it to the solver).",
        "",
        "Instantiation to the end of the first doStep (one mode):",
        "",
        "| FMU, host | first instance (ms) | second in the same process (ms) |",
        "|---|---:|---:|",
        f"| native, C master (best of {REPEATS}) | {inst_master * 1e3:.1f} | |",
        f"| native, fmpy in a fresh process | {native_fresh[1][0] * 1e3:.1f} | {native_fresh[1][1] * 1e3:.1f} |",
        f"| pythonfmu, fresh process, empty numba cache | {python_cold[0][0] * 1e3:.0f} | "
        f"{python_cold[0][1] * 1e3:.1f} |",
        f"| pythonfmu, fresh process, warm numba cache | {python_warm[1][0] * 1e3:.0f} | "
        f"{python_warm[1][1] * 1e3:.1f} |",
        "",
        "Targets (issue 11; 20 kHz; from CPU times):",
        "",
        "| target | measured | met |",
        "|---|---:|---|",
    ]
    fast = 20_000.0
    rtf_fmpy = duration / cpu(1, fast, "native FMU, fmpy")
    speedup = cpu(1, fast, "pythonfmu FMU, fmpy") / cpu(1, fast, "native FMU, fmpy")
    master_ratio = cpu(1, fast, "native FMU, C master") / floors[1][1]
    rtf_modes = duration / cpu(3, fast, "native FMU, fmpy")
    for text, value, ok in (
            ("one mode, real-time factor in fmpy >= 15", f"{rtf_fmpy:.1f}", rtf_fmpy >= 15),
            ("one mode, native >= 25 x the pythonfmu FMU in fmpy", f"{speedup:.1f} x", speedup >= 25),
            ("one mode, C master within 1.5 x of the solver's own run", f"{master_ratio:.2f} x", master_ratio <= 1.5),
            ("instantiation under 20 ms (C master)", f"{inst_master * 1e3:.1f} ms", inst_master < 0.02),
            ("three modes, real-time factor in fmpy >= 3", f"{rtf_modes:.1f}", rtf_modes >= 3)):
        lines.append(f"| {text} | {value} | {'yes' if ok else 'no'} |")
    n_fast = round(duration * fast)
    internal = FmuComputation.from_values(default_values({"modes": 1})).solver.segment_steps(1.0 / fast)[0]
    run_us = {n: cpu(n, fast, RUN_CALLS) / n_fast * 1e6 for n in MODES}
    best_us = {n: best_calls[n] * 1e6 for n in MODES}
    per_step = {host: cpu(1, fast, host) / n_fast * 1e6 for host in
                ("native FMU, C master", "native FMU, fmpy", "native FMU, fmpy (arrays made once)",
                 "pythonfmu FMU, fmpy")}
    lines += [
        "",
        "Where a 20 kHz step of one mode goes (CPU per doStep): the native FMU itself (C master) "
        f"{per_step['native FMU, C master']:.1f} us; fmpy's FMU2Slave loop adds "
        f"{per_step['native FMU, fmpy'] - per_step['native FMU, C master']:.1f} us (with arrays made once "
        f"{per_step['native FMU, fmpy (arrays made once)'] - per_step['native FMU, C master']:.1f} us) of "
        f"Python and ctypes; the pythonfmu FMU costs {per_step['pythonfmu FMU, fmpy']:.0f} us. A real-time "
        f"factor of 15 at 20 kHz leaves {1e6 / fast / 15:.1f} us a step for host and FMU together.",
        "",
        f"`Solver.run` per call at 20 kHz ({internal} internal steps a call; issue 17 target: under 10 us for "
        f"a segment of 20 steps, CPU time): {run_us[1]:.1f} us with one mode, {run_us[3]:.1f} us with three "
        f"(the '{RUN_CALLS}' rows: the whole run's mean; the 'solver alone, one run per step' rows add the "
        f"seven outputs' projection the FMU makes after each step); {best_us[1]:.1f} us and {best_us[3]:.1f} us "
        "in the best of 40 batches of 200 calls (the same calls, least disturbed by the shared machine).",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if args.write is not None:
        args.write.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
