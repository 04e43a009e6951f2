"""The full (exact) memory strategy of ``Solver`` (docs/model.md section 3; ``memory.toeplitz_weights``).

The whole node history y_0..y_n of y = v - v0 is the state; node n needs
I^beta y(t_n) = sum_j weights[n-j] y_j. Solved by recursive halving: each half's influence
on the next is one FFT convolution, so the exact history costs O(N log^2 N) (Hairer, Lubich,
Schlichte). One mode only (the scalar kernels).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import oscillator_kernels
from .memory import toeplitz_weights
from .run_protocol import FAST_CHUNK, Checkpoint, MemoryStrategy, SegmentEnd

FULL_BASE_BLOCK = 256  # nodes summed directly in the recursion


@lru_cache(maxsize=16)
def _weights(beta: float, h: float, count: int) -> np.ndarray:
    weights = toeplitz_weights(beta, h, count)
    weights.setflags(write=False)
    return weights


class FullMemory(MemoryStrategy):
    """The exact history at the solver's fixed step; a failure is confirmed on the fast memory
    rebuilt exactly from the history at a checkpoint (``oscillator_kernels.accumulate_exponential_memory``)."""

    def advance(self, solver, state, segment, progress, tangents) -> SegmentEnd:
        steps, h, forcing, record_every = segment
        s = solver.scaled
        n0 = state.memory.size - 1
        total = n0 + steps + 1
        weights = _weights(solver.beta, h, total)
        ys = np.zeros(total)
        ys[: n0 + 1] = state.memory
        xs = np.zeros(total)
        vs = np.zeros(total)
        xs[n0], vs[n0] = state.x, state.v
        accumulated = np.zeros(total)
        force = np.zeros(total)
        force[n0:] = solver._forces(forcing, state.phase, 0, steps + 1, h)
        if n0 > 0:
            _add_lagged(accumulated, ys, weights, 1, n0 + 1, total)
        status, last, p, dp = _solve_full(n0 + 1, total, n0, state.p, state.v0, xs, vs, ys, accumulated,
                                          weights, force, h, s, solver.escape_level, progress)
        done = last - n0
        out_x = xs[n0 + 1:][record_every - 1::record_every]
        out_v = vs[n0 + 1:][record_every - 1::record_every]
        dv = vs[last] - vs[last - 1] if done > 0 else 0.0
        origin = None
        if status != oscillator_kernels.STATUS_OK:
            # confirm on the fast memory, rebuilt exactly from the full history at a checkpoint
            start = max(0, done - FAST_CHUNK)
            c = solver.step_coefficients(h)
            memory = np.zeros(c.soe.size)
            oscillator_kernels.accumulate_exponential_memory(ys[: n0 + start + 1], c.decay, c.phi_prev,
                                                  c.phi_next, memory)
            p_start = _momentum(ys[: n0 + start + 1], weights, s.fractional, state.v0)
            origin = Checkpoint(start, xs[n0 + start], vs[n0 + start], p_start, memory)
        return SegmentEnd(status, done, xs[last], vs[last], p, ys[: last + 1], dv, dp, out_x, out_v,
                          origin)


def _momentum(ys, weights, b, v0) -> float:
    """p = v + b I^beta y at the last node of a full history."""
    n = ys.size - 1
    if n == 0:
        return v0
    integral = float(np.dot(weights[:n][::-1], ys[1:]))
    return v0 + ys[-1] + b * integral


def _add_lagged(accumulated, ys, weights, lo, mid, hi) -> None:
    """accumulated[n] += sum_{j=lo}^{mid-1} weights[n-j] ys[j] for mid <= n < hi (FFT)."""
    from scipy import fft  # here, not at the top: scipy.fft (with scipy.special) is ~40 % of the import

    size = fft.next_fast_len(mid - lo + hi - lo - 1, real=True)
    z = fft.irfft(fft.rfft(ys[lo:mid], size) * fft.rfft(weights[: hi - lo], size), size)
    accumulated[mid:hi] += z[mid - lo: hi - lo]


def _solve_full(lo, hi, first, p, v0, xs, vs, ys, accumulated, weights, force, h, s, escape_level,
                progress):
    """Nodes lo..hi-1 by recursive halving (module docstring). Returns (status, last node
    done, p, dp)."""
    if hi - lo <= FULL_BASE_BLOCK:
        outcome = oscillator_kernels.run_full_block(lo, hi, first, p, v0, xs, vs, ys, accumulated, weights, force, h,
                                         s.damping_ratio, s.cubic, s.fractional, escape_level)
        if progress is not None:
            progress(outcome[1] - lo + 1)
        return outcome
    mid = (lo + hi) // 2
    outcome = _solve_full(lo, mid, first, p, v0, xs, vs, ys, accumulated, weights, force, h, s,
                          escape_level, progress)
    status, last, p, _ = outcome
    if status != oscillator_kernels.STATUS_OK:
        return outcome
    _add_lagged(accumulated, ys, weights, lo, mid, hi)
    return _solve_full(mid, hi, first, p, v0, xs, vs, ys, accumulated, weights, force, h, s,
                       escape_level, progress)
