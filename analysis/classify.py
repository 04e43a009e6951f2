"""Classification of a forced response: period-n, chaotic, escaped, not settled (docs/model.md section 6).

Inputs are what a sweep level records: the stroboscopic Poincare section (one
point per forcing period, at forcing phase 0) and the displacement sampled
uniformly over the same whole periods. Tests:

- period n: the section repeats after n points, |z_{k+n} - z_k| <= tolerance times
  the response amplitude, for the smallest such n <= ``max_period``;
- symmetric: x(t + T/2) = -x(t) over the window (the symmetry of the unforced
  softening Duffing oscillator, x -> -x with a half-period shift); its breaking
  shows as an even harmonic (``spectra.harmonic_content``);
- chaotic: no period, a broadband spectrum and a positive largest Lyapunov
  exponent (above ``chaos_exponent`` times the natural frequency); without an
  exponent, the 0-1 test for chaos (Gottwald & Melbourne 2004, 2009) on the
  section decides (K near 1); with one, K is reported as a cross-check when the
  section has >= 100 points;
- not settled: none of these (a transient still drifting, or a period longer
  than ``max_period``, or the two chaos indicators disagree).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from granbeam.fmu_model.errors import ParameterError, check_positive

from .spectra import harmonic_content


ZERO_ONE_MIN_POINTS = 100  # shorter sections leave K of the 0-1 test undecided


class ResponseClass(enum.Enum):
    """Kind of steady response at one level."""

    PERIODIC = "periodic"
    CHAOTIC = "chaotic"
    ESCAPED = "escaped"
    NOT_SETTLED = "not settled"


@dataclass(frozen=True)
class ClassifierOptions:
    """Tolerances of the classification.

    ``max_period``: longest period sought (forcing periods); ``period_tolerance``:
    relative repeat error of the section; ``symmetry_tolerance``: relative
    max |x(t + T/2) + x(t)| below which the orbit is symmetric; ``chaos_exponent``:
    smallest largest-Lyapunov exponent counted as positive, in units of the natural
    frequency omega_0 (finite windows on the fractional system give |lambda| of
    order 1e-3 omega_0 on periodic orbits); ``zero_one_threshold``: K of the 0-1
    test above which the series counts as chaotic; ``broadband_floor``: smallest
    broadband fraction of a chaotic spectrum (a period dividing 16 leaves only
    leakage from the slow fractional drift, < 1e-6; the banded chaos just past the
    period-doubling cascade has 5e-4 and more).
    """

    max_period: int = 16
    period_tolerance: float = 1e-4
    symmetry_tolerance: float = 1e-3
    chaos_exponent: float = 0.01
    broadband_floor: float = 1e-4
    zero_one_threshold: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.max_period, int) or not 1 <= self.max_period <= 256:
            raise ParameterError("max_period", self.max_period, "an integer 1 .. 256")
        for name in ("period_tolerance", "symmetry_tolerance", "chaos_exponent", "broadband_floor"):
            check_positive(name, getattr(self, name))
        if not 0.0 < self.zero_one_threshold < 1.0:
            raise ParameterError("zero_one_threshold", self.zero_one_threshold, "0 < K < 1")


@dataclass(frozen=True)
class Response:
    """Classification of one level.

    ``period`` in forcing periods (None unless periodic); ``symmetric`` None when
    escaped; ``asymmetry`` = max |x(t + T/2) + x(t)| / max |x|; ``even_fraction``
    and ``broadband_fraction`` from ``spectra.harmonic_content``; ``zero_one`` the
    0-1 test K; ``lyapunov`` the largest exponent (1/time unit) or None.
    """

    kind: ResponseClass
    period: int | None
    symmetric: bool | None
    asymmetry: float
    even_fraction: float
    broadband_fraction: float
    zero_one: float | None
    lyapunov: float | None

    def __post_init__(self) -> None:
        if not isinstance(self.kind, ResponseClass):
            raise ParameterError("kind", self.kind, ", ".join(c.value for c in ResponseClass))
        if (self.period is not None) != (self.kind is ResponseClass.PERIODIC):
            raise ParameterError("period", self.period, "an integer exactly when kind is periodic")

    @property
    def label(self) -> str:
        """Short name: 'P1', 'P2', ..., 'chaos', 'escaped', 'not settled'."""
        if self.kind is ResponseClass.PERIODIC:
            return f"P{self.period}"
        return "chaos" if self.kind is ResponseClass.CHAOTIC else self.kind.value


def section_period(section: np.ndarray, scale: float, max_period: int = 16,
                   tolerance: float = 1e-4) -> int | None:
    """Smallest n <= max_period with |z_{k+n} - z_k| <= tolerance * scale for all k
    of the section (shape (N,) or (N, d)); None if there is none. Needs N >= 2 max_period."""
    z = np.asarray(section, dtype=float)
    if z.ndim == 1:
        z = z[:, None]
    if z.shape[0] < 2 * max_period:
        raise ParameterError("section", z.shape[0], f">= {2 * max_period} points (2 max_period)")
    if not np.all(np.isfinite(z)):
        return None
    limit = tolerance * scale
    for n in range(1, max_period + 1):
        if np.max(np.abs(z[n:] - z[:-n])) <= limit:
            return n
    return None


def asymmetry(samples: np.ndarray, samples_per_period: int) -> float:
    """max |x(t + T/2) + x(t)| / max |x| over the samples (even samples_per_period)."""
    x = np.asarray(samples, dtype=float)
    if samples_per_period % 2 or samples_per_period < 2:
        raise ParameterError("samples_per_period", samples_per_period, "an even integer >= 2")
    half = samples_per_period // 2
    if x.size <= half:
        raise ParameterError("samples", x.size, f"> {half} (half a forcing period)")
    peak = float(np.max(np.abs(x)))
    if peak == 0.0:
        return 0.0
    return float(np.max(np.abs(x[half:] + x[:-half]))) / peak


def zero_one_test(series: np.ndarray, frequencies: int = 100, seed: int = 0) -> float:
    """K of the 0-1 test for chaos, correlation method with the oscillating term
    removed (Gottwald & Melbourne, SIAM J. Appl. Dyn. Syst. 8 (2009) 129): about 0 for
    regular, about 1 for chaotic dynamics; the median over ``frequencies`` random
    c in (pi/5, 4 pi/5). Mean displacements use n <= N/10."""
    phi = np.asarray(series, dtype=float)
    if phi.size < 100:
        raise ParameterError("series", phi.size, ">= 100 samples")
    if not np.all(np.isfinite(phi)):
        raise ParameterError("series", "non-finite", "finite samples")
    if not isinstance(frequencies, int) or frequencies < 1:
        raise ParameterError("frequencies", frequencies, "an integer >= 1")
    n_total = phi.size
    n_cut = n_total // 10
    lags = np.arange(1, n_cut + 1)
    rng = np.random.default_rng(seed)
    cs = rng.uniform(math.pi / 5.0, 4.0 * math.pi / 5.0, frequencies)
    j = np.arange(1, n_total + 1)
    mean_sq = float(np.mean(phi)) ** 2
    values = np.empty(frequencies)
    for index, c in enumerate(cs):
        p = np.cumsum(phi * np.cos(j * c))
        q = np.cumsum(phi * np.sin(j * c))
        m = np.empty(n_cut)
        for k, n in enumerate(lags):
            dp = p[n:] - p[:-n]
            dq = q[n:] - q[:-n]
            m[k] = np.mean(dp * dp + dq * dq)
        oscillation = mean_sq * (1.0 - np.cos(lags * c)) / (1.0 - math.cos(c))
        d = m - oscillation
        if np.std(d) == 0.0:
            values[index] = 0.0
            continue
        values[index] = np.corrcoef(lags, d)[0, 1]
    return float(np.median(values))


def classify(section: np.ndarray, samples: np.ndarray, samples_per_period: int, escaped: bool = False,
             lyapunov: float | None = None, natural_frequency: float = 1.0,
             options: ClassifierOptions = ClassifierOptions(), zero_one: bool = True) -> Response:
    """Classify one level from its Poincare ``section`` ((N,) x, or (N, 2) x and v / omega
    at phase 0: coordinates in the unit of x) and uniform displacement ``samples`` over
    the same periods; repeats are measured against max |samples|. ``lyapunov``: the
    largest exponent (1/time unit) if computed; ``natural_frequency`` omega_0
    (rad/time unit) scales ``options.chaos_exponent``."""
    if escaped:
        return Response(ResponseClass.ESCAPED, None, None, math.nan, math.nan, math.nan, None,
                        lyapunov)
    x = np.asarray(samples, dtype=float)
    z = np.asarray(section, dtype=float)
    if z.ndim == 1:
        z = z[:, None]
    scale = float(np.max(np.abs(x))) or 1.0
    period = section_period(z, scale, options.max_period, options.period_tolerance)
    ratio = asymmetry(x, samples_per_period)
    content = harmonic_content(x, samples_per_period, _pow2_at_most(options.max_period))
    k_value = None
    if zero_one and period is None and z.shape[0] >= ZERO_ONE_MIN_POINTS:
        # on the section (one point a period): the 0-1 test needs a series that is not oversampled
        k_value = zero_one_test(z[:, 0])
    kind = ResponseClass.PERIODIC if period is not None else ResponseClass.NOT_SETTLED
    if period is None and content.broadband_fraction > options.broadband_floor:
        if lyapunov is not None:  # positive exponent + broadband spectrum
            chaotic = lyapunov > options.chaos_exponent * natural_frequency
        else:  # no exponent: the 0-1 test decides
            chaotic = k_value is not None and k_value > options.zero_one_threshold
        if chaotic:
            kind = ResponseClass.CHAOTIC
    return Response(kind=kind, period=period, symmetric=ratio <= options.symmetry_tolerance,
                    asymmetry=ratio, even_fraction=content.even_fraction,
                    broadband_fraction=content.broadband_fraction, zero_one=k_value,
                    lyapunov=lyapunov)


def _pow2_at_most(n: int) -> int:
    return 1 << (max(1, n).bit_length() - 1)
