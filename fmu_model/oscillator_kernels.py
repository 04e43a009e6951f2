"""numba kernels of the scaled fractional Duffing oscillator (docs/model.md section 4).

    x'' + 2 zeta x' + x + kappa x^3 + b D^q x = a(tau)

is integrated as the first-order system (see ``memory``)

    x' = v,   p' = a - 2 zeta v - x - kappa x^3,   p = v + b I^beta (v - v0)

with the trapezoidal rule for x and p and the product-trapezoidal rule for
I^beta: second order, A-stable in the linear part, one scalar Newton solve a
step. Kernels take arrays and floats only and report a status code; the
orchestration in ``solver`` turns codes into results and errors.

One loop per state layout: ``run_fast`` (one mode) and ``run_fast_modes`` (N modes, compiled
for each N by ``modes_kernel``), each optionally carrying tangent vectors (``granbeam.fmu_model.tangent``)
for Lyapunov exponents;
``run_full_block`` for the full memory. The restoring force and its derivative are in
``granbeam.fmu_model.restoring``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit, types

from .restoring import modal_restoring, restoring
from .tangent import PHYSICAL, orthonormalize, tangent_steps

STATUS_OK = 0
STATUS_ESCAPED = 1  # |x| passed the escape level
STATUS_NO_CONVERGENCE = 2  # the implicit equation had no root near the predictor
STATUS_COLLAPSED = 3  # a tangent vector lost all its norm (more vectors than the map's rank)

_NEWTON_ITERATIONS = 40


@njit(cache=True, inline="always")
def implicit_step(x, v, p, dv, force_now, force_next, memory_other, h, zeta, kappa, b, w_self, v0):
    """One trapezoidal step. ``memory_other`` is I^beta y at the new node without
    the term w_self * y_next; ``dv`` is the predicted velocity change of this step
    (``predicted_change``, for the predictor). Returns (status, x, v, p) at the new node."""
    f_now = force_now - 2.0 * zeta * v - restoring(x, kappa)
    e = 1.0 + b * w_self + h * zeta
    q = p + 0.5 * h * (f_now + force_next) - v0 - b * memory_other - h * zeta * v0
    x_base = x + 0.5 * h * (v + v0) + 0.5 * h * q / e
    stiff = 0.25 * h * h / e
    # x1 = x + h (v + v1) / 2 with v1 = v + dv: with dv from the velocity's cubic extrapolation,
    # 2e-12 of the peak of x over the bench_modes runs, so that one Newton update reaches rounding
    guess = x + h * v + 0.5 * h * dv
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
def predicted_change(d, d1, d2, d3, known):
    """The change over the coming step of a quantity whose last ``known`` (0 .. 4) changes were
    d, d1, d2, d3 (newest first): the quantity extrapolated as a polynomial of degree ``known``
    in the step (constant .. quartic)."""
    if known >= 4:
        return 4.0 * (d + d2) - 6.0 * d1 - d3
    if known == 3:
        return 3.0 * (d - d1) + d2
    if known == 2:
        return 2.0 * d - d1
    if known == 1:
        return d
    return 0.0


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
             history_weight, decay, phi_prev, phi_next, escape_level, stride, out_x, out_v,
             vectors, metric, renorm_every, log_growth):
    """Advance len(force) - 1 steps with the sum-of-exponentials memory.

    ``dv_prev`` is the velocity change of the step before (0 at rest).
    ``memory`` (updated in place) holds W_i = integral exp(-s_i (t - s)) y(s) ds at
    the current node; ``history_weight`` = w_i exp(-s_i h). ``force`` holds the
    scaled force at the current node and each new one. Every ``stride``-th new
    node is written to out_x, out_v.

    Tangent vectors (``granbeam.fmu_model.tangent``): the rows of ``vectors`` (k x (3 + m), k = 0 for
    none, orthonormal in ``metric``) advance by the derivative of each step and are
    re-orthonormalised every ``renorm_every`` steps (Benettin et al. 1980), log |R_jj| summed
    into ``log_growth``. If a vector collapses the vectors stop there (``log_growth`` covers the
    steps before), the state runs on and the call returns STATUS_COLLAPSED instead of STATUS_OK.

    Returns (status, steps done, x, v, p, the changes dv, dp of the last step, steps covered
    by log_growth).
    """
    history = memory_history(memory, history_weight)
    status = STATUS_OK
    steps = 0
    covered = 0
    tracked = vectors.shape[0]
    dv = dv_prev
    dp = 0.0
    dv1 = dv2 = 0.0  # the velocity changes of the two steps before dv's
    known = 1
    for n in range(force.size - 1):
        y = v - v0
        status, x1, v1, p1 = implicit_step(x, v, p, predicted_change(dv, dv1, dv2, 0.0, known), force[n],
                                           force[n + 1], history + w_prev * y, h, zeta, kappa, b, w_self, v0)
        if status != STATUS_OK:
            break
        history = advance_memory(memory, y, v1 - v0, decay, phi_prev, phi_next, history_weight)
        if tracked:
            tangent_steps(vectors, x, x1, h, zeta, kappa, b, w_prev, w_self, history_weight, decay,
                          phi_prev, phi_next, tracked)
        dv2, dv1, dv = dv1, dv, v1 - v
        known = min(known + 1, 3)
        dp = p1 - p
        x, v, p = x1, v1, p1
        steps += 1
        if steps % stride == 0:
            k = steps // stride - 1
            out_x[k] = x
            out_v[k] = v
        if tracked and steps % renorm_every == 0:
            if orthonormalize(vectors, metric, log_growth):
                covered = steps
            else:
                tracked = 0
        if abs(x) > escape_level:
            status = STATUS_ESCAPED
            break
    if status == STATUS_OK and tracked < vectors.shape[0]:
        status = STATUS_COLLAPSED
    return status, steps, x, v, p, dv, dp, covered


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
        known = min(n - 1 - first, 3)  # velocity changes up to node n - 1 in this segment
        dv = vs[n - 1] - vs[n - 2] if known >= 1 else 0.0
        dv1 = vs[n - 2] - vs[n - 3] if known >= 2 else 0.0
        dv2 = vs[n - 3] - vs[n - 4] if known >= 3 else 0.0
        guess_change = predicted_change(dv, dv1, dv2, 0.0, known)
        status, x1, v1, p1 = implicit_step(xs[n - 1], vs[n - 1], p, guess_change, force[n - 1], force[n],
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


@njit(cache=True, nogil=True)
def run_fast_segment(x, v, p, dv, v0, memory, steps, amplitude, phase, phase_step, constant, sampled,
                     coefficients, stride, out_x, out_v):
    """``run_fast`` over ``steps`` steps without tangent vectors, for segments so short that the
    call costs more than the steps (numba unboxes every argument, and an array costs about two
    floats): the force at the nodes is made here (``harmonic_samples`` of amplitude, phase,
    phase_step, constant, plus ``sampled``: steps + 1 values, or none) and the fixed numbers
    come in one array: ``coefficients`` = (h, zeta, kappa, b, w_prev, w_self, escape_level,
    then history_weight, decay, phi_prev, phi_next, K = memory.size values each). Returns
    (status, steps done, x, v, p, dv, dp) as ``run_fast``. Releases the GIL: the rig's other
    threads run meanwhile."""
    force = harmonic_samples(amplitude, phase, phase_step, constant, np.empty(steps + 1))
    none = np.empty(0)  # no tangent vectors
    if sampled.size:
        force += sampled
    c = coefficients
    k = memory.size
    status, done, x, v, p, dv, dp, _ = run_fast(
        x, v, p, dv, v0, memory, force, c[0], c[1], c[2], c[3], c[4], c[5], c[7:7 + k], c[7 + k:7 + 2 * k],
        c[7 + 2 * k:7 + 3 * k], c[7 + 3 * k:7 + 4 * k], c[6], stride, out_x, out_v, np.empty((0, 0)), none, 1,
        none)
    return status, done, x, v, p, dv, dp


class CompiledEntry:
    """A kernel called without numba's dispatch once it is compiled for ``signature`` (a tuple of
    numba types): ``call(*args)``. numba's dispatcher resolves the type of every argument on every
    call (about 0.6 us of ``run_fast_segment``'s 16 arguments); the overload's ``entry_point``, a
    function numba does not document, skips that. The first calls go through the dispatcher; after
    the one that compiles (or loads) ``signature``, ``call`` is the entry point if it returns what the
    dispatcher returned on copies of those arguments, else the dispatcher for good (so a numba
    without it costs the dispatch, nothing else). The entry point converts scalars to the
    signature's types but does not check arrays: a caller must hand it arrays of the signature's
    dtype, ndim and layout only."""

    __slots__ = ("dispatcher", "signature", "call")

    def __init__(self, dispatcher, signature: tuple) -> None:
        self.dispatcher, self.signature = dispatcher, signature
        self.call = self._first

    def _first(self, *args):
        spare = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args)
        result = self.dispatcher(*args)
        try:
            compiled = self.dispatcher.overloads.get(self.signature)
            if compiled is None:
                return result  # not compiled for the signature (other argument types): again next call
            entry = compiled.entry_point
            self.call = entry if entry(*spare) == result else self.dispatcher
        except (AttributeError, KeyError, TypeError, ValueError, SystemError):  # numba's internals changed
            self.call = self.dispatcher
        return result


_ARRAY = types.Array(types.float64, 1, "C")
SEGMENT = CompiledEntry(run_fast_segment, (types.float64,) * 5 + (_ARRAY, types.int64) + (types.float64,) * 4
                 + (_ARRAY, _ARRAY, types.int64, _ARRAY, _ARRAY))
"""``run_fast_segment`` for float x, v, p, dv, v0, amplitude, phase, phase_step, constant, int steps
and stride and float64 1-D C arrays memory, sampled, coefficients, out_x, out_v (writable)."""


@njit(cache=True)
def accumulate_exponential_memory(ys, decay, phi_prev, phi_next, memory):
    """Fold a node history y_0..y_n into sum-of-exponentials memory (in place):
    the fast state equivalent to a full history."""
    for m in range(1, ys.size):
        for i in range(memory.size):
            memory[i] = decay[i] * memory[i] + phi_prev[i] * ys[m - 1] + phi_next[i] * ys[m]


@functools.cache
def modes_kernel(n_modes: int, grid_points: int):
    """``run_fast_modes`` (inside) compiled for ``n_modes`` modes and a cubic load on ``grid_points``
    points, both constants to the compiler, which unrolls the step's small loops over them (the
    gain against one generic compilation for every N is in benchmarks/RESULTS-modes.md). Each
    (N, G) compiles once and is cached on disk like every kernel: numba keys a closure's cache entry by the values it closes over (held
    as ints, so that a numpy integer count makes the same entry)."""
    n_modes, grid_points = int(n_modes), int(grid_points)

    @njit(cache=True, fastmath={"reassoc", "contract"}, nogil=True)
    def run_fast_modes(x, v, p, dv, dp, v0, memory, force, drive, h, zeta, stiffness, grid_shapes,
                       load_weights, b, w_prev, w_self, history_weight, decay, phi_prev, phi_next,
                       escape_level, stride, out_x, out_v, vectors, metric, renorm_every, log_growth):
        """``run_fast`` for N modes (docs/model.md section 3, several modes): x, v, p, dv, dp (N,) and
        memory (N, K) are advanced in place over force.size - 1 steps; ``force`` is the scaled point
        force at the nodes, mode i receiving force * drive_i; the cubic load is in grid form
        (``granbeam.fmu_model.restoring``: grid_shapes (G, N), load_weights (N, G)); out_x, out_v are
        (records, N). Tangent vectors as in ``run_fast``, laid out as in
        ``granbeam.fmu_model.tangent`` (k x (3N + N K or 3N)) and advanced in this loop by that module's
        N-mode formulas (R(x) carried over as R(x1) of the step before, J = I + diag(s) R(x1)
        LU-factored once a step); a singular J stops them as a collapse does. Returns (status, steps
        done, steps covered by log_growth).

        Each step is ``implicit_step`` per mode with an N-dimensional Newton solve of
        x1_i - x_base_i + s_i r_i(x1) = 0, r_i = Omega_i^2 x1_i + c_i(x1) (``restoring.modal_restoring``,
        c the cubic load), s_i = h^2 / (4 e_i). The predictor is the root of the linear part with c
        extrapolated: x1_i = (x_base_i - s_i c_i) / (1 + s_i Omega_i^2), c quartically in the step
        from its last four changes in the call (``predicted_change``; constant .. cubic at the call's
        first four steps). The predictor's error is s_i times c's extrapolation error, below rounding
        here, so one pass of the cubic load usually ends the step (second passes come only in the
        four steps after each of the force's sample-to-sample kinks; the counts against cubic and
        quintic extrapolation are in benchmarks/RESULTS-modes.md). The Newton iteration is
        simplified: it starts with the linear part of the Jacobian, J0 = I + diag(s_i Omega_i^2)
        (diagonal; the cubic part s_i R_c(x1) is ~1e-6 of it here), so an update costs no
        factorisation. It stops when the cubic part's
        change over the update d is below rounding: by |c(x - d) - c(x)| <= load_bound (max |y_g| +
        shape_bound |d|)^2 |d| (the grid form's sums of |weights| and |shapes|), when 0.5 h times that
        (what it moves v1 and p1 by) is <= 1e-17 (1 + |x1|); then x1 - d is the new node and r is
        carried to it by its linear part, r - Omega^2 d. Otherwise: converged after two
        updates at least when the error left, about change^2 / (the change before) for a linear
        contraction, is below 1e-16 (1 + |x1|) and the change below 1e-9 (1 + |x1|), with one more pass
        for r at the new node. (The bound is 1e-17, not 1e-16, because the errors it leaves add up
        step after step; benchmarks/RESULTS-modes.md compares both with a three-pass Newton.) If an
        update is above a tenth of the one before, the whole Jacobian I + diag(s_i) R(x1) (R in grid
        form, ``granbeam.fmu_model.restoring``) is LU-factored with partial pivoting there and reused while the
        updates keep contracting, refactored otherwise. r at the old node is carried over from the
        step before.

        The step is written out in this one loop, not as calls of helpers: numba counts references
        (atomic increments and decrements) to every array handed to a function, inlined ones too:
        the grid-form slope R and the LU as ``inline="always"`` helpers, and the tangent map's 22
        arrays handed to a function, cost a measurable share of a step (benchmarks/RESULTS-modes.md).
        So R is written out here for the
        Newton's whole Jacobian, the tangent map's J and R at a call's first node, and the LU for the
        first two."""
        n = n_modes  # constants of this compilation: its loops over modes and grid points unroll
        n_terms = memory.shape[1]
        n_grid = grid_points
        if x.size != n or memory.shape[0] != n or grid_shapes.shape[0] != n_grid or grid_shapes.shape[1] != n:
            raise ValueError("run_fast_modes: arrays of another mode or grid point count than compiled for")
        tracked = vectors.shape[0]
        history = np.empty(n)
        x1 = np.empty(n)
        y_old = np.empty(n)  # v - v0 at the step's two nodes
        y_new = np.empty(n)
        r_old = np.empty(n)
        r_new = np.empty(n)
        f_now = np.empty(n)
        q = np.empty(n)
        e = np.empty(n)
        x_base = np.empty(n)
        stiff = np.empty(n)
        residual = np.empty(n)
        delta = np.empty(n)
        y = np.empty(n_grid)
        jacobian = np.empty((n, n))
        pivots = np.empty(n, dtype=np.int64)
        slope_old = np.empty((n, n))
        slope_new = np.empty((n, n))
        matrix = np.empty((n, n))
        tangent_pivots = np.empty(n, dtype=np.int64)
        work = np.empty((5, n))
        n_memory = (vectors.shape[1] - PHYSICAL * n) // n  # K, or 0 without the memory
        linear = np.empty(n)
        inv_e = np.empty(n)
        inv_linear = np.empty(n)
        cubic = np.empty(n)  # the cubic load c(x1) of the Newton's last pass
        cubic_old = np.empty(n)  # c at the current node, and its last four changes (newest first)
        dc = np.empty(n)
        dc1 = np.empty(n)
        dc2 = np.empty(n)
        dc3 = np.empty(n)
        known = 0  # changes of c known in this call
        # |c(x - d) - c(x)|_i <= sum_g |load_weights[i, g]| 3 (|y_g| + |(S d)_g|)^2 |(S d)_g|
        #                     <= load_bound (max |y_g| + shape_bound max |d|)^2 max |d|
        shape_bound = 0.0
        for g in range(n_grid):
            acc = 0.0
            for j in range(n):
                acc += abs(grid_shapes[g, j])
            shape_bound = max(shape_bound, acc)
        load_bound = 0.0
        for i in range(n):
            acc = 0.0
            for g in range(n_grid):
                acc += abs(load_weights[i, g])
            load_bound = max(load_bound, 3.0 * acc * shape_bound)
        for i in range(n):
            e[i] = 1.0 + b[i] * w_self + h * zeta[i]
            stiff[i] = 0.25 * h * h / e[i]
            linear[i] = 1.0 + stiff[i] * stiffness[i]
            inv_e[i] = 1.0 / e[i]  # products instead of divisions in the step
            inv_linear[i] = 1.0 / linear[i]
        for i in range(n):
            history[i] = memory_history(memory[i], history_weight)
        modal_restoring(x, stiffness, grid_shapes, load_weights, y, r_old)
        for i in range(n):
            cubic_old[i] = r_old[i] - stiffness[i] * x[i]
        if tracked:  # R(x) in grid form, for the tangent map of the first step
            for i in range(n):
                for j in range(n):
                    slope_old[i, j] = 0.0
            for g in range(n_grid):
                yg = 3.0 * y[g] * y[g]
                for i in range(n):
                    factor = load_weights[i, g] * yg
                    for j in range(n):
                        slope_old[i, j] += factor * grid_shapes[g, j]
            for i in range(n):
                slope_old[i, i] += stiffness[i]
        status = STATUS_OK
        steps = 0
        covered = 0
        until_record = stride
        record = 0
        for step in range(force.size - 1):
            force_now = force[step]
            force_next = force[step + 1]
            # -- the implicit step: the trapezoidal rule's right-hand side and the predictor
            for i in range(n):
                f_now[i] = force_now * drive[i] - 2.0 * zeta[i] * v[i] - r_old[i]
                q[i] = (p[i] + 0.5 * h * (f_now[i] + force_next * drive[i]) - v0[i]
                        - b[i] * (history[i] + w_prev * (v[i] - v0[i])) - h * zeta[i] * v0[i])
                x_base[i] = x[i] + 0.5 * h * (v[i] + v0[i]) + 0.5 * h * q[i] * inv_e[i]
                # the predictor: the root of the linear part with c extrapolated (``predicted_change``)
                c_next = cubic_old[i] + predicted_change(dc[i], dc1[i], dc2[i], dc3[i], known)
                x1[i] = (x_base[i] - stiff[i] * c_next) * inv_linear[i]
            # -- simplified Newton; its last pass evaluates r at the new node, or r is carried to it
            # by its linear part when the cubic part's change is below rounding
            converged = False
            full = False
            factored = False
            last = math.inf
            for iteration in range(_NEWTON_ITERATIONS + 1):
                peak = 0.0
                size = 0.0
                for g in range(n_grid):  # r_new = r(x1) in grid form
                    acc = 0.0
                    for j in range(n):
                        acc += grid_shapes[g, j] * x1[j]
                    y[g] = acc
                    peak = max(peak, abs(acc))
                update = not (full or converged or iteration == _NEWTON_ITERATIONS)
                change = 0.0
                for i in range(n):
                    acc = 0.0
                    for g in range(n_grid):
                        yg = y[g]
                        acc += load_weights[i, g] * (yg * yg * yg)
                    cubic[i] = acc
                    r_new[i] = stiffness[i] * x1[i] + acc
                    residual[i] = x1[i] - x_base[i] + stiff[i] * r_new[i]
                    size = max(size, abs(x1[i]))
                    if update:  # J0 = I + diag(s_i Omega_i^2): the linear part, diagonal
                        delta[i] = residual[i] * inv_linear[i]
                        x1[i] -= delta[i]
                        change = max(change, abs(delta[i]))
                if converged or iteration == _NEWTON_ITERATIONS:
                    break
                if full:
                    if not factored:  # J = I + diag(s) R(x1), LU with partial pivoting
                        for i in range(n):
                            for j in range(n):
                                jacobian[i, j] = 0.0
                        for g in range(n_grid):
                            yg = 3.0 * y[g] * y[g]
                            for i in range(n):
                                factor = stiff[i] * load_weights[i, g] * yg
                                for j in range(n):
                                    jacobian[i, j] += factor * grid_shapes[g, j]
                        for i in range(n):
                            jacobian[i, i] += 1.0 + stiff[i] * stiffness[i]
                        singular = False
                        for col in range(n):
                            pivot = col
                            for row in range(col + 1, n):
                                if abs(jacobian[row, col]) > abs(jacobian[pivot, col]):
                                    pivot = row
                            pivots[col] = pivot
                            if abs(jacobian[pivot, col]) < 1e-300:
                                singular = True
                                break
                            if pivot != col:
                                for k in range(n):
                                    jacobian[col, k], jacobian[pivot, k] = jacobian[pivot, k], jacobian[col, k]
                            for row in range(col + 1, n):
                                factor = jacobian[row, col] / jacobian[col, col]
                                jacobian[row, col] = factor
                                for k in range(col + 1, n):
                                    jacobian[row, k] -= factor * jacobian[col, k]
                        if singular:
                            break
                        factored = True
                    for col in range(n):  # delta = J^-1 residual: the row swaps, then L and U
                        pivot = pivots[col]
                        if pivot != col:
                            residual[col], residual[pivot] = residual[pivot], residual[col]
                    for col in range(n):
                        for row in range(col + 1, n):
                            residual[row] -= jacobian[row, col] * residual[col]
                    for row in range(n - 1, -1, -1):
                        acc = residual[row]
                        for k in range(row + 1, n):
                            acc -= jacobian[row, k] * delta[k]
                        delta[row] = acc / jacobian[row, row]
                    for i in range(n):
                        x1[i] -= delta[i]
                        change = max(change, abs(delta[i]))
                if not math.isfinite(change):
                    break
                reach = peak + shape_bound * change
                if 0.5 * h * load_bound * reach * reach * change <= 1e-17 * (1.0 + size):
                    # r(x1 - delta) = r(x1) - Omega^2 delta + (the cubic part's change, which moves
                    # v1 and p1 by less than 0.5 h times this bound: rounding)
                    for i in range(n):
                        r_new[i] -= stiffness[i] * delta[i]
                    converged = True
                    break
                tolerance = 1e-9 * (1.0 + size)
                # with J0 the error left is about change^2 / last (a linear contraction): <= 1e-16 (1 + size)
                converged = change <= tolerance and (full or change == 0.0 or (
                    iteration > 0 and change * change <= 1e-7 * tolerance * last))
                if change > 0.1 * last:
                    full = True
                    factored = False
                last = change
            if not converged:
                status = STATUS_NO_CONVERGENCE
                break
            # -- the new node: v1, p1, and the state moves there (y = v - v0 at both nodes kept for the
            # memory); every stride-th node is recorded (a count down: no integer division a step)
            until_record -= 1
            largest = 0.0
            for i in range(n):
                y_next = (q[i] - 0.5 * h * r_new[i]) * inv_e[i]
                v1_i = v0[i] + y_next
                p1_i = p[i] + 0.5 * h * (f_now[i] + force_next * drive[i] - 2.0 * zeta[i] * v1_i - r_new[i])
                y_old[i] = v[i] - v0[i]
                y_new[i] = v1_i - v0[i]
                dc3[i] = dc2[i]
                dc2[i] = dc1[i]
                dc1[i] = dc[i]
                dc[i] = cubic[i] - cubic_old[i]
                cubic_old[i] = cubic[i]
                dv[i] = v1_i - v[i]
                dp[i] = p1_i - p[i]
                x[i] = x1[i]
                v[i] = v1_i
                p[i] = p1_i
                r_old[i] = r_new[i]
                largest = max(largest, abs(x1[i]))
                if until_record == 0:
                    out_x[record, i] = x1[i]
                    out_v[record, i] = v1_i
            if until_record == 0:
                until_record = stride
                record += 1
            known = min(known + 1, 4)
            steps += 1
            if tracked:  # -- the tangent vectors: the derivative of the step (``granbeam.fmu_model.tangent``)
                for i in range(n):  # R(x1) in grid form, y_g from the Newton's last pass (at x1 to rounding)
                    for j in range(n):
                        slope_new[i, j] = 0.0
                for g in range(n_grid):
                    yg = 3.0 * y[g] * y[g]
                    for i in range(n):
                        factor = load_weights[i, g] * yg
                        for j in range(n):
                            slope_new[i, j] += factor * grid_shapes[g, j]
                for i in range(n):
                    slope_new[i, i] += stiffness[i]
                    for j in range(n):  # J = I + diag(s) R(x1)
                        matrix[i, j] = stiff[i] * slope_new[i, j]
                    matrix[i, i] += 1.0
                for col in range(n):  # LU with partial pivoting
                    pivot = col
                    for row in range(col + 1, n):
                        if abs(matrix[row, col]) > abs(matrix[pivot, col]):
                            pivot = row
                    tangent_pivots[col] = pivot
                    if abs(matrix[pivot, col]) < 1e-300:
                        tracked = 0
                        break
                    if pivot != col:
                        for k in range(n):
                            matrix[col, k], matrix[pivot, k] = matrix[pivot, k], matrix[col, k]
                    for row in range(col + 1, n):
                        factor = matrix[row, col] / matrix[col, col]
                        matrix[row, col] = factor
                        for k in range(col + 1, n):
                            matrix[row, k] -= factor * matrix[col, k]
                for t in range(tracked):  # work rows: d_force_now, d_q, rhs, dx1, dy1
                    for i in range(n):
                        d_history = 0.0
                        base = PHYSICAL * n + i * n_memory
                        for k in range(n_memory):
                            d_history += history_weight[k] * vectors[t, base + k]
                        acc = 0.0
                        for j in range(n):
                            acc += slope_old[i, j] * vectors[t, j]
                        d_v = vectors[t, n + i]
                        work[0, i] = -2.0 * zeta[i] * d_v - acc
                        work[1, i] = (vectors[t, 2 * n + i] + 0.5 * h * work[0, i]
                                      - b[i] * (d_history + w_prev * d_v))
                        work[2, i] = vectors[t, i] + 0.5 * h * d_v + 0.5 * h * work[1, i] / e[i]
                    for col in range(n):  # dx1 = J^-1 rhs: the row swaps, then L and U
                        pivot = tangent_pivots[col]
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
                        acc = 0.0
                        for j in range(n):
                            acc += slope_new[i, j] * work[3, j]
                        work[4, i] = (work[1, i] - 0.5 * h * acc) / e[i]
                        d_v = vectors[t, n + i]
                        vectors[t, 2 * n + i] += 0.5 * h * (work[0, i] - 2.0 * zeta[i] * work[4, i] - acc)
                        base = PHYSICAL * n + i * n_memory
                        for k in range(n_memory):
                            vectors[t, base + k] = (decay[k] * vectors[t, base + k] + phi_prev[k] * d_v
                                                    + phi_next[k] * work[4, i])
                        vectors[t, i] = work[3, i]
                        vectors[t, n + i] = work[4, i]
                for i in range(n):  # R at the old node of the next step
                    for j in range(n):
                        slope_old[i, j] = slope_new[i, j]
            # -- the memory of each mode
            for i in range(n % 2, n, 2):  # modes i, i + 1 in one pass: the weights loaded once for both
                y_i, y1_i = y_old[i], y_new[i]
                y_j, y1_j = y_old[i + 1], y_new[i + 1]
                acc_i = 0.0
                acc_j = 0.0
                for k in range(n_terms):
                    w_ik = decay[k] * memory[i, k] + phi_prev[k] * y_i + phi_next[k] * y1_i
                    w_jk = decay[k] * memory[i + 1, k] + phi_prev[k] * y_j + phi_next[k] * y1_j
                    memory[i, k] = w_ik
                    memory[i + 1, k] = w_jk
                    acc_i += history_weight[k] * w_ik
                    acc_j += history_weight[k] * w_jk
                history[i] = acc_i
                history[i + 1] = acc_j
            if n % 2:  # the first mode of an odd count on its own
                history[0] = advance_memory(memory[0], y_old[0], y_new[0], decay, phi_prev, phi_next,
                                            history_weight)
            if tracked and steps % renorm_every == 0:
                if orthonormalize(vectors, metric, log_growth):
                    covered = steps
                else:
                    tracked = 0
            if largest > escape_level:
                status = STATUS_ESCAPED
                break
        if status == STATUS_OK and tracked < vectors.shape[0]:
            status = STATUS_COLLAPSED
        return status, steps, covered

    return run_fast_modes
