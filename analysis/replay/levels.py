"""Per-level analysis of a recorded run (docs/model.md sections 3, 5, 6; docs/replay.md).

The amplitude levels come from the generator settings on the command channel
(``generator/command``). Each level is analysed over a window at its end (the
first ``settle_fraction`` of the level is left to the transient):

- the centre gauge (nearest the drive) in strain, low-passed without phase
  shift at ``harmonics`` times the drive frequency, is interpolated (cubic
  spline) onto ``samples_per_period`` points per drive period, aligned with the
  generator's phase fitted on the command channel: the last point of each
  period is the stroboscopic Poincare section (strain, strain rate);
- ``granbeam.analysis.classify.classify`` names the response (period n, chaos, ...), with
  its tolerances raised to what the measurement noise allows (``noise_margin``
  times the noise of a difference of two points; the noise density is read
  off the spectrum between 0.6 and 0.9 of the Nyquist frequency, where the
  beam has no content);
- the Welch spectrum (``granbeam.analysis.spectra.welch_spectrum``) and, when chaotic,
  the broadband band: the frequencies where the spectrum between the harmonic
  lines stands ``broadband_db`` above the noise floor;
- whether the gauges move in phase (single-mode assumption, docs/model.md section
  3): each gauge's correlation with the centre gauge, signed by the sign the
  single mode predicts, is >= ``in_phase_correlation`` and its fundamental is
  within ``in_phase_degrees`` of the centre gauge's.

The force of a level F0 (N, amplitude at the drive position) is the fundamental
of the force channel; the observed chaos threshold is the F0 of the first
chaotic level, compared with the Melnikov threshold of the oscillator rebuilt
from the scene recorded in the log (``thresholds``). Samples the amplifier clipped
or the exciter limited are counted per level (``drive``), and the chain's own
counters from the last status of each node in the log are reported with the run.

One concept a module: ``options`` (ReplayOptions), ``results`` (the result types and
their JSON), ``segments`` (the levels), ``granbeam.analysis.signals`` (signal helpers),
``gauges`` (centre gauge, filtering, coherence), ``drive`` (clipping), ``thresholds``
(the Melnikov bridge); this module runs them.
"""

from __future__ import annotations


from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np
from scipy import interpolate

from granbeam.fmu_model.errors import ParameterError
from granbeam.shaker_bridge import layout

from ..classify import Response, ResponseClass, asymmetry, classify
from ..signals import (delay_section, fit_sine, lowpass, noise_density, noise_gains, broadband_band,
                       stroboscopic_section)
from ..spectra import welch_spectrum
from .drive import chain_counts, chain_status
from .gauges import Gauges, coherence, filtered_strain, gap_mask, gap_spans, gauges_of
from granbeam.shaker_bridge.rig_log.reader import StreamedChannel, default_workers

from .log import ChannelData, RunLog
from .options import ReplayOptions
from .results import GaugeCoherence, Level, LevelAnalysis, ReplayResult  # noqa: F401 (the API)
from .level_program import COMMAND, find_levels
from .melnikov_bridge import escape_explanation, melnikov_threshold, observed_thresholds

DISPLACEMENT = "beam/displacement"
FORCE_SENSOR = "force_sensor/voltage"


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
            # V and A of the ideal stand-ins are N (1 A/V, 1 N/A: granbeam.shaker_bridge.scene)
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



def _longest_clean(gaps: list[tuple[int, int]], lo: int, hi: int) -> tuple[int, int]:
    """[a, b) of the longest gap-free run of samples in lo..hi (the first of equal ones;
    a = b = lo if none)."""
    best, start = (lo, lo), lo
    for a, b in gaps + [(hi, hi)]:
        a = min(max(a, lo), hi)
        b = min(max(b, a), hi)
        if a - start > best[1] - best[0]:
            best = (start, a)
        start = max(start, b)
    return best


def _window(level: Level, lo: int, hi: int, gaps: list[tuple[int, int]], period_samples: float,
            options: ReplayOptions) -> tuple[int, int, int, str, tuple[int, int]]:
    """(a, b, periods, note, clean): the gap-free samples a..b after the settling part of the
    level and the whole drive periods analysed in them (periods < min_periods: not
    analysable); a..b is at most ``options.max_window_samples`` long (the last ones of the
    longest clean run ``clean``, which the noise estimate reads whole)."""
    settle_samples = int(options.settle_fraction * (hi - lo))
    need = int(math.ceil((options.min_periods + 2) * period_samples))
    note = ""
    if (hi - lo) - settle_samples < need and not gaps:
        settle_samples = max(int(0.25 * (hi - lo)), (hi - lo) - need)
        note = f"short level: only {settle_samples / period_samples:.0f} drive periods left to settle"
    settle = lo + settle_samples
    a, b = _longest_clean(gaps, settle, hi)
    clean = (a, b)
    if b - a < (hi - settle):
        note = f"a gap cuts the level: analysed samples {a}..{b} only"
    if b - a > options.max_window_samples:
        a = b - options.max_window_samples
        note = (note + "; " if note else "") + (f"a long level: classified on its last {b - a} samples "
                                                f"({(b - a) / period_samples:.0f} drive periods), noise from "
                                                f"all {clean[1] - clean[0]} settled ones")
    usable = (b - a) / period_samples - 1.0  # the window starts at a phase-0 instant
    periods = min(options.max_periods, int(usable))
    if periods < options.min_periods:
        note = (note or "the level is too short") + \
            f": {max(0, int(usable))} drive periods after settling, need {options.min_periods}"
    return a, b, periods, note, clean


def _period_grid(log: RunLog, a: int, b: int, fs: float, f: float, periods: int, sp: int) -> np.ndarray:
    """``sp`` points a drive period over ``periods`` whole periods ending at the last instant
    of phase 0 of the generator (command = A sin(omega t + phi)) before sample b (s)."""
    omega = 2.0 * math.pi * f
    command = log.channels.get(log.command_channel or COMMAND)
    phi = 0.0
    if command is not None:
        c = command.span(a, b)
        if c.size == b - a and np.all(np.isfinite(c)):
            phi = fit_sine(c, (a + np.arange(b - a)) / fs, omega)[1]
    k_end = math.floor((omega * (b - 1) / fs + phi) / (2.0 * math.pi))
    t_stop = (2.0 * math.pi * k_end - phi) / omega
    t_start = t_stop - periods / f
    return t_start + (np.arange(periods * sp) + 1) * (1.0 / f / sp)


def _first_escape(log: RunLog, channel: ChannelData, lo: int, hi: int, piece: int) -> int | None:
    """The first sample in lo..hi where ``channel`` stops giving finite values outside a gap
    (an escape), read ``piece`` samples at a time (a channel left in its file answers from
    what its walk noted of each block); None if there is none."""
    if isinstance(channel, StreamedChannel):  # gaps hold no block: a block's NaN is never in one
        return channel.first_nonfinite(lo, hi)
    for p in range(lo, hi, piece):
        q = min(hi, p + piece)
        bad = ~np.isfinite(channel.span(p, q)) & ~gap_mask(log, channel, p, q)
        if np.any(bad):
            return p + int(np.argmax(bad))
    return None


def _escaped(log: RunLog, level: Level, centre: ChannelData, lo: int, hi: int, fs: float,
             options: ReplayOptions) -> LevelAnalysis | None:
    """The level's analysis if the gauges stop giving finite values in it (an escape), else None."""
    first = _first_escape(log, centre, lo, hi, options.max_window_samples)
    if first is None:
        return None
    response = classify(np.zeros((0, 2)), np.zeros(0), 2, escaped=True)
    if first == lo:
        note = "the beam had escaped over the saddle before this level"
    else:
        note = f"the gauges stop giving finite values at t = {first / fs:.6g} s (escape over the saddle)"
    return LevelAnalysis(level, response, note=note, window=(first, hi),
                         F0=_force_amplitude(log, level, (max(lo, first - options.max_window_samples), first))[0],
                         chain=chain_counts(log, lo, first))


def _noise(gauges: Gauges, centre: ChannelData, clean: tuple[int, int], window: np.ndarray, fs: float,
           piece: int) -> float:
    """The strain noise density (``noise_density``) of the settled clean run: of ``window``
    (its last samples, already read) when that is the whole run, else Welch-averaged over the
    whole run read ``piece`` samples at a time (every piece gives the same bins)."""
    a, b = clean
    if b - a <= piece:
        return noise_density(window - np.mean(window), fs)
    densities = []
    for p in range(b - piece * ((b - a) // piece), b, piece):  # whole pieces ending at b
        x = gauges.to_strain(centre.span(p, p + piece))
        densities.append(noise_density(x - np.mean(x), fs))
    return float(np.mean(densities))


def _plant_response(log: RunLog, a: int, b: int, fs: float, grid: np.ndarray, sp: int,
                    options: ReplayOptions) -> Response | None:
    """The same classification of the plant's own (noise-free) displacement channel."""
    plant = log.channels.get(DISPLACEMENT)
    if plant is None:
        return None
    u = plant.span(a, b)
    if u.size != b - a or not np.all(np.isfinite(u)):
        return None
    ux = interpolate.CubicSpline((a + np.arange(b - a)) / fs, u)(grid)
    return classify(delay_section(ux, sp)[0], ux, sp, options=options.classifier)


def analyse_level(log: RunLog, level: Level, gauges: Gauges | None,
                  options: ReplayOptions = ReplayOptions()) -> LevelAnalysis:
    """Analyse one level (see the module docstring); a log without gauges is classified from the
    model's own displacement channel (``displacement_level``)."""
    if level.sweep_rate != 0.0:
        return LevelAnalysis(level, None, note="a frequency sweep, not a steady level: not classified")
    if gauges is None:
        if DISPLACEMENT in log.channels:
            return displacement_level(log, level, options)
        return LevelAnalysis(level, None, note=f"the log has no gauge channel and no {DISPLACEMENT}")
    centre = log.channels[gauges.names[gauges.centre]]
    fs, f = centre.sample_rate, level.frequency
    period_samples = fs / f
    lo = max(level.start, centre.first_index)
    hi = min(level.stop, centre.stop_index)
    if hi > lo:  # an escape is read even from a level too short to classify (a log ends at the escape)
        escaped = _escaped(log, level, centre, lo, hi, fs, options)
        if escaped is not None:
            return escaped
    if hi - lo < options.min_periods * period_samples:
        return LevelAnalysis(level, None, note=f"only {max(0, hi - lo)} samples of the centre gauge "
                             f"in this level (< {options.min_periods} drive periods)")
    a, b, periods, note, clean = _window(level, lo, hi, gap_spans(log, centre, lo, hi), period_samples, options)
    if periods < options.min_periods:
        return LevelAnalysis(level, None, note=note, chain=chain_counts(log, lo, hi))
    sp = options.samples_per_period
    # the grid's periods end at b: the phase fit, the filter and the splines need only them and
    # 8 periods more (on a level shorter than max_periods + 8 periods: all of a..b)
    c = max(a, b - int(math.ceil((periods + 8) * period_samples)))
    grid = _period_grid(log, c, b, fs, f, periods, sp)
    sos = lowpass(fs, options.harmonics * f)
    spline = interpolate.CubicSpline((c + np.arange(b - c)) / fs,
                                     filtered_strain(gauges, centre, sos, c, b, log, lo, hi, period_samples))
    x, v = spline(grid), spline(grid, 1)
    w0, w1 = int(round((grid[0] - 1.0 / f / sp) * fs)), int(round(grid[-1] * fs))
    # noise and the tolerances it allows. The classifier sees a delay section of the strain:
    # the strain at every grid phase where it reaches at least half its amplitude (the
    # rate is fc/f times noisier and only plotted; the columns are rescaled by the
    # classifier to the same size, so each gains at most 2 x in noise)
    strain_ab = gauges.to_strain(centre.span(a, b))
    n0 = _noise(gauges, centre, clean, strain_ab, fs, options.max_window_samples)
    sigma_x = math.sqrt(n0 * noise_gains(sos, fs)[0])
    delay, column_max = delay_section(x, sp)
    base = options.classifier
    period_tol = max(base.period_tolerance, options.noise_margin * math.sqrt(2.0) * sigma_x / column_max)
    response = classify(delay, x, sp, options=replace(base, period_tolerance=period_tol))
    symmetry_tol = base.symmetry_tolerance
    if response.kind is ResponseClass.PERIODIC:
        scale = float(np.max(np.abs(x))) or 1.0
        response, symmetry_tol = _averaged_symmetry(response, x, sp, sigma_x, scale, options)
    spectrum = welch_spectrum(strain_ab[w0 - a:w1 - a], fs)
    band = None
    if response.kind is ResponseClass.CHAOTIC:
        band = broadband_band(spectrum, f, f, n0, options.broadband_db, options.harmonics * f,
                              options.band_width_db)
    F0, F0_sensor = _force_amplitude(log, level, (w0, w1))
    return LevelAnalysis(level, response, note=note, window=(w0, w1), periods=periods, F0=F0,
                         F0_sensor=F0_sensor, spectrum=spectrum, time=grid, strain=x, strain_rate=v,
                         section=stroboscopic_section(x, v, sp), noise=sigma_x, noise_density=n0,
                         period_tolerance=period_tol, symmetry_tolerance=symmetry_tol, band=band,
                         coherence=coherence(log, gauges, (w0, w1), 2.0 * math.pi * f, options, sos,
                                             (lo, hi), period_samples),
                         plant_response=_plant_response(log, c, b, fs, grid, sp, options),
                         chain=chain_counts(log, lo, hi))


NO_GAUGES = f"no gauges in this scene: classified from the model's {DISPLACEMENT} channel (no measurement noise)"


def displacement_level(log: RunLog, level: Level, options: ReplayOptions = ReplayOptions()) -> LevelAnalysis:
    """One level of a log without gauges, read from the plant's displacement channel (m): the
    same window, period grid, section and classifier as the gauges get, with the classifier's
    own tolerances (the channel has no measurement noise) and without gauge coherence."""
    channel = log.channels[DISPLACEMENT]
    fs, f = channel.sample_rate, level.frequency
    period_samples = fs / f
    lo = max(level.start, channel.first_index)
    hi = min(level.stop, channel.stop_index)
    if hi > lo:
        escaped = _escaped(log, level, channel, lo, hi, fs, options)
        if escaped is not None:
            return replace(escaped, note=escaped.note.replace("the gauges stop", f"{DISPLACEMENT} stops"))
    if hi - lo < options.min_periods * period_samples:
        return LevelAnalysis(level, None, note=f"only {max(0, hi - lo)} samples of {DISPLACEMENT} "
                             f"in this level (< {options.min_periods} drive periods)")
    a, b, periods, note, _ = _window(level, lo, hi, gap_spans(log, channel, lo, hi), period_samples, options)
    if periods < options.min_periods:
        return LevelAnalysis(level, None, note=note, chain=chain_counts(log, lo, hi))
    sp = options.samples_per_period
    grid = _period_grid(log, a, b, fs, f, periods, sp)
    u = channel.span(a, b)
    spline = interpolate.CubicSpline((a + np.arange(b - a)) / fs, u)
    x, v = spline(grid), spline(grid, 1)
    w0, w1 = int(round((grid[0] - 1.0 / f / sp) * fs)), int(round(grid[-1] * fs))
    base = options.classifier
    response = classify(delay_section(x, sp)[0], x, sp, options=base)
    symmetry_tol = base.symmetry_tolerance
    if response.kind is ResponseClass.PERIODIC:
        scale = float(np.max(np.abs(x))) or 1.0
        response, symmetry_tol = _averaged_symmetry(response, x, sp, 0.0, scale, options)
    spectrum = welch_spectrum(u[w0 - a:w1 - a], fs)
    F0, F0_sensor = _force_amplitude(log, level, (w0, w1))
    return LevelAnalysis(level, response, note="; ".join(n for n in (note, NO_GAUGES) if n), window=(w0, w1),
                         periods=periods, F0=F0, F0_sensor=F0_sensor, spectrum=spectrum, time=grid, strain=x,
                         strain_rate=v, section=stroboscopic_section(x, v, sp), noise=0.0,
                         noise_density=0.0, period_tolerance=base.period_tolerance,
                         symmetry_tolerance=symmetry_tol, plant_response=response,
                         chain=chain_counts(log, lo, hi))


def _averaged_symmetry(response: Response, x: np.ndarray, sp: int, sigma: float, scale: float,
                       options: ReplayOptions) -> tuple[Response, float]:
    """Symmetry of a periodic level judged on its synchronous average: the window folded
    onto one orbit of n drive periods and averaged (noise / sqrt(cycles)), then
    ``granbeam.analysis.classify.asymmetry`` over two copies of that orbit, with the tolerance
    noise_margin x sqrt2 x (noise / sqrt cycles) / amplitude, floored at the classifier's."""
    n = response.period
    cycles = x.size // (n * sp)
    orbit = x[x.size - cycles * n * sp:].reshape(cycles, n * sp).mean(axis=0)
    ratio = asymmetry(np.concatenate([orbit, orbit]), sp)
    tolerance = max(options.classifier.symmetry_tolerance,
                    options.noise_margin * math.sqrt(2.0) * sigma / math.sqrt(cycles) / scale)
    return replace(response, asymmetry=ratio, symmetric=bool(ratio <= tolerance)), tolerance



_SHARED: dict = {}  # the run being analysed, inherited by forked level workers (never pickled)


def _analyse_shared(k: int) -> LevelAnalysis:
    log, levels, gauges, options = _SHARED["run"]
    return analyse_level(log, levels[k], gauges, options)


def analyse_levels(log: RunLog, levels: tuple[Level, ...], gauges: Gauges | None, options: ReplayOptions,
                   workers: int | None = 1) -> tuple[LevelAnalysis, ...]:
    """``analyse_level`` of each level, over ``workers`` forked processes (None: the cores),
    each reading its own levels' parts of the file; in this process when 1 or one level."""
    workers = default_workers() if workers is None else workers
    workers = min(workers, len(levels))
    if workers <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return tuple(analyse_level(log, level, gauges, options) for level in levels)
    _SHARED["run"] = (log, levels, gauges, options)
    try:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
            return tuple(pool.map(_analyse_shared, range(len(levels))))
    finally:
        _SHARED.clear()


def analyse_run(log: RunLog, options: ReplayOptions = ReplayOptions(), workers: int | None = 1) -> ReplayResult:
    """Every level of ``log``, the observed chaos threshold and the Melnikov one; the levels
    analysed over ``workers`` processes (``analyse_levels``)."""
    levels = find_levels(log)
    gauges = gauges_of(log)
    analyses = analyse_levels(log, levels, gauges, options, workers)
    warnings = list(log.warnings)
    first, observed, below = observed_thresholds(analyses)
    frequencies = sorted({lv.frequency for lv in levels if lv.sweep_rate == 0.0})
    if len(frequencies) > 1:
        warnings.append(f"levels at several frequencies {frequencies} Hz: the Melnikov threshold "
                        "is given at the frequency of the first chaotic level (or the first level)")
    for item in analyses:
        for name, count in item.chain.items():
            if count:
                warnings.append(f"level {item.level.number}: {name.replace('_', ' ')} {count} samples")
    frequency = first.level.frequency if first is not None else (frequencies[0] if frequencies else None)
    melnikov = None
    if frequency is not None and log.scene is not None:
        try:
            melnikov = melnikov_threshold(log, frequency)
        except ParameterError as error:
            warnings.append(f"no Melnikov threshold for this scene: {error}")
    why = None
    if melnikov is not None:
        why = escape_explanation(log, analyses, frequency)
    centre = gauges.names[gauges.centre] if gauges is not None else None
    if gauges is None and DISPLACEMENT in log.channels:
        warnings.append(NO_GAUGES)
    return ReplayResult(log=log, levels=analyses, options=options, centre_gauge=centre,
                        strain_unit=gauges.unit if gauges is not None else
                        ("m" if DISPLACEMENT in log.channels else ""),
                        observed_threshold_F0=observed, below_threshold_F0=below, melnikov=melnikov,
                        warnings=tuple(warnings), chain_status=chain_status(log), why_no_chaos=why)
