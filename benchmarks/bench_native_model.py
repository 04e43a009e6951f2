"""Cost of the native beam model (fmu_model/fmu/native/beam_*.c) against the Python solver.

Side by side in one run, on the same signal (the experiment-h45 beam driven by its sine
source, F0 = 5 N at 350 Hz, from rest):

- the C model stepped from C, one ``gb_do_step`` per communication step (a timing driver
  compiled here with the system compiler, -O2), at 20 kHz and 1 kHz communication;
- the Python solver's own run: one ``Solver.run`` over the whole duration (the numba kernel);
- the Python solver with one ``Solver.run`` per communication step (what the pythonfmu FMU does);
- ``gb_initialize`` (the sum-of-exponentials memory built from the parameters).

Process CPU time (the machine is shared: wall time there measures the neighbours), best of
five rounds, each round running every row once (the C model and the solver alternate).
Run: ``PYTHONPATH=$PWD python benchmarks/bench_native_model.py``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from granbeam.fmu_model.fmu.interface import start_values  # noqa: E402
from granbeam.fmu_model.fmu.fmu_computation import NO_RECORDING, FmuComputation  # noqa: E402

NATIVE = ROOT / "fmu_model" / "fmu" / "native"
FORCE = 5.0  # N, source.F0
ROUNDS = 5
DURATION = {1: 1.0, 3: 0.2}  # s of beam time per measurement

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "beam_model.h"

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

int main(int argc, char **argv)
{
    int modes = atoi(argv[1]), repeats = atoi(argv[5]);
    double dt = atof(argv[2]), duration = atof(argv[3]), force = atof(argv[4]);
    double run = 1e300, init = 1e300;
    for (int r = 0; r < repeats; ++r) {
        gb_model *m = gb_create(NULL, NULL);
        gb_set_integer(m, GB_VR_MODES, modes);
        gb_set_real(m, GB_VR_SOURCE_F0, force);
        double t0 = now();
        if (gb_initialize(m) != GB_OK) return 1;
        double t1 = now();
        long n = (long)(duration / dt + 0.5);
        double t = 0.0;
        for (long k = 0; k < n; ++k, t += dt)
            if (gb_do_step(m, t, dt) != GB_OK) return 2;
        double t2 = now();
        if (t1 - t0 < init) init = t1 - t0;
        if (t2 - t1 < run) run = t2 - t1;
        gb_free(m);
    }
    printf("%.6f %.6f\n", run, init);
    return 0;
}
"""


def build_driver(folder: Path) -> Path:
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        raise SystemExit("bench_native_model: no C compiler (cc or gcc) on PATH")
    source = folder / "driver.c"
    source.write_text(DRIVER)
    binary = folder / "driver"
    subprocess.run([compiler, "-std=c99", "-O2", f"-I{NATIVE}", "-o", str(binary), str(source),
                    *map(str, sorted(NATIVE.glob("beam_*.c"))), "-lm"], check=True)
    return binary


def c_model(binary: Path, modes: int, dt: float, duration: float) -> tuple[float, float]:
    out = subprocess.run([str(binary), str(modes), repr(dt), repr(duration), repr(FORCE), "1"],
                         check=True, capture_output=True, text=True).stdout.split()
    return float(out[0]), float(out[1])


def python_model(modes: int) -> tuple[FmuComputation, object]:
    values = {**start_values(), "modes": modes, "source.F0": FORCE}
    model = FmuComputation.from_values(values)
    return model, model.drive(FORCE, values["source.frequency"])


def solver_one_run(modes: int, duration: float) -> float:
    model, drive = python_model(modes)
    solver = model.solver
    start = time.process_time()
    solver.run(solver.initial_state(), duration, drive=drive, record_every=NO_RECORDING)
    return time.process_time() - start


def solver_per_step(modes: int, duration: float, dt: float) -> float:
    model, drive = python_model(modes)
    solver = model.solver
    state = solver.initial_state()
    start = time.process_time()
    for _ in range(round(duration / dt)):
        state = solver.run(state, dt, drive=drive, record_every=NO_RECORDING).state
    return time.process_time() - start


def main() -> int:
    configs = [(modes, rate) for modes in (1, 3) for rate in (20000.0, 1000.0)]
    best: dict[tuple, list[float]] = {c: [float("inf")] * 4 for c in configs}
    with tempfile.TemporaryDirectory() as tmp:
        binary = build_driver(Path(tmp))
        for modes in (1, 3):
            solver_one_run(modes, 0.01)  # numba's kernels loaded from the cache
        for _ in range(ROUNDS):
            for modes, rate in configs:
                duration, dt = DURATION[modes], 1.0 / rate
                native, init = c_model(binary, modes, dt, duration)
                measured = (native, solver_one_run(modes, duration), solver_per_step(modes, duration, dt), init)
                best[modes, rate] = [min(a, b) for a, b in zip(best[modes, rate], measured)]
    rows = [(modes, rate, DURATION[modes], *best[modes, rate]) for modes, rate in configs]
    print("CPU time, best of", ROUNDS, "rounds")
    print("| modes | communication | beam time | C model, C loop | solver, one run | C / one run "
          "| solver, one run per step | gb_initialize |")
    print("|---|---|---|---|---|---|---|---|")
    for modes, rate, duration, native, one_run, per_step, init in rows:
        print(f"| {modes} | {rate / 1000:g} kHz | {duration:g} s | {native * 1e3:.1f} ms "
              f"({duration / native:.1f} x real time) | {one_run * 1e3:.1f} ms | {native / one_run:.2f} "
              f"| {per_step * 1e3:.0f} ms | {init * 1e3:.1f} ms |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
