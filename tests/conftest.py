"""Fixtures shared by several test files."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def default_fmu(tmp_path_factory):
    """runtime ('native' or 'python') -> the FMU ``granbeam fmu build`` makes with the default
    values, built once a session (every test that takes it only reads the file)."""
    from fmu_model.fmu import build_fmu

    built = {}

    def get(runtime: str = "native"):
        if runtime not in built:
            built[runtime] = build_fmu(tmp_path_factory.mktemp(f"fmu_{runtime}") / "GranularBeam.fmu",
                                       runtime=runtime)
        return built[runtime]

    return get
