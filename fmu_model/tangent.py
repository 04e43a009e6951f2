"""Tangent map of the solver's discrete step (for Lyapunov exponents, docs/model.md section 6).

The fast-memory solver advances the finite state z = (x, v, p, W_1 .. W_M) (see
``kernels.run_fast``) by the map z_{n+1} = Phi_n(z_n), where one step is

    H     = sum_i hw_i W_i                      (history, hw_i = w_i exp(-s_i h))
    Q     = p + h/2 (a_n - 2 zeta v - r(x) + a_{n+1}) - v0 - b (H + w_prev y) - h zeta v0
    x1    : x1 - x_base(Q) + s r(x1) = 0        (``kernels.implicit_step``, Newton)
    y1    = (Q - h/2 r(x1)) / e,   v1 = v0 + y1
    p1    = p + h/2 (a_n - 2 zeta v - r(x) + a_{n+1} - 2 zeta v1 - r(x1))
    W1_i  = exp(-s_i h) W_i + phi_prev_i y + phi_next_i y1,   y = v - v0

with r(x) = x + kappa x^3, e = 1 + b w_self + h zeta, s = h^2 / (4 e) and
x_base = x + h/2 (v + v0) + h/2 Q / e. Tangent vectors are advanced by the exact
derivative of that map, the implicit equation for x1 being differentiated by the
implicit function theorem:

    dx1 = (dx + h/2 dv + h/2 dQ / e) / (1 + s r'(x1)).

The loops that advance the state and its tangent vectors together are the solver's own
(``kernels.run_fast``, ``kernels.run_fast_modes`` with tangent vectors); this module holds
the derivative of one step and the re-orthonormalisation. Arrays and floats only
(docs/architecture.md).
"""

from __future__ import annotations

import math

from numba import njit

from .restoring import restoring_slope

__all__ = ["PHYSICAL", "orthonormalize", "tangent_step", "tangent_steps", "tangent_steps_modes"]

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
    step loop of ``kernels.run_fast``, so that a run without tangent vectors keeps its tight loop)."""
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
# One step of ``kernels.run_fast_modes`` maps z = (x_i, v_i, p_i, W_ik) to z' with, per mode i,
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
# for N = 1 that is the single-mode layout.


@njit(cache=True, fastmath={"reassoc", "contract"})
def tangent_steps_modes(vectors, count, x, x1, stiffness, grid_shapes, load_weights, h, zeta, b,
                        w_prev, w_self, history_weight, decay, phi_prev, phi_next, y, slope_old,
                        slope_new, matrix, pivots, work):
    """The derivative of one step of ``kernels.run_fast_modes`` (old displacement ``x``, new
    ``x1``) on the first ``count`` rows of ``vectors``: R at both nodes, J = I + diag(s) R(x1)
    factored once, then each vector by the formulas above. Written out in one function
    (no helper calls with arrays, see ``kernels.run_fast_modes``); ``y`` (G,), ``slope_old``,
    ``slope_new``, ``matrix`` (N, N), ``pivots`` (N,), ``work`` (5, N) are scratch. Returns False
    if J is singular. A tangent vector is laid out as in the comment above."""
    n = zeta.size
    n_grid = grid_shapes.shape[0]
    n_memory = (vectors.shape[1] - PHYSICAL * n) // n
    for which in range(2):  # R(x) and R(x1) in grid form (``fmu_model.restoring``)
        for g in range(n_grid):
            acc = 0.0
            for j in range(n):
                acc += grid_shapes[g, j] * (x[j] if which == 0 else x1[j])
            y[g] = acc
        out = slope_old if which == 0 else slope_new
        for i in range(n):
            for j in range(n):
                out[i, j] = 0.0
        for g in range(n_grid):
            yg = 3.0 * y[g] * y[g]
            for i in range(n):
                factor = load_weights[i, g] * yg
                for j in range(n):
                    out[i, j] += factor * grid_shapes[g, j]
        for i in range(n):
            out[i, i] += stiffness[i]
    for i in range(n):  # J = I + diag(s) R(x1)
        e = 1.0 + b[i] * w_self + h * zeta[i]
        stiff = 0.25 * h * h / e
        for j in range(n):
            matrix[i, j] = stiff * slope_new[i, j]
        matrix[i, i] += 1.0
    for col in range(n):  # LU with partial pivoting
        pivot = col
        for row in range(col + 1, n):
            if abs(matrix[row, col]) > abs(matrix[pivot, col]):
                pivot = row
        pivots[col] = pivot
        if abs(matrix[pivot, col]) < 1e-300:
            return False
        if pivot != col:
            for k in range(n):
                matrix[col, k], matrix[pivot, k] = matrix[pivot, k], matrix[col, k]
        for row in range(col + 1, n):
            factor = matrix[row, col] / matrix[col, col]
            matrix[row, col] = factor
            for k in range(col + 1, n):
                matrix[row, k] -= factor * matrix[col, k]
    for v in range(count):  # work rows: d_force_now, d_q, rhs, dx1, dy1
        for i in range(n):
            d_history = 0.0
            base = PHYSICAL * n + i * n_memory
            for k in range(n_memory):
                d_history += history_weight[k] * vectors[v, base + k]
            acc = 0.0
            for j in range(n):
                acc += slope_old[i, j] * vectors[v, j]
            dv = vectors[v, n + i]
            work[0, i] = -2.0 * zeta[i] * dv - acc
            work[1, i] = vectors[v, 2 * n + i] + 0.5 * h * work[0, i] - b[i] * (d_history + w_prev * dv)
            e = 1.0 + b[i] * w_self + h * zeta[i]
            work[2, i] = vectors[v, i] + 0.5 * h * dv + 0.5 * h * work[1, i] / e
        for col in range(n):  # dx1 = J^-1 rhs: the row swaps, then L and U
            pivot = pivots[col]
            if pivot != col:
                work[2, col], work[2, pivot] = work[2, pivot], work[2, col]
        for col in range(n):
            for row in range(col + 1, n):
                work[2, row] -= matrix[row, col] * work[2, col]
        for row in range(n - 1, -1, -1):
            acc = work[2, row]
            for k in range(row + 1, n):
                acc -= matrix[row, k] * work[3, k]
            work[3, row] = acc / matrix[row, row]
        for i in range(n):
            e = 1.0 + b[i] * w_self + h * zeta[i]
            acc = 0.0
            for j in range(n):
                acc += slope_new[i, j] * work[3, j]
            work[4, i] = (work[1, i] - 0.5 * h * acc) / e
            dv = vectors[v, n + i]
            vectors[v, 2 * n + i] = vectors[v, 2 * n + i] + 0.5 * h * (work[0, i] - 2.0 * zeta[i] * work[4, i] - acc)
            base = PHYSICAL * n + i * n_memory
            for k in range(n_memory):
                vectors[v, base + k] = (decay[k] * vectors[v, base + k] + phi_prev[k] * dv
                                        + phi_next[k] * work[4, i])
            vectors[v, i] = work[3, i]
            vectors[v, n + i] = work[4, i]
    return True
