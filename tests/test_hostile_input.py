"""Hostile input to the command line: non-files, outputs over inputs, scene bombs, --set
values the model cannot run, and a SIGKILLed run's secrets.

Each case crafts its input here and runs the real `granbeam` in a child under an
address-space limit (tests/hostile_run.py): exit 2 and one line of at most a few hundred
characters, no traceback, no "internal error", within the child's time limit, at a
measured peak resident memory. Nothing an input names is written over.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

from hostile_run import GRANBEAM, assert_refused, run_bounded

ROOT = Path(__file__).resolve().parents[1]
# A refusal happens before any numerics: a refused command peaks at 15-20 MB resident (measured:
# a FIFO, a 5000-deep scene, a 200 MB scene), the few that import numpy or fmpy first at about
# 0.1 GB; 0.4 GB leaves room and is far below what the bombs would take (a 200 MB description
# read and copied five times into the log, a million-element list echoed).
REFUSAL_RSS = 400 * 2**20
# The child is killed after this long: a command that blocks on a FIFO never returns, a
# refusal takes the interpreter's start (about 1-3 s on a busy machine).
REFUSAL_TIMEOUT_S = 60.0


def refused(args, cwd, *needles, timeout=REFUSAL_TIMEOUT_S, rss=REFUSAL_RSS) -> str:
    done = run_bounded(args, cwd, timeout=timeout)
    line = assert_refused(done, *needles)
    assert done.peak_rss < rss, (done.peak_rss, line)
    return line


@pytest.fixture(scope="module")
def real_log(tmp_path_factory) -> Path:
    """A real 0.5-s log of `granbeam run --fast`."""
    folder = tmp_path_factory.mktemp("log")
    done = run_bounded(["run", "--fast", "--duration", "0.5", "--out", "rig.mcap"], folder, timeout=300)
    assert done.status == 0, done.stderr
    assert "log: up to about" in done.stderr and "free on its disk" in done.stderr
    return folder / "rig.mcap"


# -- non-files as input ----------------------------------------------------------------------

@pytest.fixture()
def fifo(tmp_path) -> Path:
    path = tmp_path / "pipe.mcap"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("command", [
    ["analyze", "{fifo}"], ["mcap", "info", "{fifo}"], ["mcap", "salvage", "{fifo}", "{tmp}/out.mcap"],
    ["run", "{fifo}", "--out", "{tmp}/out.mcap"], ["fmu", "check", "{fifo}"],
    ["rig", "router", "{fifo}", "--tls", "{tmp}"], ["run", "--router", "tls/127.0.0.1:{port}", "--tls", "{lab}"],
    ["simulate", "--preset", "experiment-h45", "--parameters", "{fifo}"],
    ["melnikov", "--preset", "experiment-h45", "--parameters", "{fifo}"],
])
def test_fifo_input_is_refused_before_it_is_opened(command, fifo, tmp_path):
    """Without the check each command blocks in open() until a signal: the child's time limit
    would kill it (status -9), which assert_refused refuses."""
    lab = tmp_path / "lab"  # a lab folder whose password dictionary is a FIFO
    lab.mkdir()
    (lab / "ca.pem").write_text("not read")
    os.mkfifo(lab / "passwords.txt", 0o600)
    with socket.create_server(("127.0.0.1", 0)) as router:  # answers the rig's probe, nothing more
        args = [part.format(fifo=fifo, tmp=tmp_path, lab=lab, port=router.getsockname()[1]) for part in command]
        needles = ("--tls", "passwords.txt") if "--router" in args else ()
        refused(args, tmp_path, "FIFO", "not a regular file", *needles)
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("command", [["analyze", "/dev/zero"], ["mcap", "info", "/dev/zero"],
                                     ["run", "/dev/zero", "--out", "{tmp}/out.mcap"]])
def test_device_input_is_refused(command, tmp_path):
    refused([part.format(tmp=tmp_path) for part in command], tmp_path, "character device")


# -- outputs over inputs -------------------------------------------------------------------

def test_report_folder_holding_the_input_is_refused(tmp_path):
    report = tmp_path / "DIR"
    report.mkdir()
    summary = report / "summary.json"
    summary.write_text('{"not": "a log"}')
    refused(["analyze", str(summary), "--report", str(report)], tmp_path, "--report", "summary.json")
    assert summary.read_text() == '{"not": "a log"}'


def test_report_folder_given_as_a_symlink_is_refused(real_log, tmp_path):
    system = tmp_path / "system"  # stands for /etc: a folder the report must not land in
    system.mkdir()
    (tmp_path / "report").symlink_to(system)
    refused(["analyze", str(real_log), "--report", str(tmp_path / "report")], tmp_path, "symbolic link")
    assert list(system.iterdir()) == []


def test_symlink_planted_in_the_report_folder_is_replaced_not_followed(real_log, tmp_path):
    outside = tmp_path / "outside.md"
    outside.write_text("precious\n")
    report = tmp_path / "report"
    report.mkdir()
    (report / "report.md").symlink_to(outside)
    (report / "summary.json").symlink_to(outside)
    done = run_bounded(["analyze", str(real_log), "--report", str(report)], tmp_path, timeout=300)
    assert done.status == 0, done.stderr
    assert outside.read_text() == "precious\n"
    for name in ("report.md", "summary.json"):
        assert not (report / name).is_symlink() and (report / name).stat().st_size > 100
    assert not [p for p in report.iterdir() if ".part" in p.name]  # no temporary left behind


def test_run_out_over_its_scene_is_refused(tmp_path):
    scene = tmp_path / "scene.mcap"  # a scene file under a log's name
    text = (ROOT / "scenes" / "ideal-chain.toml").read_text()
    scene.write_text(text)
    refused(["run", str(scene), "--out", str(scene), "--force"], tmp_path, "--out", "is the input")
    assert scene.read_text() == text
    link = tmp_path / "link.mcap"
    link.symlink_to(scene)
    refused(["run", str(scene), "--out", str(link), "--force"], tmp_path, "is the input")
    hard = tmp_path / "hard.mcap"
    os.link(scene, hard)
    refused(["run", str(scene), "--out", str(hard), "--force"], tmp_path, "is the input")
    assert scene.read_text() == text


def test_run_out_given_as_a_symlink_is_refused(tmp_path):
    target = tmp_path / "elsewhere.mcap"
    target.write_bytes(b"someone else's file")
    (tmp_path / "out.mcap").symlink_to(target)
    refused(["run", "--out", str(tmp_path / "out.mcap"), "--force", "--duration", "0.01"], tmp_path,
            "symbolic link")
    assert target.read_bytes() == b"someone else's file"


def test_salvage_into_a_hard_link_of_its_input_is_refused(real_log, tmp_path):
    copy = tmp_path / "in.mcap"
    shutil.copyfile(real_log, copy)
    os.link(copy, tmp_path / "out.mcap")
    before = copy.read_bytes()
    refused(["mcap", "salvage", str(copy), str(tmp_path / "out.mcap"), "--force"], tmp_path, "OUT", "is the input")
    assert copy.read_bytes() == before


def test_simulate_out_over_its_parameters_file_is_refused(tmp_path):
    parameters = tmp_path / "p.toml"
    text = "[load]\norder = 1.5\n"
    parameters.write_text(text)
    os.link(parameters, tmp_path / "p.csv")
    refused(["simulate", "--preset", "experiment-h45", "--parameters", str(parameters), "--out",
             str(tmp_path / "p.csv")], tmp_path, "--out", "is the input")
    assert parameters.read_text() == text


# -- scene bombs ----------------------------------------------------------------------------

def _scene(tmp_path: Path, body: str, name: str = "bomb.toml") -> Path:
    path = tmp_path / name
    path.write_text(body)
    return path


@pytest.mark.parametrize("nesting", ["array", "inline table", "dotted keys"])
def test_scene_nested_5000_deep_is_refused(nesting, tmp_path):
    depth = 5000
    body = {"array": "[program]\namplitudes = " + "[" * depth + "1.0" + "]" * depth + "\n",
            "inline table": "[program]\nfrequency = " + "{a = " * depth + "1" + "}" * depth + "\n",
            "dotted keys": "[program]\n" + ".".join(["a"] * depth) + " = 1\n"}[nesting]
    scene = _scene(tmp_path, body)
    # arrays and inline tables stop the parser (its depth), dotted keys parse but name no key
    needle = "program.a = <a dict nested too deep" if nesting == "dotted keys" else "nested"
    line = refused(["run", str(scene), "--out", str(tmp_path / "out.mcap")], tmp_path, needle)
    assert "RecursionError" not in line


def test_scene_with_a_million_element_array_echoes_a_short_line(tmp_path):
    """A million elements (5 MB of text) pass the scene's size limit and are refused for it;
    150000 (0.75 MB) reach the list's check, whose line echoes 160 characters of the list."""
    scene = _scene(tmp_path, "[program]\namplitudes = [" + ", ".join(["0.5"] * 1_000_000) + "]\n")
    refused(["run", str(scene)], tmp_path, "at most 1000000 bytes")
    scene = _scene(tmp_path, "[program]\namplitudes = [" + ", ".join(["0.5"] * 150_000) + "]\n", "short.toml")
    line = refused(["run", str(scene)], tmp_path, "program.amplitudes", "150000 elements")
    assert len(line) < 400


def test_scene_with_a_200_MB_description_is_refused_unread(tmp_path):
    scene = tmp_path / "big.toml"
    with scene.open("w") as handle:
        handle.write('[scene]\nname = "big"\ndescription = "')
        chunk = "x" * 2**20
        for _ in range(200):
            handle.write(chunk)
        handle.write('"\n')
    refused(["run", str(scene)], tmp_path, "at most 1000000 bytes")  # the peak RSS: nothing read
    assert not list(tmp_path.glob("*.mcap"))


def test_scene_description_and_name_are_bounded(tmp_path):
    scene = _scene(tmp_path, '[scene]\nname = "long"\ndescription = "' + "d" * 5000 + '"\n')
    line = refused(["run", str(scene)], tmp_path, "scene.description", "at most 4000 characters")
    assert line.count("d") < 200
    scene = _scene(tmp_path, '[scene]\nname = "' + "n" * 200 + '"\n', "name.toml")
    refused(["run", str(scene)], tmp_path, "scene.name")


def test_run_whose_log_would_not_fit_on_the_disk_is_refused(tmp_path):
    """1900 s at 1 MHz with 16 gauges: under the solver-step budget (2e9), about 0.5 TB of log.
    The refusal names the estimate and the free space; nothing is created."""
    from granbeam.shaker_bridge.layout import estimated_log_bytes
    from granbeam.shaker_bridge.scene import load_scene

    positions = ", ".join(f"{0.1 + 0.001 * i:.3f}" for i in range(16))
    scene = _scene(tmp_path, f'[scene]\nname = "huge"\n[plant]\nstep = 1e-6\n[program]\nfrequency = 100.0\n'
                             f'amplitudes = [0.5]\nholds = [1900.0]\n[daq]\nsample_rate = 1e6\n'
                             f'[gauges]\npositions = [{positions}]\n', "huge.toml")
    estimate = estimated_log_bytes(load_scene(scene), 1900.0)
    free = shutil.disk_usage(tmp_path).free
    if estimate <= free:
        pytest.skip(f"the disk has {free} bytes free, more than the {estimate} of the log")
    line = refused(["run", str(scene), "--out", str(tmp_path / "huge.mcap")], tmp_path,
                   "--out", "free", "--force")
    assert "GB" in line and line.count("GB") >= 2  # both sizes named
    assert not (tmp_path / "huge.mcap").exists()


def test_log_size_estimate_bounds_the_real_log(real_log):
    """The estimate printed before a run is an upper bound: samples at 8 bytes (the widest
    coding) against the real log's zstd-compressed ADC counts and floats, and not so loose
    that it would refuse runs that fit (within 10x of the real 0.5-s log)."""
    from granbeam.shaker_bridge.layout import estimated_log_bytes
    from granbeam.shaker_bridge.scene import default_scene

    estimate = estimated_log_bytes(default_scene(), 0.5)
    size = real_log.stat().st_size
    assert size <= estimate <= 10 * size, (size, estimate)


@pytest.mark.parametrize("command", [["simulate", "--step", "x" * 100_000],
                                     ["fmu", "build", "--set", "solver.tolerance=" + "y" * 100_000]])
def test_a_100_kB_argument_is_not_echoed_whole(command, tmp_path):
    line = refused(command, tmp_path)
    assert "characters)" in line  # cut, and says how long it was


# -- --set values the model cannot run --------------------------------------------------------

@pytest.mark.parametrize("setting, allowed", [("solver.internal_step=1e-300", "1e-09 .. 0.001"),
                                              ("solver.internal_step=1", "1e-09 .. 0.001"),
                                              ("solver.tolerance=1", "1e-15 <= tolerance <= 1e-2")])
def test_fmu_build_refuses_a_set_value_out_of_the_model_range(setting, allowed, tmp_path):
    refused(["fmu", "build", "--set", setting, "--out", str(tmp_path / "x.fmu")], tmp_path,
            setting.split("=")[0], allowed)
    assert not (tmp_path / "x.fmu").exists()


# -- a SIGKILLed run's private folder -------------------------------------------------------

def _run_folders(tmp: Path) -> set[Path]:
    return {p for p in tmp.iterdir() if p.name.startswith("granbeam-rig-") and p.is_dir()}


def _start_run(tmp: Path, out: str, duration: str) -> subprocess.Popen:
    return subprocess.Popen(GRANBEAM + ["run", "--realtime", "--duration", duration, "--out", out], cwd=tmp,
                            env={**os.environ, "TMPDIR": str(tmp)}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def _wait_for_folder(tmp: Path, pid: int, timeout: float = 120.0) -> Path:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for folder in _run_folders(tmp):
            if folder.name.startswith(f"granbeam-rig-{pid}-") and (folder / "passwords.txt").exists():
                return folder
        time.sleep(0.1)
    raise AssertionError(f"no run folder of pid {pid} in {tmp}")


def test_sigkilled_run_folder_is_removed_by_the_next_run_and_a_live_one_kept(tmp_path):
    """A real run killed with SIGKILL leaves its 0700 folder and 0600 passwords; the next run
    removes it at its start, and leaves the folder of a run still going."""
    live = _start_run(tmp_path, "live.mcap", "60")
    killed = _start_run(tmp_path, "killed.mcap", "60")
    try:
        live_folder = _wait_for_folder(tmp_path, live.pid)
        killed_folder = _wait_for_folder(tmp_path, killed.pid)
        assert (killed_folder.stat().st_mode & 0o777) == 0o700
        killed.send_signal(signal.SIGKILL)
        killed.wait(timeout=30)
        assert killed_folder.exists()  # nothing could remove it
        done = subprocess.run(GRANBEAM + ["run", "--fast", "--duration", "0.05", "--out", "next.mcap"],
                              cwd=tmp_path, env={**os.environ, "TMPDIR": str(tmp_path)}, capture_output=True,
                              text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        assert not killed_folder.exists()
        assert live_folder.exists() and live.poll() is None
    finally:
        for process in (live, killed):
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in (live, killed):
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
    assert not live_folder.exists()  # the live run removed its own at its end
