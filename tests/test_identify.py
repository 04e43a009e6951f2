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


# ----------------------------------------------------------------------------- identification

from pathlib import Path  # noqa: E402

from granbeam.analysis import identification as ident  # noqa: E402

SWEEP = Path(__file__).resolve().parents[1] / "scenes" / "identify-sweep.toml"
H45 = LoadParameters(2.3e6, -1.6e15, 1.493, 47.78, 5.10912)
# two loads of the range a lab may meet (docs/identify.md): light beads at low q, stiff beads at high q
LIGHT = LoadParameters(1.6e6, -2.2e15, 1.22, 30.0, 4.0)
STIFF = LoadParameters(3.6e6, -0.8e15, 1.78, 12.0, 6.5)


def sweep_text(load: LoadParameters | None = None, noise: float | None = None, program: str | None = None,
               seed: int | None = None) -> str:
    """The identify-sweep scene with another load ([plant.load], [plant.damping]), gauge noise, program."""
    text = SWEEP.read_text()
    if noise is not None:
        text = text.replace("noise = 2e-7", f"noise = {noise!r}")
    if seed is not None:
        text = text.replace("seed = 1", f"seed = {seed}")
    if program is not None:
        head, rest = text.split("[program]", 1)
        text = head + program + "\n[daq]" + rest.split("[daq]", 1)[1]
    if load is not None:
        values = {k: v for k, v in load.values().items()}
        tables = "\n[plant.load]\n" + "".join(f"{k.split('.', 1)[1]} = {v!r}\n" for k, v in values.items()
                                             if k.startswith("load.")) + \
            f"\n[plant.damping]\nmodal = {values['damping.modal']!r}\n"
        text = text.replace("[program]", tables + "\n[program]", 1)
    return text


def write_log(tmp_path, name: str, text: str):
    from granbeam.analysis.replay import read_log
    from granbeam.shaker_bridge.direct_log import write_direct_log

    return read_log(write_direct_log(parse_scene(text, f"{name}.toml"), tmp_path / f"{name}.mcap"))


@pytest.mark.slow
@pytest.mark.parametrize("truth", [H45, LIGHT, STIFF], ids=["experiment-h45", "light-q1.22", "stiff-q1.78"])
def test_stage2_recovers_every_parameter_from_a_noise_free_sweep(tmp_path, truth):
    """Gauge noise 0 (only the 24-bit ADC's rounding of 2.4e-11 V, 1e-4 of the smallest level's
    strain): the output error plays the same plant code as the rig, so its optimum is the truth up to
    that rounding and the force channel's fixed point (1e-6 of its peak); every free parameter is
    required within 1e-3 relative. The light load escapes at the sweep's 2 N level at 220 Hz: that
    level is left out by name and the fit uses the ones before it."""
    log = write_log(tmp_path, "sweep", sweep_text(truth, noise=0.0))
    result = ident.identify([log])
    for name, expected in truth.values().items():
        estimate = result.estimates[name]
        assert estimate.free
        assert estimate.value == pytest.approx(expected, rel=1e-3), name
        # the interval of a noise-free fit is about the rounding: it may miss by a few of its widths
        assert abs(estimate.value - expected) <= max(20 * estimate.stderr, 1e-6 * abs(expected)), name
        if name in ("load.linear_stiffness", "load.order"):
            # stage 1 only starts stage 2: near q = 1 (and with c a few % of the damping) beta_0 and c
            # trade off in it, so only k_L and q are held, to 5 %
            assert result.stage1.estimates[name].value == pytest.approx(expected, rel=0.05), name
    for residual in result.residuals:
        assert residual.rms < 3.0 * residual.noise
    summary = result.summary()
    assert set(summary) == {"parameters", "stage1", "correlation", "levels_used", "levels_left_out",
                            "residual", "wall_s"}
    for item in result.levels_left_out:
        assert item.why  # every level left out says why


def test_held_out_program_is_predicted_to_the_gauge_noise(tmp_path):
    """Parameters identified from the sweep (default gauge noise 2e-7 V, c fixed as the study did)
    predict a different program (levels at 300 Hz and 260 Hz the sweep does not hold, another noise
    seed): the gauges' residual equals their noise to within 5 % (the noise of an rms over 3 x 8000
    samples is 0.5 %; a 2 % model error would add 0.25 microstrain to a 0.2 noise)."""
    log = write_log(tmp_path, "sweep", sweep_text())
    result = ident.identify([log], fixed=LoadParameters(modal_damping=5.10912))
    other = write_log(tmp_path, "other", sweep_text(seed=7, program="""[program]
kind = "levels"
frequency = 300.0
frequencies = [300.0, 300.0, 260.0]
amplitudes = [0.05, 0.15, 0.1]
holds = [0.12, 0.12, 0.16]
"""))
    data = ident.read_identification_data(other)
    predicted = ident.simulate_strains(data, result.parameters())
    residual = predicted - data.strains[:, :data.stage2_end]
    truth = ident.simulate_strains(data, H45)
    assert np.sqrt(np.mean((truth - data.strains[:, :data.stage2_end]) ** 2, axis=1)) == \
        pytest.approx(data.strain_noise, rel=0.03)  # the check can tell: the true model leaves the noise
    rms = np.sqrt(np.mean(residual**2, axis=1))
    assert np.all(rms <= 1.05 * data.strain_noise), (rms, data.strain_noise)
    # and a model off by the stage-1 spread would not pass: c doubled changes the response visibly
    wrong = ident.simulate_strains(data, LoadParameters(**{**dataclass_values(result.parameters()),
                                                            "viscous_coefficient": 1.2 * 47.78}))
    assert np.sqrt(np.mean((wrong - data.strains[:, :data.stage2_end]) ** 2)) > 1.1 * data.strain_noise[0]


def dataclass_values(parameters: LoadParameters) -> dict:
    import dataclasses

    return {f.name: getattr(parameters, f.name) for f in dataclasses.fields(parameters)}


def test_levels_that_cannot_be_used_are_named(tmp_path):
    """The default route-to-chaos scene: period 1, period 1, period 2, period 4, chaos. Only the
    period-1 levels are used; the others are left out, each with why (docs/replay.md classifies them)."""
    from granbeam.analysis.replay import read_log
    from granbeam.shaker_bridge.direct_log import write_direct_log
    from granbeam.shaker_bridge.scene import default_scene

    log = read_log(write_direct_log(default_scene(), tmp_path / "route.mcap"))
    data = ident.read_identification_data(log)
    assert [u.in_stage1 for u in data.levels] == [True, True, False, False, False]
    assert data.levels[2].stage1_note.startswith("period 2") and data.levels[3].stage1_note.startswith("period 4")
    assert not data.levels[2].why and not data.levels[3].why  # the output error plays them: stable orbits
    assert data.levels[4].why.startswith("chaotic")
    assert data.stage2_end == data.levels[4].start  # the output error stops before the chaotic level
    # two settled period-1 levels cannot start five parameters: one clear line
    with pytest.raises(ident.IdentificationError, match="2 settled period-1 level"):
        ident.identify([log])


def test_escaped_level_is_left_out_and_the_rest_fitted(tmp_path):
    program = """[program]
kind = "levels"
frequency = 200.0
frequencies = [150.0, 200.0, 250.0, 300.0, 350.0, 220.0]
amplitudes = [0.05, 0.05, 0.05, 0.05, 0.05, 3.0]
holds = [0.12, 0.12, 0.12, 0.12, 0.12, 0.1]
"""
    log = write_log(tmp_path, "escape", sweep_text(noise=0.0, program=program))
    data = ident.read_identification_data(log)
    assert data.levels[-1].why.startswith("escaped") or data.levels[-1].why.startswith("no samples")
    assert all(u.in_stage1 for u in data.levels[:-1])
    result = ident.identify([log], fixed=LoadParameters(modal_damping=5.10912, cubic_stiffness=-1.6e15))
    assert [u.number for u in result.levels_left_out] == [5]
    assert result.estimates["load.linear_stiffness"].value == pytest.approx(2.3e6, rel=1e-3)


def test_caputo_start_up_tail_decays_as_t_to_minus_q_minus_1():
    """docs/identify.md, how long to hold a level: from rest under F sin(omega t) the response of
    m u'' + c u' + k u + beta D^q u is the steady state Im(F e^{i omega t} / Z(i omega)), the poles'
    part (exponential) and the branch cut of Z(s)^(-1) = (m s^2 + c s + k + beta s^q)^(-1) on the
    negative axis, whose contribution for t > 0 is

        u_cut(t) = -(1/pi) integral_0^inf e^{-r t} Im[ F omega / ((r^2 + omega^2) Z(r e^{i pi})) ] dr

    (quadrature: the independent reference), with the asymptotic series
    u_cut ~ (F/omega) [-(beta/k^2) t^(-q-1)/Gamma(-q) + (2 c beta/k^3) t^(-q-2)/Gamma(-q-1)].
    The solver's u - u_ss is checked against the quadrature to 2 % at t = 40 and 60 (the poles'
    part, here e^-(t) or faster, and the fast kernel's 1e-12 are below that), and against the two
    terms of the series to 6 % (the next term is of relative size 3 (q+1)(q+2) c^2 / (k t)^2)."""
    from scipy import integrate

    from granbeam.fmu_model import HarmonicDrive, ModalOscillator, Solver, SolverOptions

    m, c, k, beta, q, F, omega = 1.0, 2.0, 1.0, 1.0, 1.5, 1.0, 1.0
    solver = Solver(ModalOscillator(m, c, k, 0.0, beta, q), SolverOptions(step=0.002, tolerance=1e-12))
    trajectory = solver.run(solver.initial_state(), 60.0, HarmonicDrive(F, omega), record_every=500)
    t, u = trajectory.time, trajectory.displacement
    z = k - m * omega**2 + 1j * c * omega + beta * (1j * omega) ** q
    steady = np.imag(F * np.exp(1j * omega * t) / z)

    def cut(when: float) -> float:
        def integrand(r):
            zr = m * r * r - c * r + k + beta * r**q * np.exp(1j * np.pi * q)
            return math.exp(-r * when) * (1.0 / zr).imag * F * omega / (r * r + omega**2)
        return -integrate.quad(integrand, 0.0, np.inf, limit=200)[0] / math.pi

    for when in (40.0, 60.0):
        i = int(np.argmin(np.abs(t - when)))
        deviation = u[i] - steady[i]
        assert deviation == pytest.approx(cut(t[i]), rel=0.02), when
        series = (F / omega) * (-(beta / k**2) * t[i] ** (-q - 1) / math.gamma(-q)
                                + (2 * c * beta / k**3) * t[i] ** (-q - 2) / math.gamma(-q - 1))
        assert deviation == pytest.approx(series, rel=0.06), when
    # the power law, not an exponential: from 40 to 60 the tail falls by (60/40)^-(q+1) x (1 +- 6 %)
    i40, i60 = int(np.argmin(np.abs(t - 40.0))), int(np.argmin(np.abs(t - 60.0)))
    ratio = (u[i60] - steady[i60]) / (u[i40] - steady[i40])
    assert ratio == pytest.approx(cut(t[i60]) / cut(t[i40]), rel=0.02)
    assert 0.2 < ratio < 0.5  # an exponential with the poles' rate (>= 1 1/s) would give < e^-20


def run_cli(argv, capsys):
    from granbeam.analysis.cli import main

    try:
        status = main(argv)
    except SystemExit as stop:
        status = stop.code
    captured = capsys.readouterr()
    return status, captured.out, captured.err


# a short stepped sine (8 levels of 0.12 s) for the command-line tests
SHORT_PROGRAM = """[program]
kind = "levels"
frequency = 200.0
frequencies = [150.0, 200.0, 250.0, 300.0, 350.0, 420.0, 220.0, 220.0]
amplitudes = [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.15, 0.3]
holds = [0.12, 0.12, 0.12, 0.12, 0.12, 0.12, 0.12, 0.12]
"""


def test_identify_json_interface_and_params_file(tmp_path, capsys):
    """--json prints exactly the documented object; --out writes a parameters file every command takes."""
    import json

    from granbeam.fmu_model.parameter_file import load_parameters
    from granbeam.shaker_bridge.direct_log import write_direct_log

    path = write_direct_log(parse_scene(sweep_text(noise=0.0, program=SHORT_PROGRAM), "short.toml"), tmp_path / "short.mcap")
    out = tmp_path / "params.toml"
    report = tmp_path / "report"
    status, stdout, stderr = run_cli(["identify", str(path), "--fix", "damping.modal=5.10912", "--json",
                                      "--out", str(out), "--report", str(report)], capsys)
    assert status == 0, stderr
    summary = json.loads(stdout)
    assert json.loads((report / "summary.json").read_text()) == summary
    assert (report / "identification.png").stat().st_size > 10_000
    assert set(summary) == {"parameters", "stage1", "correlation", "levels_used", "levels_left_out",
                            "residual", "wall_s"}
    names = ["load.linear_stiffness", "load.cubic_stiffness", "load.order", "load.viscous_coefficient",
             "damping.modal"]
    for block in ("parameters", "stage1"):
        assert list(summary[block]) == names
        for item in summary[block].values():
            assert set(item) == {"value", "stderr", "interval95", "free"}
            assert item["interval95"][0] <= item["value"] <= item["interval95"][1]
    assert summary["parameters"]["damping.modal"] == {"value": 5.10912, "stderr": 0.0,
                                                      "interval95": [5.10912, 5.10912], "free": False}
    assert set(summary["correlation"]) == set(names[:4])
    assert len(summary["levels_used"]) == 8 and summary["levels_left_out"] == []
    written = load_parameters(out)
    for name, value in written.values().items():
        assert value == pytest.approx(summary["parameters"][name]["value"], rel=1e-15)
    assert written.linear_stiffness == pytest.approx(2.3e6, rel=1e-3)


@pytest.mark.parametrize("extra, words", [
    (["--fix", "load.order=2.0"], "load.order"),
    (["--fix", "order=1.5"], "--fix"),
    (["--fix", "damping.modal=abc"], "--fix"),
    (["--free", "load.stiffness"], "--free"),
    (["--fix", "damping.modal=5", "--free", "damping.modal"], "--free"),
    (["--settle", "1.5"], "--settle"),
    (["--out", "params.txt"], "--out"),
])
def test_identify_bad_options_exit_2(tmp_path, capsys, extra, words):
    path = tmp_path / "none.mcap"
    path.write_bytes(b"")
    status, stdout, stderr = run_cli(["identify", str(path), *extra], capsys)
    assert status == 2
    assert len(stderr.strip().splitlines()) == 1 and words in stderr


def test_identify_log_without_force_channel_exits_2(tmp_path, capsys):
    """A scene without exciter and force sensor records no force: identification cannot start."""
    from granbeam.shaker_bridge.direct_log import write_direct_log

    text = scene_text().replace("[exciter]\nforce_constant = 10.0\n", "")
    path = write_direct_log(parse_scene(text, "noforce.toml"), tmp_path / "noforce.mcap")
    status, stdout, stderr = run_cli(["identify", str(path)], capsys)
    assert status == 2 and len(stderr.strip().splitlines()) == 1
    assert "no force channel" in stderr and "Traceback" not in stderr
    # an unusable log (every level too short to settle) is refused in one line naming why
    text = scene_text()
    path = write_direct_log(parse_scene(text, "short.toml"), tmp_path / "short.mcap")
    status, stdout, stderr = run_cli(["identify", str(path)], capsys)
    assert status == 2 and "no settled period-1 level" in stderr


def test_order_at_the_end_of_its_range_is_refused():
    with pytest.raises(ident.IdentificationError, match="1 < q < 2"):
        ident._check_order(1.00001, "stage 2")
    with pytest.raises(ident.IdentificationError, match="1 < q < 2"):
        ident._check_order(2.3, "stage 1")


def test_fmu_plant_is_given_the_scene_load():
    """The rig's FMU plant sets every value of [plant.load] and [plant.damping] on the FMU (the FMU's
    own variables, docs/fmu.md), so kind = "fmu" plays the same beam as the native plant."""
    from granbeam.shaker_bridge.fmu_plant import fmu_parameters

    scene = parse_scene(scene_text(tables=OTHER_TABLES))
    values = fmu_parameters(scene.plant, scene.daq.sample_rate, scene.gauges)
    for name, value in OTHER_LOAD.values().items():
        assert values[name] == pytest.approx(value, rel=1e-15), name


def test_backbone_of_the_figure():
    """The figure's backbone solves m omega^2 = k + beta_1 cos(q pi/2) omega^q + (3/4) gamma_1 A^2:
    with beta_1 = 0 it is the closed form sqrt((k + (3/4) gamma_1 A^2) / m) / (2 pi), and with the
    beads it satisfies the equation to the bisection's 1e-12."""
    from granbeam.analysis.figures.identification import backbone

    m, k, gamma_1 = 0.0797874, 333545.0, -1.32e14
    amplitudes = np.array([0.0, 10e-6, 30e-6])
    expected = np.sqrt((k + 0.75 * gamma_1 * amplitudes**2) / m) / (2 * math.pi)
    assert backbone(k, m, 0.0, 1.5, gamma_1, amplitudes) == pytest.approx(expected, rel=1e-12)
    beta_1, q = 5.2558, 1.493
    f = backbone(k, m, beta_1, q, gamma_1, amplitudes)
    w = 2 * math.pi * f
    residual = k + beta_1 * math.cos(q * math.pi / 2) * w**q + 0.75 * gamma_1 * amplitudes**2 - m * w**2
    assert np.all(np.abs(residual) < 1e-9 * k)
    assert f[2] < f[1] < f[0]  # softening: the backbone bends to lower frequency


def test_force_sensor_as_the_only_force_record(tmp_path):
    """A chain without an exciter channel (the lab's case: the force sensor is the record): the fit
    reads force_sensor/voltage over its sensitivity. Its noise (1e-4 V, 4.4 mN rms a sample, 2 % of
    the stepped sine's 0.2 N) enters the input: with gauge noise 0 the parameters still come within
    2e-3 (the beam filters the white input noise), and the residual warning names the force sensor."""
    text = sweep_text(noise=0.0).replace("[exciter]\nforce_constant = 10.0\nforce_limit = 45.0\n", "") \
        .replace("gain = 1.0\n", "gain = 10.0\n", 1)
    log = write_log(tmp_path, "sensor", text)
    assert "exciter/force" not in log.channels
    result = ident.identify([log], fixed=LoadParameters(modal_damping=5.10912))
    for name, expected in H45.values().items():
        assert result.estimates[name].value == pytest.approx(expected, rel=2e-3), name
    assert any("force sensor" in w for w in result.warnings)


def test_stage1_only_reports_harmonic_balance(tmp_path, capsys):
    """--stage1-only: the parameters are stage 1's, no simulation is fitted, the interface is the same."""
    import json

    from granbeam.shaker_bridge.direct_log import write_direct_log

    path = write_direct_log(parse_scene(sweep_text(noise=0.0, program=SHORT_PROGRAM), "s1.toml"), tmp_path / "s1.mcap")
    status, stdout, stderr = run_cli(["identify", str(path), "--stage1-only", "--json"], capsys)
    assert status == 0, stderr
    summary = json.loads(stdout)
    assert summary["parameters"] == summary["stage1"]
    assert summary["residual"]["evaluations"] == 0
    # harmonic balance alone: k_L and q to 1 % on these settled levels (docs/identify.md, stage 1)
    assert summary["parameters"]["load.linear_stiffness"]["value"] == pytest.approx(2.3e6, rel=0.01)
    assert summary["parameters"]["load.order"]["value"] == pytest.approx(1.493, rel=0.01)


@pytest.mark.slow
@pytest.mark.integration
def test_the_readme_example_runs(tmp_path):
    """README: `granbeam run scenes/identify-sweep.toml --fast --out sweep.mcap && granbeam identify
    sweep.mcap --out params.toml`, as a user runs it (the rig over Zenoh, then the command), from a
    folder with the repository's scenes/ beside it. With every parameter free and the default noise
    k_L, k_N and q come within 2 %, 5 % and 2 % (their 95 % intervals are 1.8 %, 4 % and 0.5 % wide with
    c fixed, RESULTS-identify), and the file is the one --parameters takes."""
    import json

    from granbeam.fmu_model.parameter_file import load_parameters

    (tmp_path / "scenes").symlink_to(SWEEP.parent)
    readme = (SWEEP.parents[1] / "README.md").read_text()
    line = next(x for x in readme.splitlines() if x.startswith("granbeam run scenes/identify-sweep.toml"))
    run_line, identify_line = (part.strip() for part in line.split("&&"))
    for command in (run_line, identify_line + " --json"):
        done = subprocess.run([sys.executable, "-m", "granbeam", *command.split()[1:]], capture_output=True,
                              text=True, timeout=280, cwd=tmp_path, stdin=subprocess.DEVNULL)
        assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    values = {name: item["value"] for name, item in summary["parameters"].items()}
    assert values["load.linear_stiffness"] == pytest.approx(2.3e6, rel=0.02)
    assert values["load.cubic_stiffness"] == pytest.approx(-1.6e15, rel=0.05)
    assert values["load.order"] == pytest.approx(1.493, rel=0.02)
    written = load_parameters(tmp_path / "params.toml")
    assert written.values() == pytest.approx(values, rel=1e-15)


@pytest.mark.slow
def test_identify_sweep_stays_below_escape_where_its_comments_say(tmp_path):
    """scenes/identify-sweep.toml at the eight corners of the range a lab may meet (k_L 1e6 / 4e6,
    q 1.2 / 1.8, beta_0 10 / 80) with the strongest softening, k_N = -3e15: the stepped sine never
    escapes; only the soft, low-q corners escape, at 220 Hz, from the levels the file names."""
    import itertools

    escapes = {}
    for k_l, q, beta_0 in itertools.product((1e6, 4e6), (1.2, 1.8), (10.0, 80.0)):
        load = LoadParameters(k_l, -3e15, q, beta_0, 5.10912)
        log = write_log(tmp_path, f"corner-{k_l:g}-{q}-{beta_0}", sweep_text(load, noise=0.0))
        data = ident.read_identification_data(log)
        escaped = [u.number for u in data.levels if u.why.startswith("escaped")]
        assert all(n >= 10 for n in escaped)  # never in the stepped sine (levels 0-9)
        if escaped:
            escapes[(k_l, q, beta_0)] = escaped[0]
    assert escapes == {(1e6, 1.2, 10.0): 11, (1e6, 1.2, 80.0): 12}  # 1 N and 2 N at 220 Hz
