"""Per-level analysis of a recorded run (MODEL.md sections 3, 5, 6; docs/replay.md).

The amplitude levels come from the generator settings on the command channel
(``generator/command``). Each level is analysed over a window at its end (the
first ``settle_fraction`` of the level is left to the transient):

- the centre gauge (nearest the drive) in strain, low-passed without phase
  shift at ``harmonics`` times the drive frequency, is interpolated (cubic
  spline) onto ``samples_per_period`` points per drive period, aligned with the
  generator's phase fitted on the command channel: the last point of each
  period is the stroboscopic Poincare section (strain, strain rate);
- ``analysis.classify.classify`` names the response (period n, chaos, ...), with
  its tolerances raised to what the measurement noise allows (``noise_margin``
  times the noise of a difference of two points; the noise density is read
  off the spectrum between 0.6 and 0.9 of the Nyquist frequency, where the
  beam has no content);
- the Welch spectrum (``analysis.spectra.welch_spectrum``) and, when chaotic,
  the broadband band: the frequencies where the spectrum between the harmonic
  lines stands ``broadband_db`` above the noise floor;
- whether the gauges move in phase (single-mode assumption, MODEL.md section
  3): each gauge's correlation with the centre gauge, signed by the sign the
  single mode predicts, is >= ``in_phase_correlation`` and its fundamental is
  within ``in_phase_degrees`` of the centre gauge's.

The force of a level F0 (N, amplitude at the drive position) is the fundamental
of the force channel; the observed chaos threshold is the F0 of the first
chaotic level, compared with the Melnikov threshold of the oscillator rebuilt
from the scene recorded in the log (``analysis.melnikov.chaos_threshold``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import interpolate, signal

from fmu_model.errors import ParameterError, check_positive
from shaker_bridge import layout
from shaker_bridge.chain import Setting, bridge_strain
from shaker_bridge.plant import plant_model

from ..classify import ClassifierOptions, Response, ResponseClass, asymmetry, classify
from ..melnikov import ChaosThreshold, chaos_threshold
from ..spectra import Spectrum, welch_spectrum
from .log import ChannelData, RunLog

COMMAND = "generator/command"
DISPLACEMENT = "beam/displacement"
FORCE_SENSOR = "force_sensor/voltage"
NOISE_BAND = (0.6, 0.9)  # fraction of the Nyquist frequency where the noise floor is read
FILTER_ORDER = 4  # Butterworth, applied forward and backward (zero phase)
LEAKAGE_DB = 45.0  # dynamic range of the Hann Welch estimate 4 bins from a line (sidelobes ~57 dB)


@dataclass(frozen=True)
class ReplayOptions:
    """How each level is analysed (see the module docstring).

    ``settle_fraction``: part of each level left to the transient; ``max_periods``:
    longest analysis window (drive periods); ``samples_per_period``: even, the grid the
    classifier sees; ``harmonics``: low-pass cutoff in multiples of the drive frequency;
    ``noise_margin``: tolerances = margin x sqrt2 x noise / amplitude, floored at the
    classifier's own; ``in_phase_correlation`` and ``in_phase_degrees``: the gauge
    criterion; ``broadband_db``: height of the broadband floor above the noise floor;
    ``band_width_db``: the band is where the floor stays within this of its highest point;
    ``classifier``: the base options of ``analysis.classify``.
    """

    settle_fraction: float = 0.5
    max_periods: int = 256
    samples_per_period: int = 32
    harmonics: float = 8.0
    noise_margin: float = 6.0
    in_phase_correlation: float = 0.99
    in_phase_degrees: float = 10.0
    broadband_db: float = 10.0
    band_width_db: float = 10.0
    classifier: ClassifierOptions = field(default_factory=ClassifierOptions)

    def __post_init__(self) -> None:
        if not 0.0 <= self.settle_fraction < 1.0:
            raise ParameterError("settle_fraction", self.settle_fraction, "0 <= settle_fraction < 1")
        minimum = 2 * self.classifier.max_period
        if not isinstance(self.max_periods, int) or self.max_periods < minimum:
            raise ParameterError("max_periods", self.max_periods, f"an integer >= {minimum} (2 max_period)")
        sp = self.samples_per_period
        if not isinstance(sp, int) or sp < 8 or sp % 2:
            raise ParameterError("samples_per_period", sp, "an even integer >= 8")
        check_positive("harmonics", self.harmonics)
        check_positive("noise_margin", self.noise_margin)
        if not 0.0 < self.in_phase_correlation < 1.0:
            raise ParameterError("in_phase_correlation", self.in_phase_correlation, "0 < value < 1")
        if not 0.0 < self.in_phase_degrees <= 90.0:
            raise ParameterError("in_phase_degrees", self.in_phase_degrees, "0 < value <= 90")
        check_positive("broadband_db", self.broadband_db)
        check_positive("band_width_db", self.band_width_db)

    @property
    def min_periods(self) -> int:
        """Shortest analysable window: the classifier's 2 max_period section points."""
        return 2 * self.classifier.max_period


@dataclass(frozen=True)
class Level:
    """One generator setting held from DAQ sample ``start`` to ``stop`` (exclusive):
    ``amplitude`` (V peak), ``frequency`` (Hz)."""

    number: int
    start: int
    stop: int
    amplitude: float
    frequency: float
    sweep_rate: float = 0.0
    source: str = "program"


@dataclass(frozen=True, eq=False)
class GaugeCoherence:
    """How the gauges move against the centre gauge: ``correlation`` (signed by the
    single-mode prediction; 1 = the same waveform), ``phase_degrees`` of the fundamental,
    ``amplitude_ratio`` (measured / single-mode prediction), per gauge in channel order."""

    names: tuple[str, ...]
    centre: str
    correlation: tuple[float, ...]
    phase_degrees: tuple[float, ...]
    amplitude_ratio: tuple[float, ...]
    in_phase: bool


@dataclass(frozen=True, eq=False)
class LevelAnalysis:
    """What one level did. ``response`` None when the level could not be analysed
    (``note`` says why). ``window`` (DAQ indices), ``periods`` analysed, ``F0`` the force
    amplitude at the drive (N), ``F0_sensor`` that read by the force sensor (N);
    ``time`` (s), ``strain`` and ``strain_rate`` (1/s) on the period grid; ``section``
    (periods, 2); ``noise`` strain rms after the low-pass; ``band`` the broadband
    band (Hz) when chaotic; ``plant_response`` the same classification of the plant's
    own displacement channel (noise free), when the log has it."""

    level: Level
    response: Response | None
    note: str = ""
    window: tuple[int, int] = (0, 0)
    periods: int = 0
    F0: float | None = None
    F0_sensor: float | None = None
    spectrum: Spectrum | None = None
    time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    strain: np.ndarray = field(default_factory=lambda: np.zeros(0))
    strain_rate: np.ndarray = field(default_factory=lambda: np.zeros(0))
    section: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    noise: float = math.nan
    noise_density: float = math.nan
    period_tolerance: float = math.nan
    symmetry_tolerance: float = math.nan
    band: tuple[float, float] | None = None
    coherence: GaugeCoherence | None = None
    plant_response: Response | None = None

    @property
    def label(self) -> str:
        return self.response.label if self.response is not None else "no data"

    @property
    def chaotic(self) -> bool:
        return self.response is not None and self.response.kind is ResponseClass.CHAOTIC

    def summary(self) -> dict:
        """Plain data for the JSON report."""
        r = self.response
        c = self.coherence
        return {
            "number": self.level.number, "start_s": None, "amplitude_V": self.level.amplitude,
            "frequency_hz": self.level.frequency, "F0": self.F0, "F0_sensor": self.F0_sensor,
            "class": r.kind.value if r else "no data", "label": self.label,
            "period": r.period if r else None, "symmetric": r.symmetric if r else None,
            "asymmetry": _num(r.asymmetry) if r else None,
            "even_fraction": _num(r.even_fraction) if r else None,
            "broadband_fraction": _num(r.broadband_fraction) if r else None,
            "zero_one_K": _num(r.zero_one) if r and r.zero_one is not None else None,
            "broadband_band_hz": list(self.band) if self.band else None,
            "gauges_in_phase": c.in_phase if c else None,
            "gauge_correlation": [_num(x) for x in c.correlation] if c else None,
            "gauge_phase_deg": [_num(x) for x in c.phase_degrees] if c else None,
            "gauge_amplitude_ratio": [_num(x) for x in c.amplitude_ratio] if c else None,
            "window_samples": list(self.window), "periods": self.periods,
            "strain_noise_rms": _num(self.noise), "period_tolerance": _num(self.period_tolerance),
            "symmetry_tolerance": _num(self.symmetry_tolerance),
            "plant_label": self.plant_response.label if self.plant_response else None,
            "note": self.note,
        }


@dataclass(frozen=True, eq=False)
class ReplayResult:
    """The whole run: its levels, the observed and the Melnikov thresholds (F0, N)."""

    log: RunLog
    levels: tuple[LevelAnalysis, ...]
    options: ReplayOptions
    centre_gauge: str | None
    strain_unit: str
    observed_threshold_F0: float | None
    below_threshold_F0: float | None
    melnikov: ChaosThreshold | None
    warnings: tuple[str, ...]

    @property
    def melnikov_threshold_F0(self) -> float | None:
        return self.melnikov.drive_force if self.melnikov is not None else None

    def summary(self) -> dict:
        log = self.log
        dt = next(iter(log.channels.values())).sample_interval if log.channels else None
        levels = []
        for item in self.levels:
            s = item.summary()
            s["start_s"] = item.level.start * dt if dt else None
            s["stop_s"] = item.level.stop * dt if dt else None
            levels.append(s)
        ratio = None
        if self.observed_threshold_F0 is not None and self.melnikov_threshold_F0:
            ratio = self.observed_threshold_F0 / self.melnikov_threshold_F0
        return {
            "file": log.path, "scene": log.scene.name if log.scene else None,
            "salvaged": log.salvaged, "centre_gauge": self.centre_gauge, "strain_unit": self.strain_unit,
            "levels": levels,
            "first_chaotic_level": next((a.level.number for a in self.levels if a.chaotic), None),
            "observed_threshold_F0": self.observed_threshold_F0,
            "last_regular_F0": self.below_threshold_F0,
            "melnikov_threshold_F0": self.melnikov_threshold_F0,
            "observed_over_melnikov": ratio,
            "melnikov": self.melnikov.as_dict() if self.melnikov is not None else None,
            "gaps": [g.as_dict() for g in log.gaps],
            "channels": {n: {"unit": c.unit, "sample_interval_s": c.sample_interval,
                             "first_index": c.first_index, "samples": int(c.samples.size),
                             "blocks": c.blocks, "ended": c.ended} for n, c in log.channels.items()},
            "warnings": list(self.warnings),
        }


def _num(x):
    return float(x) if x is not None and np.isfinite(x) else None


# ----------------------------------------------------------------------------- levels


def find_levels(log: RunLog) -> tuple[Level, ...]:
    """The amplitude levels of the run from the generator settings (or, for a log
    without settings, from the command samples themselves)."""
    command = log.channels.get(log.command_channel or COMMAND)
    if command is None:
        raise ParameterError("channel", COMMAND, "a command channel in the log",
                             "levels are read from the generator's command channel")
    end = command.first_index + command.samples.size
    settings = [s for s in log.settings if s.start < end]
    if not settings:
        settings = list(_settings_from_samples(command, log))
    levels = []
    for i, s in enumerate(settings):
        stop = settings[i + 1].start if i + 1 < len(settings) else end
        if stop > s.start:
            levels.append(Level(len(levels), s.start, stop, s.amplitude, s.frequency, s.sweep_rate, s.source))
    return tuple(levels)


def _settings_from_samples(command: ChannelData, log: RunLog) -> tuple[Setting, ...]:
    """Settings recovered from the command waveform: amplitude of each drive period
    (least-squares sine), a new level wherever it moves by more than 1e-3."""
    x = command.samples
    fs = command.sample_rate
    if log.scene is not None:
        f = log.scene.program.frequency
    else:
        spec = welch_spectrum(np.nan_to_num(x), fs)
        f = float(spec.frequency[np.argmax(spec.power)])
    n = max(4, int(round(fs / f)))
    periods = x.size // n
    t = (command.first_index + np.arange(periods * n)) / fs
    w = 2.0 * math.pi * f
    xs = x[: periods * n].reshape(periods, n)
    s, c = np.sin(w * t).reshape(periods, n), np.cos(w * t).reshape(periods, n)
    amplitude = 2.0 / n * np.hypot(np.nansum(xs * s, axis=1), np.nansum(xs * c, axis=1))
    out: list[Setting] = []
    for k, a in enumerate(amplitude):
        if not np.isfinite(a):
            continue
        if not out or abs(a - out[-1].amplitude) > 1e-3 * max(abs(a), abs(out[-1].amplitude), 1e-12):
            out.append(Setting(command.first_index + k * n, float(a), f, 0.0, "samples"))
    return tuple(out)


# ----------------------------------------------------------------------------- signal helpers


def fit_sine(samples: np.ndarray, time: np.ndarray, angular_frequency: float) -> tuple[float, float]:
    """Amplitude and phase phi of the least-squares a sin(omega t + phi) + offset."""
    design = np.column_stack([np.sin(angular_frequency * time), np.cos(angular_frequency * time),
                              np.ones_like(time)])
    (a, b, _), *_ = np.linalg.lstsq(design, samples, rcond=None)
    return float(math.hypot(a, b)), float(math.atan2(b, a))


def _lowpass(fs: float, cutoff: float):
    """Second-order sections of the zero-phase low-pass, or None if the cutoff is past 0.45 fs."""
    if cutoff >= 0.45 * fs:
        return None
    return signal.butter(FILTER_ORDER, cutoff, fs=fs, output="sos")


def _noise_gains(sos, fs: float) -> tuple[float, float]:
    """Equivalent noise bandwidths (Hz) of the forward-backward filter for the signal,
    int |H|^4 df, and for its derivative, int (2 pi f)^2 |H|^4 df (1/s^2 Hz)."""
    f = np.linspace(0.0, fs / 2.0, 8193)
    if sos is None:
        h4 = np.ones_like(f)
    else:
        _, h = signal.sosfreqz(sos, worN=f, fs=fs)
        h4 = np.abs(h) ** 4
    return float(np.trapezoid(h4, f)), float(np.trapezoid((2.0 * math.pi * f) ** 2 * h4, f))


def noise_density(samples: np.ndarray, fs: float) -> float:
    """One-sided white-noise density (unit^2/Hz) read between 0.6 and 0.9 of Nyquist:
    the mean of the Welch bins there, lines (bins above 5 x the median) left out."""
    spec = welch_spectrum(samples, fs)
    nyquist = fs / 2.0
    band = (spec.frequency >= NOISE_BAND[0] * nyquist) & (spec.frequency <= NOISE_BAND[1] * nyquist)
    power = spec.power[band]
    if power.size == 0:
        return 0.0
    median = float(np.median(power))
    keep = power[power <= 5.0 * median] if median > 0.0 else power
    return float(np.mean(keep)) if keep.size else median


def broadband_band(spec: Spectrum, drive_frequency: float, line_spacing: float, floor: float,
                   height_db: float, top: float, width_db: float = 10.0) -> tuple[float, float] | None:
    """The broadband band (Hz): the spectrum between the lines k * line_spacing, smoothed by
    a running median over a quarter of the drive frequency, is the broadband floor; the band
    is the contiguous run of bins around its highest point where it stays within
    ``width_db`` of that point and ``height_db`` above the noise ``floor`` (unit^2/Hz),
    below ``top`` Hz. None if the floor nowhere clears the noise. Bins within 4 resolution
    widths of a line are left out and the floor must stand within ``LEAKAGE_DB`` of the highest
    line (Hann leakage); the lines do not interrupt the band."""
    f, p = spec.frequency, spec.power
    df = f[1] - f[0]
    distance = np.abs(f - np.round(f / line_spacing) * line_spacing)
    off_line = (distance > 4.0 * df) & (f > 4.0 * df) & (f <= top)
    if not np.any(off_line):
        return None
    # the floor between lines: a running median over about a quarter of the drive frequency
    width = max(3, int(round(0.25 * drive_frequency / df)) | 1)
    values = np.where(off_line, p, np.nan)
    pad = width // 2
    padded = np.pad(values, pad, constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, width)
    counts = np.sum(np.isfinite(windows), axis=1)
    smooth = np.full(p.size, np.nan)
    enough = counts >= max(2, width // 4)
    if np.any(enough):
        smooth[enough] = np.nanmedian(windows[enough], axis=1)
    # clear of the noise, and of the Hann window's leakage: 4 bins from a line its sidelobes
    # are about 57 dB down, so the floor must also be within LEAKAGE_DB of the highest line
    level = max(floor * 10.0 ** (height_db / 10.0), float(np.max(p)) * 10.0 ** (-LEAKAGE_DB / 10.0))
    clear = off_line & np.isfinite(smooth) & (smooth > level)
    if not np.any(clear):
        return None
    peak = int(np.nanargmax(np.where(clear, smooth, np.nan)))
    above = clear & (smooth >= smooth[peak] * 10.0 ** (-width_db / 10.0))
    lo = hi = peak
    candidates = above | ~off_line  # the lines themselves do not break the band
    while lo > 0 and candidates[lo - 1]:
        lo -= 1
    while hi < p.size - 1 and candidates[hi + 1]:
        hi += 1
    indices = np.flatnonzero(above[lo:hi + 1]) + lo
    return float(f[indices[0]]), float(f[indices[-1]])


# ----------------------------------------------------------------------------- the analysis


@dataclass(frozen=True, eq=False)
class _Gauges:
    names: tuple[str, ...]
    centre: int
    factors: tuple[float, ...]  # strain per modal m (single mode), or ones
    to_strain: object  # callable volts -> strain
    unit: str


def _gauges(log: RunLog) -> _Gauges | None:
    names = log.gauge_channels
    if not names:
        return None
    scene = log.scene
    if scene is not None and scene.gauges is not None and len(scene.gauges.positions) == len(names):
        _, system = plant_model(scene.plant, scene.gauges)
        factors = system.strain_factors()
        centre = int(np.argmin([abs(x - system.drive_position) for x in system.gauge_positions]))
        spec = scene.gauges
        return _Gauges(names, centre, factors,
                       lambda v: bridge_strain(v, spec.gauge_factor, spec.excitation), "strain")
    return _Gauges(names, len(names) // 2, tuple(1.0 for _ in names), lambda v: v,
                   log.channels[names[0]].unit)


def _force_amplitude(log: RunLog, level: Level, window: tuple[int, int]) -> tuple[float | None, float | None]:
    """(F0 from the force into the beam, F0 read by the force sensor), N."""
    scene = log.scene
    omega = 2.0 * math.pi * level.frequency
    force = sensor = None
    if scene is not None:
        name = layout.force_channel(scene)
    else:  # without the scene the chain's gains are unknown: only a channel in N is a force
        name = next((n for n, c in log.channels.items() if c.unit == "N"), None)
    channel = log.channels.get(name) if name is not None else None
    if channel is not None:
        x = channel.span(*window)
        t = (max(window[0], channel.first_index) + np.arange(x.size)) * channel.sample_interval
        good = np.isfinite(x)
        if good.sum() > 16:
            # V and A of the ideal stand-ins are N (1 A/V, 1 N/A: shaker_bridge.scene)
            force = fit_sine(x[good], t[good], omega)[0]
    if scene is not None and scene.force_sensor is not None and FORCE_SENSOR in log.channels:
        channel = log.channels[FORCE_SENSOR]
        x = channel.span(*window)
        t = (max(window[0], channel.first_index) + np.arange(x.size)) * channel.sample_interval
        good = np.isfinite(x)
        if good.sum() > 16:
            sensor = fit_sine(x[good], t[good], omega)[0] / scene.force_sensor.sensitivity
    if force is None:
        force = sensor
    if force is None and scene is not None:
        force = level.amplitude * scene.force_per_volt
    return force, sensor


def _gap_mask(log: RunLog, channel: ChannelData, lo: int, hi: int) -> np.ndarray:
    """True where samples lo..hi of ``channel`` fall in a recorded gap."""
    mask = np.zeros(hi - lo, dtype=bool)
    for gap in log.gaps:
        if gap.channel == channel.name:
            a, b = max(lo, gap.start_index), min(hi, gap.start_index + gap.missing_samples)
            if b > a:
                mask[a - lo:b - lo] = True
    return mask


def _longest_run(good: np.ndarray) -> tuple[int, int]:
    """[start, stop) of the longest run of True in ``good`` (stop = start if none)."""
    if not np.any(good):
        return 0, 0
    edges = np.diff(np.concatenate(([0], good.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    k = int(np.argmax(stops - starts))
    return int(starts[k]), int(stops[k])


def analyse_level(log: RunLog, level: Level, gauges: _Gauges | None,
                  options: ReplayOptions = ReplayOptions()) -> LevelAnalysis:
    """Analyse one level (see the module docstring)."""
    if gauges is None:
        return LevelAnalysis(level, None, note="the log has no gauge channel")
    if level.sweep_rate != 0.0:
        return LevelAnalysis(level, None, note="a frequency sweep, not a steady level: not classified")
    centre = log.channels[gauges.names[gauges.centre]]
    fs = centre.sample_rate
    f = level.frequency
    omega = 2.0 * math.pi * f
    period_samples = fs / f
    lo = max(level.start, centre.first_index)
    hi = min(level.stop, centre.first_index + centre.samples.size)
    if hi - lo < options.min_periods * period_samples:
        return LevelAnalysis(level, None, note=f"only {max(0, hi - lo)} samples of the centre gauge "
                             f"in this level (< {options.min_periods} drive periods)")
    raw = centre.span(lo, hi)
    in_gap = _gap_mask(log, centre, lo, hi)
    escaped = ~np.isfinite(raw) & ~in_gap
    if np.any(escaped):
        first = lo + int(np.argmax(escaped))
        response = classify(np.zeros((0, 2)), np.zeros(0), 2, escaped=True)
        if first == lo:
            note = "the beam had escaped over the saddle before this level"
        else:
            note = f"the gauges stop giving finite values at t = {first / fs:.6g} s (escape over the saddle)"
        return LevelAnalysis(level, response, note=note, window=(first, hi),
                             F0=_force_amplitude(log, level, (lo, first))[0])
    settle_samples = int(options.settle_fraction * (hi - lo))
    need = int(math.ceil((options.min_periods + 2) * period_samples))
    note = ""
    if (hi - lo) - settle_samples < need and not np.any(in_gap):
        settle_samples = max(int(0.25 * (hi - lo)), (hi - lo) - need)
        note = f"short level: only {settle_samples / period_samples:.0f} drive periods left to settle"
    settle = lo + settle_samples
    good = ~in_gap[settle - lo:]
    a, b = _longest_run(good)
    a, b = settle + a, settle + b
    if b - a < (hi - settle):
        note = f"a gap cuts the level: analysed samples {a}..{b} only"
    usable = (b - a) / period_samples - 1.0  # the window starts at a phase-0 instant
    periods = min(options.max_periods, int(usable))
    if periods < options.min_periods:
        return LevelAnalysis(level, None, note=(note or "the level is too short") +
                             f": {max(0, int(usable))} drive periods after settling, need {options.min_periods}")
    # phase of the generator: command = A sin(omega t + phi)
    time_ab = (a + np.arange(b - a)) / fs
    command = log.channels.get(log.command_channel or COMMAND)
    phi = 0.0
    if command is not None:
        c = command.span(a, b)
        if c.size == b - a and np.all(np.isfinite(c)):
            phi = fit_sine(c, time_ab, omega)[1]
    # window: whole periods ending at the last phase-0 instant before b
    k_end = math.floor((omega * (b - 1) / fs + phi) / (2.0 * math.pi))
    t_stop = (2.0 * math.pi * k_end - phi) / omega
    t_start = t_stop - periods / f
    sp = options.samples_per_period
    grid = t_start + (np.arange(periods * sp) + 1) * (1.0 / f / sp)
    sos = _lowpass(fs, options.harmonics * f)
    strain_ab = gauges.to_strain(raw[a - lo:b - lo])
    filtered = _filtered(gauges, centre, sos, a, b, log, lo, hi, period_samples)
    spline = interpolate.CubicSpline(time_ab, filtered)
    x = spline(grid)
    v = spline(grid, 1)
    section = np.column_stack([x[sp - 1:: sp], v[sp - 1:: sp]])
    w0, w1 = int(round(t_start * fs)), int(round(t_stop * fs))
    # noise and the tolerances it allows. The classifier sees a delay section of the strain:
    # the strain at every grid phase where it reaches at least half its amplitude (the
    # rate is fc/f times noisier and only plotted; the columns are rescaled by the
    # classifier to the same size, so each gains at most 2 x in noise)
    n0 = noise_density(strain_ab - np.mean(strain_ab), fs)
    gain_x, _ = _noise_gains(sos, fs)
    sigma_x = math.sqrt(n0 * gain_x)
    scale = float(np.max(np.abs(x))) or 1.0
    delay, column_max = delay_section(x, sp)
    base = options.classifier
    period_tol = max(base.period_tolerance, options.noise_margin * math.sqrt(2.0) * sigma_x / column_max)
    classifier = replace(base, period_tolerance=period_tol)
    response = classify(delay, x, sp, options=classifier)
    symmetry_tol = base.symmetry_tolerance
    if response.kind is ResponseClass.PERIODIC:
        response, symmetry_tol = _averaged_symmetry(response, x, sp, sigma_x, scale, options)
    window_raw = strain_ab[w0 - a:w1 - a]
    spectrum = welch_spectrum(window_raw, fs)
    band = None
    if response.kind is ResponseClass.CHAOTIC:
        band = broadband_band(spectrum, f, f, n0, options.broadband_db, options.harmonics * f,
                              options.band_width_db)
    coherence = _coherence(log, gauges, (w0, w1), omega, options, sos, (lo, hi), period_samples)
    plant_response = None
    plant = log.channels.get(DISPLACEMENT)
    if plant is not None:
        u = plant.span(a, b)
        if u.size == b - a and np.all(np.isfinite(u)):
            u_spline = interpolate.CubicSpline(time_ab, u)
            ux = u_spline(grid)
            plant_response = classify(delay_section(ux, sp)[0], ux, sp, options=base)
    F0, F0_sensor = _force_amplitude(log, level, (w0, w1))
    return LevelAnalysis(level, response, note=note, window=(w0, w1), periods=periods, F0=F0,
                         F0_sensor=F0_sensor, spectrum=spectrum, time=grid, strain=x, strain_rate=v,
                         section=section, noise=sigma_x, noise_density=n0, period_tolerance=period_tol,
                         symmetry_tolerance=symmetry_tol, band=band, coherence=coherence,
                         plant_response=plant_response)


def delay_section(x: np.ndarray, sp: int, least: float = 0.5) -> tuple[np.ndarray, float]:
    """(periods, m) stroboscopic samples of ``x`` (``sp`` a period) at the m grid phases
    where max |x| over the periods is >= ``least`` times max |x| overall, and the smallest
    of those column maxima. A period of this section is a period of the stroboscopic map
    (any phase gives the same map up to conjugacy)."""
    grid = x[: (x.size // sp) * sp].reshape(-1, sp)
    grid = np.roll(grid, 1, axis=1)  # column 0 = the last point of each period (phase 0)
    top = np.max(np.abs(grid), axis=0)
    keep = top >= least * float(np.max(top))
    return grid[:, keep], float(np.min(top[keep]))


def _averaged_symmetry(response: Response, x: np.ndarray, sp: int, sigma: float, scale: float,
                       options: ReplayOptions) -> tuple[Response, float]:
    """Symmetry of a periodic level judged on its synchronous average: the window folded
    onto one orbit of n drive periods and averaged (noise / sqrt(cycles)), then
    ``analysis.classify.asymmetry`` over two copies of that orbit, with the tolerance
    noise_margin x sqrt2 x (noise / sqrt cycles) / amplitude, floored at the classifier's."""
    n = response.period
    cycles = x.size // (n * sp)
    orbit = x[x.size - cycles * n * sp:].reshape(cycles, n * sp).mean(axis=0)
    ratio = asymmetry(np.concatenate([orbit, orbit]), sp)
    tolerance = max(options.classifier.symmetry_tolerance,
                    options.noise_margin * math.sqrt(2.0) * sigma / math.sqrt(cycles) / scale)
    return replace(response, asymmetry=ratio, symmetric=bool(ratio <= tolerance)), tolerance


def _filtered(gauges: _Gauges, channel: ChannelData, sos, a: int, b: int, log: RunLog, lo: int,
              hi: int, period_samples: float) -> np.ndarray:
    """Strain of ``channel`` on samples a..b, low-passed forward and backward over a span
    padded by up to 4 drive periods of clean samples on both sides (inside the level), so the
    filter's start-up stays out of the window."""
    strain = gauges.to_strain(channel.span(a, b))
    if sos is None:
        return strain
    pad = int(math.ceil(4 * period_samples))
    p0, p1 = max(lo, a - pad), min(hi, b + pad)
    span = gauges.to_strain(channel.span(p0, p1))
    bad = ~np.isfinite(span) | _gap_mask(log, channel, p0, p1)
    if np.any(bad[: a - p0]):
        p0 = a - int(np.flatnonzero(bad[: a - p0][::-1])[0])
    if np.any(bad[b - p0:]):
        p1 = b + int(np.flatnonzero(bad[b - p0:])[0])
    span = gauges.to_strain(channel.span(p0, p1))
    return signal.sosfiltfilt(sos, span)[a - p0:b - p0]


def _coherence(log: RunLog, gauges: _Gauges, window: tuple[int, int], omega: float,
               options: ReplayOptions, sos, level: tuple[int, int], period_samples: float
               ) -> GaugeCoherence | None:
    """The in-phase criterion of the gauges over ``window`` (module docstring)."""
    if len(gauges.names) < 2:
        return None
    signals = []
    for name in gauges.names:
        channel = log.channels[name]
        g = channel.span(*window)
        if g.size != window[1] - window[0] or not np.all(np.isfinite(g)):
            return None
        g = _filtered(gauges, channel, sos, window[0], window[1], log, level[0], level[1], period_samples)
        signals.append(g - g.mean())
    t = (window[0] + np.arange(window[1] - window[0])) / log.channels[gauges.names[0]].sample_rate
    ref = signals[gauges.centre]
    ref_amp, ref_phase = fit_sine(ref, t, omega)
    ref_norm = float(np.sqrt(np.mean(ref * ref)))
    correlation, phases, ratios = [], [], []
    for g, factor in zip(signals, gauges.factors):
        predicted = factor / gauges.factors[gauges.centre]
        sign = 1.0 if predicted >= 0.0 else -1.0
        norm = float(np.sqrt(np.mean(g * g)))
        rho = float(np.mean(g * ref)) / (norm * ref_norm) if norm > 0.0 and ref_norm > 0.0 else math.nan
        correlation.append(sign * rho)
        amp, phase = fit_sine(sign * g, t, omega)
        phases.append(math.degrees(math.remainder(phase - ref_phase, 2.0 * math.pi)))
        ratio = float(np.mean(g * ref)) / (ref_norm**2) if ref_norm > 0.0 else math.nan
        ratios.append(ratio / predicted if predicted != 0.0 else math.nan)
    in_phase = all(c >= options.in_phase_correlation for c in correlation) and \
        all(abs(p) <= options.in_phase_degrees for p in phases)
    return GaugeCoherence(gauges.names, gauges.names[gauges.centre], tuple(correlation), tuple(phases),
                          tuple(ratios), bool(in_phase))


def melnikov_threshold(log: RunLog, frequency: float) -> ChaosThreshold | None:
    """The Melnikov threshold at ``frequency`` (Hz) of the oscillator the recorded scene
    integrates (``shaker_bridge.plant.plant_model``), with F0 at its drive position."""
    if log.scene is None:
        return None
    oscillator, system = plant_model(log.scene.plant, log.scene.gauges)
    return chaos_threshold(oscillator, 2.0 * math.pi * frequency, system.drive_factor)


def analyse_run(log: RunLog, options: ReplayOptions = ReplayOptions()) -> ReplayResult:
    """Every level of ``log``, the observed chaos threshold and the Melnikov one."""
    levels = find_levels(log)
    gauges = _gauges(log)
    analyses = tuple(analyse_level(log, level, gauges, options) for level in levels)
    warnings = list(log.warnings)
    first = next((a for a in analyses if a.chaotic), None)
    observed = first.F0 if first is not None else None
    below = None
    if first is not None:
        regular = [a.F0 for a in analyses[: analyses.index(first)]
                   if a.response is not None and a.response.kind is ResponseClass.PERIODIC and a.F0]
        below = max(regular) if regular else None
    frequencies = sorted({lv.frequency for lv in levels if lv.sweep_rate == 0.0})
    if len(frequencies) > 1:
        warnings.append(f"levels at several frequencies {frequencies} Hz: the Melnikov threshold "
                        "is given at the frequency of the first chaotic level (or the first level)")
    frequency = first.level.frequency if first is not None else (frequencies[0] if frequencies else None)
    melnikov = None
    if frequency is not None and log.scene is not None:
        try:
            melnikov = melnikov_threshold(log, frequency)
        except ParameterError as error:
            warnings.append(f"no Melnikov threshold for this scene: {error}")
    centre = gauges.names[gauges.centre] if gauges is not None else None
    return ReplayResult(log=log, levels=analyses, options=options, centre_gauge=centre,
                        strain_unit=gauges.unit if gauges is not None else "",
                        observed_threshold_F0=observed, below_threshold_F0=below, melnikov=melnikov,
                        warnings=tuple(warnings))
