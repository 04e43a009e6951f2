"""The gauges of a log: which is the centre one, their strain, their zero-phase filtering over
a padded span, and whether they move in phase (single-mode assumption, docs/model.md section 3)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import signal

from granbeam.shaker_bridge.scene_beam import plant_model
from granbeam.shaker_bridge.chain import bridge_strain

from ..signals import fit_sine
from .log import ChannelData, RunLog
from .options import ReplayOptions
from .results import GaugeCoherence


@dataclass(frozen=True, eq=False)
class Gauges:
    names: tuple[str, ...]
    centre: int
    factors: tuple[float, ...]  # strain per modal m (single mode), or ones
    to_strain: Callable[[np.ndarray], np.ndarray]  # volts -> strain
    unit: str


def gauges_of(log: RunLog) -> Gauges | None:
    """The log's gauge channels, centre gauge and strain conversion (None without gauges)."""
    names = log.gauge_channels
    if not names:
        return None
    scene = log.scene
    if scene is not None and scene.gauges is not None and len(scene.gauges.positions) == len(names):
        _, system = plant_model(scene.plant, scene.gauges)
        factors = system.strain_factors()
        centre = int(np.argmin([abs(x - system.drive_position) for x in system.gauge_positions]))
        spec = scene.gauges
        return Gauges(names, centre, factors,
                       lambda v: bridge_strain(v, spec.gauge_factor, spec.excitation), "strain")
    return Gauges(names, len(names) // 2, tuple(1.0 for _ in names), lambda v: v,
                   log.channels[names[0]].unit)



def gap_spans(log: RunLog, channel: ChannelData, lo: int, hi: int) -> list[tuple[int, int]]:
    """The recorded gaps of ``channel`` inside lo..hi, as merged [start, stop) index spans."""
    spans = sorted((max(lo, g.start_index), min(hi, g.start_index + g.missing_samples)) for g in log.gaps
                   if g.channel == channel.name)
    merged: list[list[int]] = []
    for a, b in spans:
        if b <= a:
            continue
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return [(a, b) for a, b in merged]


def gap_mask(log: RunLog, channel: ChannelData, lo: int, hi: int) -> np.ndarray:
    """True where samples lo..hi of ``channel`` fall in a recorded gap."""
    mask = np.zeros(hi - lo, dtype=bool)
    for a, b in gap_spans(log, channel, lo, hi):
        mask[a - lo:b - lo] = True
    return mask


def filtered_strain(gauges: Gauges, channel: ChannelData, sos, a: int, b: int, log: RunLog, lo: int,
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
    bad = ~np.isfinite(span) | gap_mask(log, channel, p0, p1)
    if np.any(bad[: a - p0]):
        p0 = a - int(np.flatnonzero(bad[: a - p0][::-1])[0])
    if np.any(bad[b - p0:]):
        p1 = b + int(np.flatnonzero(bad[b - p0:])[0])
    span = gauges.to_strain(channel.span(p0, p1))
    return signal.sosfiltfilt(sos, span)[a - p0:b - p0]



def coherence(log: RunLog, gauges: Gauges, window: tuple[int, int], omega: float,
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
        g = filtered_strain(gauges, channel, sos, window[0], window[1], log, level[0], level[1], period_samples)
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


