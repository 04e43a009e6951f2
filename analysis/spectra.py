"""Power spectra, harmonic content and the Poincare section of a response (docs/model.md section 6).

``welch_spectrum`` is the Welch estimate (scipy.signal.welch) used for the
figures; ``harmonic_content`` reads exact Fourier lines from a window of whole
forcing periods (no leakage for a periodic response), from which the even
harmonic fraction (symmetry breaking) and the broadband fraction (chaos) follow;
``poincare_section`` is the stroboscopic section of a window sampled on the forcing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from granbeam.fmu_model.errors import ParameterError


@dataclass(frozen=True)
class Spectrum:
    """One-sided power spectral density: ``frequency`` (Hz, or cycles per time unit),
    ``power`` (unit^2 per Hz)."""

    frequency: np.ndarray
    power: np.ndarray

    def __post_init__(self) -> None:
        if np.shape(self.frequency) != np.shape(self.power):
            raise ParameterError("power", np.shape(self.power), f"shape {np.shape(self.frequency)}")


def welch_spectrum(samples: np.ndarray, sample_rate: float, segments: int = 8) -> Spectrum:
    """Welch PSD of ``samples`` taken at ``sample_rate`` (1/time unit), Hann windows,
    about ``segments`` half-overlapping segments."""
    samples = np.asarray(samples, dtype=float)
    if samples.size < 16:
        raise ParameterError("samples", samples.size, ">= 16 samples")
    if not sample_rate > 0.0:
        raise ParameterError("sample_rate", sample_rate, "> 0")
    nperseg = max(16, int(2 * samples.size // (segments + 1)))
    frequency, power = signal.welch(samples - samples.mean(), fs=sample_rate, nperseg=nperseg)
    return Spectrum(frequency=frequency, power=power)


@dataclass(frozen=True)
class HarmonicContent:
    """Fourier content of a window of whole forcing periods.

    ``even_fraction``: power at DC and at even multiples of the forcing frequency,
    over all power at multiples of it (0 for an orbit with the symmetry
    x(t + T/2) = -x(t), docs/model.md section 6: the second harmonic marks its breaking).
    ``broadband_fraction``: power off the lines k f / ``finest_subharmonic``, over
    all power except DC (about 0 for a period dividing finest_subharmonic,
    large for chaos).
    """

    even_fraction: float
    broadband_fraction: float


def harmonic_content(samples: np.ndarray, samples_per_period: int, finest_subharmonic: int = 16
                     ) -> HarmonicContent:
    """Harmonic content of ``samples`` (uniform, ``samples_per_period`` a forcing period);
    the window used is the last whole multiple of ``finest_subharmonic`` periods."""
    samples = np.asarray(samples, dtype=float)
    if not isinstance(samples_per_period, int) or samples_per_period < 4:
        raise ParameterError("samples_per_period", samples_per_period, "an integer >= 4")
    periods = samples.size // samples_per_period
    periods -= periods % finest_subharmonic
    if periods < finest_subharmonic:
        raise ParameterError("samples", samples.size,
                             f">= {finest_subharmonic * samples_per_period} "
                             f"({finest_subharmonic} forcing periods)")
    window = samples[samples.size - periods * samples_per_period:]
    power = np.abs(np.fft.rfft(window)) ** 2
    power[1:] *= 2.0
    harmonic = power[::periods]  # bins at k * forcing frequency, k = 0, 1, ...
    total_harmonic = float(harmonic.sum())
    even = float(harmonic[::2].sum())
    lines = power[:: periods // finest_subharmonic]
    total = float(power[1:].sum())
    return HarmonicContent(
        even_fraction=even / total_harmonic if total_harmonic > 0.0 else 0.0,
        broadband_fraction=1.0 - float(lines[1:].sum()) / total if total > 0.0 else 0.0,
    )


def poincare_section(displacement: np.ndarray, velocity: np.ndarray, samples_per_period: int
                     ) -> np.ndarray:
    """The stroboscopic Poincare section (periods, 2): (displacement, velocity) at the last
    sample of each forcing period, for samples taken ``samples_per_period`` a period with the
    window starting at forcing phase 0 (so the section is at phase 0)."""
    sp = samples_per_period
    if not isinstance(sp, int) or sp < 1:
        raise ParameterError("samples_per_period", sp, "an integer >= 1")
    x = np.asarray(displacement, dtype=float).reshape(-1)
    v = np.asarray(velocity, dtype=float).reshape(-1)
    if x.size != v.size:
        raise ParameterError("velocity", v.size, f"{x.size} samples, as many as the displacement")
    return np.column_stack([x[sp - 1::sp], v[sp - 1::sp]])
