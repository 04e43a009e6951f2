"""Start-up of the command line: wall time of whole processes, as a user waits for them.

    PYTHONPATH=$PWD python benchmarks/bench_cli.py [--repeat 7] [--against OTHER_CHECKOUT]

Each command runs ``--repeat`` times in a fresh ``python -m granbeam.analysis.cli`` process
(hyperfine's method, by hand: ``time.perf_counter`` around ``subprocess.run``) after
one warm-up run (numba's cache and the OS file cache warm); the rounds go through
all commands in turn, so a change of the machine's load touches every row alike. The
table gives the median and fastest wall time and the median CPU time (user + system
of the child: what the wall time is on an idle core). Floors measured in the same
run: an empty Python, and the imports a numerical subcommand cannot avoid. With --against,
the melnikov and simulate rows of another checkout (its directory as cwd and PYTHONPATH) run
in the same rounds. A second table splits `granbeam simulate` into its phases, timed inside
one process a round (the same calls in the same order as the command).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

PY = sys.executable
CLI = [PY, "-m", "granbeam.analysis.cli"]
TARGETS = {"granbeam --help": 0.3, "any --help": 0.3, "granbeam melnikov": 0.4, "granbeam simulate": 0.6}
AGAINST = ("granbeam melnikov", "granbeam simulate")  # the rows --against repeats with the other checkout

COMMANDS = [
    ("python -c pass (floor)", [PY, "-c", "pass"], None),
    ("python -c 'import numpy' (floor)", [PY, "-c", "import numpy"], None),
    ("python -c 'import numba' (floor)", [PY, "-c", "import numba"], None),
    ("python -c 'import scipy.special' (floor of melnikov)", [PY, "-c", "import scipy.special"], None),
    ("python -c 'import scipy.fft'", [PY, "-c", "import scipy.fft"], None),
    ("python -c 'import granbeam.fmu_model.solver'", [PY, "-c", "import granbeam.fmu_model.solver"], None),
    ("python -c 'import granbeam.analysis.melnikov'", [PY, "-c", "import granbeam.analysis.melnikov"], None),
    ("granbeam --help", CLI + ["--help"], "granbeam --help"),
    ("granbeam --version", CLI + ["--version"], "any --help"),
] + [(f"granbeam {name} --help", CLI + name.split() + ["--help"], "any --help")
     for name in ("simulate", "melnikov", "melnikov-map", "bifurcation", "threshold", "lyapunov", "run",
                  "mcap info", "mcap salvage", "analyze", "fmu build", "fmu check")] + [
    ("granbeam melnikov", CLI + ["melnikov"], "granbeam melnikov"),
    ("granbeam simulate (5e5 steps)", CLI + ["simulate", "--json"], "granbeam simulate"),
]


# `granbeam simulate` phase by phase in one child process, the same calls in the same order as
# the command; each phase prints (name, wall s, CPU s of this process)
BREAKDOWN = r"""
import json, sys, time
marks = [("start", time.perf_counter(), time.process_time())]
def mark(name):
    marks.append((name, time.perf_counter(), time.process_time()))
from granbeam.analysis.cli import build_parser
args = build_parser("simulate").parse_args(["simulate", "--json"])
mark("CLI: parse the options (argparse, granbeam.fmu_model.cli_options)")
import numpy
mark("import numpy")
import numba
mark("import numba")
from granbeam.fmu_model.lazy import load_numba_target_without_extras
load_numba_target_without_extras()
mark("numba's array-math lowering, without scipy.linalg and cffi")
from granbeam.fmu_model import cli_options as opt
from granbeam.fmu_model.memory import MemoryMethod
from granbeam.fmu_model.solver import Solver, SolverOptions
preset = opt.preset_from_args(args)
drive = opt.drive_from_args(preset, args)
mark("import the solver and kernels (creates the dispatchers)")
solver = Solver(preset.oscillator, SolverOptions(step=preset.step, memory=MemoryMethod.FAST))
mark("build the solver (sum-of-exponentials memory kernel)")
from numba.core.registry import cpu_target
cpu_target.target_context.refresh()
mark("numba's CPU target: typing and lowering registries, NRT")
solver.run(solver.initial_state(), 10 * preset.step, drive)
mark("load the 2 cached kernels (10-step run)")
trajectory = solver.run(solver.initial_state(), preset.t_final, drive)
mark(f"the run, {trajectory.steps} steps")
from granbeam.fmu_model.simulate_cli import summary
print(json.dumps(opt.json_ready(summary(trajectory, 0.0, solver))), file=sys.stderr)
mark("summary and JSON output")
import gc
gc.freeze()  # as granbeam.analysis.cli.main does before the process exits
print(json.dumps(marks))
"""


def breakdown(repeat: int) -> None:
    """The phases of `granbeam simulate` (medians over ``repeat`` fresh processes)."""
    command = [PY, "-c", BREAKDOWN]
    run_once(command)  # warm-up
    rows: dict[str, list[tuple[float, float]]] = {}
    totals = []
    for _ in range(repeat):
        # perf_counter is CLOCK_MONOTONIC, one clock for parent and child: the child's first and
        # last marks split off the interpreter's start-up and exit
        start = time.perf_counter()
        wall, cpu, out = run_once(command)
        end = start + wall
        totals.append(wall)
        marks = json.loads(out)
        phases = [("Python start-up to the first line (site, editable-install finder)",
                   marks[0][1] - start, marks[0][2])]
        phases += [(name, w - w0, c - c0) for (name, w, c), (_, w0, c0) in zip(marks[1:], marks)]
        phases.append(("interpreter exit (objects frozen by granbeam.analysis.cli.main)", end - marks[-1][1],
                       cpu - marks[-1][2]))
        for name, w, c in phases:
            rows.setdefault(name, []).append((w, c))
    print()
    print("| `granbeam simulate` (5e5 steps), phase | wall median (s) | CPU median (s) |")
    print("|---|---|---|")
    wall_sum = cpu_sum = 0.0
    for name, values in rows.items():
        wall = statistics.median(v[0] for v in values)
        cpu = statistics.median(v[1] for v in values)
        wall_sum, cpu_sum = wall_sum + wall, cpu_sum + cpu
        print(f"| {name} | {wall:.3f} | {cpu:.3f} |")
    print(f"| sum of the phases | {wall_sum:.3f} | {cpu_sum:.3f} |")
    print(f"| the whole process, median | {statistics.median(totals):.3f} | |")


def run_once(command: list[str], tree: str | None = None) -> tuple[float, float, str]:
    """(wall s, CPU s of the child, stdout) of one process; ``tree``: run another checkout's code."""
    env = None if tree is None else {**os.environ, "PYTHONPATH": tree}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True, check=True, cwd=tree, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, result.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--against", metavar="DIR",
                        help="another checkout (e.g. the previous commit's worktree): its melnikov and simulate "
                        "rows run in the same rounds")
    args = parser.parse_args()
    commands = [(label, command, target, None) for label, command, target in COMMANDS]
    if args.against:
        commands += [(f"{label} [{args.against}]", command, target, args.against)
                     for label, command, target in COMMANDS if target in AGAINST]
    print(f"load average (1 min) at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          f"repeat {args.repeat}")
    walls = {label: [] for label, *_ in commands}
    cpus = {label: [] for label, *_ in commands}
    outputs = {}
    for label, command, _, tree in commands:
        run_once(command, tree)  # warm-up
    for _ in range(args.repeat):
        for label, command, _, tree in commands:
            wall, cpu, out = run_once(command, tree)
            walls[label].append(wall)
            cpus[label].append(cpu)
            outputs[label] = out
    print("| command | wall median (s) | wall fastest (s) | CPU median (s) | target (s) |")
    print("|---|---|---|---|---|")
    for label, command, target, _ in commands:
        goal = f"<= {TARGETS[target]}" if target else ""
        print(f"| `{label}` | {statistics.median(walls[label]):.3f} | {min(walls[label]):.3f} | "
              f"{statistics.median(cpus[label]):.3f} | {goal} |")
        if command[-1] == "--json":
            report = json.loads(outputs[label])
            print(f"| of which the solver's run ({report['steps']} steps, wall_s) | {report['wall_s']:.3f} | | | |")
    breakdown(args.repeat)
    print(f"load average (1 min) at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
