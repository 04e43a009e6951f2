"""Tangent map of the solver's discrete step (for Lyapunov exponents, docs/model.md section 6).

The fast-memory solver advances the finite state z = (x, v, p, W_1 .. W_M) (see
``oscillator_kernels.run_fast``) by the map z_{n+1} = Phi_n(z_n), where one step is

    H     = sum_i hw_i W_i                      (history, hw_i = w_i exp(-s_i h))
    Q     = p + h/2 (a_n - 2 zeta v - r(x) + a_{n+1}) - v0 - b (H + w_prev y) - h zeta v0
    x1    : x1 - x_base(Q) + s r(x1) = 0        (``oscillator_kernels.implicit_step``, Newton)
    y1    = (Q - h/2 r(x1)) / e,   v1 = v0 + y1
    p1    = p + h/2 (a_n - 2 zeta v - r(x) + a_{n+1} - 2 zeta v1 - r(x1))
    W1_i  = exp(-s_i h) W_i + phi_prev_i y + phi_next_i y1,   y = v - v0

with r(x) = x + kappa x^3, e = 1 + b w_self + h zeta, s = h^2 / (4 e) and
x_base = x + h/2 (v + v0) + h/2 Q / e. Tangent vectors are advanced by the exact
derivative of that map, the implicit equation for x1 being differentiated by the
implicit function theorem:

    dx1 = (dx + h/2 dv + h/2 dQ / e) / (1 + s r'(x1)).

The loops that advance the state and its tangent vectors together are the solver's own
(``oscillator_kernels.run_fast``, ``oscillator_kernels.run_fast_modes`` with tangent vectors); this module holds
the derivative of one step (for N modes its formulas, applied in ``oscillator_kernels.run_fast_modes``)
and the re-orthonormalisation. Arrays and floats only
(docs/architecture.md).
"""

from __future__ import annotations

import math

from numba import njit

from .restoring import restoring_slope

__all__ = ["PHYSICAL", "orthonormalize", "tangent_step", "tangent_steps"]

PHYSICAL = 3  # x, v, p come first in a tangent vector; the memory W_i follow


@njit(cache=True, fastmath={"reassoc", "contract"}, inline="always")
def tangent_step(z, x, x1, h, zeta, kappa, b, w_prev, w_self, history_weight, decay, phi_prev,
                 phi_next):
    """Apply the derivative of one step, taken at old displacement ``x`` and new ``x1``,
    to the tangent vector z = (dx, dv, dp, dW_1 .. dW_m) in place; m = z.size - 3 is
    either the full memory size or 0 (memory left out when b = 0: it does not act)."""
    e = 1.0 + b * w_self + h * zeta
    stiff = 0.25 * h * h / e
    dx = z[0]
    dv = z[1]
    dp = z[2]
    n_memory = z.size - PHYSICAL
    d_history = 0.0
    for i in range(n_memory):
        d_history += history_weight[i] * z[PHYSICAL + i]
    d_force_now = -2.0 * zeta * dv - restoring_slope(x, kappa) * dx
    d_q = dp + 0.5 * h * d_force_now - b * (d_history + w_prev * dv)
    slope_new = restoring_slope(x1, kappa)
    dx1 = (dx + 0.5 * h * dv + 0.5 * h * d_q / e) / (1.0 + stiff * slope_new)
    dy1 = (d_q - 0.5 * h * slope_new * dx1) / e
    dp1 = dp + 0.5 * h * (d_force_now - 2.0 * zeta * dy1 - slope_new * dx1)
    for i in range(n_memory):
        k = PHYSICAL + i
        z[k] = decay[i] * z[k] + phi_prev[i] * dv + phi_next[i] * dy1
    z[0] = dx1
    z[1] = dy1
    z[2] = dp1


@njit(cache=True, fastmath={"reassoc", "contract"})
def tangent_steps(vectors, x, x1, h, zeta, kappa, b, w_prev, w_self, history_weight, decay, phi_prev,
                  phi_next, count):
    """``tangent_step`` on the first ``count`` rows of ``vectors`` (called out of line from the
    step loop of ``oscillator_kernels.run_fast``, so that a run without tangent vectors keeps its tight loop)."""
    for j in range(count):
        tangent_step(vectors[j], x, x1, h, zeta, kappa, b, w_prev, w_self, history_weight, decay,
                     phi_prev, phi_next)


@njit(cache=True)
def orthonormalize(vectors, metric, log_growth):
    """Modified Gram-Schmidt of the rows of ``vectors`` in the inner product
    <a, b> = sum metric_j a_j b_j (in place); adds log |R_jj| to log_growth[j].
    Returns False if a vector collapsed to zero norm."""
    k, d = vectors.shape
    for j in range(k):
        for i in range(j):
            dot = 0.0
            for m in range(d):
                dot += metric[m] * vectors[j, m] * vectors[i, m]
            for m in range(d):
                vectors[j, m] -= dot * vectors[i, m]
        norm = 0.0
        for m in range(d):
            norm += metric[m] * vectors[j, m] * vectors[j, m]
        norm = math.sqrt(norm)
        if not norm > 0.0 or not math.isfinite(norm):
            return False
        log_growth[j] += math.log(norm)
        for m in range(d):
            vectors[j, m] /= norm
    return True


# -- several modes (docs/model.md section 3, "Several modes") ------------------------------------
#
# One step of ``oscillator_kernels.run_fast_modes`` maps z = (x_i, v_i, p_i, W_ik) to z' with, per mode i,
# the scalar formulas above (zeta_i, b_i, e_i, s_i per mode; w_prev, w_self, the memory weights
# shared) except that r(x) becomes the vector r_i(x) = Omega_i^2 x_i + c_i(x)
# (``restoring.modal_restoring``) and the implicit equation an N-dimensional one,
# x1_i - x_base_i + s_i r_i(x1) = 0. Differentiating it, with R_ij(x) = d r_i / d x_j:
#
#     J dx1 = dx + h/2 dv + h/2 dQ / e,   J = I + diag(s_i) R(x1)
#     dQ_i  = dp_i + h/2 (-2 zeta_i dv_i - (R(x) dx)_i) - b_i (sum_k hw_k dW_ik + w_prev dv_i)
#     dy1_i = (dQ_i - h/2 (R(x1) dx1)_i) / e_i
#     dp1_i = dp_i + h/2 (-2 zeta_i dv_i - (R(x) dx)_i - 2 zeta_i dy1_i - (R(x1) dx1)_i)
#     dW1_ik = decay_k dW_ik + phi_prev_k dv_i + phi_next_k dy1_i
#
# A tangent vector is laid out (dx_1..dx_N, dv_1..dv_N, dp_1..dp_N, dW_11..dW_1K, .., dW_NK);
# for N = 1 that is the single-mode layout. ``oscillator_kernels.run_fast_modes`` applies these formulas in
# its own step loop (R(x) is R(x1) of the step before; J LU-factored once a step): a call of a
# function handed some 20 arrays costs more in numba's reference counting (atomic increments and
# decrements) than the N = 3 tangent map itself (benchmarks/RESULTS-modes.md).
