"""Orchestration of the fractional oscillator kernels: states, segments, escape.

A ``Solver`` integrates one ``ModalOscillator`` in scaled units (docs/model.md
section 4) and reports in the oscillator's own units (SI for physical presets).
Runs are segments: ``run`` takes a ``SolverState`` (including the whole memory)
and returns a ``Trajectory`` with the state at its end, so the drive can change
between segments while the memory carries over, as on the rig.

The orchestration is written once, on ``BaseSolver``: one run loop, the
checkpoints, the escape confirmation at a finer step, the phase bookkeeping and
the optional tangent vectors (``Tangents``, for Lyapunov exponents). The history
is held by one of two strategies behind one interface (``FastMemory``, the
sum-of-exponentials state, and ``granbeam.fmu_model.full_memory.FullMemory``, the whole
node history); a state layout (one mode here, N modes in
``granbeam.fmu_model.modes.ModalSystemSolver``) implements the contract documented on
``BaseSolver``.
"""

from __future__ import annotations

import abc
import enum
import hashlib
import io
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import oscillator_kernels
from .errors import ParameterError, check_finite, check_positive
from .full_memory import FullMemory
from .memory import MemoryMethod, local_weights, sum_of_exponentials
from .parameters import HarmonicDrive, ModalOscillator
from .run_protocol import (_NO_TANGENTS, _NO_VALUES, FAST_CHUNK, Checkpoint, FastStep, Forcing,
                       MemoryStrategy, Segment, SegmentEnd, Tangents, Working)
from .tangent import PHYSICAL, orthonormalize

_new_tuple = tuple.__new__
_TWO_PI = 2.0 * math.pi


class RunStatus(enum.Enum):
    """How a segment ended."""

    COMPLETED = "completed"
    ESCAPED = "escaped"  # left the potential well; confirmed at a finer step
    STEP_TOO_LARGE = "step too large"  # the coarse step failed where a finer one did not


# the members on the short path, read once: RunStatus.X is an Enum class attribute lookup on every read
_COMPLETED, _ESCAPED = RunStatus.COMPLETED, RunStatus.ESCAPED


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


@dataclass(frozen=True, eq=False, slots=True)
class SolverState:
    """Everything a run needs to go on, in scaled units.

    ``memory`` is the sum-of-exponentials history W (fast) or the node history
    y_0..y_n of y = v - v0 (full, at fixed ``step``). ``signature`` ties the state
    to the solver that made it, so it cannot be resumed by an incompatible one. The state is
    immutable: its fields cannot be set and its arrays are read-only (copies of what it was given).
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


@dataclass(frozen=True, eq=False, slots=True)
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
        return self.status is _ESCAPED


class _StateFields:
    """The fields of a ``SolverState`` the solver made itself, set one by one (then the object
    becomes a ``SolverState``: Python allows ``__class__`` assignment between classes of the
    same slots). A frozen dataclass sets each field through ``object.__setattr__``: 1.2 us a
    state here against 0.5 us; validation and copies are for states made from outside."""

    __slots__ = SolverState.__slots__


class _TrajectoryFields:
    """The fields of a ``Trajectory``, set as ``_StateFields`` sets a state's."""

    __slots__ = Trajectory.__slots__




class BaseSolver(abc.ABC):
    """Integrator of one model (one oscillator, or N coupled modes) with one ``SolverOptions``.

    The run loop, checkpoints, escape confirmation, phase bookkeeping and tangent vectors are
    written here once. A state layout implements this contract (as scipy's ``OdeSolver``
    subclasses implement ``_step_impl``):

    - ``_kernel_arguments(h, step) -> tuple``: the kernel's fixed arguments for a step h
      (model coefficients and the ``FastStep`` of the memory), cached per h;
    - ``_advance_impl(work, force, coefficients, stride, out_x, out_v, tangents) ->
      (status, steps, covered)``: advance the ``Working`` state in place over force.size - 1
      steps of the fast memory (``force``: the scaled point force at the nodes), recording
      every ``stride``-th node into out_x, out_v, the tangent vectors with it (``tangents`` =
      (vectors, metric, renorm_every, log_growth), no rows for none; ``oscillator_kernels.run_fast``);
      a layout may instead override ``_advance_forced``, which takes the ``Forcing`` and makes
      the force itself (the base builds it with ``_forces`` and calls ``_advance_impl``);
    - optionally ``_run_once(state, steps, h, forcing, record_every) -> Trajectory | None``: a
      segment the loop would run in one kernel call, run so with least Python around it (the
      ``Trajectory`` from ``_finish``), or None when the kernel stopped early (the loop then runs
      the segment and confirms the escape) or the layout has no such path;
    - ``_working(state)``: a ``Working`` copy of a state; ``_output(count)``: the array of
      ``count`` recorded samples;
    - ``initial_state``, ``n_modes``, ``_signature_parts``, ``bead_force_scale``;
    - ``memory_methods``: the ``MemoryMethod`` values the layout supports.

    ``model`` must have ``scaled()`` (with damping_ratio, fractional, cubic, order,
    length_scale, time_scale, force_scale) and ``order``.
    """

    memory_methods: tuple[MemoryMethod, ...] = (MemoryMethod.FAST,)

    def __init__(self, model, options: SolverOptions) -> None:
        if options.memory not in self.memory_methods:
            raise ParameterError("memory", options.memory.value,
                                 " or ".join(m.value for m in self.memory_methods)
                                 + f" for {type(self).__name__}")
        self.options = options
        self.scaled = model.scaled()
        self.order = model.order
        self.beta = 2.0 - model.order
        self.h = options.step / self.scaled.time_scale
        if self.scaled.cubic < 0.0:
            self.escape_level = options.escape_level
        else:
            self.escape_level = 1e150  # no saddle: only a numerical overflow stops the run
        self._soe = None
        self._step_cache: dict[float, FastStep] = {}
        self._argument_cache: dict[float, tuple] = {}
        self._segment_cache: dict[float, tuple[int, float]] = {}
        self._forcing_cache: tuple = (None, None, None)
        if options.memory is MemoryMethod.FAST:
            self._soe = self._exponentials()
        self.signature = self._signature()
        self._no_samples = self._output(0)  # no elements: safe to share (and kernels need it writable)
        self._fast = FastMemory()
        self._memory = self._fast if options.memory is MemoryMethod.FAST else self._full_memory()
        self._bead_scale = self.bead_force_scale  # read at every segment's end
        self._memory_shape = np.shape(self.initial_state().memory) if self._soe is not None else None
        self._made = None  # the last state this solver made that can go on: run need not check it

    # -- the contract of a state layout -------------------------------------
    @abc.abstractmethod
    def _kernel_arguments(self, h: float, step: FastStep) -> tuple:
        """See the class docstring."""

    @abc.abstractmethod
    def _advance_impl(self, work: Working, force: np.ndarray, coefficients: tuple, stride: int,
                      out_x: np.ndarray, out_v: np.ndarray, tangents: tuple) -> tuple[int, int, int]:
        """See the class docstring."""

    @abc.abstractmethod
    def _working(self, state: SolverState) -> Working:
        """A ``Working`` copy of ``state`` (the kernel writes it)."""

    @abc.abstractmethod
    def _output(self, count: int) -> np.ndarray:
        """Array for ``count`` recorded samples of x or v."""

    def _records(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's out_x, out_v for ``count`` recorded samples (the shared empty one for none)."""
        if count:
            return self._output(count), self._output(count)
        return self._no_samples, self._no_samples

    @property
    @abc.abstractmethod
    def n_modes(self) -> int:
        """Modes in the state (1 for ``Solver``)."""

    @abc.abstractmethod
    def initial_state(self, displacement=0.0, velocity=0.0) -> SolverState:
        """State at t = 0 with the given modal displacement (m) and velocity (m/s)."""

    @abc.abstractmethod
    def _signature_parts(self) -> list:
        """The model's scaled numbers that a state is bound to."""

    def _full_memory(self):
        raise ParameterError("memory", self.options.memory.value, "fast")

    # -- set-up -----------------------------------------------------------
    def _exponentials(self):
        if self._soe is None:
            min_lag = self.h / self.options.escape_refinement
            self._soe = sum_of_exponentials(self.beta, min_lag,
                                            self.h * self.options.memory_horizon_steps,
                                            self.options.tolerance)
        return self._soe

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
    def bead_force_scale(self) -> float | np.ndarray:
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

    @property
    def natural_frequency(self) -> float:
        """omega_0 (rad per time unit): the first mode's for several."""
        return 1.0 / self.scaled.time_scale

    def tangent_dimension(self, memory: bool = True) -> int:
        """Size d of a tangent vector: (x, v, p) and, with ``memory``, the K exponentials, per mode."""
        return self.n_modes * (PHYSICAL + (self.memory_terms if memory else 0))

    # -- unit conversion ----------------------------------------------------
    def displacement(self, state: SolverState) -> float | np.ndarray:
        """Modal displacement U (m) of a state."""
        return state.x * self.scaled.length_scale

    def velocity(self, state: SolverState) -> float | np.ndarray:
        """Modal velocity U' (m/s) of a state."""
        return state.v * self.scaled.length_scale / self.scaled.time_scale

    def time(self, state: SolverState) -> float:
        return state.time * self.scaled.time_scale

    # -- runs -----------------------------------------------------------------
    def run(self, state: SolverState, duration: float, drive: HarmonicDrive | None = None,
            constant_force: float = 0.0, record_every: int | None = 1,
            progress: Callable[[int], None] | None = None,
            node_force: np.ndarray | None = None, tangents: Tangents | None = None) -> Trajectory:
        """Advance ``state`` by ``duration`` (time unit of the oscillator) under the
        modal force F1 sin(phase) + ``constant_force`` (N), plus, when given,
        ``node_force`` (N): a sampled force at the segment's nodes (duration / step + 1
        values, the first at the state's time), linear between them. Records every
        ``record_every``-th step (None: no samples, only the final state). ``tangents``
        (fast memory only) are advanced along with the state (``Tangents``)."""
        if state is not self._made:
            self.check_state(state)
        steps, h = self._segment_cache.get(duration) or self.segment_steps(duration)
        if record_every is None:
            record_every = steps + 1  # no node is ever a multiple: nothing recorded
        elif not isinstance(record_every, int) or record_every < 1:
            raise ParameterError("record_every", record_every, "an integer >= 1, or None")
        forcing = self.scaled_forcing(drive, constant_force)
        if node_force is not None:
            forcing = forcing._replace(sampled=self._sampled(node_force, duration))
        if (tangents is None and progress is None and self._memory is self._fast
                and steps <= (FAST_CHUNK if record_every > steps else FAST_CHUNK // record_every * record_every)):
            trajectory = self._run_once(state, steps, h, forcing, record_every)
            if trajectory is not None:
                return trajectory  # else it stopped early: the loop below runs it again and confirms
        segment = Segment(steps, h, forcing, record_every)
        if tangents is None:
            end = self._memory.advance(self, state, segment, progress, None)
        else:
            self._check_tangents(tangents, record_every, steps)
            end = self._fast.advance(self, state, segment, progress, tangents)
        if end.status == oscillator_kernels.STATUS_OK:
            return self._trajectory(state, segment, end, _COMPLETED, "", None)
        return self._trajectory(state, segment, end, *self._confirm(state, segment, end, True))

    def segment_steps(self, duration: float) -> tuple[int, float]:
        """(steps, scaled step h) of a run of ``duration``: the solver's step, shrunk to fit
        a whole number of steps (not allowed with the full memory)."""
        cached = self._segment_cache.get(duration)
        if cached is not None:
            return cached
        duration = check_positive("duration", duration)
        span = duration / self.scaled.time_scale
        steps = max(1, round(span / self.h))
        if abs(steps * self.h - span) > 1e-9 * span + 1e-12:
            if self.options.memory is MemoryMethod.FULL:
                raise ParameterError("duration", duration,
                                     f"a multiple of the step {self.options.step} for memory=full")
            steps = math.ceil(span / self.h - 1e-9)
        # the full memory's weights are those of the solver's own step
        h = self.h if self.options.memory is MemoryMethod.FULL else span / steps
        if len(self._segment_cache) >= 64:
            self._segment_cache.clear()
        cached = self._segment_cache[duration] = (steps, h)
        return cached

    def check_state(self, state: SolverState) -> None:
        """Refuse a state this solver cannot continue (other parameters, escaped, or a memory of
        another shape)."""
        if state.signature != self.signature:
            raise ParameterError("state", state.signature,
                                 f"a state made by a solver with signature {self.signature} "
                                 "(same oscillator, memory method and options)")
        if state.escaped:
            raise ParameterError("state", "escaped", "a state that has not escaped; start from rest")
        if self._memory_shape is not None and np.shape(state.memory) != self._memory_shape:
            raise ParameterError("state", f"memory of shape {np.shape(state.memory)}",
                                 f"shape {self._memory_shape} (this solver's memory terms)")

    def _check_tangents(self, tangents: Tangents, record_every: int, steps: int) -> None:
        if self.options.memory is not MemoryMethod.FAST:
            raise ParameterError("memory", self.options.memory.value,
                                 "fast (the tangent map is that of the sum-of-exponentials state)")
        dimension = tangents.vectors.shape[1]
        allowed = (self.tangent_dimension(True), self.tangent_dimension(False))
        if dimension not in allowed:
            raise ParameterError("tangents", f"dimension {dimension}",
                                 f"{allowed[0]} (with the memory) or {allowed[1]} (without)")
        if record_every <= steps and tangents.warmup_steps % record_every:
            raise ParameterError("record_every", record_every,
                                 f"a divisor of the tangents' warm-up steps {tangents.warmup_steps}")

    def scaled_forcing(self, drive: HarmonicDrive | None, constant_force: float = 0.0) -> Forcing:
        """The drive in scaled units (``Forcing``); the last one is kept, since a co-simulation
        master keeps its drive and changes only the held force."""
        last_drive, last_constant, forcing = self._forcing_cache
        if drive is last_drive and forcing is not None:
            if constant_force == last_constant:
                return forcing
            amplitude, omega = forcing.amplitude, forcing.angular_frequency
        else:
            use = drive or HarmonicDrive(0.0, 0.0)
            amplitude = use.amplitude / self.scaled.force_scale
            omega = use.angular_frequency * self.scaled.time_scale
        if constant_force.__class__ is not float or not math.isfinite(constant_force):
            constant_force = check_finite("constant_force", constant_force)
        # tuple.__new__: a Forcing without its Python-level __new__ (0.3 us less a changed force)
        forcing = _new_tuple(Forcing, (amplitude, omega, constant_force / self.scaled.force_scale, None))
        self._forcing_cache = (drive, constant_force, forcing)
        return forcing

    def forces(self, forcing: Forcing, phase: float, count: int, h: float) -> np.ndarray:
        """Scaled point force at the first ``count`` nodes of a segment starting at ``phase``
        (mode i of several receives force * its drive factor)."""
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

    def _forces(self, forcing: Forcing, phase: float, start: int, count: int, h: float) -> np.ndarray:
        """Scaled force at nodes start .. start+count-1 of a segment (step h)."""
        amplitude, omega, constant, sampled = forcing
        force = oscillator_kernels.harmonic_samples(amplitude, phase + omega * h * start, omega * h, constant,
                                         np.empty(count))
        if sampled is not None:
            force += self._sampled_at(sampled, start, count, h)
        return force

    def _sampled_at(self, sampled: np.ndarray, start: int, count: int, h: float) -> np.ndarray:
        """The sampled force (at the solver's own step, linear in between) at nodes start ..
        start+count-1 of a segment of step h."""
        if h == self.h and start + count <= sampled.size:  # on its own nodes: the samples themselves
            return sampled[start:start + count]
        nodes = (start + np.arange(count)) * (h / self.h)
        return np.interp(nodes, np.arange(sampled.size), sampled)

    def _advance_forced(self, work: Working, forcing: Forcing, phase: float, start: int, count: int,
                        h: float, coefficients: tuple, stride: int, out_x: np.ndarray, out_v: np.ndarray,
                        tangents: tuple) -> tuple[int, int, int]:
        """``_advance_impl`` over ``count`` steps from node ``start`` of a segment starting at
        ``phase``, under ``forcing`` (see the class docstring)."""
        return self._advance_impl(work, self._forces(forcing, phase, start, count + 1, h), coefficients,
                                  stride, out_x, out_v, tangents)

    def step_coefficients(self, h: float) -> FastStep:
        """The fast-memory coefficients of one step of h (scaled time): what
        ``oscillator_kernels.run_fast`` and the tangent map of ``granbeam.fmu_model.tangent`` take.
        Cached per h: a co-simulation master asks for the same step every time."""
        cached = self._step_cache.get(h)
        if cached is None:
            if len(self._step_cache) >= 16:
                self._step_cache.clear()
            cached = self._step_cache[h] = self._step_coefficients(h)
        return cached

    def _kernel_coefficients(self, h: float) -> tuple:
        """``_kernel_arguments`` of a step h, cached with ``step_coefficients``."""
        cached = self._argument_cache.get(h)
        if cached is None:
            if len(self._argument_cache) >= 16:
                self._argument_cache.clear()
            cached = self._argument_cache[h] = self._kernel_arguments(h, self.step_coefficients(h))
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

    def _confirm(self, state: SolverState, segment: Segment, end: SegmentEnd, confirm: bool
                 ) -> tuple[RunStatus, str, float | None]:
        """(status, message, t_escape) of a segment that stopped early. A coarse-step escape is
        confirmed with a finer step from the checkpoint ``end.origin``: the fine run goes on to
        the end of the segment (at most 64 chunks past the failure), since on a chaotic orbit
        the fine trajectory may leave the well later."""
        h = segment.h
        r = self.options.escape_refinement
        stop = end.done + (1 if end.status == oscillator_kernels.STATUS_NO_CONVERGENCE else 0)
        t_coarse = (state.time + stop * h) * self.scaled.time_scale
        escaped = end.status == oscillator_kernels.STATUS_ESCAPED
        if confirm and r > 1:
            r = min(r, int(h / self._exponentials().min_lag * (1.0 + 1e-9)))
        if not confirm or r < 2:  # (r < 2: the run's step was already shrunk to the minimum lag)
            if escaped:
                return RunStatus.ESCAPED, "escape not confirmed at a finer step", t_coarse
            return RunStatus.STEP_TOO_LARGE, f"no implicit solution at t = {t_coarse:.6g}: reduce step", None
        origin = end.origin
        probe = SolverState(method=MemoryMethod.FAST, time=state.time + origin.steps * h,
                            phase=state.phase + segment.forcing.angular_frequency * origin.steps * h,
                            x=origin.x, v=origin.v, p=origin.p, v0=state.v0, memory=origin.memory,
                            step=h, signature=self.signature)
        span_steps = (min(segment.steps, stop + 64 * FAST_CHUNK) - origin.steps) * r
        fine_segment = Segment(span_steps, h / r, segment.forcing, span_steps)
        fine = self._fast.advance(self, probe, fine_segment, None, None)
        if fine.status == oscillator_kernels.STATUS_ESCAPED:
            _, _, t_escape = self._confirm(probe, fine_segment, fine, False)
            return (RunStatus.ESCAPED, f"escape confirmed with step / {r}: escape_refinement "
                    f"{self.options.escape_refinement}, at most the step over the memory kernel's minimum lag",
                    t_escape)
        step = self.options.step
        return (RunStatus.STEP_TOO_LARGE,
                f"step {step:.6g} failed at t = {t_coarse:.6g} but step {step / r:.6g} "
                "did not escape in the rest of the segment: reduce step", None)

    def _run_once(self, state: SolverState, steps: int, h: float, forcing: Forcing,
                  record_every: int) -> Trajectory | None:
        """See the class docstring (no such path here)."""
        return None

    def _trajectory(self, state: SolverState, segment: Segment, end: SegmentEnd, status: RunStatus,
                    message: str, t_escape: float | None) -> Trajectory:
        return self._finish(state, end.done, segment.h, segment.forcing.angular_frequency, segment.record_every,
                            end.x, end.v, end.p, end.memory, end.dv, end.dp, end.out_x, end.out_v, status,
                            message, t_escape)

    def _finish(self, state, done, h, omega, every, x, v, p, memory, dv, dp, out_x, out_v, status, message,
                t_escape) -> Trajectory:
        """The ``Trajectory`` of a segment from ``state`` that ended after ``done`` steps of h
        (scaled, drive at omega) at x, v, p, ``memory`` (given up to the new state), the changes
        dv, dp of its last step and the records out_x, out_v of every ``every``-th node."""
        memory.setflags(False)  # write=False (positional: 0.15 us less)
        if x.__class__ is np.ndarray:  # several modes (v0 comes from a state: already read-only)
            x.setflags(False)
            v.setflags(False)
            p.setflags(False)
        escaped = status is _ESCAPED
        final = _StateFields()
        final.method = state.method
        final.time = state.time + done * h
        final.phase = math.fmod(state.phase + omega * done * h, _TWO_PI)
        final.x, final.v, final.p, final.v0, final.memory = x, v, p, state.v0, memory
        final.step, final.signature, final.escaped = state.step, self.signature, escaped
        final.__class__ = SolverState
        if not escaped:
            self._made = final
        n_rec = done // every
        if n_rec:
            s = self.scaled
            times = (state.time + np.arange(1, n_rec + 1) * every * h) * s.time_scale
            displacement = out_x[:n_rec] * s.length_scale
            velocity = out_v[:n_rec] * (s.length_scale / s.time_scale)
        else:
            times, displacement, velocity = _NO_VALUES, self._no_samples, self._no_samples
        # b D^q x = d/dtau (p - v) (see kernels), over the last step
        bead = (dp - dv) / h * self._bead_scale if done else 0.0
        trajectory = _TrajectoryFields()
        trajectory.time, trajectory.displacement, trajectory.velocity = times, displacement, velocity
        trajectory.status, trajectory.message, trajectory.steps = status, message, done
        trajectory.t_escape, trajectory.bead_force, trajectory.state = t_escape, bead, final
        trajectory.__class__ = Trajectory
        return trajectory


class FastMemory(MemoryStrategy):
    """The sum-of-exponentials state (``memory.sum_of_exponentials``), in chunks of about
    ``FAST_CHUNK`` steps with a checkpoint after each; carries tangent vectors."""

    def advance(self, solver, state, segment, progress, tangents) -> SegmentEnd:
        steps, h, forcing, every = segment
        coefficients = solver._kernel_coefficients(h)
        work = solver._working(state)
        out_x, out_v = solver._records(steps // every)
        unit = every if every <= steps else 1
        if tangents is not None:
            unit = math.lcm(unit, tangents.renorm_every)
        chunk = max(unit, FAST_CHUNK // unit * unit)
        done = 0
        status = oscillator_kernels.STATUS_OK
        origin = latest = None  # checkpoints two chunks and one chunk back (None: the start)
        while done < steps and status == oscillator_kernels.STATUS_OK:
            count = min(chunk, steps - done)
            arguments = _NO_TANGENTS
            warming = False
            if tangents is not None and not tangents.collapsed:
                warming = done < tangents.warmup_steps
                if warming:
                    count = min(count, tangents.warmup_steps - done)
                    growth = np.zeros(tangents.log_growth.size)
                else:
                    growth = tangents.log_growth
                arguments = (tangents.vectors, tangents.metric, tangents.renorm_every, growth)
            first = done // every
            status, advanced, covered = solver._advance_forced(
                work, forcing, state.phase, done, count, h, coefficients, every,
                out_x[first:] if first else out_x, out_v[first:] if first else out_v, arguments)
            if arguments is not _NO_TANGENTS:
                status = _account(tangents, status, advanced, covered, warming, h, solver)
            done += advanced
            if status == oscillator_kernels.STATUS_OK and done < steps:
                origin, latest = latest, Checkpoint(done, _copy(work.x), _copy(work.v), _copy(work.p),
                                                    work.memory.copy())
            if progress is not None:
                progress(advanced)
        if status != oscillator_kernels.STATUS_OK and origin is None:
            origin = Checkpoint(0, state.x, state.v, state.p, state.memory)
        return SegmentEnd(status, done, work.x, work.v, work.p, work.memory, work.dv, work.dp, out_x,
                          out_v, origin)


def _account(tangents: Tangents, status: int, advanced: int, covered: int, warming: bool, h: float,
             solver: BaseSolver) -> int:
    """Book one kernel call's tangent growth into ``tangents``; returns the state's status."""
    collapsed = status == oscillator_kernels.STATUS_COLLAPSED
    if collapsed:
        tangents.collapsed = True
        status = oscillator_kernels.STATUS_OK
    elif status == oscillator_kernels.STATUS_OK and covered != advanced:  # close the call's last interval
        scratch = np.zeros(tangents.log_growth.size) if warming else tangents.log_growth
        if orthonormalize(tangents.vectors, tangents.metric, scratch):
            covered = advanced
        else:
            tangents.collapsed = True
    if warming:
        tangents.warmup_steps -= advanced
    else:
        tangents.covered += covered
        tangents.duration += covered * h * solver.scaled.time_scale
    return status


def _copy(value):
    return value.copy() if isinstance(value, np.ndarray) else value


class Solver(BaseSolver):
    """Integrator of one ``ModalOscillator`` (one mode, the scalar kernels) with one set of
    ``SolverOptions``; the full (exact) memory is available for this layout."""

    memory_methods = (MemoryMethod.FAST, MemoryMethod.FULL)

    def __init__(self, oscillator: ModalOscillator, options: SolverOptions) -> None:
        self.oscillator = oscillator
        super().__init__(oscillator, options)

    def _full_memory(self):
        return FullMemory()

    @property
    def n_modes(self) -> int:
        return 1

    def _signature_parts(self) -> list:
        s = self.scaled
        return [s.damping_ratio, s.cubic, s.fractional]

    @property
    def natural_frequency(self) -> float:
        return self.oscillator.natural_frequency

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

    def _working(self, state: SolverState) -> Working:
        return Working(state.x, state.v, state.p, 0.0, 0.0, state.v0, state.memory.copy())

    def _output(self, count: int) -> np.ndarray:
        return np.empty(count)

    def _kernel_arguments(self, h: float, step: FastStep) -> tuple:
        """(run_fast's fixed arguments, the same packed for ``oscillator_kernels.run_fast_segment``)."""
        s = self.scaled
        packed = np.concatenate(([h, s.damping_ratio, s.cubic, s.fractional, step.w_prev, step.w_self,
                                  self.escape_level], step.history_weight, step.decay, step.phi_prev,
                                 step.phi_next))
        return (h, s.damping_ratio, s.cubic, s.fractional, step.w_prev, step.w_self,
                step.history_weight, step.decay, step.phi_prev, step.phi_next, self.escape_level), packed

    def _advance_impl(self, work, force, coefficients, stride, out_x, out_v, tangents):
        status, steps, work.x, work.v, work.p, work.dv, work.dp, covered = oscillator_kernels.run_fast(
            work.x, work.v, work.p, work.dv, work.v0, work.memory, force, *coefficients[0], stride,
            out_x, out_v, *tangents)
        return status, steps, covered

    def _run_once(self, state, steps, h, forcing, record_every):
        # oscillator_kernels.SEGMENT's types: the memory is a copy of a state's (check_state holds its shape),
        # the rest is the solver's own (floats, ints, float64 1-D arrays)
        out_x, out_v = self._records(steps // record_every)
        amplitude, omega, constant, sampled = forcing
        memory = state.memory.copy()
        status, done, x, v, p, dv, dp = oscillator_kernels.SEGMENT.call(
            state.x, state.v, state.p, 0.0, state.v0, memory, steps, amplitude, state.phase, omega * h, constant,
            _NO_VALUES if sampled is None else self._sampled_at(sampled, 0, steps + 1, h),
            (self._argument_cache.get(h) or self._kernel_coefficients(h))[1], record_every, out_x, out_v)
        if status != oscillator_kernels.STATUS_OK:
            return None
        return self._finish(state, done, h, omega, record_every, x, v, p, memory, dv, dp, out_x, out_v,
                            _COMPLETED, "", None)

    def _advance_forced(self, work, forcing, phase, start, count, h, coefficients, stride, out_x, out_v,
                        tangents):
        if tangents is not _NO_TANGENTS:
            return super()._advance_forced(work, forcing, phase, start, count, h, coefficients, stride,
                                           out_x, out_v, tangents)
        amplitude, omega, constant, sampled = forcing
        status, steps, work.x, work.v, work.p, work.dv, work.dp = oscillator_kernels.run_fast_segment(
            work.x, work.v, work.p, work.dv, work.v0, work.memory, count, amplitude, phase + omega * h * start,
            omega * h, constant, _NO_VALUES if sampled is None else self._sampled_at(sampled, start, count + 1, h),
            coefficients[1], stride, out_x, out_v)
        return status, steps, 0
