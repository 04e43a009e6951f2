"""The ``granbeam`` entry point: help, version, start-up imports, the error guard, wordings."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import shlex
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from granbeam.analysis import cli
from granbeam.analysis.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def granbeam(*args, timeout=120, cwd=None):
    return subprocess.run([sys.executable, "-m", "granbeam.analysis.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, stdin=subprocess.DEVNULL)


def _subparsers(parser: argparse.ArgumentParser, prefix=()):
    """(name path, parser) of every leaf subcommand."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _subparsers(sub, prefix + (name,))
            return
    yield prefix, parser


LEAVES = list(_subparsers(build_parser()))


def test_every_subcommand_is_reachable():
    names = {" ".join(path) for path, _ in LEAVES}
    assert names == {"simulate", "melnikov", "melnikov-map", "bifurcation", "threshold", "lyapunov", "run",
                     "mcap info", "mcap salvage", "rig certs", "rig router", "analyze", "identify", "reproduce",
                     "fmu build", "fmu check", "import"}


def _commands(parser: argparse.ArgumentParser) -> set[str]:
    return set(next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices)


def test_a_command_builds_only_the_parser_of_the_module_that_registers_it():
    """``COMMAND_MODULES`` names what each module registers, so a run parses as the whole CLI would."""
    for names in cli.COMMAND_MODULES.values():
        for name in names:
            assert _commands(build_parser(name)) == set(names)
    everything = _commands(build_parser())
    assert everything == {n for names in cli.COMMAND_MODULES.values() for n in names}
    assert _commands(build_parser("no-such-command")) == everything  # argparse lists every choice


@pytest.mark.parametrize("path, parser", LEAVES, ids=[" ".join(p) for p, _ in LEAVES])
def test_help_shows_every_default_and_examples(path, parser):
    text = parser.format_help()
    assert "examples:\n  granbeam " + " ".join(path) in text
    assert "None" not in text
    for action in parser._actions:
        if not action.option_strings or action.help is argparse.SUPPRESS or action.dest == "help":
            continue
        if action.nargs == 0:  # flags: off unless given
            continue
        line = parser._get_formatter()._get_help_string(action)
        assert "default" in line or action.required, f"{' '.join(path)} {action.option_strings[0]}: {line}"


def test_help_and_version_import_no_numerics():
    """Building the whole parser loads no numpy, numba, scipy, zenoh, mcap or matplotlib."""
    code = ("import sys; from granbeam.analysis.cli import build_parser; build_parser().format_help(); "
            "heavy = sorted({m.split('.')[0] for m in sys.modules} & "
            "{'numpy', 'numba', 'scipy', 'zenoh', 'mcap', 'matplotlib', 'tqdm', 'fmpy'}); "
            "print(heavy, 'granbeam.fmu_model.presets' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.stdout.strip() == "[] False", result.stderr  # not even the presets' dataclasses


RUN_IMPORTS = """
import contextlib, io, sys
from granbeam.analysis.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    main(sys.argv[1:])
heavy = ('numba', 'scipy.special', 'scipy.linalg', 'scipy.fft', 'cffi', 'shaker_bridge', 'matplotlib', 'tqdm')
print(sorted(h for h in heavy if h in sys.modules))
"""


@pytest.mark.parametrize("argv, loaded", [
    (["melnikov"], []),
    (["melnikov", "--preset", "experiment-h45", "--q", "1.7", "--json"], []),
    (["simulate", "--t-final", "2", "--json"], ["numba"]),
])
def test_a_run_imports_only_what_its_command_needs(argv, loaded):
    """``granbeam melnikov`` needs numpy only: no scipy (zeta and Gamma are the module's own);
    ``simulate`` loads numba's target without the scipy.linalg and cffi it probes; neither builds
    another command's parser."""
    result = subprocess.run([sys.executable, "-c", RUN_IMPORTS, *argv], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == str(loaded)


def test_numba_without_the_extras_it_probes_still_compiles_a_blas_call():
    """np.dot finds BLAS when its kernel compiles, after the target loaded without scipy.linalg."""
    code = ("from granbeam.fmu_model.lazy import load_numba_target_without_extras as load; load(); "
            "import sys, numba, numpy as np; assert 'scipy.linalg' not in sys.modules; "
            "print(numba.njit(lambda a, b: np.dot(a, b))(np.arange(4.0), np.full(4, 0.5)))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.stdout.strip() == "3.0", result.stderr


def test_version_matches_the_package():
    from granbeam.fmu_model import __version__

    result = granbeam("--version")
    assert result.returncode == 0 and result.stdout.strip() == f"granbeam {__version__}"


def test_console_script_is_the_top_package_main():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    module, _, name = project["project"]["scripts"]["granbeam"].partition(":")
    assert module == "granbeam.analysis.cli" and getattr(importlib.import_module(module), name) is main
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "granbeam.fmu_model.__version__"}


def test_no_package_imports_a_package_above_it():
    """fmu_model (bottom) <- shaker_bridge <- analysis (top): the CLI modules keep the order."""
    order = {"fmu_model": 0, "shaker_bridge": 1, "analysis": 2}
    for package, rank in order.items():
        for source in (ROOT / package).rglob("*.py"):
            text = source.read_text()
            for other, other_rank in order.items():
                if other_rank > rank:
                    assert f"from granbeam.{other}" not in text and f"import granbeam.{other}" not in text, (source, other)


def test_melnikov_map_offers_only_presets_it_accepts():
    parser = dict(LEAVES)[("melnikov-map",)]
    preset = next(a for a in parser._actions if a.dest == "preset")
    from granbeam.fmu_model.presets import get_preset

    assert preset.choices and all(get_preset(name).physical for name in preset.choices)


def test_light_constants_agree_with_the_library():
    from granbeam.analysis.melnikov import FREQUENCY_BAND, MapPlane
    from granbeam.analysis.melnikov_cli import MAP_BAND, MAP_PLANES
    from granbeam.fmu_model import PRESETS, MemoryMethod, get_preset
    from granbeam.fmu_model.cli_options import MEMORY_METHODS, PHYSICAL_PRESETS, PRESET_NAMES
    from granbeam.shaker_bridge.run_cli import LOOPBACK
    from granbeam.shaker_bridge.zenoh_config import LOOPBACK as ZENOH_LOOPBACK

    assert MAP_PLANES == tuple(p.value for p in MapPlane) and MAP_BAND == FREQUENCY_BAND
    assert sorted(MEMORY_METHODS) == sorted(m.value for m in MemoryMethod)
    assert PRESET_NAMES == tuple(sorted(PRESETS))
    assert PHYSICAL_PRESETS == tuple(n for n in sorted(PRESETS) if get_preset(n).physical)
    assert LOOPBACK == ZENOH_LOOPBACK


# ----------------------------------------------------------------------------- the guard


def _failing(error):
    def handler(args):
        raise error
    return handler


@pytest.mark.parametrize("error, status, words", [
    (RuntimeError("boom"), 1, "internal error: RuntimeError: boom (a bug in granbeam; rerun with GRANBEAM_DEBUG=1"),
    (KeyboardInterrupt(), 130, "granbeam melnikov: interrupted"),
    (FileNotFoundError(2, "No such file or directory", "/x/y"), 2, "error: /x/y: No such file or directory"),
])
def test_guard_turns_any_exception_into_one_line(error, status, words, monkeypatch, capsys):
    monkeypatch.setattr(cli, "_handler", lambda spec: _failing(error))
    monkeypatch.delenv("GRANBEAM_DEBUG", raising=False)
    with pytest.raises(SystemExit) as exit_info:
        main(["melnikov"])
    assert exit_info.value.code == status
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err


def test_granbeam_debug_shows_the_traceback(monkeypatch):
    monkeypatch.setattr(cli, "_handler", lambda spec: _failing(RuntimeError("boom")))
    monkeypatch.setenv("GRANBEAM_DEBUG", "1")
    with pytest.raises(RuntimeError, match="boom"):
        main(["melnikov"])


# ----------------------------------------------------------------------------- wordings


@pytest.mark.parametrize("argv, words", [
    (["lyapunov", "--F1", "abc"], "argument --F1: expected a number, got 'abc'"),
    (["simulate", "--q", "2"], "--q = 2.0 is out of range: allowed 1.0 < --q < 2.0"),
    (["simulate", "--preset", "experiment-h45", "--frequency", "-3"], "--frequency = -3.0 is out of range"),
    (["analyze", "missing.mcap"], "FILE.mcap missing.mcap: no such log file"),
    (["fmu", "build", "--set", "nonsense=1"], "--set nonsense: no such parameter or input of the FMU; valid names:"),
    (["lyapunov", "--F1", "0.3", "--count", "abc"], "argument --count: expected a whole number, got 'abc'"),
    (["melnikov", "--omega", "0"], "--omega = 0.0 is out of range: allowed > 0"),
])
def test_each_kind_of_error_has_its_wording(argv, words, tmp_path):
    result = granbeam(*argv, cwd=tmp_path)
    assert result.returncode == 2 and words in result.stderr, result.stderr
    if "out of range" not in words:
        assert "out of range" not in result.stderr


def test_lyapunov_ramp_escape_names_the_option_the_user_typed():
    result = granbeam("lyapunov", "--F1", "0.9", "--settle", "0", "--periods", "64")
    assert result.returncode == 2
    assert "--F1 = 0.9: the ramp up to it left the well" in result.stderr
    assert "ramp_levels" not in result.stderr and "--from-rest" in result.stderr


@pytest.mark.parametrize("band", [("--frequency", "2000"), ("--frequencies", "2000:2100:100")])
def test_threshold_whose_search_starts_past_escape_names_the_start_and_the_frequency(band):
    """Far above the resonance the default search range (0.4 .. 4 x Melnikov) starts where the beam
    escapes: the ramp to the first level leaves the well. One line naming --start, the frequency and
    where the ramp escaped, for one frequency and for a band (whichever of its frequencies fails first)."""
    result = granbeam("threshold", "--preset", "experiment-h45", *band)
    assert result.returncode == 2, result.stderr
    assert re.search(r"--start = [\d.e+]+ is out of range: .* at f = 2[01]00 Hz", result.stderr), result.stderr
    assert "the ramp up to it escaped at F1 = " in result.stderr and "--ramp-levels" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_melnikov_json_is_json_at_any_drive():
    """At omega = 1e6 the forcing gain underflows: no finite threshold, written as null (not Infinity)."""
    result = granbeam("melnikov", "--omega", "1e6", "--json")
    assert result.returncode == 0
    report = json.loads(result.stdout, parse_constant=lambda name: pytest.fail(f"{name} is not JSON"))
    assert report["threshold_F1"] is None and report["forcing_gain"] == 0.0
    text = granbeam("melnikov", "--omega", "1e6").stdout
    assert "none (no finite threshold at this drive)" in text and "inf" not in text


def test_no_progress_bar_off_a_terminal(tmp_path):
    result = granbeam("simulate", "--t-final", "2000", "--step", "0.01", cwd=tmp_path)
    assert result.returncode == 0 and result.stderr == ""


def test_no_progress_bar_off_a_terminal_when_a_threshold_retries(tmp_path):
    """At q = 1.6 the step fails at F1 = 0.4488 and the order is retried at half the step: the
    retry says so in one line, and draws no bar into a redirected stderr (it did)."""
    result = granbeam("threshold", "--q", "1.6", "--start", "0.444", "--stop", "0.452", "--no-lyapunov",
                      cwd=tmp_path)
    assert result.returncode == 0
    assert result.stderr.startswith("q = 1.6: the step failed at F1 = ") and result.stderr.count("\n") == 1
    assert "retrying this order at step" in result.stderr and "level/s" not in result.stderr


# ----------------------------------------------------------------------------- the rig's options


def test_foxglove_port_taken_exits_2_at_once_and_writes_nothing(tmp_path):
    pytest.importorskip("foxglove")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        start = time.perf_counter()
        result = granbeam("run", "--foxglove", "--foxglove-port", str(port), "--out", str(tmp_path / "x.mcap"),
                          timeout=30)
        wall = time.perf_counter() - start
    assert result.returncode == 2 and wall < 10
    assert f"--foxglove-port = {port}: cannot listen on 127.0.0.1:{port}" in result.stderr
    assert result.stderr.count("\n") == 1 and list(tmp_path.iterdir()) == []


def test_run_never_overwrites_a_log_without_force(tmp_path):
    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"recording")
    result = granbeam("run", "--out", str(existing))
    assert result.returncode == 2 and "exists; pass --force to replace it" in result.stderr
    assert existing.read_bytes() == b"recording"


def test_default_log_names_never_collide(tmp_path, monkeypatch):
    from granbeam.shaker_bridge.run_cli import _default_out

    monkeypatch.chdir(tmp_path)
    first = _default_out("scene")
    first.write_bytes(b"")
    second = _default_out("scene")
    assert second != first and not second.exists() and second.suffix == ".mcap"


def test_options_module_is_the_only_home_of_the_model_options():
    """--preset/--q/--omega/--frequency are defined once, in fmu_model/cli_options.py."""
    for source in [ROOT / "fmu_model" / "simulate_cli.py", ROOT / "analysis" / "melnikov_cli.py",
                   ROOT / "analysis" / "route_cli.py"]:
        text = source.read_text()
        for option in ('"--q"', '"--frequency"', "def preset_from_args", "def omega_from_args"):
            assert option not in text, (source.name, option)
    assert os.path.exists(ROOT / "fmu_model" / "cli_options.py")


class _Accepted(BaseException):
    """Raised where a sweep command's last check passed (BaseException: main's guard lets it by)."""


def _documented(*commands: str) -> list[str]:
    """The concrete ``granbeam COMMAND ...`` lines of README.md and docs/ (synopses, which hold
    [ ] or { }, left out), comments stripped."""
    lines = set()
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for line in page.read_text().splitlines():
            line = line.strip().removeprefix("$ ").split("  #")[0].strip()
            words = line.split()
            if len(words) > 1 and words[0] == "granbeam" and words[1] in commands and not set("[]{}") & set(line):
                lines.add(line)
    return sorted(lines)


SWEEPS = _documented("bifurcation", "threshold", "lyapunov")


def test_the_docs_show_sweep_commands():
    assert {line.split()[1] for line in SWEEPS} == {"bifurcation", "threshold", "lyapunov"} and len(SWEEPS) >= 8


@pytest.mark.parametrize("line", SWEEPS)
def test_every_documented_sweep_passes_its_checks(line, tmp_path, monkeypatch):
    """A documented command is never refused: its step budget (a sweep's last check, counted for
    its worst case) admits it. The three default threshold searches were refused at 2e8 steps."""
    from granbeam.fmu_model import cli_options

    checked = cli_options.check_steps

    def accept(*args, **kwargs):
        checked(*args, **kwargs)
        raise _Accepted

    monkeypatch.setattr(cli_options, "check_steps", accept)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out").mkdir()  # the docs' output folder (--plot writes into a folder that exists)
    with pytest.raises(_Accepted):
        main(shlex.split(line)[1:])
