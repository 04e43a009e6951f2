"""Route to chaos: classification, spectra, continuation sweeps, thresholds, CLI (docs/model.md section 6)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from granbeam.analysis.classify import (ClassifierOptions, ResponseClass, asymmetry, classify, section_period,
                               zero_one_test)
from granbeam.analysis.spectra import harmonic_content, welch_spectrum
from granbeam.analysis.sweep import (SweepConfig, SweepMode, build_solver, levels, map_parallel, run_from_rest,
                            run_sweep, sweep_step)
from granbeam.fmu_model import ParameterError
from granbeam.analysis.cli import main

SP = 32  # samples a forcing period in the synthetic signals


def _signal(periods, components, sp=SP, noise=0.0, seed=0):
    """x(t) = sum a sin(k w t + phase) sampled at sp points a period (period 1), and the
    section x at the end of each period."""
    t = np.arange(1, periods * sp + 1) / sp
    x = np.zeros_like(t)
    for amplitude, harmonic, phase in components:
        x += amplitude * np.sin(2 * math.pi * harmonic * t + phase)
    if noise:
        x += noise * np.random.default_rng(seed).standard_normal(t.size)
    section = x[sp - 1::sp]
    return x, section


@pytest.mark.parametrize("period", [1, 2, 4, 8])
def test_period_n_signals_are_classified_by_their_period(period):
    # the forcing harmonic plus a subharmonic 1/period: the section repeats after `period` points
    components = [(1.0, 1.0, 0.0), (0.3, 3.0, 0.2)]
    if period > 1:
        components.append((0.2, 1.0 / period, 0.4))
    x, section = _signal(64, components)
    response = classify(section, x, SP, lyapunov=-0.001)
    assert response.kind is ResponseClass.PERIODIC
    assert response.period == period
    assert response.label == f"P{period}"
    assert response.broadband_fraction < 1e-12  # every line sits on a bin k f / 16


def test_symmetry_and_the_even_harmonic():
    # odd harmonics only: x(t + T/2) = -x(t); adding a 2nd harmonic breaks it
    x, section = _signal(64, [(1.0, 1.0, 0.0), (0.3, 3.0, 0.0)])
    symmetric = classify(section, x, SP)
    assert symmetric.symmetric is True
    assert symmetric.asymmetry < 1e-12
    assert symmetric.even_fraction < 1e-20
    x, section = _signal(64, [(1.0, 1.0, 0.0), (0.3, 3.0, 0.0), (0.1, 2.0, 0.0)])
    broken = classify(section, x, SP)
    assert broken.symmetric is False
    # power ratio of the lines: 0.1^2 / (1 + 0.3^2 + 0.1^2)
    assert broken.even_fraction == pytest.approx(0.01 / 1.1, rel=1e-9)
    # max |x(t + T/2) + x(t)| = max |2 * 0.1 sin(4 pi t)| = 0.2, over max |x|
    assert broken.asymmetry == pytest.approx(0.2 / np.max(np.abs(x)), rel=1e-3)


def test_noise_is_not_periodic_and_the_zero_one_test_calls_it_chaotic():
    x, section = _signal(256, [(1.0, 1.0, 0.0)], noise=0.5)
    assert section_period(section, 1.0) is None
    response = classify(section, x, SP)  # no exponent: the 0-1 test on 256 section points decides
    assert response.zero_one > 0.8
    assert response.kind is ResponseClass.CHAOTIC
    assert response.broadband_fraction > 0.1
    # a positive-exponent claim is needed when an exponent is given
    assert classify(section, x, SP, lyapunov=-0.01).kind is ResponseClass.NOT_SETTLED


def test_zero_one_test_on_maps_with_known_dynamics():
    # logistic map at r = 4 is chaotic (K -> 1); at r = 3.5 it has period 4 (K -> 0)
    # (Gottwald & Melbourne 2009 report K within a few 1e-2 of these for N = 2000)
    def logistic(r, n, x=0.3):
        out = np.empty(n)
        for i in range(n + 500):
            x = r * x * (1 - x)
            if i >= 500:
                out[i - 500] = x
        return out

    assert zero_one_test(logistic(4.0, 2000)) > 0.9
    assert zero_one_test(logistic(3.5, 2000)) < 0.1
    with pytest.raises(ParameterError, match="series"):
        zero_one_test(np.ones(10))


def test_welch_spectrum_peaks_at_the_signal_frequency():
    rate = 64.0
    t = np.arange(8192) / rate
    spectrum = welch_spectrum(np.sin(2 * math.pi * 3.0 * t), rate)
    assert spectrum.frequency[np.argmax(spectrum.power)] == pytest.approx(3.0, abs=rate / 1024)
    # Parseval: the PSD integrates to the variance 1/2
    assert np.trapezoid(spectrum.power, spectrum.frequency) == pytest.approx(0.5, rel=0.02)


def test_harmonic_content_needs_whole_windows():
    with pytest.raises(ParameterError, match="samples"):
        harmonic_content(np.zeros(10 * SP), SP)
    with pytest.raises(ParameterError, match="samples_per_period"):
        asymmetry(np.zeros(100), 7)


def test_levels_and_config_validation_name_the_parameter():
    assert levels(0.40, 0.402, 0.0005) == (0.4, 0.4005, 0.401, 0.4015, 0.402)
    assert levels(0.5, 0.4, -0.05) == (0.5, 0.45, 0.4)
    with pytest.raises(ParameterError, match="step"):
        levels(0.4, 0.5, -0.01)
    with pytest.raises(ParameterError, match="order"):
        SweepConfig(order=2.0, values=(0.3,))
    with pytest.raises(ParameterError, match="hold_periods"):
        SweepConfig(values=(0.3,), hold_periods=64, analysis_periods=64)
    with pytest.raises(ParameterError, match="F1"):
        SweepConfig(values=(-0.1,))
    with pytest.raises(ParameterError, match="analysis_periods"):
        SweepConfig(values=(0.3,), analysis_periods=20)
    with pytest.raises(ParameterError, match="max_period"):
        ClassifierOptions(max_period=0)


def test_sweep_step_puts_a_whole_number_of_steps_in_a_period():
    config = SweepConfig(order=1.1, values=(0.3,))
    step = sweep_step(config)
    per_period = (2 * math.pi / 0.8) / step
    assert per_period == pytest.approx(round(per_period), abs=1e-9)
    assert round(per_period) % config.samples_per_period == 0
    assert step == pytest.approx(0.001, rel=0.005)  # within a sample of the preset's step


def test_from_rest_escapes_where_continuation_stays_in_the_well():
    """From rest F1 = 0.44 escapes in the start transient at q = 1.1 (measured: bounded up
    to 0.40, escape from 0.41 within t ~ 12); raised step by step (the ramp) the same level
    is a bounded period-1 orbit."""
    # 200 periods: the start transient of a fractional oscillator decays algebraically, after
    # 65 periods the section still drifts by more than the 1e-4 repeat tolerance
    rest = run_sweep(SweepConfig(order=1.1, values=(0.30, 0.44), mode=SweepMode.FROM_REST,
                                 lyapunov=False))
    assert [lv.response.kind for lv in rest.levels] == [ResponseClass.PERIODIC, ResponseClass.ESCAPED]
    assert rest.levels[0].response.symmetric is True
    continued = run_sweep(SweepConfig(order=1.1, values=(0.44,), lyapunov=False))
    assert continued.levels[0].response.label == "P1"


def test_continuation_finds_symmetry_breaking_and_period_doubling():
    """Validation preset at q = 1.1 (the published route): symmetric P1 at 0.40, asymmetric
    P1 at 0.444, P2 at 0.448, P4 at 0.4505, chaos (LE > 0) at 0.453; every periodic level
    has a non-positive exponent (|lambda| ~ 1e-3 from the slow memory)."""
    config = SweepConfig(order=1.1, values=(0.40, 0.444, 0.448, 0.4505, 0.453))
    result = run_sweep(config)
    labels = [lv.response.label for lv in result.levels]
    assert labels == ["P1", "P1", "P2", "P4", "chaos"]
    assert [lv.response.symmetric for lv in result.levels[:2]] == [True, False]
    assert result.levels[1].response.even_fraction > 0.01  # the second harmonic appears
    for level in result.levels[:4]:
        assert level.response.lyapunov < 0.005
    assert result.levels[4].response.lyapunov > 0.02
    assert result.chaos_threshold == 0.453
    # the P2 section alternates between two distinct points
    section = result.levels[2].section[:, 0]
    assert abs(section[-1] - section[-2]) > 1e-3
    assert abs(section[-1] - section[-3]) < 1e-6


def _first_label(config):
    return run_sweep(config).levels[0].response.label


def test_parallel_from_rest_equals_serial():
    config = SweepConfig(order=1.2, values=(0.20, 0.30), mode=SweepMode.FROM_REST, hold_periods=65,
                         lyapunov=False)
    serial = run_sweep(config)
    parallel = run_from_rest(config, workers=2)
    for a, b in zip(serial.levels, parallel.levels):
        assert a.response.label == b.response.label
        np.testing.assert_array_equal(a.section, b.section)  # same code, same floating point
    labels = map_parallel(_first_label, [config, config], workers=2)
    assert labels == [serial.levels[0].response.label] * 2


@pytest.mark.integration
def test_dask_local_cluster_runs_the_same_levels():
    distributed = pytest.importorskip("distributed")
    config = SweepConfig(order=1.2, values=(0.20, 0.30), mode=SweepMode.FROM_REST, hold_periods=65,
                         lyapunov=False)
    serial = run_sweep(config)
    # a real scheduler and worker on tcp://127.0.0.1 (free port), no dashboard, in this process
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = run_from_rest(config, scheduler=cluster.scheduler_address)
    for a, b in zip(serial.levels, remote.levels):
        np.testing.assert_array_equal(a.section, b.section)


def test_frequency_sweep_is_sampled_at_phase_zero():
    """An omega sweep cannot keep a whole number of steps a period; the window is run period
    by period and interpolated. At small F1 the response is a symmetric P1. (With 65 periods a
    level the whole 64-period window would still hold the start transient: not settled.)"""
    config = SweepConfig(order=1.5, parameter="omega", values=(0.8, 0.85), fixed=0.1,
                         hold_periods=200, lyapunov=False)
    result = run_sweep(config)
    assert [lv.response.label for lv in result.levels] == ["P1", "P1"]
    assert result.levels[1].response.symmetric is True
    assert build_solver(config).options.step == sweep_step(config)


def test_bifurcation_cli_json(capsys):
    code = main(["bifurcation", "--q", "1.1", "--F1", "0.30:0.31:0.01", "--json",
                 "--no-lyapunov"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert [lv["F1"] for lv in report["levels"]] == [0.30, 0.31]
    for level in report["levels"]:
        assert {"F1", "class", "period", "symmetric", "lyapunov"} <= set(level)
        assert level["class"] == "periodic" and level["period"] == 1 and level["symmetric"] is True
    assert report["chaos_threshold_F1"] is None


def test_threshold_cli_json(capsys):
    """Short search around the published threshold (F1 ~ 0.451 at q = 1.1)."""
    code = main(["threshold", "--q", "1.1", "--start", "0.449", "--stop", "0.455",
                 "--coarse-step", "0.002", "--fine-step", "0.0005", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert 0.4505 <= report["threshold_F1"] <= 0.4525
    from granbeam.analysis.melnikov import preset_threshold
    from granbeam.fmu_model import get_preset

    assert report["melnikov_F1"] == pytest.approx(preset_threshold(get_preset("validation", 1.1)).modal_force)
    assert report["melnikov_F1"] < report["threshold_F1"]  # first-order theory lies below


@pytest.mark.parametrize("argv, name", [
    (["bifurcation", "--q", "2.5", "--F1", "0.3"], "--q"),
    (["bifurcation", "--F1", "0.4:0.3:0.01"], "--F1"),
    (["bifurcation", "--F1", "abc"], "--F1"),
    (["bifurcation", "--F1", "0.3", "--hold", "10"], "--hold"),
    (["bifurcation", "--F1", "0.3:0.4:0.01", "--omega", "0.7:0.8:0.05"], "--omega"),
    (["threshold", "--q", "1.1", "--fine-step", "0.01"], "--fine-step"),
    (["threshold", "--orders", "1.1,x"], "--orders"),
    (["lyapunov", "--F1", "0.3", "--periods", "3"], "--periods"),
    (["lyapunov", "--F1", "-0.3"], "--F1"),
])
def test_bad_cli_input_exits_2_naming_the_parameter(argv, name, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert name in capsys.readouterr().err


def test_lyapunov_cli_json(capsys):
    code = main(["lyapunov", "--q", "1.1", "--F1", "0.3", "--settle", "20", "--periods", "100",
                 "--count", "2", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["label"] == "P1"
    assert len(report["exponents"]) == 2
    assert report["exponents"][0] < 0.005
    assert report["zero_one"] is None  # periodic: not computed


def test_a_failed_step_is_reported_not_classified_as_escape():
    from granbeam.analysis.sweep import _escaped
    from granbeam.fmu_model import HarmonicDrive, RunStatus

    level = _escaped(HarmonicDrive(0.45, 0.8), RunStatus.STEP_TOO_LARGE, "step 0.001 failed at t = 7")
    assert level.response.kind is ResponseClass.NOT_SETTLED
    assert level.state is None and level.status is RunStatus.STEP_TOO_LARGE
    assert "step 0.001 failed" in level.message and "smaller --step" in level.message
    assert level.summary()["status"] == "step too large"
    escaped = _escaped(HarmonicDrive(0.46, 0.8), RunStatus.ESCAPED, "escape confirmed")
    assert escaped.response.kind is ResponseClass.ESCAPED and escaped.response.symmetric is None


def test_threshold_orders_each_get_their_own_physical_range(capsys):
    """--orders on a physical preset: each order's default F range follows its own Melnikov F1
    (0.4 x .. 4 x it, steps of 1/25 and 1/250, two digits), not the first order's."""
    from granbeam.analysis.melnikov import preset_threshold
    from granbeam.fmu_model import get_preset

    code = main(["threshold", "--preset", "experiment-h45", "--orders", "1.1,1.3", "--hold", "80",
                 "--window", "64", "--no-lyapunov", "--json"])
    assert code == 0
    rows = json.loads(capsys.readouterr().out)["table"]
    for row, q in zip(rows, (1.1, 1.3)):
        melnikov = preset_threshold(get_preset("experiment-h45", q)).modal_force
        assert row["melnikov_F1"] == pytest.approx(melnikov, rel=1e-12)
        expected = [float(f"{melnikov * x:.2g}") for x in (0.4, 4.0, 1 / 25, 1 / 250)]
        assert [row["range"][k] for k in ("start", "stop", "coarse_step", "fine_step")] == expected
    assert rows[0]["range"] != rows[1]["range"]
