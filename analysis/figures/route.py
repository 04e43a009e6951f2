"""Figures of the route to chaos (docs/route-to-chaos.md): bifurcation diagrams (the study's
figures 3-4), typical responses (figure 5), thresholds against q (figure 6).

Units are the preset's: N, um and 1/s for a physical preset; per unit mass (time unit of the
study) for ``validation``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.presets import Preset
from granbeam.fmu_model.solver import RunStatus

from ..classify import ResponseClass
from ..sweep import ControlParameter, LevelResult, SweepConfig
from ..thresholds import (TYPICAL, ThresholdResult, TypicalResponse, typical_levels, typical_responses,
                          write_bifurcation_csv, write_json, write_table)
from .base import finish, plain_ticks, plt

THRESHOLD_STYLE = {"color": "C3", "ls": "--", "lw": 1.0}
MELNIKOV_STYLE = {"color": "k", "ls": ":", "lw": 1.2}
REFERENCE_STYLE = {"color": "C2", "ls": "-.", "lw": 1.0}


@dataclass(frozen=True)
class Units:
    """Labels and scales of one preset's quantities."""

    force: str  # ' (N)' or ' (per unit mass)'
    force_suffix: str  # ' N' or ''
    time: str  # 's' or 'time unit'
    displacement_scale: float
    displacement: str  # axis label of the section displacement
    omega: str

    @classmethod
    def of(cls, preset: Preset) -> Units:
        if preset.physical:
            return cls(" (N)", " N", "s", 1e6, "U at drive phase 0 (um)", "rad/s")
        return cls(" (per unit mass)", "", "time unit", 1.0, "u at forcing phase 0", "rad/time unit")


def drive_text(preset: Preset, omega: float) -> str:
    """The drive frequency as a reader of the preset expects it: f in Hz for a physical preset,
    omega in the study's units for ``validation``."""
    if preset.physical:
        return f"f = {omega / (2.0 * np.pi):.5g} Hz"
    return f"omega = {omega:.5g} {Units.of(preset).omega}"


def _title(config: SweepConfig, omega: float, what: str) -> str:
    """Two lines, so that no title runs off a figure: what is drawn, then preset, q and drive."""
    preset = config.build_preset()
    return f"{what}\n{preset.name}, q = {preset.oscillator.order:g}, {drive_text(preset, omega)}"


def stopped_level(levels_: Sequence[LevelResult]) -> LevelResult | None:
    """The first level whose step failed (``RunStatus.STEP_TOO_LARGE``), if any."""
    return next((lv for lv in levels_ if lv.status is RunStatus.STEP_TOO_LARGE), None)


def plot_bifurcation(levels_: Sequence[LevelResult], config: SweepConfig, path: Path | None,
                     threshold: float | None = None, melnikov: float | None = None,
                     reference: float | None = None, title: str = "") -> Path:
    """Figures 3-4: the Poincare displacement of each level against the control parameter,
    the largest Lyapunov exponent underneath; the numerical ``threshold`` (first chaotic
    level), the ``melnikov`` threshold and a ``reference`` value (e.g. a published one)
    marked where given, all in the control parameter's unit."""
    preset = config.build_preset()
    units = Units.of(preset)
    amplitude = config.parameter is ControlParameter.AMPLITUDE
    fig, (ax, ax_le) = plt.subplots(2, 1, figsize=(7.8, 6.4), sharex=True,
                                    gridspec_kw={"height_ratios": [3, 1.3]})
    hertz = preset.physical and not amplitude  # a frequency sweep of a physical preset: f in Hz
    values = [lv.drive.amplitude if amplitude else
              (lv.drive.frequency if hertz else lv.drive.angular_frequency) for lv in levels_]
    for value, lv in zip(values, levels_):
        if lv.section.size:
            color = "C3" if lv.response.kind is ResponseClass.CHAOTIC else "C0"
            ax.plot(np.full(lv.section.shape[0], value), lv.section[:, 0] * units.displacement_scale,
                    ".", color=color, ms=2.5, mew=0)
        else:
            ax.axvline(value, color="grey", ls=":", lw=0.8)
    failed = stopped_level(levels_)
    if failed is not None:
        value = failed.drive.amplitude if amplitude else \
            (failed.drive.frequency if hertz else failed.drive.angular_frequency)
        ax.axvline(value, color="C1", lw=1.5, label=f"step failed at {value:.5g}: sweep stopped")
    low, high = (min(values), max(values)) if values else (0.0, 1.0)
    pad = 0.03 * (high - low) if high > low else 0.05 * abs(high) + 1e-12
    for value, style, name in ((threshold, THRESHOLD_STYLE, "numerical threshold"),
                               (melnikov, MELNIKOV_STYLE, "Melnikov threshold"),
                               (reference, REFERENCE_STYLE, "reference")):
        if value is None:
            continue
        if low - pad <= value <= high + pad:
            for axis in (ax, ax_le):
                axis.axvline(value, **style, label=f"{name} {value:.5g}" if axis is ax else None)
        else:  # off the swept range: an arrow at the edge, so the diagram keeps its scale
            left = value < low
            y = 0.08 if name[0] == "M" else 0.16
            ax.annotate(f"{name} {value:.5g} (off the range)", xy=(0.0 if left else 1.0, y),
                        xycoords="axes fraction", xytext=(0.06 if left else 0.94, y),
                        textcoords="axes fraction", ha="left" if left else "right", va="center",
                        fontsize=8, color=style["color"], bbox={"fc": "white", "ec": "none", "alpha": 0.8},
                        arrowprops={"arrowstyle": "->", "color": style["color"]})
    ax.set_xlim(low - pad, high + pad)
    ax.set_ylabel(units.displacement)
    what = "bifurcation diagram" + (" (red: chaotic, dotted: escaped)" if amplitude else "")
    ax.set_title(title or _title(config, levels_[0].drive.angular_frequency if levels_ else 0.0, what),
                 fontsize=10)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")
    le = [np.nan if lv.response.lyapunov is None else lv.response.lyapunov for lv in levels_]
    ax_le.plot(values, le, ".-", ms=3, lw=0.6)
    ax_le.axhline(0.0, color="k", lw=0.6)
    ax_le.set_ylabel(f"largest LE (1/{units.time})")
    ax_le.set_xlabel(f"drive amplitude F1{units.force}" if amplitude else
                     ("drive frequency f (Hz)" if hertz else f"drive frequency omega ({units.omega})"))
    ax_le.grid(alpha=0.3)
    plain_ticks(ax, ax_le)
    return finish(fig, path)


def panel_range(levels_: Sequence[LevelResult]) -> tuple[float, float]:
    """The F1 range of one panel of figure 3: the route itself. From the first period doubling
    (period >= 2 or chaos) to the last level, widened to the left by that width again so the
    period-1 branch leading into it shows; every level when nothing doubled."""
    values = [lv.amplitude for lv in levels_]
    if not values:
        return 0.0, 1.0
    low, high = min(values), max(values)
    doubled = [lv.amplitude for lv in levels_ if lv.response.kind is ResponseClass.CHAOTIC
               or (lv.response.period or 0) >= 2]
    if doubled and high > min(doubled):
        start = min(doubled)
        low = max(low, start - (high - start))
    pad = 0.04 * (high - low) if high > low else 0.05 * abs(high) + 1e-12
    return low - pad, high + pad


def _mark(ax, value: float | None, style: dict, name: str, xlim: tuple[float, float], y: float) -> None:
    """A threshold on a panel: its line inside the range, else an arrow at the edge with its value."""
    if value is None:
        return
    if xlim[0] <= value <= xlim[1]:
        ax.axvline(value, **style)
        return
    left = value < xlim[0]
    ax.annotate(f"{name} {value:.4g}", xy=(0.0 if left else 1.0, y), xycoords="axes fraction",
                xytext=(0.05 if left else 0.95, y), textcoords="axes fraction", ha="left" if left else "right",
                va="center", fontsize=7, color=style["color"], bbox={"fc": "white", "ec": "none", "alpha": 0.8},
                arrowprops={"arrowstyle": "->", "color": style["color"]})


def plot_bifurcation_stack(results: Sequence[ThresholdResult], path: Path | None) -> Path:
    """Figure 3 as in the study: one bifurcation diagram per order q, stacked, each panel on its
    own F1 range (``panel_range``: the route, not the whole search), with its numerical (dashed)
    and Melnikov (dotted; an arrow with its value where it lies off the panel) thresholds."""
    if not results:
        raise ParameterError("results", 0, "at least one order")
    config = results[0].coarse.config
    preset = config.build_preset()
    units = Units.of(preset)
    fig, axes = plt.subplots(len(results), 1, figsize=(7.8, 1.45 * len(results) + 1.3), squeeze=False)
    for ax, r in zip(axes[:, 0], results):
        found = r.all_levels()
        for lv in found:
            if lv.section.size:
                color = "C3" if lv.response.kind is ResponseClass.CHAOTIC else "C0"
                ax.plot(np.full(lv.section.shape[0], lv.amplitude), lv.section[:, 0] * units.displacement_scale,
                        ".", color=color, ms=2.0, mew=0)
        xlim = panel_range(found)
        _mark(ax, r.threshold_F1, THRESHOLD_STYLE, "numerical threshold", xlim, 0.85)
        _mark(ax, r.melnikov_F1, MELNIKOV_STYLE, "Melnikov", xlim, 0.15)
        failed = stopped_level(found)
        if failed is not None:
            ax.axvline(failed.amplitude, color="C1", lw=1.5)
        ax.set_xlim(*xlim)
        ax.set_ylabel(f"q = {r.order:g}", rotation=0, ha="right", va="center")
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        plain_ticks(ax)
    axes[-1, 0].set_xlabel(f"drive amplitude F1{units.force} (each panel its own range)")
    fig.suptitle(f"{units.displacement} against F1\n{results[0].preset}, "
                 f"{drive_text(preset, results[0].angular_frequency)}\n(red: chaotic; dashed: numerical "
                 "threshold; dotted or arrow: Melnikov; orange: step failed)", fontsize=9)
    return finish(fig, path)


def plot_thresholds(results: Sequence[ThresholdResult], path: Path | None) -> Path:
    """Figure 6: numerical and Melnikov chaos thresholds against q, and the escape amplitude.
    An order without a numerical threshold says why at its place: escape before chaos
    (at the escape amplitude), or a failed step (at the level where the sweep stopped)."""
    config = results[0].coarse.config
    units = Units.of(config.build_preset())
    fig, ax = plt.subplots(figsize=(6.8, 4.6))
    q = [r.order for r in results]
    numeric = [np.nan if r.threshold_F1 is None else r.threshold_F1 for r in results]
    ax.plot(q, numeric, "o-", label="numerical (continuation, LE > 0)")
    if any(r.melnikov_F1 is not None for r in results):
        ax.plot(q, [np.nan if r.melnikov_F1 is None else r.melnikov_F1 for r in results], "s--",
                label="Melnikov criterion")
    escape = [np.nan if r.escape_F1 is None else r.escape_F1 for r in results]
    ax.plot(q, escape, "v:", color="grey", label="escape from the well")
    failed_label = no_chaos_label = True
    for r in results:
        failed = stopped_level(r.all_levels())
        if failed is not None:
            ax.plot([r.order], [failed.amplitude], "X", color="C1", ms=9,
                    label="step failed: sweep stopped here" if failed_label else None)
            failed_label = False
        elif r.threshold_F1 is None and r.escape_F1 is not None:
            ax.plot([r.order], [r.escape_F1], "o", mfc="none", mec="C3", ms=11,
                    label="no chaos before escape" if no_chaos_label else None)
            no_chaos_label = False
    ax.set_xlabel("fractional order q")
    ax.set_ylabel(f"threshold amplitude F1{units.force}")
    ax.set_title(f"chaos threshold against q\n{results[0].preset}, "
                 f"{drive_text(config.build_preset(), results[0].angular_frequency)}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    plain_ticks(ax)
    return finish(fig, path)


def select_levels(levels_: Sequence[LevelResult], choices: Sequence[str | float] | None = None
                  ) -> dict[str, LevelResult]:
    """The levels of figure 5: by default a representative P1, P2, P4, P8 and chaotic level
    (``granbeam.analysis.thresholds.typical_levels``); else each choice is a label ('P2', 'chaos': the
    representative level of that label) or an F1 (the bounded level nearest to it)."""
    if choices is None:
        return typical_levels(levels_)
    bounded = [lv for lv in sorted(levels_, key=lambda lv: lv.amplitude) if lv.state is not None]
    if not bounded:
        raise ParameterError("levels", len(levels_), "at least one level that stayed in the well")
    chosen: dict[str, LevelResult] = {}
    for choice in choices:
        if isinstance(choice, str):
            found = typical_levels(levels_, (choice,))
            if not found:
                labels = sorted({lv.response.label for lv in bounded})
                raise ParameterError("--fig5", choice, f"a label of a level of this sweep ({', '.join(labels)}) or an F1")
            chosen[f"{choice}"] = found[choice]
        else:
            lv = min(bounded, key=lambda lv: abs(lv.amplitude - float(choice)))
            chosen[f"{lv.response.label} at {lv.amplitude:.5g}"] = lv
    return chosen


HISTORY_PERIODS = 8  # drive periods of each time history in figure 5


def plot_typical(responses: Sequence[TypicalResponse], config: SweepConfig, path: Path | None) -> Path:
    """Figure 5: for each typical response the time history of its last ``HISTORY_PERIODS``
    drive periods, the phase portrait (with the Poincare points) and the Welch spectrum, the
    frequency in multiples of the drive frequency."""
    preset = config.build_preset()
    units = Units.of(preset)
    scale = units.displacement_scale
    v_scale = 1e3 if preset.physical else 1.0
    x_label = "U (um)" if preset.physical else "u"
    fig, axes = plt.subplots(3, len(responses), figsize=(max(7.0, 3.4 * len(responses)), 9.4),
                             squeeze=False, gridspec_kw={"height_ratios": [0.8, 1.2, 1.0]})
    for column, item in enumerate(responses):
        lv = item.level
        ax = axes[0, column]
        period = 1.0 / item.f_drive
        count = min(item.x.size, int(round(HISTORY_PERIODS * item.rate * period)))
        t = np.arange(count) / item.rate
        ax.plot(t / period, item.x[-count:] * scale, lw=0.7)
        ax.set_xlabel("t / drive period")
        ax.set_ylabel(x_label)
        ax.set_title(f"{item.label}: F1 = {lv.amplitude:.5g}{units.force_suffix}", fontsize=9)
        ax.grid(alpha=0.3)
        plain_ticks(ax)
        ax = axes[1, column]
        ax.plot(item.x * scale, item.v * v_scale, lw=0.4)
        ax.plot(lv.section[:, 0] * scale, lv.section[:, 1] * v_scale, ".", color="C3", ms=3)
        ax.set_xlabel(x_label)
        ax.set_ylabel("dU/dt (mm/s)" if preset.physical else "du/dt")
        ax.grid(alpha=0.3)
        plain_ticks(ax)
        ax = axes[2, column]
        spectrum = item.spectrum
        ax.semilogy(spectrum.frequency / item.f_drive, spectrum.power, lw=0.7)
        ax.set_xlim(0, 4)
        ax.set_ylim(spectrum.power.max() * 1e-10, spectrum.power.max() * 10)
        ax.set_xlabel("frequency / drive frequency")
        ax.set_ylabel("PSD of U (m^2/Hz)" if preset.physical else "PSD of u")
        ax.grid(alpha=0.3)
    fig.suptitle(_title(config, responses[0].level.drive.angular_frequency, "typical responses "
                        "(red dots: Poincare section)"), fontsize=10)
    return finish(fig, path)


def write_route_outputs(results: Sequence[ThresholdResult], directory: Path, typical_order: float = 1.1,
                        typical: Sequence[str | float] | None = None) -> list[Path]:
    """Figures 3-6 and their data for a threshold table into ``directory``: thresholds.csv/json,
    fig6_thresholds.png, fig3_bifurcation.png (all orders stacked), one bifurcation diagram and
    CSV per q, fig5_typical.png/json (of ``typical_order``; ``typical``: labels or F1 values,
    see ``select_levels``)."""
    directory = Path(directory)
    written = list(write_table(results, directory))
    written.append(plot_thresholds(results, directory / "fig6_thresholds.png"))
    written.append(plot_bifurcation_stack(results, directory / "fig3_bifurcation.png"))
    for r in results:
        tag = f"q{r.order:.2f}".replace(".", "_")
        lv = r.all_levels()
        written.append(plot_bifurcation(lv, r.coarse.config, directory / f"fig3_4_bifurcation_{tag}.png",
                                        threshold=r.threshold_F1, melnikov=r.melnikov_F1))
        written.append(write_bifurcation_csv(lv, directory / f"bifurcation_{tag}.csv"))
    chosen_result = next((r for r in results if abs(r.order - typical_order) < 1e-9), results[0])
    chosen = select_levels(chosen_result.all_levels(), typical)
    if chosen:
        responses = typical_responses(chosen, chosen_result.coarse.config)
        written.append(plot_typical(responses, chosen_result.coarse.config, directory / "fig5_typical.png"))
        written.append(write_json({item.label: item.as_dict() for item in responses},
                                  directory / "fig5_typical.json"))
    return written


__all__ = ["TYPICAL", "Units", "drive_text", "panel_range", "plot_bifurcation", "plot_bifurcation_stack", "plot_thresholds",
           "plot_typical", "select_levels", "stopped_level", "write_route_outputs"]
