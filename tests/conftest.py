"""Fixtures shared by several test files, and one set-up started ahead of the tests that need it."""

from __future__ import annotations

import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def default_fmu(tmp_path_factory):
    """runtime ('native' or 'python') -> the FMU ``granbeam fmu build`` makes with the default
    values, built once a session (every test that takes it only reads the file)."""
    from granbeam.fmu_model.fmu import build_fmu

    built = {}

    def get(runtime: str = "native"):
        if runtime not in built:
            built[runtime] = build_fmu(tmp_path_factory.mktemp(f"fmu_{runtime}") / "GranularBeam.fmu",
                                       runtime=runtime)
        return built[runtime]

    return get


class _FreshVenv:
    """A virtual environment with fmpy from PyPI (or the pip cache) and nothing of granbeam,
    installed in the background from the first test of the file that needs it: the download
    and install (about 20 s) overlap that file's other tests."""

    def __init__(self) -> None:
        self.folder: Path | None = None
        self.process: subprocess.Popen | None = None

    @property
    def python(self) -> Path:
        return self.folder / "venv" / "bin" / "python"

    def start(self) -> None:
        if self.process is not None:
            return
        self.folder = Path(tempfile.mkdtemp(prefix="granbeam-fresh-venv-"))
        venv, python, me = (shlex.quote(str(p)) for p in (self.folder / "venv", self.python, sys.executable))
        # without ensurepip in the venv: this interpreter's pip installs into it (--python)
        script = f"{me} -m venv --without-pip {venv} && {me} -m pip --python {python} install -q fmpy"
        with open(self.folder / "install.log", "w") as log:
            self.process = subprocess.Popen(["bash", "-c", script], stdout=log,
                                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def wait(self, timeout: float) -> tuple[int, str]:
        """(exit status, the end of the install's output)."""
        self.start()
        try:
            status = self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            status = self.process.wait()
        return status, (self.folder / "install.log").read_text()[-300:]

    def close(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)


def pytest_configure(config):
    config.stash[_VENV] = _FreshVenv()
    config.stash[_NEEDS_VENV] = set()


_VENV = pytest.StashKey[_FreshVenv]()
_NEEDS_VENV = pytest.StashKey[set]()


TIERS = ("slow", "integration")  # marked by hand; every other test is ``unit``


@pytest.hookimpl(tryfirst=True)  # before -m selects on the markers
def pytest_collection_modifyitems(session, config, items):
    for item in items:
        if not any(item.get_closest_marker(tier) for tier in TIERS):
            item.add_marker(pytest.mark.unit)
    config.stash[_NEEDS_VENV] = {item.path for item in items if "fresh_fmpy_venv" in item.fixturenames}


def pytest_runtest_setup(item):
    if item.path in item.config.stash[_NEEDS_VENV]:
        item.config.stash[_VENV].start()


def pytest_unconfigure(config):
    config.stash[_VENV].close()


@pytest.fixture(scope="session")
def fresh_fmpy_venv(request) -> Path:
    """The python of a fresh virtual environment with fmpy and without granbeam."""
    status, output = request.config.stash[_VENV].wait(timeout=900)
    if status != 0:
        pytest.skip(f"fmpy could not be installed in a fresh venv: {output.strip()}")
    return request.config.stash[_VENV].python
