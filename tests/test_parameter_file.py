"""The parameters file (``fmu_model.parameter_file``): what identify writes and every command takes.

References: the preset's own ``BeamSystem`` built with the same values by hand, and the closed-form
modal projection of docs/model.md section 3 (k = (EI n^4 pi^4 + k_L L^4) / (2 L^3))."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace

import pytest

from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.parameter_file import LoadParameters, load_parameters
from granbeam.fmu_model.parameters import BeamSystem
from granbeam.fmu_model.presets import get_preset

IDENTIFIED = LoadParameters(linear_stiffness=3.1e6, cubic_stiffness=-0.9e15, order=1.31,
                            viscous_coefficient=22.5, modal_damping=4.2)


def test_a_file_round_trips_and_sets_the_preset_as_by_hand(tmp_path):
    path = tmp_path / "params.toml"
    path.write_text(IDENTIFIED.to_toml("identified by hand"))
    assert load_parameters(path) == IDENTIFIED
    preset = get_preset("experiment-h45").with_load(IDENTIFIED)
    system = BeamSystem()
    by_hand = replace(system, load=replace(system.load, linear_stiffness=3.1e6, cubic_stiffness=-0.9e15,
                                           order=1.31, viscous_coefficient=22.5),
                      damping=replace(system.damping, modal=4.2))
    assert preset.beam_system == by_hand and preset.oscillator == by_hand.modal()
    beam, length = system.beam, system.beam.length
    k = (beam.bending_stiffness * math.pi**4 + 3.1e6 * length**4) / (2 * length**3)
    assert preset.oscillator.modal_stiffness == pytest.approx(k, rel=1e-14)
    assert preset.oscillator.modal_damping == 4.2 and preset.oscillator.order == 1.31


def test_absent_keys_keep_the_presets_values(tmp_path):
    path = tmp_path / "params.toml"
    path.write_text("[load]\norder = 1.25\n")
    preset = get_preset("experiment-h45")
    changed = preset.with_load(load_parameters(path))
    assert changed.beam_system == preset.beam_system.with_order(1.25)


@pytest.mark.parametrize("text, name", [
    ("[load]\norder = 2.5\n", "load.order"),
    ("[load]\nlinear_stiffness = -1.0\n", "load.linear_stiffness"),
    ("[damping]\nmodal = -3\n", "damping.modal"),
    ("[load]\nordr = 1.3\n", "load.ordr"),
    ("[loads]\norder = 1.3\n", "loads"),
    ("[load]\norder = 'x'\n", "load.order"),
    ("[load]\norder = nan\n", "load.order"),
    ("[load\n", "--parameters"),
])
def test_a_bad_file_names_the_key_and_the_range(tmp_path, text, name):
    path = tmp_path / "params.toml"
    path.write_text(text)
    with pytest.raises(ParameterError) as raised:
        load_parameters(path)
    assert name in str(raised.value)


def test_the_validation_preset_refuses_a_load_in_si():
    with pytest.raises(ParameterError, match="physical preset"):
        get_preset("validation").with_load(IDENTIFIED)


def test_simulate_and_melnikov_take_the_file(tmp_path):
    path = tmp_path / "params.toml"
    path.write_text(IDENTIFIED.to_toml())
    from granbeam.analysis.melnikov import chaos_threshold

    expected = chaos_threshold(get_preset("experiment-h45").with_load(IDENTIFIED).oscillator, 2 * math.pi * 350.0)
    result = subprocess.run([sys.executable, "-m", "granbeam", "melnikov", "--preset", "experiment-h45",
                             "--parameters", str(path), "--json"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["threshold_F1"] == pytest.approx(expected.modal_force, rel=1e-12)
    bad = tmp_path / "bad.toml"
    bad.write_text("[load]\norder = 2.5\n")
    result = subprocess.run([sys.executable, "-m", "granbeam", "simulate", "--preset", "experiment-h45",
                             "--parameters", str(bad)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "load.order" in result.stderr


def test_values_by_variable_name_round_trip():
    """``from_values`` is the inverse of ``values`` (the FMU variable names identify and the FMU use)."""
    assert LoadParameters.from_values(IDENTIFIED.values()) == IDENTIFIED
    assert LoadParameters.from_values({"load.order": 1.25}) == LoadParameters(order=1.25)
    with pytest.raises(ParameterError, match="load.ordr"):
        LoadParameters.from_values({"load.ordr": 1.25})
