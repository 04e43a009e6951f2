"""One import root: granbeam installs as ``granbeam`` alone, and a user's own ``analysis`` or
``fmu_model`` package lives beside it without either shadowing the other."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("fmu_model", "analysis", "shaker_bridge")


def test_the_package_list_is_every_folder_under_the_root():
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {"granbeam"} | {
        "granbeam." + ".".join(init.parent.relative_to(ROOT).parts)
        for part in PARTS for init in (ROOT / part).rglob("__init__.py")}
    assert set(setuptools["packages"]) == folders
    assert setuptools["package-dir"] == {"granbeam": "granbeam", **{f"granbeam.{p}": p for p in PARTS}}


@pytest.mark.integration
def test_the_wheel_has_granbeam_alone_at_top_level(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                    "-w", str(tmp_path), str(ROOT)], check=True, timeout=300, capture_output=True)
    wheel, = tmp_path.glob("granbeam-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {name.split("/")[0] for name in names if not name.split("/")[0].endswith((".dist-info", ".data"))}
    assert tops == {"granbeam"}
    for expected in ("granbeam/__init__.py", "granbeam/__main__.py", "granbeam/fmu_model/solver.py",
                     "granbeam/fmu_model/fmu/native/fmi2_cosimulation.c", "granbeam/shaker_bridge/default_scene.toml",
                     "granbeam/shaker_bridge/rig_log/schemas/granbeam_rig.desc", "granbeam/analysis/cli.py"):
        assert expected in names
    assert not any(name.startswith("granbeam/tests") or "__pycache__" in name for name in names)


def test_a_users_own_analysis_and_fmu_model_packages_are_not_shadowed(tmp_path):
    for name in ("analysis", "fmu_model"):
        package = tmp_path / name
        package.mkdir()
        (package / "__init__.py").write_text(f"OWNER = 'user {name}'\n")
    probe = (
        "import analysis, fmu_model\n"
        "import granbeam, granbeam.analysis.melnikov, granbeam.fmu_model.solver\n"
        "print(analysis.OWNER, fmu_model.OWNER)\n"
        "print(granbeam.analysis.melnikov.__name__, granbeam.Solver.__module__)\n"
        "try:\n"
        "    import analysis.melnikov\n"
        "except ModuleNotFoundError:\n"
        "    print('no analysis.melnikov')\n"
        "else:\n"
        "    print('granbeam leaked into the user package:', analysis.melnikov.__file__)\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split("\n")[:3] == [
        "user analysis user fmu_model", "granbeam.analysis.melnikov granbeam.fmu_model.solver",
        "no analysis.melnikov"]


def test_python_dash_m_granbeam_is_the_command_line():
    from granbeam import __version__

    result = subprocess.run([sys.executable, "-m", "granbeam", "--version"], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == f"granbeam {__version__}"
