"""Every subcommand over a table of extreme values: exit 0 or 2, one line, never a traceback.

Each case runs ``python -m analysis.cli`` in its own process (a crash, a traceback or a
hang shows as it would to a user), bounded by a timeout. The base arguments of each
subcommand make an accepted run cheap, so values that pass finish quickly; values
that would cost too much must be refused by the command's own budget ("... steps is
more than the limit ..."). The cases run three at a time in one fixture.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # 291 processes: about 2 CPU-minutes

TIMEOUT_S = 120  # a case that runs longer hangs, as far as a user is concerned
NUMBERS = ["nan", "inf", "1e300", "1e-300", "-1", "", "abc"]
COUNTS = ["1e9", "-1", "", "abc", "2.5"]
FEW = ["nan", "1e300", "-1", "abc"]  # options whose accepted runs cost most: the telling values

# subcommand -> (base arguments of a cheap accepted run, {option: values})
TABLE = {
    "simulate": (["simulate", "--t-final", "2", "--step", "0.01"],
                 {"--F1": NUMBERS, "--q": NUMBERS, "--omega": NUMBERS, "--t-final": NUMBERS,
                  "--step": NUMBERS, "--tolerance": NUMBERS}),
    "simulate-physical": (["simulate", "--preset", "experiment-h45", "--t-final", "0.002"],
                          {"--F0": NUMBERS, "--frequency": NUMBERS}),
    "melnikov": (["melnikov"], {"--q": NUMBERS, "--omega": NUMBERS, "--gamma1": NUMBERS}),
    "melnikov-physical": (["melnikov", "--preset", "experiment-h45"],
                          {"--frequency": NUMBERS, "--kN": NUMBERS}),
    "melnikov-map": (["melnikov-map", "--plane", "q-f", "--nf", "3", "--n", "3", "--out", "{tmp}/maps"],
                     {"--f-min": NUMBERS, "--f-max": NUMBERS, "--nf": COUNTS, "--n": COUNTS}),
    "bifurcation": (["bifurcation", "--F1", "0.3", "--hold", "18", "--window", "16", "--samples", "8",
                     "--no-lyapunov", "--ramp-levels", "0"],
                    {"--F1": NUMBERS, "--omega": NUMBERS, "--hold": COUNTS, "--samples": COUNTS,
                     "--ramp-periods": COUNTS, "--step": FEW, "--workers": COUNTS}),
    "threshold": (["threshold", "--start", "0.3", "--stop", "0.31", "--coarse-step", "0.01",
                   "--fine-step", "0.005", "--hold", "18", "--window", "16", "--samples", "8", "--no-lyapunov"],
                  {"--start": FEW, "--stop": FEW, "--coarse-step": FEW, "--fine-step": FEW,
                   "--orders": FEW, "--hold": COUNTS}),
    "lyapunov": (["lyapunov", "--F1", "0.3", "--settle", "0", "--periods", "64", "--from-rest"],
                 {"--F1": NUMBERS, "--omega": FEW, "--settle": COUNTS, "--periods": COUNTS,
                  "--count": COUNTS, "--step": FEW, "--q": FEW}),
    "run": (["run", "--out", "{tmp}/rig.mcap"], {"--duration": ["nan", "inf", "1e300", "-1", "0", "", "abc", "1e9"],
                                               "--foxglove-port": ["0", "70000", "abc", ""]}),
    "analyze": (["analyze", "{tmp}/random.bin"], {"--settle": FEW, "--workers": COUNTS}),
}

# one-off cases: paths a user could pass, and files that are not what they should be
PATHS = [
    ["simulate", "--out", "/proc/x.npz"], ["simulate", "--out", "{tmp}"], ["simulate", "--out", "{tmp}/no/x.csv"],
    ["simulate", "--out", "{tmp}/x.txt"], ["simulate", "--plot", "/proc/x.png"], ["simulate", "--out", ""],
    ["melnikov", "--q-table", "/etc/passwd"], ["melnikov", "--q-table", "/proc/x"], ["melnikov", "--q-table", ""],
    ["melnikov-map", "--out", "/proc/x"],
    ["bifurcation", "--F1", "0.3", "--out", "/proc/x"], ["bifurcation", "--F1", "0.3", "--out", "/etc/passwd"],
    ["bifurcation", "--F1", "0.3:0.2:0.01"], ["bifurcation", "--F1", "0.3:0.4"], ["bifurcation", "--F1", "0:1e9:1e-9"],
    ["bifurcation", "--F1", "0.3", "--from-rest", "--scheduler", "tcp://127.0.0.1:1"],
    ["bifurcation", "--F1", "0.3", "--from-rest", "--scheduler", "nonsense"],
    ["threshold", "--out", "/proc/x"], ["threshold", "--orders", ","], ["threshold", "--scheduler", "tcp://127.0.0.1:1"],
    ["lyapunov", "--F1", "0.9", "--settle", "0", "--periods", "64"], ["lyapunov", "--F1", "0.3", "--modes", "2"],
    ["lyapunov", "--F1", "0.3", "--periods", "1000000000"],
    ["run", "{tmp}/missing.toml", "--out", "{tmp}/a.mcap"], ["run", "{tmp}/latin1.toml", "--out", "{tmp}/a.mcap"],
    ["run", "{tmp}", "--out", "{tmp}/a.mcap"], ["run", "--out", "/nonexistent/dir/x.mcap"],
    ["run", "--out", "{tmp}/existing.mcap"], ["run", "--out", "{tmp}/x.txt"], ["run", "--out", "/proc/x.mcap"],
    ["run", "--out", "{tmp}/a.mcap", "--router", "tcp/127.0.0.1:1"], ["run", "--out", "{tmp}/a.mcap", "--router", "x"],
    ["mcap", "info", "{tmp}/empty.mcap"], ["mcap", "info", "{tmp}/eight.mcap"], ["mcap", "info", "{tmp}/random.bin"],
    ["mcap", "info", "{tmp}/missing.mcap"], ["mcap", "info", "{tmp}"], ["mcap", "info", "{tmp}/magic.mcap"],
    ["mcap", "salvage", "{tmp}/missing.mcap", "{tmp}/out.mcap"],
    ["mcap", "salvage", "{tmp}/existing.mcap", "{tmp}/existing.mcap"],
    ["mcap", "salvage", "{tmp}/existing.mcap", "/proc/x.mcap"],
    ["analyze", "{tmp}/empty.mcap"], ["analyze", "{tmp}/missing.mcap"], ["analyze", "{tmp}"],
    ["analyze", "{tmp}/random.bin", "--report", "/proc/x"],
    ["fmu", "check", "{tmp}/random.bin"], ["fmu", "check", "{tmp}/empty.mcap"], ["fmu", "check", "{tmp}/missing.fmu"],
    ["fmu", "check", "{tmp}/text.zip"], ["fmu", "build", "--out", "/proc/x.fmu"],
    ["fmu", "build", "--set", "nonsense=1"], ["fmu", "build", "--set", "source.F0=abc"], ["fmu", "build", "--set", "x"],
    ["nonsense"], [], ["simulate", "--nonsense"], ["mcap"], ["fmu"],
]


def _cases() -> list[list[str]]:
    cases = []
    for base, options in TABLE.values():
        for option, values in options.items():
            for value in values:
                cases.append(base + [f"{option}={value}"])
    return cases + PATHS


CASES = _cases()


def _files(tmp: Path) -> None:
    (tmp / "empty.mcap").write_bytes(b"")
    (tmp / "eight.mcap").write_bytes(b"\x89MCAP0\r\n")
    (tmp / "magic.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4 + b"\x89MCAP0\r\n")
    (tmp / "random.bin").write_bytes(os.urandom(4096))
    (tmp / "existing.mcap").write_bytes(b"\x89MCAP0\r\n")
    (tmp / "latin1.toml").write_bytes("name = 'd\xe9j\xe0'\n".encode("latin-1"))
    with zipfile.ZipFile(tmp / "text.zip", "w") as archive:
        archive.writestr("readme.txt", "not an FMU")


def _run(argv: list[str], tmp: Path) -> subprocess.CompletedProcess:
    argv = [a.replace("{tmp}", str(tmp)) for a in argv]
    env = dict(os.environ, GRANBEAM_DEBUG="0", COLUMNS="200")
    try:
        return subprocess.run([sys.executable, "-m", "analysis.cli", *argv], capture_output=True, text=True,
                              timeout=TIMEOUT_S, cwd=tmp, env=env, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return subprocess.CompletedProcess(argv, "timeout", "", f"no answer within {TIMEOUT_S} s")


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("extremes")
    _files(tmp)
    with ThreadPoolExecutor(max_workers=3) as pool:
        results = list(pool.map(lambda argv: _run(argv, tmp), CASES))
    return {" ".join(argv): result for argv, result in zip(CASES, results)}


@pytest.mark.parametrize("argv", CASES, ids=[" ".join(c) or "(no arguments)" for c in CASES])
def test_exit_0_or_2_with_one_line_never_a_traceback(argv, outcomes):
    result = outcomes[" ".join(argv)]
    assert result.returncode in (0, 2), (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr
    lines = result.stderr.splitlines()
    if result.returncode == 2:
        assert len(lines) == 1, result.stderr
        assert lines[0].startswith("granbeam") and ": error: " in lines[0]
        assert "None" not in lines[0]
    else:
        assert all(": warning: " in line for line in lines), result.stderr
