"""Run a granbeam command the way a hostile-input test needs: in a child process under an
address-space limit and a time limit, with its exit status, stderr and peak resident memory.

The limit (``resource.setrlimit(RLIMIT_AS)``) turns a command that would allocate without
bound into a MemoryError (an "internal error" line, which the tests refuse) instead of a
machine out of memory; the peak RSS (``os.wait4``'s ``ru_maxrss``) is what the command
actually held.
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

GRANBEAM = [sys.executable, "-m", "granbeam"]
# Address space a command may reserve: numba and llvmlite reserve virtual memory they never
# touch; `granbeam analyze` of a 0.5-s log runs under this limit at about 0.22 GB resident,
# and a bomb that inflates gigabytes cannot run under it.
ADDRESS_SPACE_LIMIT = 2 * 2**30
MAX_LINE = 600  # characters of the one error line (cli_options.MAX_ERROR_CHARACTERS)


@dataclass(frozen=True)
class Outcome:
    status: int  # the exit status, or -signal
    stdout: str
    stderr: str
    peak_rss: int  # bytes
    wall_s: float


def run_bounded(args: list[str], cwd: str | Path, *, limit: int = ADDRESS_SPACE_LIMIT,
                timeout: float = 120.0, env: dict | None = None) -> Outcome:
    """``granbeam ARGS`` in a child under ``limit`` bytes of address space; killed after ``timeout`` s."""
    def limits() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))

    out_path = Path(cwd) / f".outcome-{os.getpid()}-{time.monotonic_ns()}"
    began = time.monotonic()
    with open(f"{out_path}.out", "w+") as out, open(f"{out_path}.err", "w+") as err:
        child = subprocess.Popen(GRANBEAM + list(args), cwd=cwd, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                                 preexec_fn=limits, env={**os.environ, **(env or {})})
        deadline = began + timeout
        while True:
            pid, status, usage = os.wait4(child.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() > deadline:
                child.send_signal(signal.SIGKILL)
                pid, status, usage = os.wait4(child.pid, 0)
                break
            time.sleep(0.02)
        child.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    os.unlink(f"{out_path}.out")
    os.unlink(f"{out_path}.err")
    return Outcome(child.returncode, stdout, stderr, usage.ru_maxrss * 1024, time.monotonic() - began)


def assert_refused(outcome: Outcome, *needles: str, status: int = 2) -> str:
    """Exit ``status``, one line of at most MAX_LINE characters naming each needle, no
    traceback, no internal error. Returns the line."""
    lines = outcome.stderr.strip().splitlines()
    assert outcome.status == status, (outcome.status, outcome.stderr[-2000:])
    assert len(lines) == 1, outcome.stderr[-2000:]
    line = lines[0]
    assert len(line) <= MAX_LINE, len(line)
    assert "Traceback" not in outcome.stderr and "internal error" not in line, line
    for needle in needles:
        assert needle in line, (needle, line)
    return line
