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


# ----------------------------------------------------------------------------- the band (figure 10)

# Coarse searches: each point of a band is find_threshold with these settings, so the reference
# (the same command at one --omega / --frequency) must give the same numbers bit for bit.
VALIDATION_SEARCH = ["--q", "1.1", "--start", "0.42", "--stop", "0.47", "--coarse-step", "0.005",
                     "--fine-step", "0.001", "--hold", "100"]
RIG_SEARCH = ["--preset", "experiment-h45", "--start", "20", "--stop", "40", "--coarse-step", "2",
              "--fine-step", "0.5", "--hold", "60", "--window", "32", "--no-lyapunov"]


def test_validation_band_equals_threshold_at_each_omega(capsys):
    """Around the study's Omega = 0.8: chaos at both points (the route of docs/model.md section 6),
    each threshold, bracket and escape equal to ``threshold --omega`` there, and the Melnikov F1
    equal to ``melnikov --omega`` there."""
    band = _json(capsys, ["threshold", "--omegas", "0.79:0.8:0.01", "--workers", "2", "--json"] + VALIDATION_SEARCH)
    assert [row["omega"] for row in band["band"]] == [0.79, 0.8]
    for row in band["band"]:
        single = _json(capsys, ["threshold", "--omega", repr(row["omega"]), "--json"] + VALIDATION_SEARCH)
        assert single["threshold_F1"] is not None
        for key in ("threshold_F1", "bracket", "escape_F1", "melnikov_F1"):
            assert row[key] == single[key], key
        melnikov = _json(capsys, ["melnikov", "--q", "1.1", "--omega", repr(row["omega"]), "--json"])
        assert row["melnikov_F1"] == melnikov["threshold_F1"]
        assert row["melnikov_F1"] < row["threshold_F1"] < row["escape_F1"]  # first-order bound below the onset


def test_rig_band_equals_threshold_at_each_frequency_with_its_table_and_figure(tmp_path, capsys):
    measured = tmp_path / "measured.csv"
    measured.write_text("f,F0,label\n340,9.5,H = 45 mm\n360,11,H = 45 mm\n350,7,H = 35 mm\n")
    out = tmp_path / "fig10"
    band = _json(capsys, ["threshold", "--frequencies", "340:360:20", "--workers", "2", "--out", str(out),
                          "--measured", str(measured), "--json"] + RIG_SEARCH)
    rows = band["band"]
    assert [row["frequency"] for row in rows] == pytest.approx([340.0, 360.0], rel=1e-14)
    for row in rows:
        single = _json(capsys, ["threshold", "--frequency", repr(row["frequency"]), "--json"] + RIG_SEARCH)
        for key in ("threshold_F1", "bracket", "escape_F1", "melnikov_F1"):
            assert row[key] == single[key], key
        melnikov = _json(capsys, ["melnikov", "--preset", "experiment-h45", "--frequency", repr(row["frequency"]),
                                  "--json"])
        assert row["melnikov_F0"] == melnikov["threshold_F0"]
        assert row["threshold_F0"] is None and row["escape_F0"] > row["melnikov_F0"]
        assert row["why_no_chaos"]["escape"] == row["escape_F0"]
    assert rows[0]["melnikov_F0"] < rows[1]["melnikov_F0"]  # the threshold rises with f (section 5)
    table = (out / "frequency_thresholds.csv").read_text().splitlines()
    assert table[0].split(",")[:3] == ["frequency", "omega", "threshold_F1"] and len(table) == 3
    data = json.loads((out / "frequency_thresholds.json").read_text())
    assert [r["melnikov_F0"] for r in data["rows"]] == [r["melnikov_F0"] for r in rows]
    assert (out / "fig10_thresholds.png").stat().st_size > 10_000


def test_frequency_thresholds_api_draws_the_measured_points():
    """The public function (what ``granbeam reproduce`` calls) and the figure: its Melnikov line
    holds chaos_threshold's F0 at each frequency and the measured points sit where the file puts them."""
    from granbeam.analysis.figures.base import plt
    from granbeam.analysis.figures.frequency_band import plot_frequency_thresholds
    from granbeam.analysis.melnikov import chaos_threshold
    from granbeam.analysis.thresholds import (MeasuredThreshold, ThresholdOptions, frequency_thresholds)

    template = SweepConfig(preset="experiment-h45", values=(0.0,), hold_periods=60, analysis_periods=32,
                           lyapunov=False)
    options = ThresholdOptions(start=26.0, stop=40.0, coarse_step=4.0, fine_step=1.0, template=template)
    omegas = (2 * math.pi * 330.0, 2 * math.pi * 350.0)
    band = frequency_thresholds("experiment-h45", omegas, options, workers=1)
    preset = get_preset("experiment-h45")
    expected = [chaos_threshold(preset.oscillator, w, preset.beam_system.drive_factor).drive_force for w in omegas]
    assert [row["melnikov_F0"] for row in band.rows()] == expected
    assert band.frequencies == pytest.approx((330.0, 350.0), rel=1e-14)
    measured = (MeasuredThreshold(350.0, 9.5, "study, H = 45 mm"),)
    fig = plot_frequency_thresholds(band, None, measured)
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    np.testing.assert_array_equal(lines["Melnikov criterion"].get_ydata(), expected)
    assert tuple(lines["study, H = 45 mm"].get_xydata()[0]) == (350.0, 9.5)
    plt.close(fig)


@pytest.mark.parametrize("text, words", [
    ("f,F0\n350,abc\n", "row 2, column F0"),
    ("f,F0\n350,9\n-3,4\n", "row 3, column f"),
    ("freq,F0\n350,9\n", "column f"),
    ("f,F0\n", "at least one row"),
])
def test_bad_measured_file_exits_2_naming_row_and_column(text, words, tmp_path, capsys):
    path = tmp_path / "measured.csv"
    path.write_text(text)
    with pytest.raises(SystemExit) as exit_info:
        main(["threshold", "--preset", "experiment-h45", "--frequencies", "340:360:20", "--measured", str(path),
              "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "--measured" in err and words in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()  # refused before anything is written


@pytest.mark.parametrize("argv, option", [
    (["threshold", "--frequencies", "0.7:0.9:0.1"], "--frequencies"),
    (["threshold", "--omegas", "0.7:0.9:0.1", "--omega", "0.8"], "--omegas"),
    (["threshold", "--omegas", "0.7:0.9:0.1", "--orders", "1.1,1.2"], "--omegas"),
    (["threshold", "--preset", "experiment-h45", "--frequencies", "300:200:10"], "--frequencies"),
    (["threshold", "--preset", "experiment-h45", "--frequencies", "-10:20:10"], "--frequencies"),
    (["threshold", "--measured", "x.csv"], "--measured"),
])
def test_bad_band_exits_2_naming_the_option(argv, option, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert option in err and len(err.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- why no chaos

def _rig_scaled_numbers(frequency: float = F_RIG) -> tuple[float, float, float]:
    """(b, Omega, zeta_b) of the rig from Table 2 and the H = 45 mm load by the closed forms of
    docs/model.md sections 3-4: m = rho S L/2, k = (E I pi^4 + k_L L^4)/(2 L^3), beta = beta_0 L/2 / m,
    b = beta omega_0^(q-2), zeta_b = b Omega^(q-1) sin(q pi/2)/2."""
    length, width, thickness, modulus, density = 0.220, 0.028, 0.0033, 210e9, 7850.0
    k_l, q, beta_0 = 2.3e6, 1.4930, 47.78
    mass = density * width * thickness * length / 2
    stiffness = (modulus * width * thickness**3 / 12 * math.pi**4 + k_l * length**4) / (2 * length**3)
    omega_0 = math.sqrt(stiffness / mass)
    b = beta_0 * length / 2 / mass * omega_0 ** (q - 2)
    omega = 2 * math.pi * frequency / omega_0
    return b, omega, 0.5 * b * omega ** (q - 1) * math.sin(q * math.pi / 2)


def test_explanation_numbers_follow_the_closed_form():
    from granbeam.analysis.explain import escape_without_chaos
    from granbeam.analysis.melnikov import preset_threshold

    b, omega, zeta_b = _rig_scaled_numbers()
    assert b == pytest.approx(1.3811, abs=1e-4)  # docs/model.md section 4
    preset = get_preset("experiment-h45")
    why = escape_without_chaos(preset.oscillator, 2 * math.pi * F_RIG, 31.5, 1.0, last_regular_F1=31.0)
    assert why.fractional == pytest.approx(b, rel=1e-12)
    assert why.scaled_frequency == pytest.approx(omega, rel=1e-12)
    assert why.fractional_damping_ratio == pytest.approx(zeta_b, rel=1e-12)
    assert why.melnikov_force == preset_threshold(preset).drive_force  # 11.97 N
    # the validation preset at q = 1.1, Omega = 0.8: zeta = 0.2, b = 0.1
    assert why.reference_damping == pytest.approx(0.2 + 0.05 * 0.8**0.1 * math.sin(1.1 * math.pi / 2), rel=1e-12)
    text = why.sentence()
    for number in (f"b = {b:.4g}", f"Omega = {omega:.4g}", f"damping ratio of {zeta_b:.3g}", "F0 = 31.5 N",
                   f"{31.5 / why.melnikov_force:.3g} x the Melnikov threshold F0 = {why.melnikov_force:.4g} N"):
        assert number in text, number


def test_threshold_says_why_no_chaos_on_the_identified_load(capsys):
    assert main(["threshold", "--frequency", str(F_RIG)] + RIG_SEARCH) == 0
    out = capsys.readouterr().out
    b, omega, zeta_b = _rig_scaled_numbers()
    assert "no chaotic level before escape" in out
    line = next(line for line in out.splitlines() if "why no chaos" in line)
    assert f"b = {b:.4g}" in line and f"damping ratio of {zeta_b:.3g}" in line and "Melnikov threshold F0 = 11.97 N" in line


def test_study_scene_stays_period_1_and_analyze_says_why(tmp_path, capsys):
    """The study's experiment on the virtual rig (scenes/study-h45-350.toml, written in process
    by the benchmark writer): F0 = 2.5, 6, 9, 9.5 N are the study's levels; the identified model
    reads period 1 on each and escapes on the last level, and analyze explains it with the
    recorded plant's numbers."""
    from pathlib import Path

    from granbeam.analysis.replay import analyse_run, read_log
    from granbeam.shaker_bridge.direct_log import write_direct_log
    from granbeam.shaker_bridge.scene import load_scene

    scene = load_scene(Path(__file__).resolve().parents[1] / "scenes" / "study-h45-350.toml")
    assert scene.program.frequency == F_RIG
    assert scene.force_per_volt == pytest.approx(10.0)  # amplifier gain 1 A/V, exciter 10 N/A
    forces = [scene.force_per_volt * v for v in scene.program.amplitudes]
    assert forces[:4] == pytest.approx([2.5, 6.0, 9.0, 9.5])
    path = write_direct_log(scene, tmp_path / "study.mcap")
    result = analyse_run(read_log(path))
    labels = [a.label for a in result.levels]
    assert labels[:-1] == ["P1"] * (len(forces) - 1) and labels[-1] == "escaped", labels
    why = result.why_no_chaos
    b, omega, zeta_b = _rig_scaled_numbers()
    assert why is not None and why.highest_period == 1
    assert why.fractional == pytest.approx(b, rel=1e-12) and why.fractional_damping_ratio == pytest.approx(zeta_b, rel=1e-12)
    assert why.escape_force == result.levels[-1].F0 and why.melnikov_force == result.melnikov_threshold_F0
    assert main(["analyze", str(path), "--report", str(tmp_path / "report")]) == 0
    out = capsys.readouterr().out
    assert why.sentence() in out
    page = (tmp_path / "report" / "report.md").read_text()
    assert "**Why no chaos**" in page and f"b = {b:.4g}" in page


def test_band_with_a_parameters_file_is_that_load_s_curve(tmp_path, capsys):
    """``--parameters`` gives the band of the file's load: its Melnikov F0 is ``melnikov
    --parameters`` at each frequency (below the identified load's: a tenth of beta_0), and each
    numerical point equals ``threshold --frequency --parameters`` there."""
    path = _params(tmp_path)
    search = ["--preset", "experiment-h45", "--start", "8", "--stop", "24", "--coarse-step", "2",
              "--fine-step", "0.5", "--hold", "60", "--window", "32", "--no-lyapunov", "--parameters", str(path)]
    band = _json(capsys, ["threshold", "--frequencies", "340:360:20", "--workers", "2", "--json"] + search)
    for row in band["band"]:
        light = _json(capsys, ["melnikov", "--preset", "experiment-h45", "--frequency", repr(row["frequency"]),
                               "--parameters", str(path), "--json"])
        identified = _json(capsys, ["melnikov", "--preset", "experiment-h45", "--frequency", repr(row["frequency"]),
                                    "--json"])
        assert row["melnikov_F0"] == light["threshold_F0"] < identified["threshold_F0"]
    single = _json(capsys, ["threshold", "--frequency", repr(band["band"][0]["frequency"]), "--json"] + search)
    for key in ("threshold_F1", "bracket", "escape_F1"):
        assert band["band"][0][key] == single[key], key


@pytest.mark.integration
def test_band_on_a_dask_cluster_equals_the_local_band():
    """``scheduler=``: the frequencies as Dask tasks on a real scheduler and worker (tcp on
    127.0.0.1, in this process) give the local processes' numbers exactly."""
    distributed = pytest.importorskip("distributed")
    from granbeam.analysis.thresholds import ThresholdOptions, frequency_thresholds

    template = SweepConfig(preset="experiment-h45", values=(0.0,), hold_periods=40, analysis_periods=32,
                           lyapunov=False)
    options = ThresholdOptions(start=26.0, stop=36.0, coarse_step=5.0, fine_step=2.5, template=template)
    omegas = (2 * math.pi * 340.0, 2 * math.pi * 360.0)
    local = frequency_thresholds("experiment-h45", omegas, options, workers=2)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        remote = frequency_thresholds("experiment-h45", omegas, options, scheduler=cluster.scheduler_address)
    assert [r["escape_F1"] for r in remote.rows()] == [r["escape_F1"] for r in local.rows()]
    assert remote.rows() == local.rows()
