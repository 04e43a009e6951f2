"""The docs run as documented: every concrete ``granbeam ...`` line of the code blocks of README.md
and docs/*.md is accepted by the command's own parser; the ones that finish in seconds are run
for real, in a fresh folder, and must exit 0; the short Python blocks are
executed (those that need a master not installed here are compiled and their granbeam imports
resolved). What the docs say of the code's defaults is held to the code. Longer commands (sweeps)
are held to their checks in tests/test_cli.py::test_every_documented_sweep_passes_its_checks.
"""

from __future__ import annotations

import ast
import importlib
import re
import shlex
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

from granbeam.analysis.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PLACEHOLDER = re.compile(r"[A-Z][A-Z0-9_]*([:.][A-Za-z0-9_]+)*")  # FILE.mcap, DIR, START:STOP:STEP, P, Q


def _blocks(text: str) -> list[tuple[str, list[str]]]:
    """(language, lines) of every fenced block and every indented block after a blank line."""
    out, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        fence = re.match(r"^\s*```(\w*)", lines[i])
        if fence:
            body, i = [], i + 1
            while i < len(lines) and not lines[i].strip().startswith("```"):
                body.append(lines[i])
                i += 1
            out.append((fence.group(1), body))
        elif lines[i].startswith("    ") and (i == 0 or not lines[i - 1].strip()):
            body = []
            while i < len(lines) and (lines[i].startswith("    ") or not lines[i].strip()):
                body.append(lines[i][4:])
                i += 1
            out.append(("indented", body))
            continue
        i += 1
    return out


def _concrete(line: str) -> str | None:
    """A command line as a user types it (no prompt, no comment), or None for a synopsis
    (``[ ]``, ``{ }``, ``|`` or an upper-case placeholder such as FILE.mcap or DIR)."""
    line = line.strip().removeprefix("$ ").split("  #")[0].split(" # ")[0].strip()
    words = line.split()
    if len(words) < 2 or words[0] != "granbeam" or set("[]{}|") & set(line):
        return None
    if any(PLACEHOLDER.fullmatch(w) for w in words[1:] if not w.startswith("-")):
        return None
    return line


def documented_commands() -> dict[str, list[str]]:
    """Concrete command lines by page, in page order (a line joined by && counts as several)."""
    found: dict[str, list[str]] = {}
    for page in PAGES:
        text = page.read_text()
        candidates = [line for _, body in _blocks(text) for line in body]
        for candidate in candidates:
            for part in candidate.split("&&"):
                line = _concrete(part)
                if line is not None and line not in found.setdefault(page.name, []):
                    found[page.name].append(line)
    return found


COMMANDS = sorted({(page, line) for page, lines in documented_commands().items() for line in lines})


def test_the_docs_hold_commands_of_every_kind():
    names = {shlex.split(line)[1] for _, line in COMMANDS}
    assert {"simulate", "bifurcation", "threshold", "lyapunov", "run", "analyze", "fmu", "rig",
            "reproduce"} <= names
    assert len(COMMANDS) >= 25 and len(RUN) >= 5


@pytest.mark.parametrize("page, line", COMMANDS, ids=[f"{p}: {c}" for p, c in COMMANDS])
def test_every_documented_command_parses(page, line, capsys):
    """The command's own parser accepts the documented options and values (exit 2 is a refusal)."""
    argv = shlex.split(line)[1:]
    try:
        build_parser(argv[0]).parse_args(argv)
    except SystemExit as exit_:
        if exit_.code == 0:  # --version, --help: done
            return
        pytest.fail(f"{page}: `{line}` is refused by the parser (exit {exit_.code}): {capsys.readouterr().err}")


# commands that finish in seconds and need no file made before them, run for real
FAST = ("simulate", "melnikov ", "rig certs", "run scenes/ideal-chain.toml --fast", "run --fast")


def _fast(line: str) -> bool:
    words = " ".join(shlex.split(line)[1:])
    return any(words.startswith(prefix) for prefix in FAST)


RUN = [(page, line) for page, line in COMMANDS if _fast(line)]


def granbeam(line: str, cwd: Path, timeout: float = 120):
    return subprocess.run([sys.executable, "-m", "granbeam", *shlex.split(line)[1:]], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("page, line", RUN, ids=[f"{p}: {c}" for p, c in RUN])
def test_documented_fast_commands_run(page, line, tmp_path):
    """From a folder like the repository's root: its scenes/ beside, an out/ folder to write in."""
    (tmp_path / "out").mkdir()
    (tmp_path / "scenes").symlink_to(ROOT / "scenes")
    done = granbeam(line, tmp_path)
    assert done.returncode == 0, f"{page}: `{line}`: {done.stderr}"


def test_the_replay_commands_run_on_a_fresh_log(tmp_path):
    """docs/replay.md's command block, on a log the default scene just wrote."""
    done = granbeam("granbeam run --fast --out run.mcap", tmp_path)
    assert done.returncode == 0, done.stderr
    lines = [line for page, line in COMMANDS if page == "replay.md"]
    assert len(lines) == 3
    for line in lines:
        done = granbeam(line, tmp_path)
        assert done.returncode == 0, f"`{line}`: {done.stderr}"
    assert (tmp_path / "out" / "report.md").exists()


def _python_blocks() -> list[tuple[str, int, str]]:
    out = []
    for page in PAGES:
        for k, (lang, body) in enumerate(_blocks(page.read_text())):
            if lang == "python":
                out.append((page.name, k, "\n".join(body)))
    return out


PYTHON = _python_blocks()
NEEDS_FMU = ("GranularBeam.fmu", "GranularBeam3.fmu")  # the documented FMI 2.0 and FMI 3.0 builds
NOT_INSTALLED_HERE = ("libcosimpy", "OMSimulator")  # masters the docs show but the tests do not run


def test_every_python_block_compiles_and_imports_what_granbeam_has():
    assert len(PYTHON) >= 5
    for page, k, code in PYTHON:
        tree = ast.parse(code, filename=f"{page} block {k}")
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "granbeam":
                module = importlib.import_module(node.module)
                for alias in node.names:
                    assert hasattr(module, alias.name), f"{page}: {node.module} has no {alias.name}"


@pytest.fixture(scope="module")
def fmu_folder(tmp_path_factory):
    """The documented native builds (FMI 2.0 and 3.0), in the folder the fmpy blocks run in."""
    folder = tmp_path_factory.mktemp("fmu-docs")
    for command in ("granbeam fmu build --out GranularBeam.fmu", "granbeam fmu build --fmi 3 --out GranularBeam3.fmu"):
        done = granbeam(command, folder, timeout=300)
        assert done.returncode == 0, done.stderr
    return folder


def test_documented_fmu_check_runs(fmu_folder):
    done = granbeam("granbeam fmu check GranularBeam.fmu", fmu_folder, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr


RUNNABLE = [(page, k, code) for page, k, code in PYTHON
            if not any(name in code for name in NOT_INSTALLED_HERE) and "build_platform_binary" not in code
            and "run_sweep(" not in code]


@pytest.mark.parametrize("page, k, code", RUNNABLE, ids=[f"{p} block {k}" for p, k, _ in RUNNABLE])
def test_short_python_blocks_run(page, k, code, fmu_folder, tmp_path):
    """Each block in a fresh interpreter, in a folder that holds the documented FMU."""
    cwd = fmu_folder if any(name in code for name in NEEDS_FMU) else tmp_path
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, cwd=cwd)
    assert done.returncode == 0, f"{page} block {k}: {done.stderr[-2000:]}"


def test_the_fmpy_input_example_drives_through_F_d_without_escape(fmu_folder):
    """docs/fmu.md: a 20 N drive ramped over 0.1 s stays in the well (from rest it escapes in ms)."""
    (code,) = [c for p, _, c in PYTHON if p == "fmu.md" and "input=signal" in c]
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, cwd=fmu_folder)
    escaped, peak = done.stdout.split()
    assert escaped == "False" and 20e-6 < float(peak) < 50.3e-6  # below the saddle (50.3 um)


# ----------------------------------------------------------------------------- defaults the docs state


def test_the_route_to_chaos_scene_file_is_the_default_scene():
    """docs/shaker-bridge.md: scenes/route-to-chaos.toml '= the default'."""
    embedded = resources.files("granbeam.shaker_bridge").joinpath("default_scene.toml").read_text(encoding="utf-8")
    assert (ROOT / "scenes" / "route-to-chaos.toml").read_text(encoding="utf-8") == embedded
    assert "`route-to-chaos.toml` (= the default)" in (ROOT / "docs" / "shaker-bridge.md").read_text()


def test_the_scene_table_gives_the_gauge_and_sensor_defaults_of_scene_py():
    from granbeam.shaker_bridge.scene import ForceSensorSpec, GaugeSpec

    rows = {line.split("|")[1].strip(): line.split("|")[3].strip()
            for line in (ROOT / "docs" / "shaker-bridge.md").read_text().splitlines()
            if line.startswith("| `gauges.") or line.startswith("| `force_sensor.")}
    gauges = rows["`gauges.positions`, `.gauge_factor`, `.excitation`, `.noise`, `.adc_range`, `.adc_bits`"]
    spec = GaugeSpec()
    written = [float(cell.split()[0]) for cell in gauges.split(", ")[1:]]
    assert written == [spec.gauge_factor, spec.excitation, spec.noise, spec.adc_range, spec.adc_bits]
    assert "(the default scene sets 2e-8)" in gauges
    sensor = ForceSensorSpec()
    written = [float(cell) for cell in rows["`force_sensor.sensitivity`, `.noise`"].split(", ")]
    assert written == [sensor.sensitivity, sensor.noise]


def test_the_default_scene_sets_the_gauge_noise_the_table_says():
    from granbeam.shaker_bridge.scene import default_scene

    assert default_scene().gauges.noise == 2e-8
