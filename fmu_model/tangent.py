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

Kernels take arrays and floats only (STYLE.md practice 1); the orchestration is
in ``analysis.lyapunov``.
"""

from __future__ import annotations

import math

from numba import njit

from .kernels import STATUS_ESCAPED, STATUS_OK, implicit_step, restoring, run_fast

__all__ = ["PHYSICAL", "STATUS_COLLAPSED", "orthonormalize", "restoring", "restoring_slope",
           "run_lyapunov", "step_state", "tangent_step"]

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
    n_modes = memory.size
    history = 0.0
    for i in range(n_modes):
        history += history_weight[i] * memory[i]
    for n in range(force.size - 1):
        y = v - v0
        status, x1, v1, p1 = implicit_step(x, v, p, dv, force[n], force[n + 1],
                                           history + w_prev * y, h, zeta, kappa, b, w_self, v0)
        if status != STATUS_OK:
            break
        y1 = v1 - v0
        history = 0.0
        for i in range(n_modes):
            w_i = decay[i] * memory[i] + phi_prev[i] * y + phi_next[i] * y1
            memory[i] = w_i
            history += history_weight[i] * w_i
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
