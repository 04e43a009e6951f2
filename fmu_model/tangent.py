"""Tangent map of the solver's discrete step (for Lyapunov exponents, MODEL.md section 6).

The fast-memory solver advances the finite state z = (x, v, p, W_1 .. W_M) (see
``kernels.run_fast``) by the map z_{n+1} = Phi_n(z_n), where one step is

    H     = sum_i hw_i W_i                      (history, hw_i = w_i exp(-s_i h))
    Q     = p + h/2 (a_n - 2 zeta v - r(x) + a_{n+1}) - v0 - b (H + w_prev y) - h zeta v0
    x1    : x1 - x_base(Q) + s r(x1) = 0        (``kernels.implicit_step``, Newton)
    y1    = (Q - h/2 r(x1)) / e,   v1 = v0 + y1
    p1    = p + h/2 (a_n - 2 zeta v - r(x) + a_{n+1} - 2 zeta v1 - r(x1))
    W1_i  = exp(-s_i h) W_i + phi_prev_i y + phi_next_i y1,   y = v - v0

with r(x) = x + kappa x^3, e = 1 + b w_self + h zeta, s = h^2 / (4 e) and
x_base = x + h/2 (v + v0) + h/2 Q / e. The state is advanced here by the solver's
own step ``kernels.implicit_step`` and the memory recursion of ``kernels.run_fast``
(``step_state`` is one step of ``run_fast`` itself, for checks); the tangent
vectors are advanced by the exact derivative of that map, the implicit equation
for x1 being differentiated by the implicit function theorem:

    dx1 = (dx + h/2 dv + h/2 dQ / e) / (1 + s r'(x1)).

Several modes (``kernels.run_fast_modes``): the same map per mode with the N-dimensional
implicit equation, differentiated the same way (``tangent_step_modes``, formulas below
``orthonormalize``), and ``run_lyapunov_modes``.

Kernels take arrays and floats only (STYLE.md practice 1); the orchestration is
in ``analysis.lyapunov``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .kernels import (STATUS_ESCAPED, STATUS_OK, advance_memory, implicit_step, implicit_step_modes,
                      memory_history, restoring, run_fast, solve_small)

__all__ = ["PHYSICAL", "STATUS_COLLAPSED", "modal_restoring_slope", "orthonormalize", "restoring",
           "restoring_slope", "run_lyapunov", "run_lyapunov_modes", "step_state", "tangent_step",
           "tangent_step_modes"]

PHYSICAL = 3  # x, v, p come first in a tangent vector; the memory W_i follow
STATUS_COLLAPSED = -1  # run_lyapunov: a tangent vector lost all its norm (count > rank)


@njit(cache=True, inline="always")
def restoring_slope(x, kappa):
    """d/dx restoring(x, kappa) = 1 + 3 kappa x^2."""
    return 1.0 + 3.0 * kappa * x * x


@njit(cache=True)
def step_state(x, v, p, dv, v0, memory, force, h, zeta, kappa, b, w_prev, w_self, history_weight,
               decay, phi_prev, phi_next, escape_level, out_x, out_v):
    """One step of the solver's map (``kernels.run_fast`` with two force nodes).

    ``memory`` is updated in place; out_x, out_v are length-1 scratch arrays.
    Returns (status, x1, v1, p1, dv1)."""
    status, _, x1, v1, p1, dv1, _ = run_fast(x, v, p, dv, v0, memory, force, h, zeta, kappa, b,
                                             w_prev, w_self, history_weight, decay, phi_prev,
                                             phi_next, escape_level, 1, out_x, out_v)
    return status, x1, v1, p1, dv1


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


@njit(cache=True, fastmath={"reassoc", "contract"})
def run_lyapunov(x, v, p, dv, v0, memory, force, h, zeta, kappa, b, w_prev, w_self, history_weight,
                 decay, phi_prev, phi_next, escape_level, vectors, metric, renorm_every,
                 log_growth):
    """Advance the state len(force) - 1 steps together with the tangent ``vectors``
    (k x (3 + m), rows orthonormal in ``metric``), re-orthonormalising every
    ``renorm_every`` steps and at the end (Benettin et al. 1980), summing log |R_jj|
    into ``log_growth``. ``memory`` is updated in place.

    The state follows the solver's step (``kernels.implicit_step``) and memory
    recursion of ``kernels.run_fast`` (one step of it is ``step_state``; the tests
    check that both give the same trajectory).
    Returns (status, steps done, x, v, p, dv, steps covered by log_growth)."""
    status = STATUS_OK
    steps = 0
    covered = 0
    k = vectors.shape[0]
    history = memory_history(memory, history_weight)
    for n in range(force.size - 1):
        y = v - v0
        status, x1, v1, p1 = implicit_step(x, v, p, dv, force[n], force[n + 1],
                                           history + w_prev * y, h, zeta, kappa, b, w_self, v0)
        if status != STATUS_OK:
            break
        y1 = v1 - v0
        history = advance_memory(memory, y, y1, decay, phi_prev, phi_next, history_weight)
        for j in range(k):
            tangent_step(vectors[j], x, x1, h, zeta, kappa, b, w_prev, w_self, history_weight,
                         decay, phi_prev, phi_next)
        dv = v1 - v
        x, v, p = x1, v1, p1
        steps += 1
        if steps % renorm_every == 0:
            if not orthonormalize(vectors, metric, log_growth):
                status = STATUS_COLLAPSED
                break
            covered = steps
        if abs(x) > escape_level:
            status = STATUS_ESCAPED
            break
    if status == STATUS_OK and covered != steps:
        if orthonormalize(vectors, metric, log_growth):
            covered = steps
    return status, steps, x, v, p, dv, covered


# -- several modes (MODEL.md section 3, "Several modes") ------------------------------------
#
# One step of ``kernels.run_fast_modes`` maps z = (x_i, v_i, p_i, W_ik) to z' with, per mode i,
# the scalar formulas above (zeta_i, b_i, e_i, s_i per mode; w_prev, w_self, the memory weights
# shared) except that r(x) becomes the vector r_i(x) = Omega_i^2 x_i + sum_jkl kappa_ijkl x_j x_k x_l
# (``kernels.modal_restoring``) and the implicit equation an N-dimensional one,
# x1_i - x_base_i + s_i r_i(x1) = 0. Differentiating it, with R_ij(x) = d r_i / d x_j:
#
#     J dx1 = dx + h/2 dv + h/2 dQ / e,   J = I + diag(s_i) R(x1)   (``kernels.solve_small``)
#     dQ_i  = dp_i + h/2 (-2 zeta_i dv_i - (R(x) dx)_i) - b_i (sum_k hw_k dW_ik + w_prev dv_i)
#     dy1_i = (dQ_i - h/2 (R(x1) dx1)_i) / e_i
#     dp1_i = dp_i + h/2 (-2 zeta_i dv_i - (R(x) dx)_i - 2 zeta_i dy1_i - (R(x1) dx1)_i)
#     dW1_ik = decay_k dW_ik + phi_prev_k dv_i + phi_next_k dy1_i
#
# A tangent vector is laid out (dx_1..dx_N, dv_1..dv_N, dp_1..dp_N, dW_11..dW_1K, .., dW_NK);
# for N = 1 that is the single-mode layout.


@njit(cache=True)
def modal_restoring_slope(x, stiffness, coupling, out):
    """out_ij = d r_i / d x_j = Omega_i^2 delta_ij + sum_kl (kappa_ijkl + kappa_ikjl + kappa_iklj) x_k x_l,
    the exact derivative of ``kernels.modal_restoring`` for any tensor (3 sum_kl kappa_ijkl x_k x_l
    when kappa is symmetric in its last three indices, as the beam's is)."""
    n = x.size
    for i in range(n):
        for j in range(n):
            slope = 0.0
            for k in range(n):
                for m in range(n):
                    xkm = x[k] * x[m]
                    slope += (coupling[i, j, k, m] + coupling[i, k, j, m] + coupling[i, k, m, j]) * xkm
            out[i, j] = slope
        out[i, i] += stiffness[i]


@njit(cache=True)
def tangent_step_modes(z, slope_old, slope_new, h, zeta, b, w_prev, w_self, history_weight,
                       decay, phi_prev, phi_next, work, matrix):
    """Apply the derivative of one step of ``kernels.run_fast_modes`` to the tangent vector ``z``
    (layout above) in place; ``slope_old``, ``slope_new`` are R at the old and new displacements
    (``modal_restoring_slope``). The memory block holds K = (z.size - 3N) / N terms a mode, the
    full memory or 0 (left out when b = 0). ``work`` (5, N), ``matrix`` (N, N) are scratch.
    Returns False if J is singular."""
    n = zeta.size
    n_memory = (z.size - PHYSICAL * n) // n
    d_force_now, d_q, rhs, dx1, dy1 = work[0], work[1], work[2], work[3], work[4]
    for i in range(n):
        d_history = 0.0
        base = PHYSICAL * n + i * n_memory
        for k in range(n_memory):
            d_history += history_weight[k] * z[base + k]
        acc = 0.0
        for j in range(n):
            acc += slope_old[i, j] * z[j]
        dv = z[n + i]
        d_force_now[i] = -2.0 * zeta[i] * dv - acc
        d_q[i] = z[2 * n + i] + 0.5 * h * d_force_now[i] - b[i] * (d_history + w_prev * dv)
        e = 1.0 + b[i] * w_self + h * zeta[i]
        stiff = 0.25 * h * h / e
        rhs[i] = z[i] + 0.5 * h * dv + 0.5 * h * d_q[i] / e
        for j in range(n):
            matrix[i, j] = stiff * slope_new[i, j]
        matrix[i, i] += 1.0
    if not solve_small(matrix, rhs, dx1):
        return False
    for i in range(n):
        e = 1.0 + b[i] * w_self + h * zeta[i]
        acc = 0.0
        for j in range(n):
            acc += slope_new[i, j] * dx1[j]
        dy1[i] = (d_q[i] - 0.5 * h * acc) / e
        dv = z[n + i]
        z[2 * n + i] = z[2 * n + i] + 0.5 * h * (d_force_now[i] - 2.0 * zeta[i] * dy1[i] - acc)
        base = PHYSICAL * n + i * n_memory
        for k in range(n_memory):
            z[base + k] = decay[k] * z[base + k] + phi_prev[k] * dv + phi_next[k] * dy1[i]
        z[i] = dx1[i]
        z[n + i] = dy1[i]
    return True


@njit(cache=True, fastmath={"reassoc", "contract"})
def run_lyapunov_modes(x, v, p, dv, v0, memory, force, h, zeta, stiffness, coupling, b, w_prev,
                       w_self, history_weight, decay, phi_prev, phi_next, escape_level, vectors,
                       metric, renorm_every, log_growth):
    """``run_lyapunov`` for N modes: x, v, p, dv (N,) and memory (N, K) advance in place over
    force.shape[0] - 1 steps (force (steps + 1, N)) by ``kernels.implicit_step_modes`` and the
    memory recursion of ``kernels.run_fast_modes``, the tangent ``vectors`` (k x (3N + N K or 3N),
    rows orthonormal in ``metric``) by ``tangent_step_modes``. Returns (status, steps done,
    steps covered by log_growth)."""
    n = x.size
    n_memory_terms = memory.shape[1]
    k_vectors = vectors.shape[0]
    history = np.zeros(n)
    other = np.empty(n)
    x1 = np.empty(n)
    v1 = np.empty(n)
    p1 = np.empty(n)
    work = np.empty((7, n))
    jacobian = np.empty((n, n))
    slope_old = np.empty((n, n))
    slope_new = np.empty((n, n))
    tangent_work = np.empty((5, n))
    matrix = np.empty((n, n))
    for i in range(n):
        history[i] = memory_history(memory[i], history_weight)
    modal_restoring_slope(x, stiffness, coupling, slope_old)
    status = STATUS_OK
    steps = 0
    covered = 0
    for step in range(force.shape[0] - 1):
        for i in range(n):
            other[i] = history[i] + w_prev * (v[i] - v0[i])
        status = implicit_step_modes(x, v, p, dv, force[step], force[step + 1], other, h, zeta,
                                     stiffness, coupling, b, w_self, v0, x1, v1, p1, work, jacobian)
        if status != STATUS_OK:
            break
        modal_restoring_slope(x1, stiffness, coupling, slope_new)
        for j in range(k_vectors):
            if not tangent_step_modes(vectors[j], slope_old, slope_new, h, zeta, b, w_prev, w_self,
                                      history_weight, decay, phi_prev, phi_next, tangent_work,
                                      matrix):
                status = STATUS_COLLAPSED
        if status != STATUS_OK:
            break
        largest = 0.0
        for i in range(n):
            history[i] = advance_memory(memory[i], v[i] - v0[i], v1[i] - v0[i], decay, phi_prev,
                                        phi_next, history_weight)
            dv[i] = v1[i] - v[i]
            x[i] = x1[i]
            v[i] = v1[i]
            p[i] = p1[i]
            largest = max(largest, abs(x[i]))
        slope_old, slope_new = slope_new, slope_old
        steps += 1
        if steps % renorm_every == 0:
            if not orthonormalize(vectors, metric, log_growth):
                status = STATUS_COLLAPSED
                break
            covered = steps
        if largest > escape_level:
            status = STATUS_ESCAPED
            break
    if status == STATUS_OK and covered != steps:
        if orthonormalize(vectors, metric, log_growth):
            covered = steps
    return status, steps, covered
