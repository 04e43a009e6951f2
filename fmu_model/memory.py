"""Quadrature of the fractional memory term (docs/model.md section 3).

For 1 < q < 2 and a start from rest the Caputo term is
D^q x = d/dt I^beta y with y = x' - x'(0) and beta = 2 - q in (0, 1), where

    I^beta y(t) = integral_0^t k(t - s) y(s) ds,   k(t) = t^(beta-1) / Gamma(beta).

Both memory methods integrate the piecewise-linear interpolant of y exactly
against a kernel; they differ only in the kernel used for lags beyond the last
step:

- ``full``: the exact kernel; product-trapezoidal weights ``toeplitz_weights``
  applied to the whole stored history.
- ``fast``: a sum of exponentials ``k(t) ~ sum_i w_i exp(-s_i t)`` with a
  measured relative error below ``tolerance`` for min_lag <= t <= horizon, so the
  history is a finite state vector of one value per exponential.

All quantities here are in scaled (solver) time.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .errors import ParameterError, check_open_interval, check_positive


class MemoryMethod(enum.Enum):
    """How the history of the Caputo term is held."""

    FULL = "full"
    FAST = "fast"


def local_weights(beta: float, h: float) -> tuple[float, float]:
    """Exact weights of I^beta over the last step [t_n, t_n + h] on the
    linear interpolant: (weight of y_n, weight of y_{n+1})."""
    scale = h**beta / math.gamma(beta + 2.0)
    return beta * scale, scale


def toeplitz_weights(beta: float, h: float, count: int) -> np.ndarray:
    """c_k, k = 0..count-1, with I^beta y(t_n) = sum_{j=1}^n c_{n-j} y_j when y_0 = 0.

    c_0 = h^beta / Gamma(beta+2) and c_k = h^beta/Gamma(beta+2) * [(k+1)^(beta+1)
    - 2 k^(beta+1) + (k-1)^(beta+1)]; the second difference loses digits for large
    k, so it is summed from its binomial series there.
    """
    k = np.arange(count, dtype=float)
    p = beta + 1.0
    out = np.empty(count)
    out[:1] = 1.0
    small = (k >= 1) & (k < 16)
    ks = k[small]
    out[small] = (ks + 1.0) ** p - 2.0 * ks**p + (ks - 1.0) ** p
    large = k >= 16
    kl = k[large]
    inv2 = 1.0 / kl**2
    series = np.zeros_like(kl)
    term_power = np.ones_like(kl)
    for m in range(2, 22, 2):
        term_power = term_power * inv2
        series += 2.0 * _binomial(p, m) * term_power
    out[large] = kl**p * series
    return out * (h**beta / math.gamma(beta + 2.0))


def _binomial(p: float, m: int) -> float:
    """Generalised binomial coefficient p (p-1) ... (p-m+1) / m!."""
    value = 1.0
    for i in range(m):
        value *= (p - i) / (i + 1)
    return value


@dataclass(frozen=True)
class SumOfExponentials:
    """k(t) ~ sum_i weights[i] * exp(-exponents[i] * t) for min_lag <= t <= horizon.

    ``max_relative_error`` is measured on a dense logarithmic grid of that range.
    """

    beta: float
    min_lag: float
    horizon: float
    tolerance: float
    exponents: np.ndarray
    weights: np.ndarray
    max_relative_error: float

    @property
    def size(self) -> int:
        return int(self.exponents.size)

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.exp(-np.multiply.outer(t, self.exponents)) @ self.weights

    def step_weights(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(decay, phi_prev, phi_next) for a step h: the history of each exponential
        W_i(t) = integral_0^t exp(-s_i (t - s)) y(s) ds advances as
        W_i(t + h) = decay_i W_i(t) + phi_prev_i y(t) + phi_next_i y(t + h)."""
        check_positive("step", h)
        z = self.exponents * h
        decay = np.exp(-z)
        mean = _exp_mean(z)  # (1 - e^-z) / z
        first = _exp_first_moment(z)  # (1 - e^-z (1 + z)) / z^2
        return decay, h * first, h * (mean - first)


def kernel(beta: float, t: np.ndarray) -> np.ndarray:
    """k(t) = t^(beta-1) / Gamma(beta)."""
    return np.asarray(t, dtype=float) ** (beta - 1.0) / math.gamma(beta)


def _exp_mean(z: np.ndarray) -> np.ndarray:
    """(1 - exp(-z)) / z, accurate for small z."""
    z = np.asarray(z, dtype=float)
    out = np.empty_like(z)
    big = z > 0.5
    out[big] = -np.expm1(-z[big]) / z[big]
    zs = z[~big]
    acc = np.zeros_like(zs)
    term = np.ones_like(zs)
    for k in range(1, 24):
        acc += term
        term = term * (-zs) / (k + 1)
    out[~big] = acc
    return out


def _exp_first_moment(z: np.ndarray) -> np.ndarray:
    """(1 - exp(-z) (1 + z)) / z^2 = integral_0^1 u exp(-z u) du, accurate for small z."""
    z = np.asarray(z, dtype=float)
    out = np.empty_like(z)
    big = z > 0.5
    zb = z[big]
    out[big] = (-np.expm1(-zb) - zb * np.exp(-zb)) / zb**2
    zs = z[~big]
    acc = np.zeros_like(zs)
    power = np.ones_like(zs)
    factorial = 2.0
    for k in range(0, 24):
        acc += (k + 1) * power / factorial
        power = power * (-zs)
        factorial *= k + 3
    out[~big] = acc
    return out


def _trapezoid_range(beta: float, tolerance: float, ratio: float) -> tuple[float, float]:
    """The x range of the trapezoidal rule of ``_trapezoid_nodes``: below x_low the integrand, at
    most its t = 0 value, is negligible against k(1); above x_high exp(-s t) is, for t >= 1/ratio."""
    a = 1.0 - beta
    prefactor = math.sin(math.pi * a) / math.pi
    x_high = math.log(ratio * (math.log(1.0 / tolerance) + 40.0))
    floor = tolerance * 1e-3 / math.gamma(beta)
    x_low = 0.0
    while prefactor * math.exp(a * (x_low - math.exp(-x_low))) * (1.0 + math.exp(-x_low)) > floor:
        x_low -= 0.05
    return x_low, x_high


def _trapezoid_nodes(beta: float, spacing: float, x_low: float, x_high: float):
    """Nodes of k(t) for 1/ratio <= t <= 1 from the substitution s = exp(x - exp(-x))
    in k(t) = sin(pi a)/pi integral_0^inf s^(a-1) exp(-s t) ds, a = 1 - beta
    (McLean, 'Exponential sum approximations for t^-beta', 2018): the integrand
    decays double-exponentially as x -> -inf, so the trapezoidal rule needs few
    nodes for the slowly decaying small-s end. [x_low, x_high]: ``_trapezoid_range``."""
    a = 1.0 - beta
    prefactor = math.sin(math.pi * a) / math.pi
    nodes = np.arange(math.floor(x_low / spacing), math.ceil(x_high / spacing) + 1) * spacing
    log_s = nodes - np.exp(-nodes)
    w = prefactor * spacing * np.exp(a * log_s) * (1.0 + np.exp(-nodes))
    s = np.exp(log_s)  # may underflow to 0: such a node is a pure integrator
    return s, w


PREFILTER = 16  # a spacing's first test uses every PREFILTER-th grid point (``sum_of_exponentials``)


def _relative_error(s: np.ndarray, w: np.ndarray, t: np.ndarray, exact: np.ndarray) -> float:
    """max |sum_i w_i exp(-s_i t) - k(t)| / k(t) over the points t (k(t) = ``exact``)."""
    return float(np.max(np.abs(np.exp(-np.multiply.outer(t, s)) @ w - exact) / exact))


@lru_cache(maxsize=64)
def sum_of_exponentials(beta: float, min_lag: float, horizon: float, tolerance: float) -> SumOfExponentials:
    """Build and verify a sum-of-exponentials kernel with relative error <= tolerance
    on [min_lag, horizon] (scaled time). The node spacing is refined until the
    error measured on a dense logarithmic grid meets the tolerance."""
    check_open_interval("beta", beta, 0.0, 1.0)
    check_positive("min_lag", min_lag)
    if not horizon > min_lag:
        raise ParameterError("memory_horizon", horizon, f"> min lag {min_lag}")
    if not 1e-15 <= tolerance <= 1e-2:
        raise ParameterError("tolerance", tolerance, "1e-15 <= tolerance <= 1e-2")
    ratio = horizon / min_lag
    grid = np.geomspace(1.0 / ratio, 1.0, max(2000, int(400 * math.log10(ratio))))
    exact = kernel(beta, grid)
    # a spacing is first tried on every PREFILTER-th point of the grid: a subset, so its error is
    # at most the whole grid's (to rounding: the slack) and a spacing it refuses the whole grid
    # refuses too: the kernel of testing every spacing on the whole grid, at about a quarter of the cost
    coarse, coarse_exact = grid[::PREFILTER], exact[::PREFILTER]
    x_low, x_high = _trapezoid_range(beta, tolerance * 0.25, ratio)
    # the trapezoidal error decays like exp(-c / spacing); start near the estimate
    spacing = 1.0
    for _ in range(40):
        s, w = _trapezoid_nodes(beta, spacing, x_low, x_high)
        keep = w * np.exp(-s / ratio) > tolerance * 1e-3 / math.gamma(beta)
        s, w = s[keep], w[keep]
        if _relative_error(s, w, coarse, coarse_exact) <= tolerance * (1.0 + 1e-9):
            error = _relative_error(s, w, grid, exact)
            if error <= tolerance:
                scale = horizon ** (beta - 1.0)
                return SumOfExponentials(
                    beta=beta,
                    min_lag=min_lag,
                    horizon=horizon,
                    tolerance=tolerance,
                    exponents=s / horizon,
                    weights=w * scale,
                    max_relative_error=error,
                )
        spacing *= 0.92
    raise ParameterError("tolerance", tolerance, "a tolerance the kernel quadrature reaches (>= 1e-14)")
