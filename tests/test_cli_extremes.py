"""Every subcommand over a table of extreme values: exit 0 or 2, one line, never a traceback.

Every case runs in this process (``granbeam.analysis.cli.main``, stderr read at the file
descriptor, warnings shown as a fresh interpreter shows them), bounded by a
timeout, and must leave no signal handler, thread, logging handler, working
directory or environment variable behind. A subset runs as a user runs it, in its
own process, three at a time: one case per subcommand, the case that reaches the
rig, and one through the installed ``granbeam`` script. Each of those must give
the same exit status and the same stderr in its process as in this one, so the
in-process run stands for a process's. The base arguments of each subcommand make
an accepted run cheap, so values that pass finish quickly; values that would cost
too much must be refused by the command's own budget ("... steps is more than the
limit ...").
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import sysconfig
import threading
import warnings
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from granbeam.analysis import cli

pytestmark = pytest.mark.slow  # 291 cases in this process, 14 in their own: about half a CPU-minute

TIMEOUT_S = 120  # a case that runs longer hangs, as far as a user is concerned
ENV = {"GRANBEAM_DEBUG": "0", "COLUMNS": "200"}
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


def _key(argv: list[str]) -> str:
    return " ".join(argv) or "(no arguments)"


# in their own process, one case per subcommand: the first option at 1e300 (it passes the parser,
# so the command itself answers) or a file it is given; for run, the rig probing its router; and,
# through the installed script, what a user types first
IN_A_PROCESS = [TABLE[name][0] + [f"{next(iter(TABLE[name][1]))}=1e300"]
                for name in ("simulate", "melnikov", "melnikov-map", "bifurcation", "threshold", "lyapunov",
                             "analyze")]
IN_A_PROCESS += [["run", "--out", "{tmp}/a.mcap", "--router", "tcp/127.0.0.1:1"], ["mcap", "info", "{tmp}/random.bin"],
                 ["mcap", "salvage", "{tmp}/missing.mcap", "{tmp}/out.mcap"], ["fmu", "check", "{tmp}/text.zip"],
                 ["fmu", "build", "--set", "source.F0=abc"], ["nonsense"]]
BY_SCRIPT: list[str] = []  # the script runs this one; python -m granbeam.analysis.cli the others
IN_A_PROCESS.append(BY_SCRIPT)
assert all(argv in CASES for argv in IN_A_PROCESS)


class Outcome(NamedTuple):
    returncode: int | str
    stderr: str


def _files(tmp: Path) -> None:
    (tmp / "empty.mcap").write_bytes(b"")
    (tmp / "eight.mcap").write_bytes(b"\x89MCAP0\r\n")
    (tmp / "magic.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4 + b"\x89MCAP0\r\n")
    (tmp / "random.bin").write_bytes(os.urandom(4096))
    (tmp / "existing.mcap").write_bytes(b"\x89MCAP0\r\n")
    (tmp / "latin1.toml").write_bytes("name = 'd\xe9j\xe0'\n".encode("latin-1"))
    with zipfile.ZipFile(tmp / "text.zip", "w") as archive:
        archive.writestr("readme.txt", "not an FMU")


def _argv(argv: list[str], tmp: Path) -> list[str]:
    return [a.replace("{tmp}", str(tmp)) for a in argv]


def _check(result: Outcome) -> None:
    assert result.returncode in (0, 2), (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr
    lines = result.stderr.splitlines()
    if result.returncode == 2:
        assert len(lines) == 1, result.stderr
        assert lines[0].startswith("granbeam") and ": error: " in lines[0]
        assert "None" not in lines[0]
    else:
        assert all(": warning: " in line for line in lines), result.stderr


@pytest.fixture(scope="module")
def tmp(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("extremes")
    _files(folder)
    return folder


# ----------------------------------------------------------------------------- in this process


class _NoAnswer(BaseException):
    """Raised by the timer in a case that hangs (past ``except Exception`` in the guard)."""


def _no_answer(signum, frame):
    raise _NoAnswer(f"no answer within {TIMEOUT_S} s")


def _show_on_stderr(message, category, filename, lineno, file=None, line=None):
    sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def _process_state() -> dict:
    """What one case could leave behind for the next test in this process."""
    loggers = [logging.getLogger()] + [item for item in logging.Logger.manager.loggerDict.values()
                                        if isinstance(item, logging.Logger)]
    return {"signal handlers": {s.name: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM)},
            "threads": set(threading.enumerate()),
            "logging handlers": {item.name: list(item.handlers) for item in loggers if item.handlers},
            "working directory": os.getcwd(), "environment": dict(os.environ)}


@pytest.fixture
def in_process(tmp, capfd, monkeypatch):
    """argv -> Outcome of ``granbeam argv`` run by ``granbeam.analysis.cli.main`` in this process."""
    monkeypatch.chdir(tmp)
    for name, value in ENV.items():
        monkeypatch.setenv(name, value)

    def run(argv: list[str]) -> Outcome:
        capfd.readouterr()
        before = _process_state()
        previous = signal.signal(signal.SIGALRM, _no_answer)
        try:
            with warnings.catch_warnings(), np.errstate(all="warn", under="ignore"):
                warnings.resetwarnings()  # as python starts: DeprecationWarning only from __main__
                warnings.simplefilter("default")
                for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
                    warnings.simplefilter("ignore", category)
                warnings.filterwarnings("default", category=DeprecationWarning, module="__main__")
                warnings.showwarning = _show_on_stderr
                signal.setitimer(signal.ITIMER_REAL, TIMEOUT_S)
                try:
                    code = cli.main(_argv(argv, tmp))
                except SystemExit as done:
                    code = done.code
                except _NoAnswer as error:
                    code = f"timeout: {error}"
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
        finally:
            signal.signal(signal.SIGALRM, previous)
        stderr = capfd.readouterr().err
        assert _process_state() == before, f"{_key(argv)} left state behind in the process"
        return Outcome(0 if code is None else code, stderr)

    return run


@pytest.mark.parametrize("argv", CASES, ids=[_key(c) for c in CASES])
def test_exit_0_or_2_with_one_line_never_a_traceback(argv, in_process):
    _check(in_process(argv))


# ----------------------------------------------------------------------------- in their own process


def _script() -> Path:
    script = Path(sysconfig.get_path("scripts")) / "granbeam"
    assert script.is_file(), f"{script}: no granbeam script; install the package (pip install -e .)"
    return script


def _run(argv: list[str], tmp: Path) -> Outcome:
    command = [str(_script())] if argv == BY_SCRIPT else [sys.executable, "-m", "granbeam.analysis.cli"]
    try:
        done = subprocess.run(command + _argv(argv, tmp), capture_output=True, text=True, timeout=TIMEOUT_S,
                              cwd=tmp, env=dict(os.environ, **ENV), stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return Outcome("timeout", f"no answer within {TIMEOUT_S} s")
    return Outcome(done.returncode, done.stderr)


@pytest.fixture(scope="module")
def processes(tmp) -> dict[str, Outcome]:
    with ThreadPoolExecutor(max_workers=3) as pool:
        results = list(pool.map(lambda argv: _run(argv, tmp), IN_A_PROCESS))
    return {_key(argv): result for argv, result in zip(IN_A_PROCESS, results)}


@pytest.mark.parametrize("argv", IN_A_PROCESS,
                         ids=[("granbeam " if c == BY_SCRIPT else "") + _key(c) for c in IN_A_PROCESS])
def test_in_its_own_process_the_same_as_in_this_one(argv, processes, in_process):
    result = processes[_key(argv)]
    _check(result)
    assert result == in_process(argv)
