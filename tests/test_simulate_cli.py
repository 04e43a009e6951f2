"""``granbeam simulate`` end to end: the installed console script and the library agree."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from fmu_model import HarmonicDrive, MemoryMethod, Solver, SolverOptions, get_preset
from fmu_model.cli import main


def granbeam(*args):
    executable = shutil.which("granbeam")
    command = [executable] if executable else [sys.executable, "-m", "fmu_model.cli"]
    return subprocess.run(command + list(args), capture_output=True, text=True, timeout=300)


def test_json_summary_and_npz_match_the_library(tmp_path):
    out = tmp_path / "run.npz"
    result = granbeam("simulate", "--preset", "validation", "--q", "1.3", "--F1", "0.3",
                      "--t-final", "50", "--step", "0.01", "--memory", "full", "--out", str(out), "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    for key in ("steps", "wall_s", "escaped", "t_escape", "u_max", "u_final", "v_final"):
        assert key in report
    assert report["steps"] == 5000 and report["escaped"] is False and report["t_escape"] is None
    oscillator = get_preset("validation", 1.3).oscillator
    solver = Solver(oscillator, SolverOptions(step=0.01, memory=MemoryMethod.FULL))
    trajectory = solver.run(solver.initial_state(), 50.0, HarmonicDrive(0.3, 0.8))
    data = np.load(out)
    assert np.array_equal(data["u"], trajectory.displacement)
    assert np.array_equal(data["t"], trajectory.time) and np.array_equal(data["v"], trajectory.velocity)
    assert report["u_final"] == trajectory.displacement[-1]
    assert report["u_max"] == pytest.approx(np.abs(trajectory.displacement).max())


def test_physical_preset_takes_point_force_and_frequency(capsys):
    assert main(["simulate", "--preset", "experiment-h45", "--F0", "1.5", "--frequency", "300",
                 "--t-final", "0.01", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    system = get_preset("experiment-h45").beam_system
    assert report["F1"] == pytest.approx(1.5 * system.drive_factor)
    assert report["omega"] == pytest.approx(2 * np.pi * 300)
    assert 0 < report["u_max"] < get_preset("experiment-h45").oscillator.saddle_amplitude


def test_escape_is_reported_not_nan(capsys):
    assert main(["simulate", "--F1", "0.6", "--t-final", "100", "--step", "0.005", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["escaped"] is True and 0 < report["t_escape"] < 100
    assert np.isfinite(report["u_max"])


def test_plot_is_written(tmp_path):
    path = tmp_path / "response.png"
    assert main(["simulate", "--t-final", "20", "--step", "0.01", "--plot", str(path)]) == 0
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "args, name",
    [(["--q", "2.0"], "--q"), (["--q", "nan"], "--q"), (["--F0", "1"], "--F0"),
     (["--step", "0"], "--step"), (["--tolerance", "0.5"], "--tolerance"), (["--F1", "-1"], "--F1"),
     (["--t-final", "-3"], "--t-final"), (["--memory", "exact"], "--memory")],
)
def test_bad_input_exits_2_naming_the_parameter(args, name):
    result = granbeam("simulate", *args)
    assert result.returncode == 2
    assert name in result.stderr
