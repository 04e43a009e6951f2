"""What the replay of a run found: its levels, each level's analysis, the whole run, as plain
data for the JSON report (docs/replay.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..classify import Response, ResponseClass
from ..melnikov import ChaosThreshold
from ..spectra import Spectrum
from .log import RunLog
from .options import ReplayOptions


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
    chain: dict = field(default_factory=dict)  # samples the drive chain clipped / limited in the level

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
            "amplifier_clipped_samples": self.chain.get("amplifier_clipped"),
            "exciter_limited_samples": self.chain.get("exciter_limited"),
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
    chain_status: dict = field(default_factory=dict)  # node -> counters of its last status in the log
    why_no_chaos: object = None  # granbeam.analysis.explain.EscapeWithoutChaos: escaped, never chaotic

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
                             "first_index": c.first_index, "samples": int(c.size),
                             "blocks": c.blocks, "ended": c.ended} for n, c in log.channels.items()},
            "chain_status": self.chain_status,
            "why_no_chaos": None if self.why_no_chaos is None else self.why_no_chaos.sentence(),
            "warnings": list(self.warnings),
        }


def _num(x):
    return float(x) if x is not None and np.isfinite(x) else None


