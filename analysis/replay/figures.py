"""Figures of a replayed run (PNG, labelled axes with units; matplotlib without a display)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import ticker  # noqa: E402
import numpy as np  # noqa: E402

from .levels import LevelAnalysis, ReplayResult  # noqa: E402

MICRO = 1e6  # strain -> microstrain
PORTRAIT_PERIODS = 48  # drive periods drawn in a phase portrait (dense tangles draw slowly)


def _strain_scale(result: ReplayResult) -> tuple[float, str, str]:
    """(factor, strain label, rate label) for the plots."""
    if result.strain_unit == "strain":
        return MICRO, "strain (µε)", "strain rate (µε/ms)"
    unit = result.strain_unit or "V"
    return 1.0, f"gauge ({unit})", f"gauge rate ({unit}/s)"


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def level_figure(result: ReplayResult, item: LevelAnalysis, path: Path) -> Path:
    """Spectrum, phase portrait and Poincare section of one level."""
    scale, s_label, r_label = _strain_scale(result)
    rate_scale = scale * (1e-3 if result.strain_unit == "strain" else 1.0)
    fig, (ax_s, ax_p, ax_q) = plt.subplots(1, 3, figsize=(15, 4.4))
    lv = item.level
    force = "-" if item.F0 is None else f"{item.F0:.4g}"
    title = f"level {lv.number}: F0 = {force} N, f = {lv.frequency:g} Hz: {item.label}"
    fig.suptitle(title + (f" ({item.note})" if item.note else ""))
    if item.spectrum is not None:
        f, p = item.spectrum.frequency, item.spectrum.power * scale**2
        ax_s.semilogy(f[1:], p[1:], lw=0.7)
        if math.isfinite(item.noise_density):
            ax_s.axhline(item.noise_density * scale**2, color="0.5", ls=":", label="noise floor")
        if item.band is not None:
            ax_s.axvspan(*item.band, color="C3", alpha=0.15, label="broadband band")
        ax_s.set_xlim(0.0, min(f[-1], result.options.harmonics * lv.frequency))
        top = float(np.max(p[1:]))
        bottom = item.noise_density * scale**2 / 30.0 if item.noise_density > 0 else top * 1e-12
        ax_s.set_ylim(max(bottom, top * 1e-14), top * 3.0)
        # plain "1e-05" tick labels: the default 10^n labels go through mathtext (slow)
        ax_s.yaxis.set_major_formatter(ticker.LogFormatter(labelOnlyBase=True))
        ax_s.yaxis.set_minor_locator(ticker.NullLocator())
        ax_s.legend(loc="upper right", fontsize=8)
    ax_s.set_xlabel("frequency (Hz)")
    ax_s.set_ylabel("PSD (µε²/Hz)" if result.strain_unit == "strain" else "PSD (unit²/Hz)")
    ax_s.set_title(f"Welch spectrum, {result.centre_gauge}")
    if item.strain.size:
        tail = slice(-PORTRAIT_PERIODS * result.options.samples_per_period, None)
        ax_p.plot(item.strain[tail] * scale, item.strain_rate[tail] * rate_scale, lw=0.4)
        ax_q.plot(item.section[:, 0] * scale, item.section[:, 1] * rate_scale, ".", ms=4)
    for ax, name in ((ax_p, f"phase portrait, last {PORTRAIT_PERIODS} drive periods"), (ax_q, "Poincaré section (drive phase 0)")):
        ax.set_xlabel(s_label)
        ax.set_ylabel(r_label)
        ax.set_title(name)
    for ax in (ax_s, ax_p, ax_q):
        ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.13, top=0.84, wspace=0.28)
    return _save(fig, path)


def overview_figure(result: ReplayResult, path: Path) -> Path:
    """Section strain against F0 per level (the bifurcation diagram of the run), with the
    observed and the Melnikov thresholds."""
    scale, s_label, _ = _strain_scale(result)
    fig, ax = plt.subplots(figsize=(8, 4.6))
    for item in result.levels:
        if item.section.size and item.F0 is not None:
            ax.plot(np.full(item.section.shape[0], item.F0), item.section[:, 0] * scale, ".", ms=3,
                    color="C3" if item.chaotic else "C0")
    if result.observed_threshold_F0 is not None:
        ax.axvline(result.observed_threshold_F0, color="C3", ls="--", label="first chaotic level")
    if result.melnikov_threshold_F0 is not None:
        ax.axvline(result.melnikov_threshold_F0, color="k", ls=":", label="Melnikov threshold")
    ax.set_xlabel("F0, force amplitude at the drive (N)")
    ax.set_ylabel(f"{s_label} at drive phase 0")
    ax.set_title("stroboscopic samples per level")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.12, top=0.92)
    return _save(fig, path)


def run_figure(result: ReplayResult, path: Path) -> Path:
    """The centre gauge and the force channel over the whole run, level boundaries marked."""
    log = result.log
    scale, s_label, _ = _strain_scale(result)
    fig, (ax_g, ax_f) = plt.subplots(2, 1, figsize=(11, 5.5), sharex=True)
    first = next(iter(log.channels.values()), None)
    frequency = result.levels[0].level.frequency if result.levels else 1.0
    least = int(math.ceil(2.0 * first.sample_rate / frequency)) if first is not None else 1
    if result.centre_gauge is not None:
        ch = log.channels[result.centre_gauge]
        y = ch.samples
        if log.scene is not None and log.scene.gauges is not None:
            from shaker_bridge.chain import bridge_strain

            y = bridge_strain(y, log.scene.gauges.gauge_factor, log.scene.gauges.excitation)
        _envelope(ax_g, ch.time, y * scale, "C0", least)
    ax_g.set_ylabel(s_label)
    force = log.channels.get(log.command_channel) if log.command_channel else None
    if force is not None:
        _envelope(ax_f, force.time, force.samples, "C1", least)
        ax_f.set_ylabel(f"command ({force.unit})")
    for item in result.levels:
        dt = force.sample_interval if force is not None else 1.0
        for ax in (ax_g, ax_f):
            ax.axvline(item.level.start * dt, color="0.6", lw=0.6)
    for gap in log.gaps:
        for ax in (ax_g, ax_f):
            ax.axvspan(gap.start_time, gap.start_time + gap.duration, color="C3", alpha=0.3)
    ax_f.set_xlabel("t (s, DAQ clock)")
    ax_g.set_title("centre gauge and generator command (grey: level changes, red: gaps)")
    for ax in (ax_g, ax_f):
        ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.09, right=0.98, bottom=0.1, top=0.93, hspace=0.12)
    return _save(fig, path)


def _envelope(ax, t: np.ndarray, y: np.ndarray, color: str, least: int, bins: int = 3000) -> None:
    """min/max of ``y`` in time bins of at least ``least`` samples (two drive periods, so the
    envelope does not alias) and at most ``bins`` of them: a long record drawn in little time."""
    n = max(least, y.size // bins)
    bins = y.size // n
    if bins < 2:
        ax.plot(t, y, lw=0.4, color=color)
        return
    shaped = y[: n * bins].reshape(bins, n)
    with np.errstate(all="ignore"):
        low, high = np.nanmin(shaped, axis=1), np.nanmax(shaped, axis=1)
    ax.fill_between(t[: n * bins: n], low, high, color=color, lw=0, step="post")
