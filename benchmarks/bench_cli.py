"""Start-up of the command line: wall time of whole processes, as a user waits for them.

    PYTHONPATH=$PWD python benchmarks/bench_cli.py [--repeat 7]

Each command runs ``--repeat`` times in a fresh ``python -m analysis.cli`` process
(hyperfine's method, by hand: ``time.perf_counter`` around ``subprocess.run``) after
one warm-up run (numba's cache and the OS file cache warm); the rounds go through
all commands in turn, so a change of the machine's load touches every row alike. The
table gives the median and fastest wall time and the median CPU time (user + system
of the child: what the wall time is on an idle core). Floors measured in the same
run: an empty Python, and the imports a numerical subcommand cannot avoid.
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
CLI = [PY, "-m", "analysis.cli"]
TARGETS = {"granbeam --help": 0.3, "any --help": 0.3, "granbeam melnikov": 0.4, "granbeam simulate": 0.6}

COMMANDS = [
    ("python -c pass (floor)", [PY, "-c", "pass"], None),
    ("python -c 'import numpy' (floor)", [PY, "-c", "import numpy"], None),
    ("python -c 'import numba' (floor)", [PY, "-c", "import numba"], None),
    ("python -c 'import scipy.special' (floor of melnikov)", [PY, "-c", "import scipy.special"], None),
    ("python -c 'import scipy.fft'", [PY, "-c", "import scipy.fft"], None),
    ("python -c 'import fmu_model.solver'", [PY, "-c", "import fmu_model.solver"], None),
    ("python -c 'import analysis.melnikov'", [PY, "-c", "import analysis.melnikov"], None),
    ("granbeam --help", CLI + ["--help"], "granbeam --help"),
    ("granbeam --version", CLI + ["--version"], "any --help"),
] + [(f"granbeam {name} --help", CLI + name.split() + ["--help"], "any --help")
     for name in ("simulate", "melnikov", "melnikov-map", "bifurcation", "threshold", "lyapunov", "run",
                  "mcap info", "mcap salvage", "analyze", "fmu build", "fmu check")] + [
    ("granbeam melnikov", CLI + ["melnikov"], "granbeam melnikov"),
    ("granbeam simulate (5e5 steps)", CLI + ["simulate", "--json"], "granbeam simulate"),
]


def run_once(command: list[str]) -> tuple[float, float, str]:
    """(wall s, CPU s of the child, stdout) of one process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, result.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    print(f"load average (1 min) at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          f"repeat {args.repeat}")
    walls = {label: [] for label, _, _ in COMMANDS}
    cpus = {label: [] for label, _, _ in COMMANDS}
    outputs = {}
    for label, command, _ in COMMANDS:
        run_once(command)  # warm-up
    for _ in range(args.repeat):
        for label, command, _ in COMMANDS:
            wall, cpu, out = run_once(command)
            walls[label].append(wall)
            cpus[label].append(cpu)
            outputs[label] = out
    print("| command | wall median (s) | wall fastest (s) | CPU median (s) | target (s) |")
    print("|---|---|---|---|---|")
    for label, command, target in COMMANDS:
        goal = f"<= {TARGETS[target]}" if target else ""
        print(f"| `{label}` | {statistics.median(walls[label]):.3f} | {min(walls[label]):.3f} | "
              f"{statistics.median(cpus[label]):.3f} | {goal} |")
        if command[-1] == "--json":
            report = json.loads(outputs[label])
            print(f"| of which the solver's run ({report['steps']} steps, wall_s) | {report['wall_s']:.3f} | | | |")
    print(f"load average (1 min) at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
