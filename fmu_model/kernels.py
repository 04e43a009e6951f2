"""numba kernels of the scaled fractional Duffing oscillator (MODEL.md section 4).

    x'' + 2 zeta x' + x + kappa x^3 + b D^q x = a(tau)

is integrated as the first-order system (see ``memory``)

    x' = v,   p' = a - 2 zeta v - x - kappa x^3,   p = v + b I^beta (v - v0)

with the trapezoidal rule for x and p and the product-trapezoidal rule for
I^beta: second order, A-stable in the linear part, one scalar Newton solve a
step. Kernels take arrays and floats only and report a status code; the
orchestration in ``solver`` turns codes into results and errors.
"""

from __future__ import annotations

import numpy as np
from numba import njit

STATUS_OK = 0
STATUS_ESCAPED = 1  # |x| passed the escape level
STATUS_NO_CONVERGENCE = 2  # the implicit equation had no root near the predictor

_NEWTON_ITERATIONS = 40


@njit(cache=True, inline="always")
def restoring(x, kappa):
    """x + kappa x^3: the scaled elastic force."""
    return x + kappa * x * x * x


@njit(cache=True, inline="always")
def implicit_step(x, v, p, dv, force_now, force_next, memory_other, h, zeta, kappa, b, w_self, v0):
    """One trapezoidal step. ``memory_other`` is I^beta y at the new node without
    the term w_self * y_next; ``dv`` is the velocity change of the previous step
    (for the predictor). Returns (status, x, v, p) at the new node."""
    f_now = force_now - 2.0 * zeta * v - restoring(x, kappa)
    e = 1.0 + b * w_self + h * zeta
    q = p + 0.5 * h * (f_now + force_next) - v0 - b * memory_other - h * zeta * v0
    x_base = x + 0.5 * h * (v + v0) + 0.5 * h * q / e
    stiff = 0.25 * h * h / e
    guess = x + h * v + 0.5 * h * dv  # O(h^3) predictor: Newton then needs about one update
    converged = False
    for _ in range(_NEWTON_ITERATIONS):
        residual = guess - x_base + stiff * restoring(guess, kappa)
        slope = 1.0 + stiff * (1.0 + 3.0 * kappa * guess * guess)
        if slope <= 1e-3:
            break
        delta = residual / slope
        guess -= delta
        # quadratic convergence: the error left after an update of 1e-9 is ~1e-18
        if abs(delta) <= 1e-9 * (1.0 + abs(guess)):
            converged = True
            break
    if not converged or not np.isfinite(guess):
        return STATUS_NO_CONVERGENCE, x, v, p
    y_next = (q - 0.5 * h * restoring(guess, kappa)) / e
    v_next = v0 + y_next
    p_next = p + 0.5 * h * (f_now + force_next - 2.0 * zeta * v_next - restoring(guess, kappa))
    return STATUS_OK, guess, v_next, p_next


@njit(cache=True, inline="always")
def memory_history(memory, history_weight):
    """sum_i history_weight_i W_i: the history part of I^beta y at the next node."""
    history = 0.0
    for i in range(memory.size):
        history += history_weight[i] * memory[i]
    return history


@njit(cache=True, inline="always")
def advance_memory(memory, y, y_next, decay, phi_prev, phi_next, history_weight):
    """W_i <- decay_i W_i + phi_prev_i y + phi_next_i y_next (in place, the exact integral of
    the linear interpolant over the step); returns the next ``memory_history``."""
    history = 0.0
    for i in range(memory.size):
        w_i = decay[i] * memory[i] + phi_prev[i] * y + phi_next[i] * y_next
        memory[i] = w_i
        history += history_weight[i] * w_i
    return history


@njit(cache=True, fastmath={"reassoc", "contract"})
def run_fast(x, v, p, dv_prev, v0, memory, force, h, zeta, kappa, b, w_prev, w_self,
             history_weight, decay, phi_prev, phi_next, escape_level, stride, out_x, out_v):
    """Advance len(force) - 1 steps with the sum-of-exponentials memory.

    ``dv_prev`` is the velocity change of the step before (0 at rest).
    ``memory`` (updated in place) holds W_i = integral exp(-s_i (t - s)) y(s) ds at
    the current node; ``history_weight`` = w_i exp(-s_i h). ``force`` holds the
    scaled force at the current node and each new one. Every ``stride``-th new
    node is written to out_x, out_v. Returns (status, steps done, x, v, p, and the
    changes dv, dp of the last step).
    """
    history = memory_history(memory, history_weight)
    status = STATUS_OK
    steps = 0
    dv = dv_prev
    dp = 0.0
    for n in range(force.size - 1):
        y = v - v0
        status, x1, v1, p1 = implicit_step(x, v, p, dv, force[n], force[n + 1],
                                           history + w_prev * y, h, zeta, kappa, b, w_self, v0)
        if status != STATUS_OK:
            break
        history = advance_memory(memory, y, v1 - v0, decay, phi_prev, phi_next, history_weight)
        dv = v1 - v
        dp = p1 - p
        x, v, p = x1, v1, p1
        steps += 1
        if steps % stride == 0:
            k = steps // stride - 1
            out_x[k] = x
            out_v[k] = v
        if abs(x) > escape_level:
            status = STATUS_ESCAPED
            break
    return status, steps, x, v, p, dv, dp


@njit(cache=True)
def run_full_block(lo, hi, first, p, v0, xs, vs, ys, accumulated, weights, force, h, zeta, kappa, b,
                   escape_level):
    """Solve nodes lo..hi-1 with the exact (full-history) memory.

    Node n needs I^beta y(t_n) = sum_{j=1}^{n} weights[n-j] y_j; ``accumulated[n]``
    already holds the part j < lo, the rest is summed here; ``first`` is the
    segment's first node index minus one. xs, vs, ys (= v - v0)
    are the node arrays, filled in place. Returns (status, last node done, p, dp).
    """
    w_self = weights[0]
    dp = 0.0
    for n in range(lo, hi):
        memory_other = accumulated[n]
        for j in range(lo, n):
            memory_other += weights[n - j] * ys[j]
        dv = vs[n - 1] - vs[n - 2] if n - 2 >= first else 0.0
        status, x1, v1, p1 = implicit_step(xs[n - 1], vs[n - 1], p, dv, force[n - 1], force[n],
                                           memory_other, h, zeta, kappa, b, w_self, v0)
        if status != STATUS_OK:
            return status, n - 1, p, dp
        xs[n] = x1
        vs[n] = v1
        ys[n] = v1 - v0
        dp = p1 - p
        p = p1
        if abs(x1) > escape_level:
            return STATUS_ESCAPED, n, p, dp
    return STATUS_OK, hi - 1, p, dp


@njit(cache=True)
def harmonic_samples(amplitude, phase, phase_step, constant, out):
    """out[n] = amplitude sin(phase + n phase_step) + constant, by rotation with an
    exact re-anchor every 1024 samples (error ~1e-13 of amplitude)."""
    c = np.cos(phase_step)
    s = np.sin(phase_step)
    sin_n = 0.0
    cos_n = 1.0
    for n in range(out.size):
        if n % 1024 == 0:
            angle = phase + n * phase_step
            sin_n = np.sin(angle)
            cos_n = np.cos(angle)
        out[n] = amplitude * sin_n + constant
        sin_n, cos_n = sin_n * c + cos_n * s, cos_n * c - sin_n * s
    return out


@njit(cache=True)
def accumulate_exponential_memory(ys, decay, phi_prev, phi_next, memory):
    """Fold a node history y_0..y_n into sum-of-exponentials memory (in place):
    the fast state equivalent to a full history."""
    for m in range(1, ys.size):
        for i in range(memory.size):
            memory[i] = decay[i] * memory[i] + phi_prev[i] * ys[m - 1] + phi_next[i] * ys[m]


@njit(cache=True, inline="always")
def modal_restoring(x, stiffness, coupling, i):
    """Omega_i^2 x_i + sum_jkl kappa_ijkl x_j x_k x_l: the scaled elastic force on mode i."""
    n = x.size
    cubic = 0.0
    for j in range(n):
        for k in range(n):
            xjk = x[j] * x[k]
            for m in range(n):
                cubic += coupling[i, j, k, m] * xjk * x[m]
    return stiffness[i] * x[i] + cubic


@njit(cache=True)
def solve_small(matrix, rhs, out):
    """out = matrix^-1 rhs by Gaussian elimination with partial pivoting (matrix and rhs
    are overwritten). Returns False when the matrix is singular."""
    n = rhs.size
    for col in range(n):
        pivot = col
        for row in range(col + 1, n):
            if abs(matrix[row, col]) > abs(matrix[pivot, col]):
                pivot = row
        if abs(matrix[pivot, col]) < 1e-300:
            return False
        if pivot != col:
            for k in range(n):
                matrix[col, k], matrix[pivot, k] = matrix[pivot, k], matrix[col, k]
            rhs[col], rhs[pivot] = rhs[pivot], rhs[col]
        for row in range(col + 1, n):
            factor = matrix[row, col] / matrix[col, col]
            for k in range(col, n):
                matrix[row, k] -= factor * matrix[col, k]
            rhs[row] -= factor * rhs[col]
    for row in range(n - 1, -1, -1):
        acc = rhs[row]
        for k in range(row + 1, n):
            acc -= matrix[row, k] * out[k]
        out[row] = acc / matrix[row, row]
    return True


@njit(cache=True, inline="always")
def implicit_step_modes(x, v, p, dv, force_now, force_next, memory_other, h, zeta, stiffness,
                        coupling, b, w_self, v0, x1, v1, p1, work, jacobian):
    """``implicit_step`` for N coupled modes (MODEL.md section 3, several modes): the same
    trapezoidal step with an N-dimensional Newton solve. Writes x1, v1, p1; ``work`` (7, N)
    and ``jacobian`` (N, N) are scratch space. Returns the status."""
    n = x.size
    f_now, q, e, x_base, stiff, residual, delta = work[0], work[1], work[2], work[3], work[4], work[5], work[6]
    for i in range(n):
        f_now[i] = force_now[i] - 2.0 * zeta[i] * v[i] - modal_restoring(x, stiffness, coupling, i)
        e[i] = 1.0 + b[i] * w_self + h * zeta[i]
        q[i] = (p[i] + 0.5 * h * (f_now[i] + force_next[i]) - v0[i] - b[i] * memory_other[i]
                - h * zeta[i] * v0[i])
        x_base[i] = x[i] + 0.5 * h * (v[i] + v0[i]) + 0.5 * h * q[i] / e[i]
        stiff[i] = 0.25 * h * h / e[i]
        x1[i] = x[i] + h * v[i] + 0.5 * h * dv[i]
    converged = False
    for _ in range(_NEWTON_ITERATIONS):
        size = 0.0
        for i in range(n):
            # S_ij = sum_km kappa_ijkm x_k x_m gives both the cubic force sum_j S_ij x_j
            # and its Jacobian 3 S_ij (kappa symmetric in j, k, m): one N^4 pass
            cubic = 0.0
            for j in range(n):
                slope = 0.0
                for k in range(n):
                    for m in range(n):
                        slope += coupling[i, j, k, m] * x1[k] * x1[m]
                cubic += slope * x1[j]
                jacobian[i, j] = stiff[i] * 3.0 * slope
            jacobian[i, i] += 1.0 + stiff[i] * stiffness[i]
            residual[i] = x1[i] - x_base[i] + stiff[i] * (stiffness[i] * x1[i] + cubic)
            size = max(size, abs(x1[i]))
        if not solve_small(jacobian, residual, delta):
            break
        step = 0.0
        for i in range(n):
            x1[i] -= delta[i]
            step = max(step, abs(delta[i]))
        if not np.isfinite(step):
            break
        if step <= 1e-9 * (1.0 + size):
            converged = True
            break
    if not converged:
        return STATUS_NO_CONVERGENCE
    for i in range(n):
        r_i = modal_restoring(x1, stiffness, coupling, i)
        y_next = (q[i] - 0.5 * h * r_i) / e[i]
        v1[i] = v0[i] + y_next
        p1[i] = p[i] + 0.5 * h * (f_now[i] + force_next[i] - 2.0 * zeta[i] * v1[i] - r_i)
    return STATUS_OK


@njit(cache=True, fastmath={"reassoc", "contract"})
def run_fast_modes(x, v, p, dv, dp, v0, memory, force, h, zeta, stiffness, coupling, b, w_prev,
                   w_self, history_weight, decay, phi_prev, phi_next, escape_level, stride,
                   out_x, out_v):
    """``run_fast`` for N modes: x, v, p, dv, dp (N,) and memory (N, K) are advanced in
    place over force.shape[0] - 1 steps (force is (steps + 1, N)); out_x, out_v are
    (records, N). Returns (status, steps done)."""
    n = x.size
    history = np.zeros(n)
    other = np.empty(n)
    x1 = np.empty(n)
    v1 = np.empty(n)
    p1 = np.empty(n)
    work = np.empty((7, n))
    jacobian = np.empty((n, n))
    for i in range(n):
        history[i] = memory_history(memory[i], history_weight)
    status = STATUS_OK
    steps = 0
    for step in range(force.shape[0] - 1):
        for i in range(n):
            other[i] = history[i] + w_prev * (v[i] - v0[i])
        status = implicit_step_modes(x, v, p, dv, force[step], force[step + 1], other, h, zeta,
                                     stiffness, coupling, b, w_self, v0, x1, v1, p1, work,
                                     jacobian)
        if status != STATUS_OK:
            break
        largest = 0.0
        for i in range(n):
            history[i] = advance_memory(memory[i], v[i] - v0[i], v1[i] - v0[i], decay, phi_prev,
                                        phi_next, history_weight)
            dv[i] = v1[i] - v[i]
            dp[i] = p1[i] - p[i]
            x[i] = x1[i]
            v[i] = v1[i]
            p[i] = p1[i]
            largest = max(largest, abs(x[i]))
        steps += 1
        if steps % stride == 0:
            row = steps // stride - 1
            for i in range(n):
                out_x[row, i] = x[i]
                out_v[row, i] = v[i]
        if largest > escape_level:
            status = STATUS_ESCAPED
            break
    return status, steps
