"""Identification of the bead load (docs/identify.md): scenes that carry the load in SI, the
harmonic-balance and output-error stages on real rig logs (written by the in-process runner and
read back by the replay's reader), and the command's bad-input cases."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from granbeam.fmu_model import get_preset
from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.parameter_file import LoadParameters
from granbeam.shaker_bridge.scene import parse_scene
from granbeam.shaker_bridge.scene_beam import plant_model, plant_modal_system

BASE_SCENE = """
[scene]
name = "identify-test"

[plant]
preset = "experiment-h45"
{plant}

[program]
kind = "levels"
frequency = 300.0
amplitudes = [0.1]
holds = [0.01]

[daq]
sample_rate = 20000.0
block_size = 1000

[exciter]
force_constant = 10.0

[gauges]
positions = [0.095, 0.110, 0.125]
noise = 0.0
"""

OTHER_LOAD = LoadParameters(linear_stiffness=1.4e6, cubic_stiffness=-2.5e15, order=1.25,
                            viscous_coefficient=20.0, modal_damping=3.0)
OTHER_TABLES = """
[plant.load]
linear_stiffness = 1.4e6
cubic_stiffness = -2.5e15
order = 1.25
viscous_coefficient = 20.0

[plant.damping]
modal = 3.0
"""


def scene_text(plant: str = "", tables: str = "") -> str:
    return BASE_SCENE.format(plant=plant) + tables


def test_scene_load_is_the_preset_with_that_load():
    """A scene's [plant.load] and [plant.damping] give exactly the modal oscillator (and the N-mode
    system) of Preset.with_load with the same values: both go through LoadParameters.apply and
    BeamSystem.modal, so the numbers are equal, not close."""
    scene = parse_scene(scene_text(tables=OTHER_TABLES))
    assert scene.plant.parameters == OTHER_LOAD
    oscillator, system = plant_model(scene.plant, scene.gauges)
    by_hand = get_preset("experiment-h45").with_load(OTHER_LOAD)
    assert oscillator == by_hand.oscillator
    assert system.load == by_hand.beam_system.load
    modal, _, _ = plant_modal_system(scene.plant, scene.gauges)
    assert modal.modal_stiffness[0] == by_hand.oscillator.modal_stiffness
    assert modal.cubic_coupling[0, 0, 0, 0] == pytest.approx(by_hand.oscillator.cubic_stiffness, rel=1e-15)
    # docs/model.md section 3 by hand: k = (E I pi^4 + k_L L^4) / (2 L^3), beta_1 = beta_0 L / 2
    length, ei = 0.220, 210e9 * 0.028 * 0.0033**3 / 12.0
    assert oscillator.modal_stiffness == pytest.approx((ei * math.pi**4 + 1.4e6 * length**4) / (2 * length**3), rel=1e-13)
    assert oscillator.fractional_coefficient == pytest.approx(20.0 * length / 2.0, rel=1e-14)


def test_scene_keys_partly_given_keep_the_preset():
    scene = parse_scene(scene_text(tables="[plant.load]\ncubic_stiffness = -1e15\n"))
    oscillator, system = plant_model(scene.plant, scene.gauges)
    preset = get_preset("experiment-h45")
    assert system.load.cubic_stiffness == -1e15
    assert system.load.linear_stiffness == preset.beam_system.load.linear_stiffness
    assert oscillator.modal_damping == preset.oscillator.modal_damping
    # the scaled keys act on the beam with the SI load: zeta relative to its m and omega_0
    scene = parse_scene(scene_text(plant="damping_ratio = 0.05", tables="[plant.load]\nlinear_stiffness = 3e6\n"))
    oscillator, _ = plant_model(scene.plant, scene.gauges)
    assert oscillator.modal_damping == pytest.approx(2 * 0.05 * oscillator.modal_mass * oscillator.natural_frequency,
                                                     rel=1e-14)


@pytest.mark.parametrize("plant, tables, names", [
    ("", "[plant.load]\nstiffness = 1e6\n", "plant.load.stiffness"),
    ("", "[plant.load]\norder = 2.0\n", "plant.load.order"),
    ("", "[plant.load]\nlinear_stiffness = -1.0\n", "plant.load.linear_stiffness"),
    ("", "[plant.damping]\nmodal = 'high'\n", "plant.damping.modal"),
    ("", "[plant.beads]\norder = 1.5\n", "plant.beads"),
    ("order = 1.3", "[plant.load]\norder = 1.4\n", "plant.order"),
    ("damping_ratio = 0.1", "[plant.damping]\nmodal = 4.0\n", "plant.damping_ratio"),
    ("fractional = 0.1", "[plant.load]\nviscous_coefficient = 30.0\n", "plant.fractional"),
])
def test_bad_scene_load_is_refused_by_name(plant, tables, names):
    with pytest.raises(ParameterError) as error:
        parse_scene(scene_text(plant=plant, tables=tables))
    assert names in str(error.value)
    if plant:  # a key and its scaled counterpart: both are named
        assert tables.split("]")[0].split(".")[1] in str(error.value)


def test_bad_scene_load_exits_2_in_run(tmp_path):
    """granbeam run refuses the scene before any work: exit 2, one line naming the key and range."""
    path = tmp_path / "bad.toml"
    path.write_text(scene_text(tables="[plant.load]\norder = 2.5\n"))
    done = subprocess.run([sys.executable, "-m", "granbeam", "run", str(path), "--fast",
                           "--out", str(tmp_path / "x.mcap")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "plant.load.order" in lines[0] and "Traceback" not in done.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_log_records_the_load_and_the_replay_rebuilds_it(tmp_path):
    """The log's scene metadata carries the load: the replay's reader rebuilds the same beam, and the
    Melnikov bridge's threshold equals the one of Preset.with_load by hand (same code, same numbers)."""
    from granbeam.analysis.melnikov import chaos_threshold
    from granbeam.analysis.replay import read_log
    from granbeam.analysis.replay.melnikov_bridge import melnikov_threshold
    from granbeam.shaker_bridge.direct_log import write_direct_log

    scene = parse_scene(scene_text(tables=OTHER_TABLES))
    log = read_log(write_direct_log(scene, tmp_path / "load.mcap"))
    assert log.scene.plant.parameters == OTHER_LOAD
    by_hand = get_preset("experiment-h45").with_load(OTHER_LOAD)
    assert plant_model(log.scene.plant, log.scene.gauges)[0] == by_hand.oscillator
    threshold = melnikov_threshold(log, 300.0)
    expected = chaos_threshold(by_hand.oscillator, 2 * math.pi * 300.0, by_hand.beam_system.drive_factor)
    assert threshold.drive_force == pytest.approx(expected.drive_force, rel=1e-14)
    # the plain-data form of the scene (Scene.to_dict) rebuilds the same load too
    from granbeam.shaker_bridge.rig_log.reader import scene_from_dict

    assert scene_from_dict(scene.to_dict()).plant.parameters == OTHER_LOAD


def test_stepped_sine_program_plays_one_frequency_a_level():
    from granbeam.shaker_bridge.chain import Generator

    scene = parse_scene(scene_text().replace("holds = [0.01]", "holds = [0.01, 0.01]\nfrequencies = [250.0, 400.0]")
                        .replace("amplitudes = [0.1]", "amplitudes = [0.1, 0.2]"))
    generator = Generator(scene.program, 20000.0, scene.program.duration)
    assert [(s.start, s.amplitude, s.frequency) for s in generator.settings] == [(0, 0.1, 250.0), (200, 0.2, 400.0)]
    with pytest.raises(ParameterError, match="program.frequencies"):
        parse_scene(scene_text().replace("holds = [0.01]", "holds = [0.01]\nfrequencies = [250.0, 400.0]"))
