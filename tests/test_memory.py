"""Quadrature of the Caputo memory against closed forms and adaptive quadrature."""

import math

import mpmath
import numpy as np
import pytest
from scipy import integrate

from granbeam.fmu_model import memory
from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.memory import kernel, local_weights, sum_of_exponentials, toeplitz_weights


def hat_integral(beta: float, k: int) -> float:
    """integral_{k-1}^{k+1} u^(beta-1) (1 - |k - u|) du / Gamma(beta) (the unit hat at
    lag k; only u >= 0 exists for k = 0) by tanh-sinh quadrature in 30 digits: the
    reference for c_k."""
    mpmath.mp.dps = 30
    b = mpmath.mpf(beta)

    def piece(lo, hi):
        if lo == 0:  # u = w^(1/beta) removes the end-point singularity
            return mpmath.quad(lambda w: (1 - abs(k - w ** (1 / b))) / b, [0, 1])
        return mpmath.quad(lambda u: u ** (b - 1) * (1 - abs(k - u)), [lo, hi])

    value = piece(k, k + 1) + (piece(k - 1, k) if k >= 1 else 0)
    return float(value / mpmath.gamma(b))


@pytest.mark.parametrize("beta", [0.01, 0.3, 0.5, 0.9, 0.99])
def test_toeplitz_weights_match_quadrature(beta):
    weights = toeplitz_weights(beta, 1.0, 50_001)
    for k in (0, 1, 2, 7, 15, 16, 17, 100, 5_000, 50_000):
        reference = hat_integral(beta, k)
        # the series branch (k >= 16) and the direct branch must both hold to near rounding
        assert weights[k] == pytest.approx(reference, rel=1e-11), k


def test_local_weights_are_the_last_interval():
    beta, h = 0.4, 0.01
    w_prev, w_self = local_weights(beta, h)
    prev, _ = integrate.quad(lambda r: (h - r) / h, 0.0, h, weight="alg", wvar=(0.0, beta - 1.0))
    self_, _ = integrate.quad(lambda r: r / h, 0.0, h, weight="alg", wvar=(0.0, beta - 1.0))
    assert w_prev == pytest.approx(prev / math.gamma(beta), rel=1e-12)
    assert w_self == pytest.approx(self_ / math.gamma(beta), rel=1e-12)


@pytest.mark.parametrize("beta", [0.01, 0.1, 0.5, 0.9, 0.99])
@pytest.mark.parametrize("tolerance", [1e-6, 1e-10, 1e-13])
def test_sum_of_exponentials_meets_tolerance_off_grid(beta, tolerance):
    soe = sum_of_exponentials(beta, 1e-3, 1e5, tolerance)
    # random lags, not the construction grid
    t = np.exp(np.random.default_rng(1).uniform(np.log(1e-3), np.log(1e5), 4000))
    relative = np.abs(soe.evaluate(t) - kernel(beta, t)) / kernel(beta, t)
    assert relative.max() <= tolerance
    assert soe.max_relative_error <= tolerance


@pytest.mark.parametrize("beta", [0.05, 0.5, 0.95])
@pytest.mark.parametrize("tolerance", [1e-4, 1e-10, 1e-14])
@pytest.mark.parametrize("ratio", [1e4, 8e6, 1e10])
def test_sum_of_exponentials_prefilter_keeps_the_whole_grid_search(beta, tolerance, ratio, monkeypatch):
    # the first test of a spacing on a subset of the grid only skips spacings the whole grid
    # refuses: the kernel is the one of testing every spacing on the whole grid (PREFILTER = 1)
    args = (beta, 1e-3, 1e-3 * ratio, tolerance)
    fast = sum_of_exponentials.__wrapped__(*args)
    monkeypatch.setattr(memory, "PREFILTER", 1)
    whole = sum_of_exponentials.__wrapped__(*args)
    assert np.array_equal(fast.exponents, whole.exponents)
    assert np.array_equal(fast.weights, whole.weights)
    assert fast.max_relative_error == whole.max_relative_error <= tolerance


def test_sum_of_exponentials_size_grows_with_log_of_horizon_only():
    sizes = [sum_of_exponentials(0.5, 1e-3, 1e-3 * ratio, 1e-10).size for ratio in (1e4, 1e8, 1e12)]
    # each factor 1e4 of horizon adds a bounded number of exponentials
    assert sizes[0] < sizes[1] < sizes[2]
    assert sizes[2] - sizes[1] <= 1.5 * (sizes[1] - sizes[0]) + 2
    assert sizes[2] < 150


def test_step_weights_integrate_the_interpolant_exactly():
    soe = sum_of_exponentials(0.5, 1e-3, 1e3, 1e-10)
    h = 0.37
    decay, phi_prev, phi_next = soe.step_weights(h)
    for s, d, a, b in zip(soe.exponents[::7], decay[::7], phi_prev[::7], phi_next[::7]):
        # u = h - r is the lag; split where the exponential has decayed
        split = [0, min(h, 1 / s), h] if 1 / s < h else [0, h]
        ref_a = float(mpmath.quad(lambda u: mpmath.exp(-s * u) * u / h, split))
        ref_b = float(mpmath.quad(lambda u: mpmath.exp(-s * u) * (1 - u / h), split))
        assert d == pytest.approx(math.exp(-s * h), rel=1e-14)
        assert a == pytest.approx(ref_a, rel=1e-12, abs=1e-300)
        assert b == pytest.approx(ref_b, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize(
    "args, name",
    [((1.0, 1e-3, 1.0, 1e-8), "beta"), ((0.5, -1.0, 1.0, 1e-8), "min_lag"),
     ((0.5, 1e-3, 1e-4, 1e-8), "memory_horizon"), ((0.5, 1e-3, 1.0, 0.5), "tolerance")],
)
def test_sum_of_exponentials_rejects_bad_input(args, name):
    with pytest.raises(ParameterError, match=name):
        sum_of_exponentials(*args)
