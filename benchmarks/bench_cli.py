"""Start-up of the command line: wall time of whole processes, as a user waits for them.

    PYTHONPATH=$PWD python benchmarks/bench_cli.py [--repeat 7]

Each command runs ``--repeat`` times in a fresh ``python -m analysis.cli`` process
(hyperfine's method, by hand: ``time.perf_counter`` around ``subprocess.run``) after
one warm-up run (numba's cache and the OS file cache warm); the table gives the
median and the fastest. Floors measured in the same run: an empty Python, and the
imports a numerical subcommand cannot avoid (numpy; numba for the solver).
"""

from __future__ import annotations

import argparse
import json
import os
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
    ("python -c 'import fmu_model.solver'", [PY, "-c", "import fmu_model.solver"], None),
    ("granbeam --help", CLI + ["--help"], "granbeam --help"),
    ("granbeam --version", CLI + ["--version"], "any --help"),
] + [(f"granbeam {name} --help", CLI + name.split() + ["--help"], "any --help")
     for name in ("simulate", "melnikov", "melnikov-map", "bifurcation", "threshold", "lyapunov", "run",
                  "mcap info", "mcap salvage", "analyze", "fmu build", "fmu check")] + [
    ("granbeam melnikov", CLI + ["melnikov"], "granbeam melnikov"),
    ("granbeam simulate (5e5 steps)", CLI + ["simulate", "--json"], "granbeam simulate"),
]


def measure(command: list[str], repeat: int) -> tuple[list[float], str]:
    subprocess.run(command, capture_output=True, check=True)  # warm-up
    times, out = [], ""
    for _ in range(repeat):
        start = time.perf_counter()
        result = subprocess.run(command, capture_output=True, text=True, check=True)
        times.append(time.perf_counter() - start)
        out = result.stdout
    return times, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    load = os.getloadavg()[0]
    print(f"load average (1 min) at start: {load:.1f} on {os.cpu_count()} cores; repeat {args.repeat}")
    print(f"| command | median (s) | fastest (s) | target (s) |")
    print(f"|---|---|---|---|")
    for label, command, target in COMMANDS:
        times, out = measure(command, args.repeat)
        goal = f"<= {TARGETS[target]}" if target else ""
        print(f"| `{label}` | {statistics.median(times):.3f} | {min(times):.3f} | {goal} |")
        if command[-1] == "--json":
            report = json.loads(out)
            print(f"|   of which the solver's run (wall_s, {report['steps']} steps) | {report['wall_s']:.3f} | | |")
    print(f"load average (1 min) at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
