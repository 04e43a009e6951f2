"""Orchestration of the fractional oscillator kernels: states, segments, escape.

A ``Solver`` integrates one ``ModalOscillator`` in scaled units (MODEL.md
section 4) and reports in the oscillator's own units (SI for physical presets).
Runs are segments: ``run`` takes a ``SolverState`` (including the whole memory)
and returns a ``Trajectory`` with the state at its end, so the drive can change
between segments while the memory carries over, as on the rig.
"""

from __future__ import annotations

import enum
import hashlib
import io
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from . import kernels
from .errors import ParameterError, check_finite, check_positive
from .memory import MemoryMethod, local_weights, sum_of_exponentials, toeplitz_weights
from .parameters import HarmonicDrive, ModalOscillator

FAST_CHUNK = 8192  # steps between fast-method checkpoints
FULL_BASE_BLOCK = 256  # nodes summed directly in the full method's recursion


class RunStatus(enum.Enum):
    """How a segment ended."""

    COMPLETED = "completed"
    ESCAPED = "escaped"  # left the potential well; confirmed at a finer step
    STEP_TOO_LARGE = "step too large"  # the coarse step failed where a finer one did not


@dataclass(frozen=True)
class SolverOptions:
    """Speed-accuracy choices of a run.

    ``step``: time step in the oscillator's time unit (s for SI presets).
    ``memory``: how the Caputo history is held (``MemoryMethod``).
    ``tolerance``: relative error of the fast memory kernel, 1e-15 .. 1e-2.
    ``memory_horizon_steps``: lags (in steps) over which that error is
    guaranteed; the state size grows with its logarithm only.
    ``escape_level``: |x| in scaled units (saddles at 1) past which the beam has
    left the well; ``escape_refinement``: a coarse escape is confirmed with
    the step divided by this (1 = no confirmation).
    """

    step: float
    memory: MemoryMethod = MemoryMethod.FAST
    tolerance: float = 1e-10
    memory_horizon_steps: float = 1e8
    escape_level: float = 3.0
    escape_refinement: int = 4

    def __post_init__(self) -> None:
        check_positive("step", self.step)
        if not isinstance(self.memory, MemoryMethod):
            try:
                object.__setattr__(self, "memory", MemoryMethod(self.memory))
            except ValueError:
                raise ParameterError("memory", self.memory, "full or fast") from None
        if not 1e-15 <= check_finite("tolerance", self.tolerance) <= 1e-2:
            raise ParameterError("tolerance", self.tolerance, "1e-15 <= tolerance <= 1e-2")
        if not 10.0 <= check_finite("memory_horizon_steps", self.memory_horizon_steps) <= 1e15:
            raise ParameterError("memory_horizon_steps", self.memory_horizon_steps, "10 .. 1e15")
        if not check_finite("escape_level", self.escape_level) > 1.0:
            raise ParameterError("escape_level", self.escape_level, "> 1 (the saddles are at 1)")
        if not isinstance(self.escape_refinement, int) or not 1 <= self.escape_refinement <= 64:
            raise ParameterError("escape_refinement", self.escape_refinement, "an integer 1 .. 64")


@dataclass(frozen=True, eq=False)
class SolverState:
    """Everything a run needs to go on, in scaled units.

    ``memory`` is the sum-of-exponentials history W (fast) or the node history
    y_0..y_n of y = v - v0 (full, at fixed ``step``). ``signature`` ties the state
    to the solver that made it, so it cannot be resumed by an incompatible one.
    """

    method: MemoryMethod
    time: float  # tau
    phase: float  # forcing phase (rad)
    x: float
    v: float
    p: float  # v + b I^beta (v - v0)
    v0: float  # velocity at t = 0 (Caputo initial value)
    memory: np.ndarray
    step: float  # scaled step the memory was built with
    signature: str
    escaped: bool = False

    def __post_init__(self) -> None:
        for name in ("memory", "x", "v", "p", "v0"):
            value = getattr(self, name)
            if name == "memory" or isinstance(value, np.ndarray):  # arrays for several modes
                value = np.array(value, dtype=float, copy=True)
                value.setflags(write=False)
                object.__setattr__(self, name, value)

    def to_bytes(self) -> bytes:
        """The state as .npz bytes (what an FMU serializes)."""
        buffer = io.BytesIO()
        self.save(buffer)
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> SolverState:
        return cls.load(io.BytesIO(data))

    def save(self, path) -> None:
        """Write the state to an .npz file (a path or a binary file object)."""
        np.savez(path, method=self.method.value, time=self.time, phase=self.phase, x=self.x,
                 v=self.v, p=self.p, v0=self.v0, memory=self.memory, step=self.step,
                 signature=self.signature, escaped=self.escaped)

    @classmethod
    def load(cls, path) -> SolverState:
        with np.load(path, allow_pickle=False) as data:
            def value(name):
                array = data[name]
                return float(array) if array.ndim == 0 else array

            return cls(method=MemoryMethod(str(data["method"])), time=float(data["time"]),
                       phase=float(data["phase"]), x=value("x"), v=value("v"),
                       p=value("p"), v0=value("v0"), memory=data["memory"],
                       step=float(data["step"]), signature=str(data["signature"]),
                       escaped=bool(data["escaped"]))


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A segment's samples in the oscillator's units, how it ended, and the final state."""

    time: np.ndarray  # s (or the preset's time unit)
    displacement: np.ndarray  # modal amplitude U (m)
    velocity: np.ndarray  # U' (m/s)
    status: RunStatus
    message: str
    steps: int
    t_escape: float | None
    bead_force: float  # beta_1 D^q U (N), mean over the last step
    state: SolverState = field(repr=False)

    @property
    def escaped(self) -> bool:
        return self.status is RunStatus.ESCAPED


@dataclass(frozen=True, eq=False)
class FastStep:
    """Coefficients of one fast-memory step of fixed h (scaled): the kernel quadrature
    ``soe``, its per-step ``decay``, ``phi_prev``, ``phi_next``, the local weights
    ``w_prev``, ``w_self`` of the last interval and ``history_weight`` = weights * decay."""

    soe: object
    decay: np.ndarray
    phi_prev: np.ndarray
    phi_next: np.ndarray
    w_prev: float
    w_self: float
    history_weight: np.ndarray


@lru_cache(maxsize=16)
def _weights(beta: float, h: float, count: int) -> np.ndarray:
    weights = toeplitz_weights(beta, h, count)
    weights.setflags(write=False)
    return weights


class Solver:
    """Integrator of one oscillator with one set of ``SolverOptions``."""

    def __init__(self, oscillator: ModalOscillator, options: SolverOptions) -> None:
        self.oscillator = oscillator
        self.options = options
        self.scaled = oscillator.scaled()
        self.beta = 2.0 - oscillator.order
        self.h = options.step / self.scaled.time_scale
        if self.scaled.cubic < 0.0:
            self.escape_level = options.escape_level
        else:
            self.escape_level = 1e150  # no saddle: only a numerical overflow stops the run
        self._soe = None
        self._step_cache: dict[float, FastStep] = {}
        if options.memory is MemoryMethod.FAST:
            self._soe = self._exponentials()
        self.signature = self._signature()

    # -- set-up -----------------------------------------------------------
    def _exponentials(self):
        if self._soe is None:
            min_lag = self.h / self.options.escape_refinement
            self._soe = sum_of_exponentials(self.beta, min_lag,
                                            self.h * self.options.memory_horizon_steps,
                                            self.options.tolerance)
        return self._soe

    def _signature_parts(self) -> list:
        s = self.scaled
        return [s.damping_ratio, s.cubic, s.fractional]

    def _signature(self) -> str:
        s = self.scaled
        parts = [self.options.memory.value, s.order, s.length_scale, s.time_scale]
        parts += self._signature_parts()
        if self.options.memory is MemoryMethod.FAST:
            parts += [self._soe.min_lag, self._soe.horizon, self._soe.tolerance]
        else:
            parts += [self.h]
        return hashlib.sha1(repr(parts).encode()).hexdigest()[:16]

    @property
    def bead_force_scale(self) -> float:
        """N per scaled unit of the memory force b D^q x."""
        return self.scaled.force_scale

    @property
    def memory_quadrature(self):
        """The sum-of-exponentials kernel of the fast memory (``memory.SumOfExponentials``)."""
        return self._exponentials()

    @property
    def memory_terms(self) -> int:
        """Length of the memory state: exponentials (fast) or 0 meaning 'grows' (full)."""
        return self._soe.size if self.options.memory is MemoryMethod.FAST else 0

    def initial_state(self, displacement: float = 0.0, velocity: float = 0.0) -> SolverState:
        """State at t = 0 with the given modal displacement (m) and velocity (m/s)."""
        s = self.scaled
        x0 = check_finite("displacement", displacement) / s.length_scale
        v0 = check_finite("velocity", velocity) * s.time_scale / s.length_scale
        if self.options.memory is MemoryMethod.FAST:
            memory = np.zeros(self._soe.size)
        else:
            memory = np.zeros(1)
        return SolverState(method=self.options.memory, time=0.0, phase=0.0, x=x0, v=v0, p=v0,
                           v0=v0, memory=memory, step=self.h, signature=self.signature)

    # -- unit conversion ----------------------------------------------------
    def displacement(self, state: SolverState) -> float:
        """Modal displacement U (m) of a state."""
        return state.x * self.scaled.length_scale

    def velocity(self, state: SolverState) -> float:
        """Modal velocity U' (m/s) of a state."""
        return state.v * self.scaled.length_scale / self.scaled.time_scale

    def time(self, state: SolverState) -> float:
        return state.time * self.scaled.time_scale

    # -- runs -----------------------------------------------------------------
    def run(self, state: SolverState, duration: float, drive: HarmonicDrive | None = None,
            constant_force: float = 0.0, record_every: int | None = 1,
            progress: Callable[[int], None] | None = None,
            node_force: np.ndarray | None = None) -> Trajectory:
        """Advance ``state`` by ``duration`` (time unit of the oscillator) under the
        modal force F1 sin(phase) + ``constant_force`` (N), plus, when given,
        ``node_force`` (N): a sampled force at the segment's nodes (duration / step + 1
        values, the first at the state's time), linear between them. Records every
        ``record_every``-th step (None: no samples, only the final state)."""
        self.check_state(state)
        duration = check_positive("duration", duration)
        if record_every is not None and (not isinstance(record_every, int) or record_every < 1):
            raise ParameterError("record_every", record_every, "an integer >= 1, or None")
        forcing = self.scaled_forcing(drive, constant_force)
        s = self.scaled
        if node_force is not None:
            forcing = forcing + (self._sampled(node_force, duration),)
        span = duration / s.time_scale
        steps = max(1, round(span / self.h))
        if abs(steps * self.h - span) > 1e-9 * span + 1e-12:
            if self.options.memory is MemoryMethod.FULL:
                raise ParameterError("duration", duration,
                                     f"a multiple of the step {self.options.step} for memory=full")
            steps = math.ceil(span / self.h - 1e-9)
        h = span / steps
        if record_every is None:
            record_every = steps + 1  # no node is ever a multiple: nothing recorded
        if self.options.memory is MemoryMethod.FAST:
            return self._run_fast(state, steps, h, forcing, record_every, progress)
        return self._run_full(state, steps, forcing, record_every, progress)

    def check_state(self, state: SolverState) -> None:
        """Refuse a state this solver cannot continue (other parameters, or escaped)."""
        if state.signature != self.signature:
            raise ParameterError("state", state.signature,
                                 f"a state made by a solver with signature {self.signature} "
                                 "(same oscillator, memory method and options)")
        if state.escaped:
            raise ParameterError("state", "escaped", "a state that has not escaped; start from rest")

    def scaled_forcing(self, drive: HarmonicDrive | None, constant_force: float = 0.0):
        """(amplitude, angular frequency, constant) of the drive in scaled units."""
        drive = drive or HarmonicDrive(0.0, 0.0)
        s = self.scaled
        return (drive.amplitude / s.force_scale, drive.angular_frequency * s.time_scale,
                check_finite("constant_force", constant_force) / s.force_scale)

    def forces(self, forcing, phase: float, count: int, h: float) -> np.ndarray:
        """Scaled force at the first ``count`` nodes of a segment starting at ``phase``."""
        return self._forces(forcing, phase, 0, count, h)

    def _sampled(self, node_force, duration: float) -> np.ndarray:
        """Validated, scaled ``node_force`` of a run of ``duration`` at the solver's step."""
        values = np.array(node_force, dtype=float).reshape(-1)
        steps = duration / self.options.step
        if abs(steps - round(steps)) > 1e-9 * steps or values.size != round(steps) + 1:
            raise ParameterError("node_force", f"{values.size} values",
                                 f"duration / step + 1 = {steps + 1:.6g} values (a whole number of steps)")
        if not np.all(np.isfinite(values)):
            raise ParameterError("node_force", "non-finite values", "finite forces (N)")
        return values / self.scaled.force_scale

    def _forces(self, forcing, phase: float, start: int, count: int, h: float) -> np.ndarray:
        """Scaled force at nodes start .. start+count-1 of a segment (step h)."""
        amplitude, omega, constant = forcing[:3]
        force = kernels.harmonic_samples(amplitude, phase + omega * h * start, omega * h, constant,
                                         np.empty(count))
        if len(forcing) > 3:  # a sampled force at the solver's own step, linear in between
            sampled = forcing[3]
            nodes = (start + np.arange(count)) * (h / self.h)
            force += np.interp(nodes, np.arange(sampled.size), sampled)
        return force

    def step_coefficients(self, h: float) -> FastStep:
        """The fast-memory coefficients of one step of h (scaled time): what
        ``kernels.run_fast`` and the tangent map of ``fmu_model.tangent`` take.
        Cached per h: a co-simulation master asks for the same step every time."""
        cached = self._step_cache.get(h)
        if cached is None:
            if len(self._step_cache) >= 16:
                self._step_cache.clear()
            cached = self._step_cache[h] = self._step_coefficients(h)
        return cached

    def _step_coefficients(self, h: float) -> FastStep:
        soe = self._exponentials()
        if h < soe.min_lag * (1.0 - 1e-12):
            raise ParameterError("step", h * self.scaled.time_scale,
                                 f">= {soe.min_lag * self.scaled.time_scale} (the memory's minimum lag); "
                                 "build the solver with a smaller step")
        decay, phi_prev, phi_next = soe.step_weights(h)
        w_prev, w_self = local_weights(self.beta, h)
        return FastStep(soe=soe, decay=decay, phi_prev=phi_prev, phi_next=phi_next, w_prev=w_prev,
                        w_self=w_self, history_weight=soe.weights * decay)

    def _run_fast(self, state, steps, h, forcing, record_every, progress,
                  confirm: bool = True) -> Trajectory:
        c = self.step_coefficients(h)
        decay, phi_prev, phi_next = c.decay, c.phi_prev, c.phi_next
        w_prev, w_self, history_weight = c.w_prev, c.w_self, c.history_weight
        memory = np.array(state.memory)
        x, v, p = state.x, state.v, state.p
        dv = dp = 0.0 * np.asarray(x)
        n_out = steps // record_every
        out_x = self._output(n_out)
        out_v = self._output(n_out)
        done = 0
        status = kernels.STATUS_OK
        checkpoints = [(0, x, v, p, memory.copy())]
        if record_every > steps:  # nothing to record
            chunk = FAST_CHUNK
        else:
            chunk = max(record_every, FAST_CHUNK // record_every * record_every)
        while done < steps and status == kernels.STATUS_OK:
            count = min(chunk, steps - done)
            force = self._forces(forcing, state.phase, done, count + 1, h)
            first = done // record_every
            status, advanced, x, v, p, dv, dp = self._advance_fast(
                x, v, p, dv, state.v0, memory, force, h, w_prev, w_self, history_weight, decay,
                phi_prev, phi_next, record_every, out_x[first:], out_v[first:])
            done += advanced
            if status == kernels.STATUS_OK:
                checkpoints = checkpoints[-1:] + [(done, _copy(x), _copy(v), _copy(p), memory.copy())]
            if progress is not None:
                progress(advanced)
        n_rec = done // record_every
        result = dict(x=x, v=v, p=p, memory=memory, done=done, n_rec=n_rec, dv=dv, dp=dp)
        if status != kernels.STATUS_OK:
            origin = checkpoints[0]
            return self._escape(state, origin, result, status, h, forcing, record_every,
                                out_x, out_v, confirm, steps)
        return self._trajectory(state, result, h, forcing, record_every, out_x, out_v,
                                RunStatus.COMPLETED, "", None)

    def _output(self, count: int) -> np.ndarray:
        """Array for ``count`` recorded samples of x or v."""
        return np.empty(count)

    def _advance_fast(self, x, v, p, dv, v0, memory, force, h, w_prev, w_self, history_weight,
                      decay, phi_prev, phi_next, stride, out_x, out_v):
        """One call of the fast kernel: (status, steps, x, v, p, dv, dp); memory in place."""
        s = self.scaled
        return kernels.run_fast(x, v, p, dv, v0, memory, force, h, s.damping_ratio, s.cubic,
                                s.fractional, w_prev, w_self, history_weight, decay, phi_prev,
                                phi_next, self.escape_level, stride, out_x, out_v)

    def _escape(self, state, origin, result, status, h, forcing, record_every, out_x, out_v,
                confirm, segment_steps) -> Trajectory:
        """Confirm a coarse-step escape with a finer step from the checkpoint ``origin``:
        the fine run goes on to the end of the segment (at most 64 chunks past the
        failure), since on a chaotic orbit the fine trajectory may leave the well later."""
        r = self.options.escape_refinement
        end = result["done"] + (1 if status == kernels.STATUS_NO_CONVERGENCE else 0)
        t_coarse = (state.time + end * h) * self.scaled.time_scale
        if not confirm or r == 1:
            escaped = status == kernels.STATUS_ESCAPED
            return self._trajectory(state, result, h, forcing, record_every, out_x, out_v,
                                    RunStatus.ESCAPED if escaped else RunStatus.STEP_TOO_LARGE,
                                    "escape not confirmed at a finer step" if escaped else
                                    f"no implicit solution at t = {t_coarse:.6g}: reduce step",
                                    t_coarse if escaped else None, escaped=escaped)
        start, x, v, p, memory = origin
        probe = SolverState(method=MemoryMethod.FAST, time=state.time + start * h,
                            phase=state.phase + forcing[1] * start * h, x=x, v=v, p=p, v0=state.v0,
                            memory=memory, step=h, signature=self.signature)
        r = min(r, int(h / self._exponentials().min_lag * (1.0 + 1e-9)))
        if r < 2:  # the run's step was already shrunk to the memory's minimum lag
            return self._escape(state, origin, result, status, h, forcing, record_every, out_x,
                                out_v, False, segment_steps)
        span_steps = (min(segment_steps, end + 64 * FAST_CHUNK) - start) * r
        fine = self._run_fast(probe, span_steps, h / r, forcing, span_steps, None, confirm=False)
        if fine.status is RunStatus.ESCAPED:
            return self._trajectory(state, result, h, forcing, record_every, out_x, out_v,
                                    RunStatus.ESCAPED,
                                    f"escape confirmed with step / {r}", fine.t_escape, escaped=True)
        step = self.options.step
        return self._trajectory(state, result, h, forcing, record_every, out_x, out_v,
                                RunStatus.STEP_TOO_LARGE,
                                f"step {step:.6g} failed at t = {t_coarse:.6g} but step {step / r:.6g} "
                                "did not escape in the rest of the segment: reduce step", None,
                                escaped=False)

    def _trajectory(self, state, result, h, forcing, record_every, out_x, out_v, status, message,
                    t_escape, escaped: bool = False) -> Trajectory:
        s = self.scaled
        done, n_rec = result["done"], result["n_rec"]
        final = SolverState(method=state.method, time=state.time + done * h,
                            phase=math.fmod(state.phase + forcing[1] * done * h, 2.0 * math.pi),
                            x=result["x"], v=result["v"], p=result["p"], v0=state.v0,
                            memory=result["memory"], step=state.step, signature=self.signature,
                            escaped=escaped)
        nodes = np.arange(1, n_rec + 1) * record_every
        # b D^q x = d/dtau (p - v) (see kernels), over the last step
        bead = (result["dp"] - result["dv"]) / h * self.bead_force_scale if done else 0.0
        return Trajectory(time=(state.time + nodes * h) * s.time_scale,
                          displacement=out_x[:n_rec] * s.length_scale,
                          velocity=out_v[:n_rec] * (s.length_scale / s.time_scale),
                          status=status, message=message, steps=done, t_escape=t_escape,
                          bead_force=bead, state=final)

    def _run_full(self, state, steps, forcing, record_every, progress) -> Trajectory:
        s, h = self.scaled, self.h
        n0 = state.memory.size - 1
        total = n0 + steps + 1
        weights = _weights(self.beta, h, total)
        ys = np.zeros(total)
        ys[: n0 + 1] = state.memory
        xs = np.zeros(total)
        vs = np.zeros(total)
        xs[n0], vs[n0] = state.x, state.v
        accumulated = np.zeros(total)
        force = np.zeros(total)
        force[n0:] = self._forces(forcing, state.phase, 0, steps + 1, h)
        if n0 > 0:
            _add_lagged(accumulated, ys, weights, 1, n0 + 1, total)
        outcome = _solve_full(n0 + 1, total, n0, state.p, state.v0, xs, vs, ys, accumulated, weights,
                              force, h, s, self.escape_level, progress)
        status, last, p, dp = outcome
        done = last - n0
        out_x = xs[n0 + 1:][record_every - 1::record_every]
        out_v = vs[n0 + 1:][record_every - 1::record_every]
        n_rec = done // record_every
        dv = vs[last] - vs[last - 1] if done > 0 else 0.0
        result = dict(x=xs[last], v=vs[last], p=p, memory=ys[: last + 1], done=done, n_rec=n_rec,
                      dv=dv, dp=dp)
        if status == kernels.STATUS_OK:
            return self._trajectory(state, result, h, forcing, record_every, out_x, out_v,
                                    RunStatus.COMPLETED, "", None)
        # confirm on the fast memory, rebuilt exactly from the full history at a checkpoint
        start = max(0, done - FAST_CHUNK)
        c = self.step_coefficients(h)
        memory = np.zeros(c.soe.size)
        kernels.accumulate_exponential_memory(ys[: n0 + start + 1], c.decay, c.phi_prev, c.phi_next,
                                              memory)
        p_start = _momentum(ys[: n0 + start + 1], weights, s.fractional, state.v0)
        origin = (start, xs[n0 + start], vs[n0 + start], p_start, memory)
        return self._escape(state, origin, result, status, h, forcing, record_every,
                            out_x, out_v, True, steps)


def _copy(value):
    return value.copy() if isinstance(value, np.ndarray) else value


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
    """Nodes lo..hi-1 by recursive halving: each half's influence on the next is one
    FFT convolution, so the exact history costs O(N log^2 N) (Hairer, Lubich, Schlichte)."""
    if hi - lo <= FULL_BASE_BLOCK:
        outcome = kernels.run_full_block(lo, hi, first, p, v0, xs, vs, ys, accumulated, weights, force, h,
                                         s.damping_ratio, s.cubic, s.fractional, escape_level)
        if progress is not None:
            progress(outcome[1] - lo + 1)
        return outcome
    mid = (lo + hi) // 2
    outcome = _solve_full(lo, mid, first, p, v0, xs, vs, ys, accumulated, weights, force, h, s,
                          escape_level, progress)
    status, last, p, _ = outcome
    if status != kernels.STATUS_OK:
        return outcome
    _add_lagged(accumulated, ys, weights, lo, mid, hi)
    return _solve_full(mid, hi, first, p, v0, xs, vs, ys, accumulated, weights, force, h, s,
                       escape_level, progress)
