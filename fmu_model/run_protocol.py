"""The objects the solver's run loop and its memory strategies exchange (scaled units).

``granbeam.fmu_model.solver`` owns the loop; ``FastMemory`` (there) and ``full_memory.FullMemory``
implement ``MemoryStrategy``; ``Tangents`` are the tangent vectors a run may carry.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .errors import ParameterError

if TYPE_CHECKING:
    from .solver import BaseSolver, SolverState

FAST_CHUNK = 8192  # steps between fast-method checkpoints


class Forcing(NamedTuple):
    """The drive of a segment in scaled units: amplitude sin(phase + angular_frequency tau)
    + constant, plus ``sampled`` (scaled force at the solver's own step, linear in between;
    None without one)."""

    amplitude: float
    angular_frequency: float
    constant: float
    sampled: np.ndarray | None = None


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


_NO_VECTORS = np.zeros((0, 0))
_NO_VALUES = np.zeros(0)
_NO_TANGENTS = (_NO_VECTORS, _NO_VALUES, 1, _NO_VALUES)


@dataclass(eq=False)
class Tangents:
    """Tangent vectors carried through ``BaseSolver.run`` (Benettin's method for Lyapunov
    exponents, ``granbeam.fmu_model.tangent``); updated in place by each run.

    ``vectors`` (k, d): rows orthonormal in the inner product sum metric_j a_j b_j,
    ``metric`` (d,) > 0, laid out as the solver's state (``BaseSolver.tangent_dimension``:
    d = 3N + N K with the memory, 3N without). They are re-orthonormalised every
    ``renorm_every`` steps and at the end of each run; log |R_jj| is summed into
    ``log_growth`` (k,) over ``covered`` steps (``duration`` in the oscillator's time unit),
    except during the first ``warmup_steps`` steps of the next run (then set to 0).
    ``collapsed``: a vector lost its norm (more vectors than the map's rank); the vectors
    stopped there and ``log_growth`` covers the steps before.
    """

    vectors: np.ndarray
    metric: np.ndarray
    renorm_every: int = 64
    warmup_steps: int = 0
    log_growth: np.ndarray | None = None
    covered: int = 0
    duration: float = 0.0
    collapsed: bool = False

    def __post_init__(self) -> None:
        self.vectors = np.array(self.vectors, dtype=float, order="C", ndmin=2)
        self.metric = np.array(self.metric, dtype=float).reshape(-1)
        count, dimension = self.vectors.shape
        if count < 1:
            raise ParameterError("count", count, "at least one tangent vector")
        if self.metric.size != dimension or not np.all(self.metric > 0.0):
            raise ParameterError("metric", self.metric.size, f"{dimension} positive weights")
        if not isinstance(self.renorm_every, int) or self.renorm_every < 1:
            raise ParameterError("renorm_every", self.renorm_every, "an integer >= 1")
        if not isinstance(self.warmup_steps, int) or self.warmup_steps < 0:
            raise ParameterError("warmup_steps", self.warmup_steps, "an integer >= 0")
        if self.log_growth is None:
            self.log_growth = np.zeros(count)
        self.log_growth = np.array(self.log_growth, dtype=float).reshape(-1)
        if self.log_growth.size != count:
            raise ParameterError("log_growth", self.log_growth.size, f"{count} values, one per vector")

    @property
    def exponents(self) -> np.ndarray:
        """log_growth / duration (1/time unit), descending; NaN before any step is covered."""
        if self.covered == 0:
            return np.full(self.log_growth.size, math.nan)
        return np.sort(self.log_growth / self.duration)[::-1]


class Checkpoint(NamedTuple):
    """A fast-memory state ``steps`` steps into a segment (where a confirmation restarts)."""

    steps: int
    x: float | np.ndarray
    v: float | np.ndarray
    p: float | np.ndarray
    memory: np.ndarray


class SegmentEnd(NamedTuple):
    """What a memory strategy hands back to the run loop (scaled units): the kernel ``status``
    (``oscillator_kernels.STATUS_*``), ``done`` steps, the state there (x, v, p, memory), the changes
    dv, dp of the last step, the recorded samples ``out_x``, ``out_v`` and, when the segment
    failed, the fast-memory ``origin`` an escape is confirmed from."""

    status: int
    done: int
    x: float | np.ndarray
    v: float | np.ndarray
    p: float | np.ndarray
    memory: np.ndarray
    dv: float | np.ndarray
    dp: float | np.ndarray
    out_x: np.ndarray
    out_v: np.ndarray
    origin: Checkpoint | None


class Working:
    """The fast-memory state a kernel advances in place over one segment (scaled): floats
    for one mode, arrays (N,) for several; ``memory`` (K,) or (N, K)."""

    __slots__ = ("x", "v", "p", "dv", "dp", "v0", "memory")

    def __init__(self, x, v, p, dv, dp, v0, memory) -> None:
        self.x, self.v, self.p, self.dv, self.dp, self.v0, self.memory = x, v, p, dv, dp, v0, memory


class Segment(NamedTuple):
    """One run's shape: ``steps`` of ``h`` (scaled), every ``record_every``-th node recorded
    (``steps + 1``: none)."""

    steps: int
    h: float
    forcing: Forcing
    record_every: int


class MemoryStrategy(abc.ABC):
    """How the Caputo history is held and advanced over a segment (``MemoryMethod``): the one
    interface behind which the fast and the full memory sit."""

    @abc.abstractmethod
    def advance(self, solver: BaseSolver, state: SolverState, segment: Segment,
                progress: Callable[[int], None] | None, tangents: Tangents | None) -> SegmentEnd:
        """Run ``segment`` from ``state``; stop at the first kernel failure (escape, no
        implicit solution) with the fast-memory ``origin`` to confirm it from."""


