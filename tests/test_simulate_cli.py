"""``granbeam simulate`` end to end: the command line and the library agree."""

import json
import subprocess
import sys

import numpy as np
import pytest

from granbeam.fmu_model import HarmonicDrive, MemoryMethod, Solver, SolverOptions, get_preset
from granbeam.analysis.cli import main


def granbeam(*args):
    return subprocess.run([sys.executable, "-m", "granbeam.analysis.cli", *args], capture_output=True, text=True,
                          timeout=300)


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


def test_csv_by_suffix_matches_the_npz(tmp_path):
    """--out writes the format its suffix names: the CSV holds the npz's numbers (repr precision)."""
    args = ["simulate", "--F1", "0.3", "--t-final", "5", "--step", "0.01", "--json"]
    assert main(args + ["--out", str(tmp_path / "run.npz")]) == 0
    assert main(args + ["--out", str(tmp_path / "run.csv")]) == 0
    data = np.load(tmp_path / "run.npz")
    lines = (tmp_path / "run.csv").read_text().splitlines()
    # one name and one unit a column: csv readers take the header as the column names
    assert lines[0].split(",") == ["t (time unit)", "u (per unit mass)", "v (per unit mass per time unit)"]
    table = np.loadtxt(tmp_path / "run.csv", delimiter=",", skiprows=1)
    assert table.shape == (data["t"].size, 3)
    assert np.array_equal(table[:, 1], data["u"]) and np.array_equal(table[:, 2], data["v"])
    assert not (tmp_path / "run.csv.npz").exists()


@pytest.mark.parametrize("args, words", [
    (["--out", "run.txt"], "--out run.txt: the file name must end in .npz or .csv"),
    (["--plot", "/proc/x.png"], "--plot /proc/x.png: cannot write here"),
    (["--out", "missing/run.csv"], "folder missing does not exist"),
    (["--t-final", "1e12"], "--t-final/--step: 1e+15 steps is more than the limit"),
    (["--step", "1e300"], "--step = 1e+300 is longer than --t-final = 500"),
    (["--t-final", "inf"], "argument --t-final: expected a finite number, got 'inf'"),
    (["--F1", "abc"], "argument --F1: expected a number, got 'abc'"),
    (["--preset", "experiment-h45", "--frequency", "-300"], "--frequency = -300.0 is out of range: allowed > 0 Hz"),
])
def test_refused_before_the_run_in_one_line(args, words, tmp_path):
    """Paths, suffixes and step budgets are checked before the solver starts: one line, exit 2."""
    result = subprocess.run([sys.executable, "-m", "granbeam.analysis.cli", "simulate", *args], capture_output=True,
                            text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and words in result.stderr
    assert result.stdout == "" and list(tmp_path.iterdir()) == []


def test_console_report_has_units_and_no_python_none(capsys):
    assert main(["simulate", "--preset", "experiment-h45", "--F0", "1", "--t-final", "0.005"]) == 0
    out = capsys.readouterr().out
    assert "None" not in out
    assert " N, omega = " in out and "rad/s (350 Hz)" in out and "max |u| = " in out and " m, " in out
    assert main(["simulate", "--F1", "0.3", "--t-final", "5", "--step", "0.01"]) == 0
    out = capsys.readouterr().out
    assert "(per unit mass, dimensionless time)" in out and "None" not in out


def _stderr_at_a_terminal(*args) -> str:
    """What ``granbeam simulate ARGS`` writes to stderr when stderr is a terminal (a pty)."""
    import fcntl
    import os
    import pty
    import struct
    import termios

    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))  # a new pty has 0 columns
    try:
        subprocess.run([sys.executable, "-m", "granbeam.analysis.cli", "simulate", *args], stdout=subprocess.DEVNULL,
                       stderr=follower, timeout=300, check=True)
        os.set_blocking(leader, False)
        chunks = []
        while True:
            try:
                chunk = os.read(leader, 65536)
            except BlockingIOError:
                break
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(follower)
        os.close(leader)
    return b"".join(chunks).decode(errors="replace")


def test_progress_bar_only_for_runs_of_about_a_second_or_more():
    """At a terminal the default 5e5 fast-memory steps (0.1 s) draw no bar; 1e5 full-memory steps do."""
    assert "step" not in _stderr_at_a_terminal("--t-final", "500")
    assert "simulate" in _stderr_at_a_terminal("--memory", "full", "--t-final", "100")
