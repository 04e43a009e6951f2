"""Continuation sweeps of the drive on the running system (docs/model.md section 6).

A sweep raises (or lowers) the drive amplitude F1, or the drive frequency omega,
level by level. In ``continuation`` mode the whole solver state, the fractional
memory included, is carried from one level to the next (``traj.state`` into the
next ``Solver.run``), as when the rig's amplitude knob is turned with the shaker
running; in ``from-rest`` mode each level starts from rest (the published
bifurcation diagrams of a fractional system with t0 = 0 are of this kind, and from
rest the validation preset escapes above F1 of about 0.35 at q = 1.1, while the
continuation stays in the well up to about 0.455).

Each level is held ``hold_periods`` forcing periods; the last
``analysis_periods`` of them are the analysis window: the stroboscopic Poincare
section (forcing phase 0), the displacement at ``samples_per_period`` points a
period, and, if asked, the largest Lyapunov exponent along the same window
(``granbeam.analysis.lyapunov``, from the same state). For amplitude sweeps the step is
chosen so that a forcing period is a whole number of steps and the samples fall
exactly on the section; for frequency sweeps the window is run period by period
(the solver shrinks the step to fit each period) and sampled by interpolation.

Sweeps are sequential within one parameter path; ``run_sweeps`` runs independent
sweeps (orders q, or from-rest levels) in parallel on local processes, or on a
Dask cluster when given a scheduler address.
"""

from __future__ import annotations

import enum
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace

import numpy as np

from granbeam.fmu_model.errors import ParameterError, check_finite, check_positive
from granbeam.fmu_model.parameter_file import LoadParameters
from granbeam.fmu_model.parameters import HarmonicDrive, check_order
from granbeam.fmu_model.presets import PRESETS, Preset, get_preset
from granbeam.fmu_model.solver import BaseSolver, RunStatus, Solver, SolverOptions, SolverState

from .classify import ClassifierOptions, Response, ResponseClass, classify
from .lyapunov import LyapunovResult, lyapunov_exponents
from .spectra import poincare_section


class ControlParameter(enum.Enum):
    """The drive parameter a sweep varies."""

    AMPLITUDE = "F1"  # modal force amplitude (N, or per unit mass)
    FREQUENCY = "omega"  # angular frequency (rad/time unit)


class SweepMode(enum.Enum):
    """How each level starts."""

    CONTINUATION = "continuation"  # from the state at the end of the previous level
    FROM_REST = "from-rest"  # from rest, independently


@dataclass(frozen=True)
class SweepConfig:
    """One sweep of one preset at one order.

    ``values``: the levels of ``parameter`` in sweep order (F1 in N or per unit mass,
    omega in rad/time unit); ``fixed``: the other drive parameter (default: the
    preset's); ``hold_periods``: forcing periods per level (>= analysis_periods + 1);
    ``analysis_periods``: the window at the end of each level that is classified
    (>= 2 max_period and >= 16); ``samples_per_period``: even, >= 8; ``step``: target
    time step (default the preset's), adjusted so a period is a whole number of
    steps; ``lyapunov``: estimate the largest exponent in each window (``exponents``
    of them, re-orthonormalised every ``renorm_every`` steps, default the steps between
    two samples); ``tolerance``: the fast memory's kernel tolerance. A continuation that starts
    from rest first ramps the parameter from 0 (F1) or holds it (omega) up to the first
    level in ``ramp_levels`` unanalysed steps of ``ramp_periods`` periods (0 = no
    ramp): the amplitude is raised step by step as on the rig, so a first level
    above the from-rest escape amplitude stays in the well. ``load``: a bead load and modal
    damping (``--parameters PARAMS.toml``) in place of the physical preset's, applied before
    ``order``; it travels with the config into every worker process, so every level of every
    sweep runs the same model (``build_preset`` is the one place it is applied).
    """

    preset: str = "validation"
    order: float | None = None
    parameter: ControlParameter = ControlParameter.AMPLITUDE
    values: tuple[float, ...] = ()
    fixed: float | None = None
    mode: SweepMode = SweepMode.CONTINUATION
    hold_periods: int = 200
    analysis_periods: int = 64
    samples_per_period: int = 32
    step: float | None = None
    lyapunov: bool = True
    tolerance: float = 1e-10
    classifier: ClassifierOptions = field(default_factory=ClassifierOptions)
    ramp_levels: int = 8
    ramp_periods: int = 50
    exponents: int = 1
    renorm_every: int | None = None
    load: LoadParameters | None = None

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ParameterError("preset", self.preset, " or ".join(sorted(PRESETS)))
        if self.load is not None:
            if not isinstance(self.load, LoadParameters):
                raise ParameterError("parameters", type(self.load).__name__, "a LoadParameters or None")
            get_preset(self.preset).with_load(self.load)  # a physical preset only
        if self.order is not None:
            check_order("order", self.order)
        for name, kind in (("parameter", ControlParameter), ("mode", SweepMode)):
            value = getattr(self, name)
            if not isinstance(value, kind):
                try:
                    object.__setattr__(self, name, kind(value))
                except ValueError:
                    raise ParameterError(name, value, " or ".join(k.value for k in kind)) from None
        values = tuple(check_finite("values", v) for v in self.values)
        if not values:
            raise ParameterError("values", self.values, "at least one level")
        low = 0.0 if self.parameter is ControlParameter.AMPLITUDE else 1e-300
        for v in values:
            if not v >= low:
                raise ParameterError(self.parameter.value, v,
                                     ">= 0" if low == 0.0 else "> 0 (rad per time unit)")
        object.__setattr__(self, "values", values)
        if self.fixed is not None:
            if self.parameter is ControlParameter.AMPLITUDE:
                check_positive("omega", self.fixed)  # the fixed drive frequency
            elif not check_finite("F1", self.fixed) >= 0.0:
                raise ParameterError("F1", self.fixed, ">= 0")  # the fixed amplitude
        for name, least in (("hold_periods", 2), ("analysis_periods", 16), ("samples_per_period", 8)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise ParameterError(name, value, f"an integer >= {least}")
        if self.analysis_periods >= self.hold_periods:
            raise ParameterError("hold_periods", self.hold_periods,
                                 f"> analysis_periods = {self.analysis_periods}")
        if self.analysis_periods < 2 * self.classifier.max_period:
            raise ParameterError("analysis_periods", self.analysis_periods,
                                 f">= 2 max_period = {2 * self.classifier.max_period}")
        if self.samples_per_period % 2:
            raise ParameterError("samples_per_period", self.samples_per_period, "an even integer")
        if self.step is not None:
            check_positive("step", self.step)
        for name in ("ramp_levels", "ramp_periods"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ParameterError(name, value, "an integer >= 0")
        for name in ("exponents", "renorm_every"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
                raise ParameterError("count" if name == "exponents" else name, value, "an integer >= 1")

    def build_preset(self) -> Preset:
        """The named preset, with ``load`` and then ``order`` applied."""
        preset = get_preset(self.preset)
        if self.load is not None:
            preset = preset.with_load(self.load)
        return preset if self.order is None else preset.with_order(self.order)

    def drive(self, value: float) -> HarmonicDrive:
        """The drive of the level with parameter ``value``."""
        base = self.build_preset().drive
        if self.parameter is ControlParameter.AMPLITUDE:
            omega = self.fixed if self.fixed is not None else base.angular_frequency
            return HarmonicDrive(value, omega)
        amplitude = self.fixed if self.fixed is not None else base.amplitude
        return HarmonicDrive(amplitude, value)


@dataclass(frozen=True, eq=False)
class LevelResult:
    """One level: its drive, the classified response and the window's data.

    ``section``: (analysis_periods, 2) displacement and velocity at phase 0 (preset
    units); ``samples``: displacement at samples_per_period points a period over the
    window; ``state``: the state at the end of the level (None after an escape);
    ``exponents``: the Lyapunov estimate over the window (None without one).
    """

    drive: HarmonicDrive
    response: Response
    section: np.ndarray
    samples: np.ndarray
    status: RunStatus
    message: str
    state: SolverState | None = field(repr=False, default=None)
    exponents: LyapunovResult | None = field(repr=False, default=None)

    @property
    def amplitude(self) -> float:
        return self.drive.amplitude

    def summary(self) -> dict:
        """JSON-ready summary (the CLI's ``levels`` entries)."""
        r = self.response
        return {
            "F1": self.drive.amplitude, "omega": self.drive.angular_frequency,
            "class": r.kind.value, "label": r.label, "period": r.period, "symmetric": r.symmetric,
            "asymmetry": _finite(r.asymmetry), "even_fraction": _finite(r.even_fraction),
            "broadband_fraction": _finite(r.broadband_fraction),
            "zero_one": _finite(r.zero_one), "lyapunov": _finite(r.lyapunov),
            "status": self.status.value,
            "section_x": [float(x) for x in self.section[:, 0]] if self.section.size else [],
        }


@dataclass(frozen=True, eq=False)
class SweepResult:
    """All levels of one sweep, in sweep order."""

    config: SweepConfig
    levels: tuple[LevelResult, ...]
    step: float  # the time step used (preset time unit)
    natural_frequency: float  # omega_0 (rad/time unit)

    @property
    def order(self) -> float:
        return self.config.build_preset().oscillator.order

    def values(self) -> np.ndarray:
        return np.array([_level_value(self.config, lv) for lv in self.levels])

    def first(self, kind: ResponseClass) -> LevelResult | None:
        """The first level of the given class, in sweep order."""
        return next((lv for lv in self.levels if lv.response.kind is kind), None)

    @property
    def chaos_threshold(self) -> float | None:
        """Parameter value of the first chaotic level (None if none)."""
        level = self.first(ResponseClass.CHAOTIC)
        return None if level is None else _level_value(self.config, level)

    @property
    def escape_value(self) -> float | None:
        """Parameter value of the first escaped level (None if none)."""
        level = self.first(ResponseClass.ESCAPED)
        return None if level is None else _level_value(self.config, level)

    @property
    def stopped(self) -> LevelResult | None:
        """The level where a continuation stopped (escaped or failed step), if any."""
        return next((lv for lv in self.levels if lv.state is None), None)


def _level_value(config: SweepConfig, level: LevelResult) -> float:
    if config.parameter is ControlParameter.AMPLITUDE:
        return level.drive.amplitude
    return level.drive.angular_frequency


def _finite(x):
    return None if x is None or not math.isfinite(x) else float(x)


def sweep_step(config: SweepConfig) -> float:
    """Time step (preset unit) with a whole number of steps per forcing period of the
    first level, that number a multiple of samples_per_period, closest to the target."""
    preset = config.build_preset()
    target = config.step if config.step is not None else preset.step
    period = 2.0 * math.pi / config.drive(config.values[0]).angular_frequency
    sp = config.samples_per_period
    per_period = max(sp, sp * round(period / target / sp))
    return period / per_period


def build_solver(config: SweepConfig) -> Solver:
    """The solver of a sweep: the preset at the config's order, fast memory, ``sweep_step``."""
    preset = config.build_preset()
    return Solver(preset.oscillator, SolverOptions(step=sweep_step(config), tolerance=config.tolerance))


def run_level(solver: BaseSolver, state: SolverState, drive: HarmonicDrive, config: SweepConfig,
              shapes: np.ndarray | None = None, settle_periods: int | None = None) -> LevelResult:
    """Hold one level from ``state``: settle ``settle_periods`` (default hold_periods -
    analysis_periods) periods and up to the next forcing phase 0, then the analysis window
    (classified). ``shapes``: with several modes, each mode's factor in the observed
    displacement (Phi_n(L/2) for the midspan deflection); the section and samples are of
    sum_n shapes_n U_n."""
    observe = _observer(solver, shapes)
    period = 2.0 * math.pi / drive.angular_frequency
    sp = config.samples_per_period
    phase_gap = (-state.phase) % (2.0 * math.pi)  # to start the window at phase 0
    if phase_gap > 2.0 * math.pi * (1.0 - 1e-9) or phase_gap < 2.0 * math.pi * 1e-9:
        phase_gap = 0.0
    if settle_periods is None:
        settle_periods = config.hold_periods - config.analysis_periods
    settle = settle_periods * period + phase_gap / drive.angular_frequency
    if settle > 0.0:
        traj = solver.run(state, settle, drive=drive,
                          record_every=max(1, round(settle / solver.options.step)))
        if traj.status is not RunStatus.COMPLETED:
            return _escaped(drive, traj.status, traj.message)
        state = traj.state
    start = state
    window = config.analysis_periods * period
    steps_per_period = period / solver.options.step
    whole = abs(steps_per_period - round(steps_per_period)) <= 1e-7 * steps_per_period and \
        round(steps_per_period) % sp == 0
    if whole:
        traj = solver.run(start, window, drive=drive, record_every=round(steps_per_period) // sp)
        if traj.status is not RunStatus.COMPLETED:
            return _escaped(drive, traj.status, traj.message)
        x, v, end = observe(traj.displacement), observe(traj.velocity), traj.state
    else:
        x, v, end, status, message = _window_by_periods(solver, start, drive, config, observe)
        if status is not RunStatus.COMPLETED:
            return _escaped(drive, status, message)
    section = poincare_section(x, v, sp)
    estimate = None
    if config.lyapunov:
        renorm = config.renorm_every or max(1, round(steps_per_period) // sp)
        estimate = lyapunov_exponents(solver, start, window, drive=drive, count=config.exponents,
                                      renorm_every=renorm)
    lyapunov = estimate.largest if estimate is not None and estimate.status is RunStatus.COMPLETED else None
    comparable = section / np.array([1.0, drive.angular_frequency])  # (x, v / omega): both in x's unit
    response = classify(comparable, x, sp, lyapunov=lyapunov, natural_frequency=solver.natural_frequency,
                        options=config.classifier)
    return LevelResult(drive=drive, response=response, section=section, samples=x,
                       status=RunStatus.COMPLETED, message="", state=end, exponents=estimate)


def _observer(solver: BaseSolver, shapes):
    """Modal samples, one row a sample and a column a mode in any layout the solver records,
    -> the observed displacement sum_n shapes_n U_n (samples,); no shapes: the single mode."""
    factors = np.ones(1) if shapes is None else np.asarray(shapes, dtype=float).reshape(-1)
    if factors.size != solver.n_modes:
        raise ParameterError("shapes", None if shapes is None else factors.size,
                             f"{solver.n_modes} factors, one per mode")
    n_modes = solver.n_modes
    return lambda modal: np.reshape(modal, (-1, n_modes)) @ factors


def _window_by_periods(solver, state, drive, config, observe):
    """Analysis window period by period (the solver fits its step to each period),
    densely recorded, interpolated to samples_per_period points a period."""
    period = 2.0 * math.pi / drive.angular_frequency
    sp = config.samples_per_period
    xs, vs = [], []
    for _ in range(config.analysis_periods):
        traj = solver.run(state, period, drive=drive, record_every=1)
        if traj.status is not RunStatus.COMPLETED:
            return None, None, None, traj.status, traj.message
        t = np.concatenate([[solver.time(state)], traj.time])
        x = np.concatenate([observe(np.asarray(solver.displacement(state))[None]),
                            observe(traj.displacement)])
        v = np.concatenate([observe(np.asarray(solver.velocity(state))[None]), observe(traj.velocity)])
        grid = solver.time(state) + period * np.arange(1, sp + 1) / sp
        xs.append(np.interp(grid, t, x))
        vs.append(np.interp(grid, t, v))
        state = traj.state
    return np.concatenate(xs), np.concatenate(vs), state, RunStatus.COMPLETED, ""


def _escaped(drive, status, message) -> LevelResult:
    """A level that ended early: escaped (a physical outcome), or the step failed where a
    finer one did not escape (STEP_TOO_LARGE: classified not settled, the message says
    so). Either way there is no state to continue from."""
    response = classify(np.zeros((0, 2)), np.zeros(0), 2, escaped=True)
    if status is not RunStatus.ESCAPED:
        response = replace(response, kind=ResponseClass.NOT_SETTLED)
        message = (f"{message or status.value} (level F1 = {drive.amplitude:g}: the sweep stops here; "
                   "a smaller --step may carry it on)")
    return LevelResult(drive=drive, response=response, section=np.zeros((0, 2)), samples=np.zeros(0),
                       status=status, message=message, state=None)


def run_sweep(config: SweepConfig, start: SolverState | None = None,
              progress: Callable[[int], None] | bool | None = None) -> SweepResult:
    """Run the levels of ``config`` in order (continuation) or each from rest.

    ``start``: the state to continue from (continuation mode; default: rest).
    A continuation stops at the first escaped level (the beam has left the well).
    ``progress``: True for a tqdm bar, or a callable given 1 per level done.
    """
    solver = build_solver(config)
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=len(config.values), desc=f"sweep q={solver.order:g}", unit="level")
        progress = bar.update
    levels = []
    state = start
    if state is None:
        state = solver.initial_state()
        if config.mode is SweepMode.CONTINUATION:
            state = ramp(solver, state, config)
    try:
        for value in config.values:
            if config.mode is SweepMode.FROM_REST:
                state = solver.initial_state()
            level = run_level(solver, state, config.drive(value), config)
            levels.append(level)
            if progress:
                progress(1)
            if config.mode is SweepMode.CONTINUATION:
                if level.state is None:
                    break
                state = level.state
    finally:
        if bar is not None:
            bar.close()
    return SweepResult(config=config, levels=tuple(levels), step=solver.options.step,
                       natural_frequency=solver.natural_frequency)


class RampEscape(ParameterError):
    """The ramp up to a sweep's first level left the well at amplitude ``escaped_at`` (F1)."""

    def __init__(self, escaped_at: float, ramp_levels: int) -> None:
        super().__init__("ramp_levels", ramp_levels,
                         f"a ramp that stays in the well (escaped at F1 = {escaped_at:g}); start the sweep lower")
        self.escaped_at = escaped_at


def ramp(solver: BaseSolver, state: SolverState, config: SweepConfig) -> SolverState:
    """Raise the amplitude from 0 to the first level in ``ramp_levels`` steps of
    ``ramp_periods`` periods each, the steps shrinking towards the first level
    (F1_k = F1 (1 - (1 - k/(n+1))^2)); the frequency is held at the first level's."""
    if config.ramp_levels == 0 or config.ramp_periods == 0:
        return state
    drive = config.drive(config.values[0])
    period = 2.0 * math.pi / drive.angular_frequency
    for k in range(1, config.ramp_levels + 1):
        fraction = 1.0 - (1.0 - k / (config.ramp_levels + 1)) ** 2
        level = HarmonicDrive(drive.amplitude * fraction, drive.angular_frequency)
        traj = solver.run(state, config.ramp_periods * period, drive=level,
                          record_every=round(config.ramp_periods * period / solver.options.step))
        if traj.status is not RunStatus.COMPLETED:
            raise RampEscape(level.amplitude, config.ramp_levels)
        state = traj.state
    return state


def levels(start: float, stop: float, step: float) -> tuple[float, ...]:
    """START:STOP:STEP inclusive of STOP (to 1e-9 of a step), STEP of either sign."""
    start, stop, step = (check_finite(n, v) for n, v in (("start", start), ("stop", stop), ("step", step)))
    if step == 0.0 or (stop - start) * step < 0.0:
        raise ParameterError("step", step, f"non-zero, with the sign of stop - start = {stop - start:g}")
    count = int(math.floor((stop - start) / step + 1e-9)) + 1
    if count > 100_000:
        raise ParameterError("step", step, f"a step giving at most 100000 levels (gives {count})")
    return tuple(round(start + i * step, 12) for i in range(count))


# ----------------------------------------------------------------------------- parallel


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def map_parallel(function: Callable, items: Sequence, workers: int | None = None,
                 scheduler: str | None = None, progress: bool = False, description: str = "") -> list:
    """[function(item) for item in items], in order, on ``workers`` local processes
    (default: all cores; 1 = in this process) or on the Dask cluster at ``scheduler``
    (needs the ``dask`` extra). ``function`` must be a module-level function."""
    items = list(items)
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ParameterError("workers", workers, "an integer >= 1")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc=description or "tasks", unit="task")
    try:
        if scheduler is not None:
            return _map_dask(function, items, scheduler, bar)
        workers = workers or default_workers()
        if workers == 1 or len(items) <= 1:
            results = []
            for item in items:
                results.append(function(item))
                if bar is not None:
                    bar.update(1)
            return results
        results = [None] * len(items)
        with ProcessPoolExecutor(max_workers=min(workers, len(items))) as pool:
            futures = {pool.submit(function, item): i for i, item in enumerate(items)}
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                if bar is not None:
                    bar.update(1)
        return results
    finally:
        if bar is not None:
            bar.close()


def _map_dask(function, items, scheduler, bar):
    try:
        from distributed import Client, as_completed as dask_completed
    except ImportError:
        raise ParameterError("scheduler", scheduler,
                             "None unless dask.distributed is installed (pip install granbeam[dask])") from None
    with Client(scheduler, timeout=30) as client:
        futures = client.map(function, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        results = [None] * len(items)
        for future in dask_completed(futures):
            results[index[future.key]] = future.result()
            if bar is not None:
                bar.update(1)
        return results


def _from_rest_level(args) -> LevelResult:
    config, value = args
    solver = build_solver(config)
    return run_level(solver, solver.initial_state(), config.drive(value), config)


def run_sweeps(configs: Sequence[SweepConfig], workers: int | None = None,
               scheduler: str | None = None, progress: bool = False) -> list[SweepResult]:
    """Several independent sweeps (e.g. one per order q) in parallel."""
    return map_parallel(run_sweep, configs, workers, scheduler, progress, "sweeps")


def run_from_rest(config: SweepConfig, workers: int | None = None, scheduler: str | None = None,
                  progress: bool = False) -> SweepResult:
    """A from-rest sweep with its independent levels in parallel."""
    if config.mode is not SweepMode.FROM_REST:
        config = replace(config, mode=SweepMode.FROM_REST)
    results = map_parallel(_from_rest_level, [(config, v) for v in config.values], workers,
                           scheduler, progress, "levels from rest")
    solver = build_solver(config)
    return SweepResult(config=config, levels=tuple(results), step=solver.options.step,
                       natural_frequency=solver.natural_frequency)
