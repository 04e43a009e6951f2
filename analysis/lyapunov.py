"""Lyapunov exponents of the fractional oscillator from the solver's finite state (MODEL.md section 6).

The fast-memory solver is a finite map z_{n+1} = Phi_n(z_n) on z = (x, v, p, W_1..W_M)
(``fmu_model.kernels.run_fast``). Its exponents are computed by Benettin's method:
k tangent vectors are advanced by the exact derivative of that map
(``fmu_model.tangent``) and re-orthonormalised (modified Gram-Schmidt) every few
steps; lambda_j = (sum of log |R_jj|) / (elapsed time). The forcing phase is the
fifth, trivial direction (exponent 0) and is not part of the map.

Several modes (``fmu_model.modes.ModalSystemSolver``, MODEL.md section 3): the state is
(x_i, v_i, p_i, W_ik) for modes i = 1..N, advanced by ``kernels.run_fast_modes``; the
tangent map is ``tangent.run_lyapunov_modes`` (the N-dimensional implicit step
differentiated by the implicit function theorem). Same result type; the dimension is
3N + N M.

Norm: Euclidean in (x, v, p) (scaled units) and in b w_i W_i for the memory, the
part each exponential contributes to the momentum p (per mode: b_i w_k W_ik). Any norm gives the same
limit; this one keeps the slow memory integrals from dominating finite-time
values. With b = 0 the memory does not act on the motion and is left out.

Reading the numbers: the true fractional system relaxes algebraically, so on a
stable periodic orbit the largest exponent over a window T is slightly negative
(of order -log(T)/T, the slowest memory modes), not the Floquet rate of the
integer-order oscillator; a chaotic orbit gives a clearly positive exponent.
Exponents are reported in 1/(the preset's time unit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fmu_model import kernels, tangent
from fmu_model.errors import ParameterError, check_positive
from fmu_model.memory import MemoryMethod
from fmu_model.modes import ModalSystemSolver
from fmu_model.parameters import HarmonicDrive
from fmu_model.solver import RunStatus, Solver, SolverState

STATUS_COLLAPSED = tangent.STATUS_COLLAPSED


@dataclass(frozen=True)
class LyapunovResult:
    """Benettin estimate over one window.

    ``exponents``: the k largest exponents, descending (1/time unit of the preset);
    ``duration``: the window length covered (time unit); ``dimension``: size of the
    tangent space (3 + memory terms, or 3 when b = 0; N times that for N modes);
    ``status``: how the state run ended (an escape stops the estimate); ``state``: the
    state at the end, to go on.
    """

    exponents: tuple[float, ...]
    duration: float
    steps: int
    dimension: int
    status: RunStatus
    state: SolverState

    def __post_init__(self) -> None:
        object.__setattr__(self, "exponents", tuple(float(x) for x in self.exponents))
        if self.steps < 0:
            raise ParameterError("steps", self.steps, ">= 0")

    @property
    def largest(self) -> float:
        """The largest exponent (1/time unit)."""
        return self.exponents[0]

    @property
    def total(self) -> float:
        """Sum of the k exponents (1/time unit): the mean log-volume growth rate of k-volumes."""
        return float(sum(self.exponents))


def _run_modes(state, memory, force, h, s, step, escape_level, vectors, metric, renorm_every,
               warmup, scratch, log_growth):
    """The warm-up and the measured part of the window with ``tangent.run_lyapunov_modes``;
    ``force`` is (steps + 1, N), each mode's share (``ModalSystemSolver.forces``).
    Returns (status, steps, covered, (x, v, p))."""
    x, v, p = (np.array(a, dtype=float) for a in (state.x, state.v, state.p))
    v0 = np.array(state.v0, dtype=float)
    dv = np.zeros_like(x)
    coefficients = (h, s.damping_ratio, s.stiffness, s.coupling, s.fractional, step.w_prev,
                    step.w_self, step.history_weight, step.decay, step.phi_prev, step.phi_next,
                    escape_level, vectors, metric, renorm_every)
    status, done, covered = kernels.STATUS_OK, 0, 0
    if warmup:
        status, done, _ = tangent.run_lyapunov_modes(x, v, p, dv, v0, memory, force[: warmup + 1],
                                                     *coefficients, scratch)
    if status == kernels.STATUS_OK:
        status, more, covered = tangent.run_lyapunov_modes(x, v, p, dv, v0, memory, force[done:],
                                                           *coefficients, log_growth)
        done += more
    return status, done, covered, (x, v, p)


def lyapunov_exponents(solver: Solver, state: SolverState, duration: float,
                       drive: HarmonicDrive | None = None, count: int = 1,
                       renorm_every: int = 64, seed: int = 0,
                       include_memory: bool | None = None, warmup_steps: int | None = None
                       ) -> LyapunovResult:
    """The ``count`` largest Lyapunov exponents along the run of ``state`` for ``duration``.

    ``solver`` (a ``Solver`` or a ``ModalSystemSolver``) must use the fast memory.
    ``renorm_every``: steps between re-orthonormalisations (growth per step is
    ~1 + lambda h, so dozens of steps are safe). ``include_memory`` (default: when the
    fractional term acts, b > 0) keeps the memory W in the tangent space. The initial
    tangent vectors are random (``seed``), orthonormalised, and advanced ``warmup_steps`` (default
    ``renorm_every``) steps of the window before the growth is counted, so that their
    one-time projection onto the map's image (the step sets p - v by the memory) does
    not bias the rates.
    """
    modal = isinstance(solver, ModalSystemSolver)
    if not modal and type(solver) is not Solver:
        raise ParameterError("solver", type(solver).__name__,
                             "an fmu_model.Solver or fmu_model.modes.ModalSystemSolver")
    if solver.options.memory is not MemoryMethod.FAST:
        raise ParameterError("memory", solver.options.memory.value,
                             "fast (the tangent map is that of the sum-of-exponentials state)")
    solver.check_state(state)
    duration = check_positive("duration", duration)
    if not isinstance(renorm_every, int) or renorm_every < 1:
        raise ParameterError("renorm_every", renorm_every, "an integer >= 1")
    drive = drive or HarmonicDrive(0.0, 0.0)
    s = solver.scaled
    n_modes = solver.system.n_modes if modal else 1
    fractional = np.broadcast_to(np.asarray(s.fractional, dtype=float), (n_modes,))
    if include_memory is None:
        include_memory = bool(np.any(fractional > 0.0))
    span = duration / s.time_scale
    steps = max(1, round(span / solver.h))
    h = span / steps
    step = solver.step_coefficients(h)
    soe, decay, phi_prev, phi_next = step.soe, step.decay, step.phi_prev, step.phi_next
    w_prev, w_self, history_weight = step.w_prev, step.w_self, step.history_weight
    n_memory = soe.size if include_memory else 0
    physical = tangent.PHYSICAL * n_modes
    dimension = physical + n_modes * n_memory
    if not isinstance(count, int) or not 1 <= count <= dimension:
        raise ParameterError("count", count, f"an integer 1 .. {dimension} (the tangent dimension)")
    metric = np.ones(dimension)
    if n_memory:  # mode i's memory block weighted by (b_i w_k)^2, the momentum it carries
        metric[physical:] = (np.multiply.outer(fractional, soe.weights) ** 2).reshape(-1)
    rng = np.random.default_rng(seed)
    vectors = rng.standard_normal((count, dimension)) / np.sqrt(metric)
    scratch = np.zeros(count)
    if not tangent.orthonormalize(vectors, metric, scratch):
        raise ParameterError("count", count, "at most the tangent dimension")
    forcing = solver.scaled_forcing(drive)
    force = solver.forces(forcing, state.phase, steps + 1, h)
    memory = np.array(state.memory)
    log_growth = np.zeros(count)
    warmup = renorm_every if warmup_steps is None else warmup_steps
    if not isinstance(warmup, int) or not 0 <= warmup < steps:
        raise ParameterError("warmup_steps", warmup, f"an integer 0 .. {steps - 1} (steps in the window)")
    if modal:
        status, done, covered, (x, v, p) = _run_modes(state, memory, force, h, s, step,
                                                       solver.escape_level, vectors, metric,
                                                       renorm_every, warmup, scratch, log_growth)
    else:
        coefficients = (h, s.damping_ratio, s.cubic, s.fractional, w_prev, w_self, history_weight,
                        decay, phi_prev, phi_next, solver.escape_level, vectors, metric, renorm_every)
        x, v, p, dv, done = state.x, state.v, state.p, 0.0, 0
        status = kernels.STATUS_OK
        if warmup:
            status, done, x, v, p, dv, _ = tangent.run_lyapunov(
                x, v, p, dv, state.v0, memory, force[: warmup + 1], *coefficients, scratch)
        covered = 0
        if status == kernels.STATUS_OK:
            status, more, x, v, p, _, covered = tangent.run_lyapunov(
                x, v, p, dv, state.v0, memory, force[done:], *coefficients, log_growth)
            done += more
    elapsed = covered * h * s.time_scale
    exponents = np.sort(log_growth / elapsed)[::-1] if covered else np.full(count, math.nan)
    run_status = RunStatus.COMPLETED if status == kernels.STATUS_OK else (
        RunStatus.ESCAPED if status == kernels.STATUS_ESCAPED else RunStatus.STEP_TOO_LARGE)
    if status == STATUS_COLLAPSED:
        run_status = RunStatus.COMPLETED
    final = SolverState(method=state.method, time=state.time + done * h,
                        phase=math.fmod(state.phase + forcing[1] * done * h, 2.0 * math.pi),
                        x=x, v=v, p=p, v0=state.v0, memory=memory, step=state.step,
                        signature=solver.signature, escaped=run_status is RunStatus.ESCAPED)
    return LyapunovResult(exponents=tuple(exponents), duration=elapsed, steps=int(done),
                          dimension=dimension, status=run_status, state=final)
