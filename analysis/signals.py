"""Signal helpers of the offline analysis (docs/model.md section 6): a least-squares sine, the
zero-phase low-pass and its noise bandwidths, the white-noise floor, the broadband band of a
spectrum, and the stroboscopic (Poincare) section of a response on a grid of whole drive
periods. Spectra themselves are ``granbeam.analysis.spectra``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from .spectra import Spectrum, welch_spectrum

NOISE_BAND = (0.6, 0.9)  # fraction of the Nyquist frequency where the noise floor is read
FILTER_ORDER = 4  # Butterworth, applied forward and backward (zero phase)
LEAKAGE_DB = 45.0  # dynamic range of the Hann Welch estimate 4 bins from a line (sidelobes ~57 dB)


def sine_coefficients(samples: np.ndarray, time: np.ndarray, angular_frequency: float) -> tuple[float, float]:
    """(s, c) of the least-squares s sin(omega t) + c cos(omega t) + offset."""
    design = np.column_stack([np.sin(angular_frequency * time), np.cos(angular_frequency * time),
                              np.ones_like(time)])
    (s, c, _), *_ = np.linalg.lstsq(design, samples, rcond=None)
    return float(s), float(c)


def fit_sine(samples: np.ndarray, time: np.ndarray, angular_frequency: float) -> tuple[float, float]:
    """Amplitude and phase phi of the least-squares a sin(omega t + phi) + offset."""
    s, c = sine_coefficients(samples, time, angular_frequency)
    return float(math.hypot(s, c)), float(math.atan2(c, s))


def lowpass(fs: float, cutoff: float):
    """Second-order sections of the zero-phase low-pass, or None if the cutoff is past 0.45 fs."""
    if cutoff >= 0.45 * fs:
        return None
    return signal.butter(FILTER_ORDER, cutoff, fs=fs, output="sos")


def noise_gains(sos, fs: float) -> tuple[float, float]:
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



def stroboscopic_section(x: np.ndarray, rate: np.ndarray, sp: int) -> np.ndarray:
    """(periods, 2) Poincare section of a response sampled ``sp`` times a drive period on a
    grid whose last point of each period is phase 0: (x, rate) at those points."""
    return np.column_stack([x[sp - 1:: sp], rate[sp - 1:: sp]])
