"""Figures of a replayed rig log (``granbeam analyze --report``, docs/replay.md), drawn beside
the study's: the three gauges together per level (its figure 8, row 1), a spectrum fine enough
to separate the subharmonics, the phase portrait and the Poincare section on the level's own
scale; the whole run as per-period extremes, a spectrogram and the drive amplitude."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib import ticker
from scipy import signal

from ..replay.levels import LevelAnalysis, ReplayResult
from .base import finish, plt

MICRO = 1e6  # strain -> microstrain
PORTRAIT_PERIODS = 48  # drive periods drawn in a phase portrait (dense tangles draw slowly)
GAUGE_PERIODS = 6  # drive periods of the gauges' time histories
DPI = 110


def strain_scale(result: ReplayResult) -> tuple[float, str, str]:
    """(factor, strain label, rate label) for the plots: microstrain for gauges in strain,
    else the channel's own unit."""
    if result.strain_unit == "strain":
        return MICRO, "strain (µε)", "strain rate (µε/ms)"
    if result.strain_unit == "m":  # no gauges: the plant's displacement channel
        return MICRO, "displacement (µm)", "velocity (µm/ms)"
    unit = result.strain_unit or "V"
    return 1.0, f"gauge ({unit})", f"gauge rate ({unit}/s)"


def gauge_strain(result: ReplayResult, name: str, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
    """(time in s, strain or raw samples) of gauge channel ``name`` over DAQ samples start..stop,
    converted as the analysis converts it (the bridge equation when the log's scene has gauges)."""
    log = result.log
    channel = log.channels[name]
    y = channel.span(start, stop)
    t = (max(start, channel.first_index) + np.arange(y.size)) * channel.sample_interval
    return t, gauge_strain_values(result, y)


def _read_channel(result: ReplayResult) -> str:
    """The channel the classes were read from: the centre gauge, or without gauges the plant's
    displacement."""
    return result.centre_gauge if result.centre_gauge is not None else "beam/displacement"


def period_spectrum(item: LevelAnalysis, samples_per_period: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Welch PSD (unit^2/Hz) of the level's strain on the drive-period grid, in segments of a
    whole number of periods (a power of two, 4 .. 32, at most half the window) so every line
    k f / n of a period-n response falls on a bin: (frequency Hz, power, periods a segment)."""
    f = item.level.frequency
    periods = item.strain.size // samples_per_period
    segment = 4
    while segment * 2 <= min(32, periods // 2):
        segment *= 2
    frequency, power = signal.welch(item.strain - item.strain.mean(), fs=samples_per_period * f,
                                    nperseg=segment * samples_per_period)
    return frequency, power, segment


def level_figure(result: ReplayResult, item: LevelAnalysis, path: Path | None) -> Path:
    """One level: the gauges' time histories together (top), then the spectrum, the phase
    portrait and the Poincare section of the centre gauge."""
    scale, s_label, r_label = strain_scale(result)
    rate_scale = scale * (1e-3 if result.strain_unit in ("strain", "m") else 1.0)
    fig = plt.figure(figsize=(15, 8.2))
    grid = fig.add_gridspec(2, 3, height_ratios=[1.0, 1.15])
    ax_g = fig.add_subplot(grid[0, :])
    ax_s, ax_p, ax_q = (fig.add_subplot(grid[1, i]) for i in range(3))
    lv = item.level
    force = "-" if item.F0 is None else f"{item.F0:.4g}"
    plant = "" if item.plant_response is None else f" (noise-free plant: {item.plant_response.label})"
    title = f"level {lv.number}: F0 = {force} N, f = {lv.frequency:g} Hz: gauges read {item.label}{plant}"
    fig.suptitle(title + (f"\n{item.note}" if item.note else ""), fontsize=11)
    _gauges_panel(ax_g, result, item, scale, s_label)
    sp = result.options.samples_per_period
    if item.strain.size >= 8 * sp:
        f, p, segment = period_spectrum(item, sp)
        p = p * scale**2
        ax_s.semilogy(f[1:], p[1:], lw=0.7)
        if math.isfinite(item.noise_density) and item.noise_density > 0:
            ax_s.axhline(item.noise_density * scale**2, color="0.5", ls=":", label="noise floor")
        if item.band is not None:
            ax_s.axvspan(*item.band, color="C3", alpha=0.15, label="broadband band")
        top = float(np.max(p[1:]))
        bottom = item.noise_density * scale**2 / 30.0 if item.noise_density > 0 else top * 1e-12
        ax_s.set_xlim(0.0, min(f[-1], result.options.harmonics * lv.frequency))
        ax_s.set_ylim(max(bottom, top * 1e-14), top * 3.0)
        ax_s.xaxis.set_major_locator(ticker.MultipleLocator(lv.frequency))
        ax_s.xaxis.set_major_formatter(ticker.FuncFormatter(lambda x, _: f"{x / lv.frequency:.0f}f"))
        ax_s.xaxis.set_minor_locator(ticker.MultipleLocator(lv.frequency / 4))
        # plain "1e-05" tick labels: the default 10^n labels go through mathtext (slow)
        ax_s.yaxis.set_major_formatter(ticker.LogFormatter(labelOnlyBase=True))
        ax_s.yaxis.set_minor_locator(ticker.NullLocator())
        if ax_s.get_legend_handles_labels()[0]:
            ax_s.legend(loc="upper right", fontsize=8)
        ax_s.set_title(f"spectrum, {_read_channel(result)}: {segment}-period segments "
                       f"({lv.frequency / segment:.3g} Hz bins)", fontsize=10)
        ax_s.grid(alpha=0.3, which="both")
    ax_s.set_xlabel(f"frequency (multiples of f = {lv.frequency:g} Hz; minor ticks f/4)")
    ax_s.set_ylabel("PSD (µε²/Hz)" if result.strain_unit == "strain" else "PSD (unit²/Hz)")
    if item.strain.size:
        tail = slice(-PORTRAIT_PERIODS * sp, None)
        x, v = item.strain[tail] * scale, item.strain_rate[tail] * rate_scale
        ax_p.plot(x, v, lw=0.4)
        ax_q.plot(item.section[:, 0] * scale, item.section[:, 1] * rate_scale, ".", ms=4)
        # the section on the level's own scale: the orbit's extent, so noise reads as small
        x_all, v_all = item.strain * scale, item.strain_rate * rate_scale
        for ax in (ax_p, ax_q):
            ax.set_xlim(1.1 * float(np.min(x_all)), 1.1 * float(np.max(x_all)))
            ax.set_ylim(1.1 * float(np.min(v_all)), 1.1 * float(np.max(v_all)))
    for ax, name in ((ax_p, f"phase portrait, last {PORTRAIT_PERIODS} drive periods"),
                     (ax_q, "Poincaré section (drive phase 0), same scale")):
        ax.set_xlabel(s_label)
        ax.set_ylabel(r_label)
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.08, top=0.88, wspace=0.28, hspace=0.42)
    return finish(fig, path, dpi=DPI, tight=False)


def _gauges_panel(ax, result: ReplayResult, item: LevelAnalysis, scale: float, label: str) -> None:
    """Every gauge over the last GAUGE_PERIODS drive periods of the window, on one axis."""
    names = result.log.gauge_channels
    w0, w1 = item.window
    lv = item.level
    if not names or w1 <= w0:
        ax.text(0.5, 0.5, "no gauge samples in this level", transform=ax.transAxes, ha="center")
        return
    fs = result.log.channels[names[0]].sample_rate
    start = max(w0, w1 - int(round(GAUGE_PERIODS * fs / lv.frequency)))
    c = item.coherence
    for i, name in enumerate(names):
        t, y = gauge_strain(result, name, start, w1)
        extra = ""
        if c is not None and name in c.names:
            k = c.names.index(name)
            extra = f" (r = {c.correlation[k]:.3f}, {c.phase_degrees[k]:+.1f} deg)"
        ax.plot((t - t[0]) * 1e3, y * scale, lw=1.0 if name == result.centre_gauge else 0.8,
                label=f"{name}{' (centre)' if name == result.centre_gauge else ''}{extra}")
    verdict = "" if c is None else (": in phase" if c.in_phase else ": NOT in phase")
    ax.set_title(f"the gauges together, last {GAUGE_PERIODS} drive periods{verdict}", fontsize=10, loc="left")
    ax.set_xlabel("t (ms from the start of the panel)")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=len(names), frameon=False,
              borderaxespad=0.1)


def overview_figure(result: ReplayResult, path: Path | None) -> Path:
    """Section strain against F0 per level (the bifurcation diagram of the run), with the
    observed and the Melnikov thresholds."""
    scale, s_label, _ = strain_scale(result)
    fig, ax = plt.subplots(figsize=(8, 4.6))
    for item in result.levels:
        if item.section.size and item.F0 is not None:
            ax.plot(np.full(item.section.shape[0], item.F0), item.section[:, 0] * scale, ".", ms=3,
                    color="C3" if item.chaotic else "C0", zorder=3)
    observed = result.observed_threshold_F0
    if observed is not None:  # a marker above the points, not a line through the chaotic ones
        ax.plot([observed], [1.0], "v", color="C3", ms=9, transform=ax.get_xaxis_transform(), clip_on=False,
                zorder=4, label=f"first chaotic level, F0 = {observed:.4g} N")
    if result.melnikov_threshold_F0 is not None:
        ax.axvline(result.melnikov_threshold_F0, color="k", ls=":", zorder=1,
                   label=f"Melnikov threshold, F0 = {result.melnikov_threshold_F0:.4g} N")
    ax.margins(x=0.06)
    ax.set_xlabel("F0, force amplitude at the drive (N)")
    ax.set_ylabel(f"{s_label} at drive phase 0")
    ax.set_title("stroboscopic samples per level (centre gauge; red: chaotic)", pad=12)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.12, top=0.92)
    return finish(fig, path, dpi=DPI, tight=False)


def period_extremes(t: np.ndarray, y: np.ndarray, period_samples: float) -> tuple[np.ndarray, ...]:
    """(time of each whole drive period, its maximum, its minimum) of ``y``; periods with a
    missing sample are left out."""
    count = int(y.size // period_samples)
    edges = np.round(np.arange(count + 1) * period_samples).astype(int)
    times, highs, lows = [], [], []
    for a, b in zip(edges[:-1], edges[1:]):
        chunk = y[a:b]
        if chunk.size and np.all(np.isfinite(chunk)):
            times.append(t[a])
            highs.append(float(chunk.max()))
            lows.append(float(chunk.min()))
    return np.array(times), np.array(highs), np.array(lows)


RUN_PIECE = 1 << 20  # samples of a channel the run figure reads at a time


def gauge_strain_values(result: ReplayResult, y: np.ndarray) -> np.ndarray:
    """Gauge samples converted as ``gauge_strain`` converts them."""
    log = result.log
    if result.strain_unit == "strain" and log.scene is not None and log.scene.gauges is not None:
        from granbeam.shaker_bridge.chain import bridge_strain

        return bridge_strain(y, log.scene.gauges.gauge_factor, log.scene.gauges.excitation)
    return y


def run_summary(channel, convert, period_samples: float, nfft: int | None = None, top: float | None = None):
    """Fixed-size summaries of a whole channel, read ``RUN_PIECE`` samples at a time (so the run
    figure holds no channel whole): (time of each whole drive period, its maximum, its minimum:
    ``period_extremes`` of ``convert(samples)``; periods with a missing sample left out) and,
    given ``nfft``, the PSD spectrogram of the samples (NaN as 0; Hann frames of ``nfft``, half
    overlapping, as matplotlib's ``specgram``) up to ``top`` Hz as (power (bins, frames), its
    top frequency), or None when the channel is shorter than a frame."""
    first, size, fs = channel.first_index, channel.size, channel.sample_rate
    count = int(size // period_samples)
    edges = np.round(np.arange(count + 1) * period_samples).astype(np.int64)
    per_piece = max(1, int(RUN_PIECE // period_samples))
    times, highs, lows = [], [], []
    for k0 in range(0, count, per_piece):
        k1 = min(count, k0 + per_piece)
        y = convert(channel.span(first + int(edges[k0]), first + int(edges[k1])))
        local = edges[k0:k1] - edges[k0]
        good = np.logical_and.reduceat(np.isfinite(y), local)
        safe = np.where(np.isfinite(y), y, 0.0)
        times.append((first + edges[k0:k1][good]) * channel.sample_interval)
        highs.append(np.maximum.reduceat(safe, local)[good])
        lows.append(np.minimum.reduceat(safe, local)[good])
    join = (lambda parts: np.concatenate(parts) if parts else np.zeros(0))
    spectrogram = None
    if nfft is not None and size > nfft:
        hop = nfft // 2
        frames = (size - nfft) // hop + 1
        window = np.hanning(nfft)
        bins = int(min(nfft // 2 + 1, math.ceil(1.1 * top * nfft / fs) + 1))
        columns = []
        per = max(1, RUN_PIECE // hop)
        for j0 in range(0, frames, per):
            j1 = min(frames, j0 + per)
            x = np.nan_to_num(convert(channel.span(first + j0 * hop, first + (j1 - 1) * hop + nfft)))
            view = np.lib.stride_tricks.sliding_window_view(x, nfft)[::hop][: j1 - j0]
            spectrum = np.abs(np.fft.rfft(view * window, axis=1)[:, :bins]) ** 2 / (fs * np.sum(window**2))
            spectrum[:, 1:] *= 2.0  # one-sided (the bins kept are below Nyquist)
            columns.append(spectrum.T)
        spectrogram = (np.concatenate(columns, axis=1), (bins - 0.5) * fs / nfft)
    return join(times), join(highs), join(lows), spectrogram


def run_figure(result: ReplayResult, path: Path | None) -> Path:
    """The whole run: the centre gauge's maximum and minimum in each drive period (one line
    per branch: period 2 shows two, chaos a cloud), its spectrogram up to 3 f (subharmonics
    f/2, f/4 as bands below f), and the generator's amplitude per period."""
    log = result.log
    scale, s_label, _ = strain_scale(result)
    fig, (ax_e, ax_sg, ax_f) = plt.subplots(3, 1, figsize=(11, 8.4), sharex=True,
                                            gridspec_kw={"height_ratios": [1.4, 1.2, 0.7]})
    frequency = result.levels[0].level.frequency if result.levels else None
    command = log.channels.get(log.command_channel) if log.command_channel else None
    read = _read_channel(result)
    if read in log.channels and frequency:
        channel = log.channels[read]
        period_samples = channel.sample_rate / frequency
        nfft = int(2 ** math.ceil(math.log2(16 * period_samples)))  # >= 16 periods: f/16 bins
        times, highs, lows, spectrogram = run_summary(
            channel, lambda y: gauge_strain_values(result, y) * scale, period_samples, nfft, 3.0 * frequency)
        ax_e.plot(times, highs, ".", ms=1.5, color="C0", label="maximum in each drive period")
        ax_e.plot(times, lows, ".", ms=1.5, color="C2", label="minimum in each drive period")
        ax_e.legend(fontsize=8, loc="lower left", markerscale=5)
        t0, t1 = channel.start_time, (channel.stop_index - 1) * channel.sample_interval
        if spectrogram is not None:
            power, top = spectrogram
            ax_sg.imshow(10.0 * np.log10(np.maximum(power, np.finfo(float).tiny)), origin="lower", aspect="auto",
                         extent=(t0, t1, 0.0, top), cmap="magma", interpolation="nearest")
            ax_sg.set_ylim(0.0, 3.0 * frequency)
            for k, name in ((0.25, "f/4"), (0.5, "f/2"), (1.0, "f")):
                ax_sg.axhline(k * frequency, color="w", lw=0.4, ls=":")
                ax_sg.text(t0, k * frequency, f" {name}", color="w", fontsize=7, va="bottom")
            ax_sg.set_title(f"spectrogram of {read} ({channel.sample_rate / nfft:.3g} Hz bins, "
                            "dB of µε²/Hz)" if result.strain_unit == "strain" else
                            f"spectrogram of {read}", fontsize=10)
    ax_e.set_ylabel(s_label)
    ax_sg.set_ylabel("frequency (Hz)")
    if command is not None and frequency:
        times, highs, lows, _ = run_summary(command, lambda y: y, command.sample_rate / frequency)
        ax_f.plot(times, 0.5 * (highs - lows), lw=1.0, color="C1")
        ax_f.set_ylabel(f"command amplitude ({command.unit})")
    for item in result.levels:
        dt = command.sample_interval if command is not None else 1.0
        for ax in (ax_e, ax_f):
            ax.axvline(item.level.start * dt, color="0.6", lw=0.6)
        if item.F0 is not None:
            ax_e.text(item.level.start * dt, 1.0, f" {item.label}", transform=ax_e.get_xaxis_transform(),
                      fontsize=8, va="bottom")
    for gap in log.gaps:
        for ax in (ax_e, ax_f):
            ax.axvspan(gap.start_time, gap.start_time + gap.duration, color="C3", alpha=0.3)
    ax_f.set_xlabel("t (s, DAQ clock)")
    ax_e.set_title("centre gauge per drive period (grey: level changes, labels: class read, red: gaps)",
                   fontsize=10, pad=14)
    for ax in (ax_e, ax_f):
        ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.09, right=0.98, bottom=0.07, top=0.94, hspace=0.3)
    return finish(fig, path, dpi=DPI, tight=False)
