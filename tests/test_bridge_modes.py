"""Several Galerkin modes on the virtual rig (``plant.modes``): scene key, plant, log, replay.

The 3-mode run is a real rig run (Zenoh on 127.0.0.1, fast pacing) read back from
its MCAP file; the reference is an independent ``ModalSystemSolver.run`` of the
recorded force history in one call, built from ``fmu_model`` directly.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from granbeam.fmu_model import SolverOptions, get_preset
from granbeam.analysis.cli import main
from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.modes import ModalProjection, ModalSystemSolver, beam_modal_system
from granbeam.shaker_bridge.chain import bridge_strain
from granbeam.shaker_bridge.mcap_tools import read_metadata, read_signals
from granbeam.shaker_bridge.plant import substeps_per_sample
from granbeam.shaker_bridge.rig import RunOptions, run_scene
from granbeam.shaker_bridge.rig_log.reader import read_run
from granbeam.shaker_bridge.scene import load_scene, parse_scene

from test_bridge import ROOT

OFF_CENTRE = ROOT / "scenes" / "off-centre-modes.toml"


def _scene_text(modes: int, holds: str = "[0.2, 0.2]", noise: str = "0.0") -> str:
    """The shipped off-centre scene, shortened to two levels, gauge noise set to ``noise``."""
    text = OFF_CENTRE.read_text()
    text = text.replace("modes = 3", f"modes = {modes}")
    text = text.replace("amplitudes = [0.6707, 0.80, 0.90]", "amplitudes = [0.6707, 0.80]")
    text = text.replace("holds = [0.3, 0.3, 0.3]", f"holds = {holds}")
    text = text.replace("noise = 2e-7", f"noise = {noise}")
    return text.replace('prefix = "granbeam/rig"', f'prefix = "test/modes{modes}"')


@pytest.mark.parametrize("value", ["0", "6", '"three"', "2.0", "true"])
def test_modes_key_is_checked(value):
    text = OFF_CENTRE.read_text().replace("modes = 3", f"modes = {value}")
    with pytest.raises(ParameterError, match=r"plant\.modes") as info:
        parse_scene(text)
    assert "1 .. 5" in str(info.value)


def test_drive_position_key_is_checked():
    for value in ("0.0", "0.22", "-0.01"):
        with pytest.raises(ParameterError, match=r"plant\.drive_position"):
            parse_scene(OFF_CENTRE.read_text().replace("drive_position = 0.065", f"drive_position = {value}"))


def test_one_mode_is_the_default_and_the_shipped_scene_has_three():
    assert parse_scene("[scene]\nname = 'x'\n").plant.modes == 1
    assert load_scene(OFF_CENTRE).plant.modes == 3


def _reference(scene, force: np.ndarray) -> tuple[np.ndarray, ModalProjection]:
    """Modal amplitudes (samples, 3) of the recorded force history in one solver call,
    the model built from fmu_model alone (docs/model.md section 3) with the scene's overrides:
    c = 2 zeta m omega_1 and beta_1 = b m omega_1^(2-q) on every mode."""
    p = scene.plant
    system = get_preset(p.preset).beam_system.with_order(p.order)
    system = dataclasses.replace(system, drive_position=p.drive_position,
                                 gauge_positions=scene.gauges.positions)
    modal = beam_modal_system(system, p.modes)
    m, omega1 = modal.modal_mass[0], modal.natural_frequencies[0]
    modal = dataclasses.replace(
        modal, modal_damping=np.full(p.modes, 2.0 * p.damping_ratio * m * omega1),
        fractional_coefficient=p.fractional * m * omega1 ** (2.0 - p.order))
    sub = substeps_per_sample(p, scene.daq.sample_rate)
    options = SolverOptions(step=scene.daq.sample_interval / sub, tolerance=p.tolerance)
    solver = ModalSystemSolver(modal, options)
    intervals = force.size - 1
    node_force = np.interp(np.arange(intervals * sub + 1) / sub, np.arange(force.size), force)
    trajectory = solver.run(solver.initial_state(), intervals * sub * options.step, record_every=sub,
                            node_force=node_force)
    assert trajectory.displacement.shape == (intervals, p.modes)  # the samples after t = 0
    modal_t = np.vstack([np.zeros((1, p.modes)), trajectory.displacement])  # at rest at t = 0
    return modal_t, ModalProjection.of(system, p.modes)


def _fixed_point_tolerance(path, channel: str, reference: np.ndarray) -> float:
    """Largest allowed |logged - reference| of a beam channel re-run from the logged force:
    half the channel's step, plus the response to the force's rounding (half a step,
    2**-21 = 4.8e-7 of the largest level's force) times 10, the beam's dynamic gain
    (Q = 1 / 2 zeta = 2.5 at resonance, more near the saddle; 1.7 measured on this scene)."""
    meta = read_run(path).channels[channel].metadata
    return 0.5 * float(meta["adc_scale"]) + 10.0 * 2.0**-21 * np.max(np.abs(reference))


@pytest.fixture(scope="module")
def three_mode_run(tmp_path_factory):
    scene = parse_scene(_scene_text(3))
    out = tmp_path_factory.mktemp("modes") / "three.mcap"
    result = run_scene(scene, out, RunOptions())
    assert result.complete and not result.errors, result.errors
    return scene, out, result


@pytest.mark.integration
def test_three_mode_log_matches_a_direct_modal_solve(three_mode_run):
    scene, out, result = three_mode_run
    assert result.gaps == 0
    signals = read_signals(out, scene.rig.prefix)
    expected = {"generator/command", "amplifier/current", "exciter/force", "force_sensor/voltage",
                "beam/displacement", "beam/strain/0", "beam/strain/1", "beam/strain/2",
                "gauge/0", "gauge/1", "gauge/2"}
    assert set(signals) == expected
    n = int(round(scene.program.duration * scene.daq.sample_rate))
    dt = scene.daq.sample_interval
    for sig in signals.values():  # no gaps: every block in order, every sample on the clock
        assert sig.seqs == list(range(len(sig.seqs))) and sig.samples.size == n
        np.testing.assert_allclose(np.diff(sig.time), dt, rtol=1e-6)
    force = signals["exciter/force"].samples
    modal, projection = _reference(scene, force)
    assert modal.shape == (n, 3)
    # the plant runs the same solver block by block from saved states; what differs is the
    # log's fixed point (rig_log/channels.py): each beam sample is at most half its step off,
    # and the reference is driven by the logged force, rounded by up to half its step
    # (2**-21 of the largest level's force)
    midspan = modal @ projection.midspan_factors
    np.testing.assert_allclose(signals["beam/displacement"].samples, midspan,
                               rtol=0, atol=_fixed_point_tolerance(out, "beam/displacement", midspan))
    lsb = 2.0 * scene.gauges.adc_range / 2**scene.gauges.adc_bits
    g = scene.gauges
    for i in range(3):
        strain = modal @ projection.strain_factors[i]
        assert np.max(np.abs(strain)) > 1e-6  # a real signal, well above the ADC step
        np.testing.assert_allclose(signals[f"beam/strain/{i}"].samples, strain,
                                   rtol=0, atol=_fixed_point_tolerance(out, f"beam/strain/{i}", strain))
        # gauge noise is 0 in this scene: the gauge differs from the strain by the ADC rounding,
        # half an LSB of bridge voltage = 0.5 lsb x 4 / (GF V_ex) in strain (x 1.01 for the
        # bridge's nonlinearity at these strains), plus the reference's response to the logged
        # force's rounding (as in _fixed_point_tolerance)
        measured = bridge_strain(signals[f"gauge/{i}"].samples, g.gauge_factor, g.excitation)
        np.testing.assert_allclose(measured, strain, rtol=0,
                                   atol=0.5 * lsb * 4.0 / (g.gauge_factor * g.excitation) * 1.01 + 10.0 * 2.0**-21
                                   * np.max(np.abs(strain)))
    # the modes matter: the strain differs from what mode 1 alone would give with these U_1
    single = modal[:, 0] * projection.strain_factors[0, 0]
    assert np.max(np.abs(signals["beam/strain/0"].samples - single)) > 0.05 * np.max(np.abs(single))
    plant = json.loads(read_metadata(out)["parameters"]["plant"])
    assert plant["modes"] == 3 and plant["strain_channels"] == ["beam/strain/0", "beam/strain/1",
                                                                  "beam/strain/2"]
    np.testing.assert_allclose(plant["modal_strain_factors_per_m"], projection.strain_factors, rtol=1e-15)


def _analyze(path, capsys) -> dict:
    assert main(["analyze", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.integration
def test_analyze_finds_the_gauges_out_of_phase_only_with_three_modes(three_mode_run, tmp_path, capsys):
    scene, out, _ = three_mode_run
    three = _analyze(out, capsys)
    assert [lv["gauges_in_phase"] for lv in three["levels"]] == [False, False]
    # the same scene, one mode, in the direct (no Zenoh) writer of the replay
    from granbeam.shaker_bridge.direct_log import write_direct_log

    one_path = write_direct_log(parse_scene(_scene_text(1, noise="2e-7")), tmp_path / "one.mcap")
    one = _analyze(one_path, capsys)
    assert [lv["gauges_in_phase"] for lv in one["levels"]] == [True, True]
    # the 3-mode gauges: fundamentals more than the criterion's 10 degrees apart
    assert max(abs(p) for p in three["levels"][0]["gauge_phase_deg"]) > 10.0
    assert max(abs(p) for p in one["levels"][0]["gauge_phase_deg"]) < 1.0
    # the Melnikov threshold is the single-mode theory (mode 1 at the drive) in both
    assert three["melnikov_threshold_F0"] == pytest.approx(one["melnikov_threshold_F0"], rel=1e-12)


def test_direct_log_of_three_modes_rebuilds_the_model(tmp_path):
    """The replay's reader rebuilds the 3-mode scene from the log's metadata."""
    from granbeam.shaker_bridge.direct_log import write_direct_log
    from granbeam.analysis.replay.log import read_log

    scene = parse_scene(_scene_text(3, holds="[0.05, 0.05]"))
    log = read_log(write_direct_log(scene, tmp_path / "d.mcap"))
    assert log.scene.plant.modes == 3 and log.scene.plant.drive_position == 0.065
    modal, projection = _reference(scene, log.channels["exciter/force"].samples)
    strain = modal @ projection.strain_factors[1]
    np.testing.assert_allclose(log.channels["beam/strain/1"].samples, strain, rtol=0,
                               atol=_fixed_point_tolerance(log.path, "beam/strain/1", strain))


@pytest.mark.integration
def test_fmu_plant_with_three_modes_matches_the_native_plant(tmp_path):
    """The FMU plant sets the FMU's ``modes`` and gauge positions and reads its midspan
    deflection and strains. Against the native 3-mode plant on the same 50 ms of an 8 N
    sine (from rest): the plants differ only in how the force is held between samples
    (the FMU: the interval's mean, the native plant: linear), a second-order difference,
    measured 6.5e-3, 1.6e-3, 4.0e-4 of the peak at 20, 40, 80 kHz (one mode: 4.0e-3 at
    20 kHz); so 3e-3 at 40 kHz. A wrong mode count or drive position is an O(5e-2) error."""
    from granbeam.shaker_bridge.fmu_plant import FmuPlant
    from granbeam.shaker_bridge.plant import NativePlant

    scene = parse_scene(OFF_CENTRE.read_text().replace("sample_rate = 20000.0", "sample_rate = 40000.0"))
    fs = scene.daq.sample_rate
    force = 8.0 * np.sin(2 * np.pi * scene.program.frequency * np.arange(2000) / fs)
    fmu = FmuPlant(scene.plant, fs, scene.gauges, tmp_path)
    try:
        from_fmu = fmu.process(force)
    finally:
        fmu.close()
    native = NativePlant(scene.plant, fs, scene.gauges).process(force)
    assert len(from_fmu.strains) == len(native.strains) == 3
    for a, b in zip((from_fmu.midspan, *from_fmu.strains), (native.midspan, *native.strains)):
        peak = np.max(np.abs(b))
        assert peak > 1e-6
        assert np.max(np.abs(a - b)) < 3e-3 * peak
