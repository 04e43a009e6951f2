"""Drive frequency in Hz, a parameters file and the band of frequencies on the route-to-chaos
commands (``bifurcation``, ``threshold``, ``lyapunov``), and the explanation of a run that
escapes from period 1.

Settings are coarse (short holds, no exponent where the class does not need it) so that each
test runs in seconds; the references are the same commands at one point, the Melnikov closed
form of ``granbeam.analysis.melnikov`` and the scaled form of docs/model.md section 4.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from granbeam.analysis.cli import main
from granbeam.analysis.sweep import SweepConfig, SweepMode, run_from_rest
from granbeam.fmu_model import get_preset
from granbeam.fmu_model.parameter_file import LoadParameters

F_RIG = 350.0  # Hz, the study's drive frequency at H = 45 mm
LIGHT_BEADS = LoadParameters(viscous_coefficient=5.0)  # beta_0 a tenth of the identified one


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def _params(tmp_path, text="[load]\nviscous_coefficient = 5.0\n"):
    path = tmp_path / "params.toml"
    path.write_text(text)
    return path


def test_frequency_in_hz_is_the_same_drive_as_omega(capsys):
    """``--frequency F`` is ``--omega 2 pi F`` exactly: the same exponent to the last bit."""
    common = ["lyapunov", "--preset", "experiment-h45", "--F1", "5", "--settle", "20", "--periods", "100",
              "--from-rest", "--json"]
    by_hz = _json(capsys, common + ["--frequency", str(F_RIG)])
    by_omega = _json(capsys, common + ["--omega", repr(2.0 * math.pi * F_RIG)])
    assert by_hz["omega"] == by_omega["omega"] == 2.0 * math.pi * F_RIG
    assert by_hz["exponents"] == by_omega["exponents"]


def test_bifurcation_frequency_range_sweeps_omega_in_hz(capsys):
    report = _json(capsys, ["bifurcation", "--preset", "experiment-h45", "--F1", "2",
                            "--frequency", "340:360:20", "--hold", "60", "--window", "32",
                            "--no-lyapunov", "--json"])
    assert report["parameter"] == "omega"
    assert [lv["omega"] for lv in report["levels"]] == pytest.approx([2 * math.pi * 340, 2 * math.pi * 360],
                                                                      rel=1e-12)
    assert [lv["label"] for lv in report["levels"]] == ["P1", "P1"]


@pytest.mark.parametrize("argv, option", [
    (["bifurcation", "--F1", "0.3", "--frequency", "1"], "--frequency"),
    (["threshold", "--frequency", "0.1"], "--frequency"),
    (["lyapunov", "--F1", "0.3", "--frequency", "2"], "--frequency"),
    (["lyapunov", "--preset", "experiment-h45", "--F1", "3", "--frequency", "-350"], "--frequency"),
    (["bifurcation", "--F1", "0.3", "--omega", "0.8", "--frequency", "1"], "--frequency"),
])
def test_bad_frequency_exits_2_in_one_line(argv, option, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert option in err and len(err.strip().splitlines()) == 1


def test_parameters_reach_every_worker_process(tmp_path, capsys):
    """A from-rest sweep on 2 processes with ``--parameters``: each level equals the same level
    run here on ``Preset.with_load`` of the file's values (the reference), and differs from the
    identified load's (a tenth of beta_0 lets 10 N escape, where the identified beads hold it)."""
    path = _params(tmp_path)
    argv = ["bifurcation", "--preset", "experiment-h45", "--F1", "4:10:6", "--from-rest", "--workers", "2",
            "--hold", "60", "--window", "32", "--no-lyapunov", "--json"]
    light = _json(capsys, argv + ["--parameters", str(path)])
    identified = _json(capsys, argv)
    config = SweepConfig(preset="experiment-h45", values=(4.0, 10.0), mode=SweepMode.FROM_REST,
                         hold_periods=60, analysis_periods=32, lyapunov=False, load=LIGHT_BEADS)
    assert config.build_preset().oscillator == get_preset("experiment-h45").with_load(LIGHT_BEADS).oscillator
    reference = run_from_rest(config, workers=1)
    assert [lv["label"] for lv in light["levels"]] == [lv.response.label for lv in reference.levels]
    np.testing.assert_array_equal(light["levels"][0]["section_x"], reference.levels[0].section[:, 0])
    assert [lv["label"] for lv in identified["levels"]] == ["P1", "P1"]
    assert light["levels"][1]["label"] == "escaped"


def test_parameters_file_order_and_q(tmp_path):
    """``--q`` overrides the file's order, as in simulate; the file's other values stay."""
    load = LoadParameters(order=1.3, viscous_coefficient=20.0)
    config = SweepConfig(preset="experiment-h45", order=1.6, values=(1.0,), load=load)
    preset = config.build_preset()
    assert preset.oscillator.order == 1.6
    assert preset.beam_system.load.viscous_coefficient == 20.0
    assert SweepConfig(preset="experiment-h45", values=(1.0,), load=load).build_preset().oscillator.order == 1.3
    from granbeam.fmu_model.errors import ParameterError

    with pytest.raises(ParameterError, match="parameters"):
        SweepConfig(preset="validation", values=(1.0,), load=load)
