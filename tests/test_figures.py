"""Every figure command makes its file with the axes it promises, and marks the numbers it
computed (granbeam.analysis.figures; docs/route-to-chaos.md, docs/melnikov.md, docs/replay.md).

The figure functions return the open matplotlib Figure when given no path, so the tests read
the axes, lines and labels themselves; the commands are run as a user runs them and their PNG
files are read back. References: the Melnikov threshold of granbeam.analysis.melnikov, the saddle and
peak velocity of the unperturbed orbit from the modal coefficients (k U + gamma_1 U^3 = 0 and
the energy at the saddle), the sweep's own first chaotic level, the exponents of
granbeam.analysis.lyapunov over the same window.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from types import SimpleNamespace

import matplotlib.image
import numpy as np
import pytest

from granbeam.analysis.figures.base import engineering_scale, plt
from granbeam.analysis.figures.melnikov_figures import plot_phase_portrait, plot_threshold_maps
from granbeam.analysis.figures.replay import level_figure, period_extremes, period_spectrum, run_figure
from granbeam.analysis.figures.response import lyapunov_convergence, plot_lyapunov_convergence
from granbeam.analysis.figures.route import (plot_bifurcation, plot_bifurcation_stack, plot_thresholds,
                                    select_levels, write_route_outputs)
from granbeam.analysis.lyapunov import lyapunov_exponents
from granbeam.analysis.melnikov import MapPlane, preset_threshold, threshold_map
from granbeam.analysis.route_cli import _threshold_range, _verdict
from granbeam.analysis.sweep import SweepConfig, _escaped, build_solver, levels, ramp, run_sweep
from granbeam.analysis.thresholds import ThresholdOptions, find_threshold, melnikov_threshold
from granbeam.fmu_model import HarmonicDrive, get_preset
from granbeam.analysis.cli import main
from granbeam.analysis.classify import ResponseClass
from granbeam.fmu_model.solver import RunStatus
from scene_text import route_scene

PNG = b"\x89PNG\r\n\x1a\n"


def _png(path):
    assert path.read_bytes()[:8] == PNG
    height, width = matplotlib.image.imread(path).shape[:2]
    assert height > 200 and width > 300
    return height, width


def _vertical_lines(ax):
    """x of every vertical line (axvline) on ``ax``."""
    out = []
    for line in ax.get_lines():
        x = np.asarray(line.get_xdata(), dtype=float)
        if x.size == 2 and x[0] == x[1] and tuple(line.get_ydata()) == (0, 1):
            out.append(float(x[0]))
    return out


# ----------------------------------------------------------------------------- route to chaos


@pytest.fixture(scope="module")
def cascade():
    """Continuation over the published threshold at q = 1.1 (chaos at about 0.451)."""
    config = SweepConfig(order=1.1, values=levels(0.449, 0.455, 0.002))
    return config, run_sweep(config)


def test_bifurcation_marks_the_computed_thresholds(cascade, tmp_path):
    config, result = cascade
    assert result.chaos_threshold is not None
    melnikov = melnikov_threshold(config)
    assert melnikov == pytest.approx(preset_threshold(get_preset("validation", 1.1)).modal_force, rel=1e-12)
    fig = plot_bifurcation(result.levels, config, None, threshold=result.chaos_threshold,
                           melnikov=melnikov, reference=0.451)
    ax, ax_le = fig.axes
    assert result.chaos_threshold in _vertical_lines(ax) and 0.451 in _vertical_lines(ax)
    # the Melnikov value (0.372) lies off the swept range: an arrow with its number, same scale kept
    texts = [t.get_text() for t in ax.texts]
    assert any(f"Melnikov threshold {melnikov:.5g}" in t for t in texts)
    assert ax.get_xlim()[0] > 0.44
    assert ax_le.get_ylabel() == "largest LE (1/time unit)"
    assert ax_le.get_xlabel() == "drive amplitude F1 (per unit mass)"
    for word in ("validation", "q = 1.1", "omega = 0.8"):
        assert word in ax.get_title()
    # the exponent panel holds the sweep's exponents
    le = [lv.response.lyapunov for lv in result.levels]
    (curve,) = [line for line in ax_le.get_lines() if len(line.get_xdata()) == len(le)]
    np.testing.assert_array_equal(curve.get_ydata(), le)
    plt.close(fig)
    _png(plot_bifurcation(result.levels, config, tmp_path / "b.png", threshold=result.chaos_threshold))


def test_bifurcation_cli_reference_option(tmp_path, capsys):
    out = tmp_path / "bif"
    assert main(["bifurcation", "--q", "1.1", "--F1", "0.30:0.31:0.01", "--no-lyapunov", "--out", str(out),
                 "--reference", "0.451", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["melnikov_F1"] == pytest.approx(preset_threshold(get_preset("validation", 1.1)).modal_force)
    _png(out / "bifurcation.png")


@pytest.fixture(scope="module")
def no_chaos():
    """The rig's preset near its escape (about 31 N at 350 Hz): no chaotic level before it."""
    options = ThresholdOptions(start=27.0, stop=34.0, coarse_step=1.0, fine_step=0.25,
                               template=SweepConfig(values=(0.0,), hold_periods=120, lyapunov=False))
    return find_threshold("experiment-h45", 1.493, options), options


def test_no_chaos_before_escape_is_said_and_marked(no_chaos):
    result, options = no_chaos
    assert result.threshold_F1 is None and result.escape_F1 is not None
    text = _verdict(result, options, None, " N", 1.0)
    assert text == f"no chaotic level before escape at F0 = {result.escape_F1:.5g} N"
    fig = plot_thresholds([result], None)
    ax = fig.axes[0]
    marks = [line for line in ax.get_lines() if line.get_label() == "no chaos before escape"]
    assert len(marks) == 1
    assert tuple(marks[0].get_xydata()[0]) == (1.493, result.escape_F1)
    assert ax.get_ylabel() == "threshold amplitude F1 (N)"
    plt.close(fig)


def test_a_failed_step_is_marked_on_figure_6_and_said(no_chaos):
    result, options = no_chaos
    failed = _escaped(HarmonicDrive(29.5, result.angular_frequency), RunStatus.STEP_TOO_LARGE, "step failed")
    broken = replace(result, coarse=replace(result.coarse, levels=result.coarse.levels + (failed,)))
    fig = plot_thresholds([broken], None)
    marks = [line for line in fig.axes[0].get_lines() if line.get_label().startswith("step failed")]
    assert tuple(marks[0].get_xydata()[0]) == (1.493, 29.5)
    plt.close(fig)
    retry = {"step": 2e-6, "failed_at_F1": 29.5, "retry_step": 1e-6, "retry_failed_at_F1": 29.5}
    text = _verdict(broken, options, retry, " N", 1.0)
    assert "retry" not in text.split(";")[0] and "again at F0 = 29.5 N at step 1e-06" in text
    carried = dict(retry, retry_failed_at_F1=None)
    assert "which carried the sweep on" in _verdict(result, options, carried, " N", 1.0)


def test_default_ranges_follow_the_preset():
    args = SimpleNamespace(preset="validation", omega=None, start=None, stop=None, coarse_step=None,
                           fine_step=None)
    assert _threshold_range(args, 1.1) == (0.36, 0.6, 0.002, 0.0002)
    args.preset = "experiment-h45"
    melnikov = preset_threshold(get_preset("experiment-h45")).modal_force  # 11.9675 N
    assert _threshold_range(args, 1.493) == tuple(float(f"{melnikov * x:.2g}") for x in (0.4, 4.0, 0.04, 0.004))
    assert _threshold_range(args, 1.493) == (4.8, 48.0, 0.48, 0.048)
    args.start = 10.0
    assert _threshold_range(args, 1.493)[0] == 10.0


def test_route_outputs_and_the_stacked_figure_3(no_chaos, tmp_path):
    result, _ = no_chaos
    files = write_route_outputs([result], tmp_path, typical_order=1.493, typical=["P1", 28.2])
    names = {p.name for p in files}
    assert {"fig3_bifurcation.png", "fig6_thresholds.png", "fig5_typical.png", "thresholds.csv"} <= names
    for name in ("fig3_bifurcation.png", "fig6_thresholds.png", "fig5_typical.png"):
        _png(tmp_path / name)
    fig5 = json.loads((tmp_path / "fig5_typical.json").read_text())
    nearest = min((lv for lv in result.all_levels() if lv.state is not None), key=lambda lv: abs(lv.amplitude - 28.2))
    assert fig5[f"P1 at {nearest.amplitude:.5g}"]["F1"] == nearest.amplitude
    other = replace(result, order=1.4)
    fig = plot_bifurcation_stack([result, other], None)
    top, bottom = fig.axes
    assert [top.get_ylabel(), bottom.get_ylabel()] == ["q = 1.493", "q = 1.4"]
    assert bottom.get_xlabel() == "drive amplitude F1 (N) (each panel its own range)"
    # the Melnikov 11.97 N lies far below the swept 27 .. 34 N: an arrow with its value, the panel's
    # range kept on the levels
    assert result.melnikov_F1 not in _vertical_lines(top)
    assert f"Melnikov {result.melnikov_F1:.4g}" in [t.get_text() for t in top.texts]
    assert top.get_xlim()[0] > result.melnikov_F1
    assert "f = 350 Hz" in fig._suptitle.get_text()  # Hz for a physical preset
    plt.close(fig)


def _titles_inside(fig):
    """Every axes title and the figure title lie inside the figure (none cut off)."""
    fig.canvas.draw()
    width = fig.bbox.width
    texts = [t for ax in fig.axes for t in (ax.title, ax._left_title, ax._right_title) if t.get_text()]
    texts += [fig._suptitle] if fig._suptitle is not None else []
    assert texts
    for text in texts:
        box = text.get_window_extent()
        assert box.x0 >= 0.0 and box.x1 <= width, text.get_text()


def test_titles_of_the_physical_preset_fit_and_give_hertz(no_chaos):
    result, _ = no_chaos
    levels_ = result.all_levels()
    for fig in (plot_bifurcation(levels_, result.coarse.config, None, threshold=None, melnikov=result.melnikov_F1),
                plot_bifurcation_stack([result], None), plot_thresholds([result], None)):
        _titles_inside(fig)
        titles = [ax.get_title() for ax in fig.axes] + [fig._suptitle.get_text() if fig._suptitle else ""]
        assert any("f = 350 Hz" in t for t in titles) and not any("rad/s" in t for t in titles)
        plt.close(fig)


@pytest.fixture(scope="module")
def route_search():
    """A short threshold search at q = 1.1 from well below the cascade (0.40) to escape."""
    options = ThresholdOptions(start=0.40, stop=0.47, coarse_step=0.005, fine_step=0.001)
    return find_threshold("validation", 1.1, options)


def test_figure_3_gives_each_panel_the_route(route_search):
    """Each panel spans the route itself: from the first doubling back by as much again, to the
    last level, so the cascade fills half the panel instead of its right tenth; the numerical
    threshold is a line inside it, the Melnikov value (0.372, far left) an arrow with its number."""
    r = route_search
    doubled = min(lv.amplitude for lv in r.all_levels()
                  if lv.response.kind is ResponseClass.CHAOTIC or (lv.response.period or 0) >= 2)
    last = max(lv.amplitude for lv in r.all_levels())
    fig = plot_bifurcation_stack([r], None)
    (ax,) = fig.axes
    low, high = ax.get_xlim()
    width = last - doubled
    assert low == pytest.approx(doubled - width - 0.04 * 2 * width, rel=1e-9)
    assert high == pytest.approx(last + 0.04 * 2 * width, rel=1e-9)
    assert (doubled - low) / (high - low) < 0.6  # the cascade takes the right half, not a tenth
    assert r.threshold_F1 in _vertical_lines(ax)
    assert f"Melnikov {r.melnikov_F1:.4g}" in [t.get_text() for t in ax.texts]
    plt.close(fig)


def test_figure_5_shows_time_histories(route_search):
    """Top row: the last 8 drive periods of each continued response, the samples themselves."""
    from granbeam.analysis.figures.route import HISTORY_PERIODS, plot_typical
    from granbeam.analysis.thresholds import typical_responses

    r = route_search
    responses = typical_responses(select_levels(r.all_levels(), ["P1", "chaos"]), r.coarse.config, periods=32)
    fig = plot_typical(responses, r.coarse.config, None)
    for column, item in enumerate(responses):
        ax = fig.get_axes()[column]  # the first row: one time history a column
        (line,) = ax.get_lines()
        count = round(HISTORY_PERIODS * item.rate / item.f_drive)
        np.testing.assert_array_equal(line.get_ydata(), item.x[-count:])
        assert line.get_xdata()[-1] == pytest.approx((count - 1) * item.f_drive / item.rate, rel=1e-12)
        assert ax.get_xlabel() == "t / drive period"
    plt.close(fig)


def test_select_levels_by_label_and_amplitude(cascade):
    _, result = cascade
    chosen = select_levels(result.levels, ["chaos", 0.4512])
    assert chosen["chaos"].response.label == "chaos"
    (key,) = [k for k in chosen if k != "chaos"]
    assert key.endswith("at 0.451")
    with pytest.raises(Exception, match="--fig5"):
        select_levels(result.levels, ["P16"])


# ----------------------------------------------------------------------------- Lyapunov


def test_lyapunov_convergence_is_the_exponent_chunk_by_chunk(tmp_path, capsys):
    config = SweepConfig(order=1.1, values=(0.3,), ramp_levels=4, ramp_periods=20)
    solver = build_solver(config)
    state = ramp(solver, solver.initial_state(), config)
    drive = config.drive(0.3)
    period = 2.0 * math.pi / drive.angular_frequency
    convergence = lyapunov_convergence(solver, state, 64 * period, drive, count=2, chunks=4)
    first = lyapunov_exponents(solver, state, 16 * period, drive=drive, count=2)
    np.testing.assert_allclose(convergence.exponents[0], first.exponents, rtol=1e-12)
    assert np.all(np.diff(convergence.time) > 0) and convergence.time.size == 4
    assert convergence.time[-1] == pytest.approx(64 * period, rel=0.05)  # less the chunks' warm-ups
    fig = plot_lyapunov_convergence(convergence, None, "title", "time unit", 1.0)
    ax = fig.axes[0]
    np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), convergence.exponents[:, 0])
    assert ax.get_ylabel() == "running Lyapunov exponent (1/time unit)"
    assert 0.01 in [float(line.get_ydata()[0]) for line in ax.get_lines() if line.get_label().startswith("0.01")]
    plt.close(fig)
    png = tmp_path / "ly.png"
    assert main(["lyapunov", "--q", "1.1", "--F1", "0.3", "--settle", "20", "--periods", "64",
                 "--plot", str(png), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["plot"] == str(png)
    _png(png)


# ----------------------------------------------------------------------------- Melnikov


def test_phase_portrait_shows_the_heteroclinic_orbit(tmp_path, capsys):
    preset = get_preset("experiment-h45")
    o = preset.oscillator
    saddle = math.sqrt(o.modal_stiffness / -o.cubic_stiffness)  # k U + gamma_1 U^3 = 0
    energy = (0.5 * o.modal_stiffness * saddle**2 + 0.25 * o.cubic_stiffness * saddle**4) / o.modal_mass
    peak = math.sqrt(2.0 * energy)  # the orbit's speed where it crosses U = 0
    fig = plot_phase_portrait(preset, None)
    ax = fig.axes[0]
    (orbit,) = [line for line in ax.get_lines() if line.get_label() == "heteroclinic orbits"]
    assert float(np.max(orbit.get_ydata())) == pytest.approx(peak * 1e3, rel=1e-9)  # mm/s
    assert float(np.max(np.abs(orbit.get_xdata()))) == pytest.approx(saddle * 1e6, rel=1e-9)  # um
    saddles = [line for line in ax.get_lines() if line.get_label().startswith("saddles")][0]
    np.testing.assert_allclose(saddles.get_xdata(), [-saddle * 1e6, saddle * 1e6], rtol=1e-12)
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("U (um)", "dU/dt (mm/s)")
    plt.close(fig)
    png = tmp_path / "fig2.png"
    assert main(["melnikov", "--preset", "validation", "--plot", str(png), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["plot"] == str(png)
    _png(png)


def test_figure_9_is_one_2x2_figure_with_scaled_units(tmp_path, capsys):
    system = get_preset("experiment-h45").beam_system
    maps = [threshold_map(system, plane, frequencies=np.linspace(250.0, 450.0, 5), base_frequency=350.0)
            for plane in MapPlane]
    fig = plot_threshold_maps(maps, None, "figure 9")
    axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.get_xlabel()]
    assert [ax.get_ylabel() for ax in axes] == ["q", "beta_0 (N s^q/m^2)", "k_L (1e6 N/m^2)", "k_N (1e15 N/m^4)"]
    fig.canvas.draw()
    for ax in axes:
        assert ax.yaxis.get_offset_text().get_text() == ""  # no 1e15 in a corner
    k_n = axes[3]
    low, high = k_n.get_ylim()
    assert -3.3 < low < high < 0.0  # -2 x 1.6e15 .. -0.1 x 1.6e15 N/m^4 in units of 1e15
    star = [line for line in k_n.get_lines() if line.get_marker() == "*"][0]
    assert tuple(star.get_xydata()[0]) == (350.0, pytest.approx(-1.6))
    plt.close(fig)
    assert engineering_scale([2.3e6, 4.6e6], "N/m^2") == (1e-6, "1e6 N/m^2")
    out = tmp_path / "maps"
    assert main(["melnikov-map", "--out", str(out), "--nf", "5", "--n", "5", "--json"]) == 0
    assert str(out / "melnikov_maps.png") in json.loads(capsys.readouterr().out)["files"]
    _png(out / "melnikov_maps.png")


# ----------------------------------------------------------------------------- replay


def test_period_extremes_separate_the_branches_of_period_2():
    fs, f = 20000.0, 250.0
    t = np.arange(int(fs * 0.2)) / fs
    y = np.sin(2 * math.pi * f * t) + 0.2 * np.sin(math.pi * f * t)  # subharmonic f/2: period 2
    times, highs, lows = period_extremes(t, y, fs / f)
    assert times.size == 50
    branches = np.unique(np.round(highs, 2))
    assert branches.size == 2  # two maxima alternate
    np.testing.assert_allclose(highs[::2], highs[0], atol=1e-9)


@pytest.fixture(scope="module")
def replay_result(tmp_path_factory):
    from granbeam.analysis.replay import analyse_run, read_log
    from granbeam.shaker_bridge.direct_log import write_direct_log
    from granbeam.shaker_bridge.scene import parse_scene

    scene = parse_scene(route_scene("figures", [6.0, 7.5], [0.4, 0.5], """
[daq]
sample_rate = 20000.0
[force_sensor]
[gauges]
noise = 2e-9
"""))
    path = write_direct_log(scene, tmp_path_factory.mktemp("figures") / "run.mcap")
    return analyse_run(read_log(path))


def test_level_figure_shows_the_gauges_together_and_fine_spectra(replay_result, tmp_path):
    result = replay_result
    item = result.levels[1]
    fig = level_figure(result, item, None)
    ax_g, ax_s, ax_p, ax_q = fig.axes
    labels = [line.get_label() for line in ax_g.get_lines()]
    assert len(labels) == 3 and all(name in " ".join(labels) for name in result.log.gauge_channels)
    assert ax_g.get_title(loc="left").endswith(": in phase" if item.coherence.in_phase else ": NOT in phase")
    # whole-period segments: bins of f/segment, fine enough for f/4 and f/8
    f, _, segment = period_spectrum(item, result.options.samples_per_period)
    assert f[1] - f[0] == pytest.approx(item.level.frequency / segment, rel=1e-12)
    assert segment >= 8
    # the section on the level's own scale (its strain range), not on the noise
    x = item.strain * 1e6
    assert ax_q.get_xlim() == pytest.approx((1.1 * x.min(), 1.1 * x.max()))
    assert ax_q.get_xlim() == ax_p.get_xlim()
    plt.close(fig)
    fig = run_figure(result, None)
    ax_e, ax_sg, ax_f = fig.axes[:3]
    assert ax_sg.images and ax_sg.get_ylim() == pytest.approx((0.0, 3 * 260.4))
    assert ax_e.get_ylabel() == "strain (µε)"
    amplitude = ax_f.get_lines()[0].get_ydata()
    assert np.median(amplitude[-50:]) == pytest.approx(7.5, rel=1e-3)  # V: the ideal chain, 1 N/V
    plt.close(fig)


def test_levels_figure_marks_the_threshold_without_hiding_the_chaotic_points(replay_result):
    """The first chaotic level is a marker above the points (no line drawn through them), the
    Melnikov threshold a dotted line beneath them; both carry their values."""
    from granbeam.analysis.figures.replay import overview_figure

    observed = replay_result.observed_threshold_F0
    if observed is None:  # mark a level as if it were the first chaotic one: the drawing is the test
        observed = replay_result.levels[-1].F0
        result = replace(replay_result, observed_threshold_F0=observed)
    else:
        result = replay_result
    fig = overview_figure(result, None)
    (ax,) = fig.axes
    assert observed not in _vertical_lines(ax)
    (marker,) = [line for line in ax.get_lines() if line.get_label().startswith("first chaotic level")]
    assert tuple(marker.get_xdata()) == (observed,) and marker.get_label().endswith(f"F0 = {observed:.4g} N")
    points = [line for line in ax.get_lines() if line.get_linestyle() == "None" and line is not marker]
    assert points and all(p.get_zorder() > 1 for p in points)
    melnikov = result.melnikov_threshold_F0
    if melnikov is not None:
        (line,) = [line for line in ax.get_lines() if line.get_label().startswith("Melnikov")]
        assert float(line.get_xdata()[0]) == melnikov and line.get_zorder() < points[0].get_zorder()
    plt.close(fig)


def test_report_shows_both_readings(replay_result, tmp_path):
    from granbeam.analysis.replay.report import write_report

    page = write_report(replay_result, tmp_path)
    text = page.read_text()
    summary = json.loads((tmp_path / "summary.json").read_text())
    gauges = ", ".join(s["label"] for s in summary["levels"])
    plant = ", ".join(s["plant_label"] for s in summary["levels"])
    assert f"Read from the gauges: {gauges}." in text
    assert f"(no measurement noise): {plant}." in text
    assert "| plant, noise-free |" in text
    for name in ("run.png", "levels.png", "level-00.png", "level-01.png"):
        _png(tmp_path / name)
