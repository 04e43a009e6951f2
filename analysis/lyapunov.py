"""Lyapunov exponents of the fractional oscillator from the solver's finite state (docs/model.md section 6).

The fast-memory solver is a finite map z_{n+1} = Phi_n(z_n) on z = (x, v, p, W_1..W_M)
(``granbeam.fmu_model.oscillator_kernels.run_fast``). Its exponents are computed by Benettin's method:
k tangent vectors are advanced by the exact derivative of that map
(``granbeam.fmu_model.tangent``) and re-orthonormalised (modified Gram-Schmidt) every few
steps; lambda_j = (sum of log |R_jj|) / (elapsed time). The forcing phase is the
fifth, trivial direction (exponent 0) and is not part of the map. The vectors ride
along the solver's own run (``Solver.run(..., tangents=Tangents(...))``); this module
chooses the norm, the initial vectors and the warm-up, and reads the result.

Several modes (``granbeam.fmu_model.modes.ModalSystemSolver``, docs/model.md section 3): the state is
(x_i, v_i, p_i, W_ik) for modes i = 1..N, advanced by ``oscillator_kernels.run_fast_modes`` (the
N-dimensional implicit step differentiated by the implicit function theorem for the
tangents). Same result type; the dimension is 3N + N M.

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

from dataclasses import dataclass

import numpy as np

from granbeam.fmu_model import tangent
from granbeam.fmu_model.errors import ParameterError, check_positive
from granbeam.fmu_model.parameters import HarmonicDrive
from granbeam.fmu_model.solver import BaseSolver, RunStatus, SolverState, Tangents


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


def lyapunov_exponents(solver: BaseSolver, state: SolverState, duration: float,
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
    not bias the rates. The run is ``solver.run(..., tangents=...)`` itself: its status
    (escapes confirmed at a finer step) and final state are the solver's.
    """
    if not isinstance(solver, BaseSolver):
        raise ParameterError("solver", type(solver).__name__,
                             "an fmu_model.Solver or granbeam.fmu_model.modes.ModalSystemSolver")
    solver.check_state(state)
    if solver.memory_terms == 0:
        raise ParameterError("memory", solver.options.memory.value,
                             "fast (the tangent map is that of the sum-of-exponentials state)")
    if not isinstance(renorm_every, int) or renorm_every < 1:
        raise ParameterError("renorm_every", renorm_every, "an integer >= 1")
    steps, _ = solver.segment_steps(check_positive("duration", duration))
    fractional = np.broadcast_to(np.asarray(solver.scaled.fractional, dtype=float), (solver.n_modes,))
    if include_memory is None:
        include_memory = bool(np.any(fractional > 0.0))
    dimension = solver.tangent_dimension(include_memory)
    if not isinstance(count, int) or not 1 <= count <= dimension:
        raise ParameterError("count", count, f"an integer 1 .. {dimension} (the tangent dimension)")
    metric = np.ones(dimension)
    physical = tangent.PHYSICAL * solver.n_modes
    if include_memory:  # mode i's memory block weighted by (b_i w_k)^2, the momentum it carries
        metric[physical:] = (np.multiply.outer(fractional, solver.memory_quadrature.weights) ** 2).reshape(-1)
    rng = np.random.default_rng(seed)
    vectors = rng.standard_normal((count, dimension)) / np.sqrt(metric)
    if not tangent.orthonormalize(vectors, metric, np.zeros(count)):
        raise ParameterError("count", count, "at most the tangent dimension")
    warmup = renorm_every if warmup_steps is None else warmup_steps
    if not isinstance(warmup, int) or not 0 <= warmup < steps:
        raise ParameterError("warmup_steps", warmup, f"an integer 0 .. {steps - 1} (steps in the window)")
    tangents = Tangents(vectors, metric, renorm_every=renorm_every, warmup_steps=warmup)
    trajectory = solver.run(state, duration, drive=drive, record_every=None, tangents=tangents)
    return LyapunovResult(exponents=tuple(tangents.exponents), duration=tangents.duration,
                          steps=trajectory.steps, dimension=dimension, status=trajectory.status,
                          state=trajectory.state)
