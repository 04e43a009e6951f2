"""Round trips: a rig log, a parameters file (identified from the log, or written from the scene's
known load), ``granbeam fmu build --parameters`` and the FMU reproducing the log.

Without identification: a rig log of a scene with a non-default load, the
parameters file of that load, ``granbeam fmu build --parameters`` and the FMU, driven in fmpy
by the log's recorded force, reproducing the log's gauges to the gauge noise.

The parameters file is written from the load the scene gives the plant (a scene sets q and
the scaled damping and bead coefficient, docs/model.md section 4; the physical k_L, k_N,
beta_0 and c follow: c = 2 zeta m omega_0, beta_0 from beta_1 = b m omega_0^(2-q), linear in
beta_0), checked first against the scene's own oscillator. Its gauges' noise (2e-8 V rms, 2e-8
strain with GF = 2 and V_ex = 2 V) is the reference: the FMU's strain minus the gauges' must
have exactly that rms, and the FMU must sit far inside it from the plant's noise-free strain.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from granbeam.analysis.cli import main
from granbeam.analysis.replay import find_levels, read_log
from granbeam.analysis.signals import fit_sine
from granbeam.fmu_model import get_preset
from granbeam.fmu_model.fmu.reference_check import run_fmpy
from granbeam.fmu_model.parameter_file import LoadParameters, load_parameters
from granbeam.shaker_bridge.chain import bridge_strain
from granbeam.shaker_bridge.direct_log import write_direct_log
from granbeam.shaker_bridge.scene import load_scene, parse_scene
from granbeam.shaker_bridge.scene_beam import plant_model

pytestmark = pytest.mark.integration

GAUGE_NOISE = 2e-8  # V rms at the bridge = strain rms, 4 v / (GF V_ex) with GF = 2, V_ex = 2 V
SCENE = f"""
[scene]
name = "round-trip"
description = "q = 1.3, light damping, a stronger bead coefficient: two periodic levels"
[plant]
order = 1.3
damping_ratio = 0.1
fractional = 0.5
[program]
frequency = 260.4
amplitudes = [0.1, 0.25]
holds = [0.25, 0.25]
[amplifier]
[exciter]
[force_sensor]
[gauges]
noise = {GAUGE_NOISE}
"""


def scene_load(scene) -> LoadParameters:
    """The physical load and damping of the scene's plant (module docstring)."""
    oscillator, _ = plant_model(scene.plant, scene.gauges)
    base = get_preset(scene.plant.preset).beam_system.with_order(scene.plant.order)
    beta_0 = base.load.viscous_coefficient * oscillator.fractional_coefficient / base.modal().fractional_coefficient
    return LoadParameters(base.load.linear_stiffness, base.load.cubic_stiffness, scene.plant.order, beta_0,
                          oscillator.modal_damping)


def _fmu_strains(fmu, log, dt: float) -> dict[str, np.ndarray]:
    """The FMU's outputs at the log's samples 1, 2, ..., driven in fmpy by the log's exciter force.

    The rig's plant takes the force linear between samples; the FMU holds F_d over a step. Held
    over a whole sample, the mean of each segment weakens the fundamental by
    (pi f dt)^2 (1/2 + 1/6) against the linear force's (pi f dt)^2 / 3: 5.6e-4 at 260 Hz,
    5 x the noise's standard error on an amplitude. So the FMU steps ``substeps`` times a sample
    with the linear force at each substep's middle: (pi f dt / substeps)^2 / 6 = 1.7e-5."""
    force = log.channels["exciter/force"].samples
    substeps = 4
    k = np.arange((force.size - 1) * substeps)
    held = np.interp((k + 0.5) / substeps, np.arange(force.size), force)
    stepped = run_fmpy(fmu, {}, [dt / substeps] * held.size, list(held))
    out = {name: values[substeps - 1::substeps] for name, values in stepped.items()}  # at samples 1, 2 ...
    return out


def test_fmu_built_from_the_parameters_reproduces_the_log(tmp_path):
    scene = parse_scene(SCENE)
    params = tmp_path / "params.toml"
    params.write_text(scene_load(scene).to_toml("the load of scene round-trip"))
    oscillator, _ = plant_model(scene.plant, scene.gauges)
    rebuilt = load_parameters(params).apply(get_preset("experiment-h45").beam_system).modal()
    for name in ("modal_mass", "modal_damping", "modal_stiffness", "cubic_stiffness", "fractional_coefficient",
                 "order"):
        assert getattr(rebuilt, name) == pytest.approx(getattr(oscillator, name), rel=1e-12), name

    log_path = write_direct_log(scene, tmp_path / "rig.mcap")
    fmu = tmp_path / "beam.fmu"
    # the rig's solver step and memory tolerance (scene [plant] step and tolerance)
    assert main(["fmu", "build", "--parameters", str(params), "--out", str(fmu),
                 "--set", f"solver.internal_step={scene.plant.step}",
                 "--set", f"solver.tolerance={scene.plant.tolerance}",
                 "--set", "source.F0=0"]) == 0  # driven through F_d alone: the FMU's own sine source off

    log = read_log(log_path)
    dt = 1.0 / scene.daq.sample_rate
    out = _fmu_strains(fmu, log, dt)
    levels = find_levels(log)
    assert len(levels) == 2
    for i in range(3):
        model = out[f"strain[{i + 1}]"]
        plant = log.channels[f"beam/strain/{i}"].samples[1:]
        gauge = bridge_strain(log.channels[f"gauge/{i}"].samples[1:], 2.0, 2.0)
        peak = float(np.max(np.abs(plant)))
        assert peak > 100 * GAUGE_NOISE  # the beam moved well above the noise
        # the FMU against the noise-free plant: measured 0.009 of the gauge noise at most, 4e-5 of
        # the peak (the held force's 1.7e-5, the log's fixed-point force and strain, 2**-20 and
        # 2**-22 of their scales, docs/logs.md)
        assert np.max(np.abs(model - plant)) <= 0.02 * GAUGE_NOISE
        for level in levels:
            lo, hi = (level.start + level.stop) // 2, level.stop - 1  # the settled half of the level
            residual = model[lo:hi] - gauge[lo:hi]
            # what is left is the gauge noise itself: its rms estimate over n samples is within
            # 3 sqrt(1 / (2 n)) = 6 % of the truth (n = 2500), ADC steps (3e-10 rms) included
            assert np.sqrt(np.mean(residual**2)) == pytest.approx(GAUGE_NOISE, rel=3.0 / math.sqrt(2 * (hi - lo)))
            t = (lo + 1 + np.arange(hi - lo)) * dt
            omega = 2.0 * math.pi * level.frequency
            a_model, p_model = fit_sine(model[lo:hi], t, omega)
            a_gauge, p_gauge = fit_sine(gauge[lo:hi], t, omega)
            sigma = GAUGE_NOISE * math.sqrt(2.0 / (hi - lo))  # standard error of a fitted amplitude
            assert abs(a_model - a_gauge) <= 4.0 * sigma
            assert abs(math.remainder(p_model - p_gauge, 2.0 * math.pi)) <= 4.0 * sigma / a_gauge


SWEEP = Path(__file__).resolve().parents[1] / "scenes" / "identify-sweep.toml"


@pytest.mark.slow
def test_run_identify_build_and_the_fmu_reproduces_the_log(tmp_path):
    """The loop closed as a lab runs it: the identify sweep on the rig, `granbeam identify` (c fixed
    at the value measured in air, as the study did), `granbeam fmu build --parameters` with the
    identified file, and the FMU driven by the log's recorded force reproduces each periodic level
    of the log at the gauges to their noise: over the settled half of every level the FMU's strain
    minus the gauge's has the noise's rms (its estimate from n samples is within 3 sqrt(1 / (2 n))
    of the truth, 4 % more allowed for the identified parameters' own error; measured: at most 1.04
    times the noise over the 42 level-gauge pairs)."""
    scene = load_scene(SWEEP)
    noise = scene.gauges.noise  # V rms at the bridge = strain rms with GF = 2 and V_ex = 2 V
    log_path = write_direct_log(scene, tmp_path / "sweep.mcap")
    params = tmp_path / "params.toml"
    c_in_air = get_preset("experiment-h45").beam_system.damping.modal
    assert main(["identify", str(log_path), "--fix", f"damping.modal={c_in_air}", "--out", str(params),
                 "--json"]) == 0
    fmu = tmp_path / "lab.fmu"
    assert main(["fmu", "build", "--parameters", str(params), "--out", str(fmu),
                 "--set", f"solver.internal_step={scene.plant.step}",
                 "--set", f"solver.tolerance={scene.plant.tolerance}", "--set", "source.F0=0"]) == 0
    log = read_log(log_path)
    out = _fmu_strains(fmu, log, 1.0 / scene.daq.sample_rate)
    checked = 0
    for level in find_levels(log):
        lo, hi = (level.start + level.stop) // 2, level.stop - 1
        for i in range(3):
            gauge = bridge_strain(log.channels[f"gauge/{i}"].samples[1:], 2.0, 2.0)[lo:hi]
            if not np.all(np.isfinite(gauge)):
                continue  # an amplitude level that escapes is left out by identify too
            residual = out[f"strain[{i + 1}]"][lo:hi] - gauge
            rms = float(np.sqrt(np.mean(residual**2)))
            assert rms <= noise * (1.0 + 3.0 / math.sqrt(2 * (hi - lo)) + 0.04), (level.number, i, rms / noise)
            checked += 1
    assert checked >= 3 * 10  # at least the ten stepped-sine levels at every gauge
