"""Identification of the bead load from recorded periodic responses (docs/identify.md).

Numerics only, no I/O: the logs come in as ``granbeam.analysis.replay.RunLog`` (the replay's
reader) and the results go out as frozen dataclasses; ``identify_cli`` is the command.

The unknowns are the five values of a parameters file (``LoadParameters``, SI): k_L, k_N, q,
beta_0 and the modal damping c, by their FMU variable names (``PARAMETER_NAMES``).

Stage 1, harmonic balance (docs/identify.md, eq. HB): on each settled period-1 level the
first harmonics of the force F0 and of the gauge strains give the modal amplitude U (the
strain factors of mode 1, docs/model.md section 3) and the dynamic stiffness

    Z = Phi(xi) F0 / U + m omega^2 = k + i omega c + beta_1 (i omega)^q + (3/4) gamma_1 |U|^2

(the fractional term of a harmonic is exact in steady state; the cubic by its describing
function). For a fixed q it is linear in (k, c, beta_1, gamma_1): a linear least squares per
q and a one-dimensional search over q. The modal values go back to the SI load with the
projection of docs/model.md section 3: k_L = 2 k / L - E I pi^4 / L^4, k_N = 8 gamma_1 / (3 L),
beta_0 = 2 beta_1 / L.

Stage 2, output error: the recorded program is played again on the scene's own plant
(``granbeam.shaker_bridge.plant.NativePlant``, the rig's beam code) fed the recorded force into
the beam, and ``scipy.optimize.least_squares`` fits the gauge strains, starting from stage 1 with its
own bias removed (``calibrated_start``: harmonic balance of the model's simulation).
Uncertainties: the Jacobian at the optimum scaled by the residual variance, a profile interval
for q, the correlation matrix, the residual per gauge against the gauge noise.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from granbeam.fmu_model.errors import GranbeamError, ParameterError
from granbeam.fmu_model.parameter_file import LoadParameters
from granbeam.fmu_model.parameters import ORDER_MAX, ORDER_MIN
from granbeam.shaker_bridge.plant import NativePlant
from granbeam.shaker_bridge.scene import PlantKind, Scene
from granbeam.shaker_bridge.scene_beam import plant_modal_system, plant_model

from .classify import ClassifierOptions, ResponseClass
from .replay.gauges import gauges_of
from .replay.level_program import find_levels
from .replay.levels import analyse_level
from .replay.log import RunLog
from .replay.options import ReplayOptions
from .signals import sine_coefficients

# the parameters, by FMU variable name, and the LoadParameters field of each
PARAMETER_NAMES = ("load.linear_stiffness", "load.cubic_stiffness", "load.order", "load.viscous_coefficient",
                   "damping.modal")
FIELDS = {LoadParameters.variable(item.name): item.name for item in dataclasses.fields(LoadParameters)}
SYMBOLS = dict(zip(PARAMETER_NAMES, ("k_L", "k_N", "q", "beta_0", "c")))
EXCITER_FORCE = "exciter/force"
FORCE_SENSOR = "force_sensor/voltage"
Z95 = 1.959963984540054  # two-sided 95 % quantile of the normal distribution
CHI2_95 = 3.841458820694124  # 95 % quantile of chi^2 with one degree of freedom (profile interval)
CORRELATION_WARNING = 0.95  # |correlation| above which two parameters are named as not told apart
LOOSE_RELATIVE = 0.01  # ... when one of them has a relative standard error above this
SETTLE_TOLERANCE = 0.01  # relative change of the first harmonic between the halves of a window
ORDER_MARGIN = 1e-4  # the fit keeps q inside (1 + margin, 2 - margin)
CLASSIFIED_PERIOD = 4  # longest period the level check tells apart (the replay's classifier)
MAX_EVALUATIONS = 200
CALIBRATION_STEPS = 12  # fixed-point steps of the bias-corrected harmonic balance (one simulation each)
MAX_FIT_S = 900.0  # wall time an output-error fit may take (s)
FIT_TOLERANCE = 1e-12  # least_squares' xtol, ftol, gtol: far below the 1e-3 asked of a noise-free fit


class IdentificationError(GranbeamError):
    """The logs cannot identify the load (no force channel, no usable level, q leaves (1, 2))."""


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Estimate:
    """One parameter: ``value`` (SI), ``stderr``, ``interval95`` (low, high), ``free`` (fitted)."""

    value: float
    stderr: float
    interval95: tuple[float, float]
    free: bool

    def as_dict(self) -> dict:
        return {"value": self.value, "stderr": self.stderr, "interval95": list(self.interval95),
                "free": self.free}


@dataclass(frozen=True)
class LevelUse:
    """A level of a log and whether it is used: ``why`` is empty when the output error fits it,
    ``stage1_note`` empty when harmonic balance uses it too (a settled period-1 level)."""

    log: str
    number: int
    frequency: float  # Hz
    F0: float | None  # force amplitude at the drive (N)
    start: int  # DAQ samples
    stop: int
    why: str = ""  # why it is left out (of both stages)
    stage1_note: str = ""  # why harmonic balance does not use it (the output error does)

    @property
    def in_stage1(self) -> bool:
        return not self.why and not self.stage1_note

    def as_dict(self) -> dict:
        out = {"log": self.log, "level": self.number, "frequency_hz": self.frequency, "F0_N": self.F0}
        if self.why:
            out["why"] = self.why
        else:
            out["stage1"] = self.in_stage1
            if self.stage1_note:
                out["stage1_why_not"] = self.stage1_note
        return out


@dataclass(frozen=True, eq=False)
class LevelPhasors:
    """Stage 1's data of one used level: omega (rad/s), modal force F1 and amplitude U (complex,
    x(t) = Re(X e^{i omega t})), per gauge the measured and the mode-1 strain phasor, and the
    modal mass m (kg)."""

    use: LevelUse
    omega: float
    force: complex  # F1 = Phi(xi) F0, N
    amplitude: complex  # U, m
    strains: np.ndarray  # (gauges,) complex, m/m
    strain_factors: np.ndarray  # (gauges,) 1/m
    modal_mass: float
    window: tuple[int, int]


@dataclass(frozen=True, eq=False)
class LevelFit:
    """One used level's first harmonics over its settled window: modal force F1 (N) and amplitude
    U (m), and per gauge the measured and the stage-2 simulated strain phasors (m/m)."""

    use: LevelUse
    omega: float
    force: complex
    amplitude: complex
    measured: np.ndarray
    fitted: np.ndarray


@dataclass(frozen=True, eq=False)
class Stage1:
    """Harmonic-balance estimate: ``estimates`` by parameter name, the modal values (k, c, beta_1,
    gamma_1, q), the phasors of the levels, ``wall_s``."""

    estimates: dict[str, Estimate]
    modal: dict[str, float]
    levels: tuple[LevelPhasors, ...]
    rms_relative: float  # rms of the dynamic-stiffness residual / |Z|
    wall_s: float

    def values(self) -> dict[str, float]:
        """The estimates by FMU variable name, unchecked: harmonic balance may give a value outside
        the model (a negative k_L, beta_0 or c under noise), which stage 2 then replaces."""
        return {n: e.value for n, e in self.estimates.items()}


@dataclass(frozen=True, eq=False)
class GaugeResidual:
    name: str
    rms: float  # m/m
    noise: float  # m/m, the gauge's white noise in strain (with the ADC's rounding)


@dataclass(frozen=True, eq=False)
class Identification:
    """Everything ``granbeam identify`` reports (docs/identify.md)."""

    estimates: dict[str, Estimate]
    stage1: Stage1
    correlation: dict[str, dict[str, float]]
    levels_used: tuple[LevelUse, ...]
    levels_left_out: tuple[LevelUse, ...]
    residuals: tuple[GaugeResidual, ...]
    warnings: tuple[str, ...]
    evaluations: int
    stage2_wall_s: float
    wall_s: float
    measured: dict = field(default_factory=dict)  # log -> (gauges, samples) strain of the fitted spans
    fitted: dict = field(default_factory=dict)  # log -> the same, simulated at the estimate
    level_fits: tuple = ()  # LevelFit per used level: measured and fitted first harmonics

    def parameters(self) -> LoadParameters:
        return LoadParameters.from_values({n: e.value for n, e in self.estimates.items()})

    def summary(self) -> dict:
        """The ``--json`` object (docs/identify.md, "Interface")."""
        residual = {"gauges": {r.name: {"rms": r.rms, "noise": r.noise} for r in self.residuals},
                    "rms": float(math.sqrt(np.mean([r.rms**2 for r in self.residuals]))) if self.residuals else None,
                    "noise": float(math.sqrt(np.mean([r.noise**2 for r in self.residuals]))) if self.residuals else None,
                    "unit": "m/m", "evaluations": self.evaluations, "warnings": list(self.warnings)}
        return {
            "parameters": {n: e.as_dict() for n, e in self.estimates.items()},
            "stage1": {n: e.as_dict() for n, e in self.stage1.estimates.items()},
            "correlation": self.correlation,
            "levels_used": [u.as_dict() for u in self.levels_used],
            "levels_left_out": [u.as_dict() for u in self.levels_left_out],
            "residual": residual,
            "wall_s": self.wall_s,
        }


# ----------------------------------------------------------------------------- the logs


@dataclass(frozen=True, eq=False)
class LogData:
    """What identification reads from one log: the scene, the force into the beam (N) and the
    gauge strains (m/m) on the DAQ clock, the levels and which of them are usable."""

    name: str
    scene: Scene
    sample_rate: float
    force: np.ndarray
    strains: np.ndarray  # (gauges, samples)
    gauge_names: tuple[str, ...]
    strain_noise: np.ndarray  # (gauges,) m/m
    levels: tuple[LevelUse, ...]  # every level, why set on those left out
    stage2_end: int  # DAQ sample up to which the program is played and fitted
    force_source: str = EXCITER_FORCE  # the channel the force was read from


def _force(log: RunLog) -> tuple[np.ndarray, str]:
    """The force into the beam at the drive (N): the exciter's channel, else the force sensor's
    voltage over its sensitivity; a log with neither raises ``IdentificationError``."""
    scene = log.scene
    if EXCITER_FORCE in log.channels:
        channel = log.channels[EXCITER_FORCE]
        scale = 1.0
    elif FORCE_SENSOR in log.channels and scene is not None and scene.force_sensor is not None:
        channel = log.channels[FORCE_SENSOR]
        scale = 1.0 / scene.force_sensor.sensitivity
    else:
        raise IdentificationError(f"{log.path}: no force channel ({EXCITER_FORCE} or {FORCE_SENSOR}); "
                                  "identification needs the measured force into the beam")
    if channel.first_index != 0:
        raise IdentificationError(f"{log.path}: the force channel starts at sample {channel.first_index}, "
                                  "not at the start of the run")
    return _read_converted(channel, channel.size, lambda v: v * scale), channel.name


READ_PIECE = 1 << 20  # samples a channel is read and converted at a time (``_read_converted``)


def _read_converted(channel, n: int, convert) -> np.ndarray:
    """``convert`` of the channel's samples at DAQ indices 0 .. n, NaN before its first: read
    ``READ_PIECE`` samples at a time, so that only the result is held whole (a channel's
    ``samples`` would keep a second copy, and a whole-record conversion its temporaries)."""
    out = np.full(n, np.nan)
    for k in range(channel.first_index, n, READ_PIECE):
        stop = min(n, k + READ_PIECE)
        out[k:stop] = convert(channel.span(k, stop))
    return out


def _phasor(x: np.ndarray, t: np.ndarray, omega: float) -> complex:
    """X with x ~ Re(X e^{i omega t}) + offset (least squares): s sin + c cos is Re((c - i s) e^{i omega t})."""
    s, c = sine_coefficients(x, t, omega)
    return complex(c, -s)


def read_identification_data(log: RunLog, settle_fraction: float = 0.5) -> LogData:
    """The force, strains and levels of ``log``; levels that cannot be used carry why (escaped,
    chaotic or not period 1, never settled, a gap, a sweep)."""
    scene = log.scene
    if scene is None:
        raise IdentificationError(f"{log.path}: the log records no scene (the beam and chain are unknown)")
    if scene.gauges is None or not log.gauge_channels:
        raise IdentificationError(f"{log.path}: no gauge channel; identification fits the gauges")
    force, force_source = _force(log)
    gauges = gauges_of(log)
    fs = log.channels[gauges.names[0]].sample_rate
    n = min(force.size, *(log.channels[g].first_index + log.channels[g].size for g in gauges.names))
    strains = np.empty((len(gauges.names), n))
    for row, g in enumerate(gauges.names):
        strains[row] = _read_converted(log.channels[g], n, gauges.to_strain)
    force = force[:n]
    spec = scene.gauges
    # white noise at the bridge and the ADC's rounding, in strain (small-signal bridge: eps = 4 v / (GF V_ex))
    volts = math.hypot(spec.noise, spec.adc_step / math.sqrt(12.0))
    noise = np.full(len(gauges.names), 4.0 * volts / (spec.gauge_factor * spec.excitation))
    # period 1 is what is used: periods up to 4 are told apart, longer ones count as not periodic,
    # so the window needs only 2 x 4 drive periods
    options = ReplayOptions(settle_fraction=settle_fraction,
                            classifier=dataclasses.replace(ClassifierOptions(), max_period=CLASSIFIED_PERIOD))
    uses: list[LevelUse] = []
    stage2_end = None
    for level in find_levels(log):
        why = note = ""  # why: left out of both stages; note: why stage 1 does not use it
        lo, hi = level.start, min(level.stop, n)
        F0 = None
        if level.sweep_rate != 0.0:
            why = "a frequency sweep, not a steady level"
        elif hi - lo <= 0:
            why = "no samples: the log ends before this level"
        elif not np.all(np.isfinite(force[lo:hi])) or not np.all(np.isfinite(strains[:, lo:hi])):
            analysis = analyse_level(log, level, gauges, options)
            F0 = analysis.F0
            if analysis.response is not None and analysis.response.kind is ResponseClass.ESCAPED:
                why = "escaped over the saddle: " + analysis.note
            else:
                why = "a gap in the force or a gauge"
            stage2_end = lo if stage2_end is None else stage2_end
        else:
            analysis = analyse_level(log, level, gauges, options)
            F0 = analysis.F0
            response = analysis.response
            if response is None:
                note = f"not analysable: {analysis.note}"
            elif response.kind is ResponseClass.ESCAPED:
                why = "escaped over the saddle: " + analysis.note
            elif response.kind is ResponseClass.CHAOTIC:
                why = "chaotic: neither stage can follow it"
            elif response.kind is ResponseClass.NOT_SETTLED:
                note = ("never settled: the response still drifts at the end of the level (the replay's "
                        "classifier); hold the level longer")
            elif response.period != 1:  # a true subharmonic, or the beat of a transient that has not died
                note = _unsettled(force, strains, lo, hi, fs, level.frequency, settle_fraction, noise) or \
                    (f"period {response.period} by the replay's classifier (a subharmonic, or a transient not yet "
                     "died out): harmonic balance uses settled period-1 levels")
            else:
                note = _unsettled(force, strains, lo, hi, fs, level.frequency, settle_fraction, noise)
            if why and stage2_end is None:
                stage2_end = lo  # the history after an escape or chaos is not reproducible
        uses.append(LevelUse(log.path, level.number, level.frequency, F0, lo, hi, why, note))
    if stage2_end is None:
        stage2_end = n
    # levels after the first escaped / chaotic one are left out of both stages
    uses = [u if u.why or u.start < stage2_end else dataclasses.replace(
        u, why="after a level left out: its history cannot be played again") for u in uses]
    if not np.all(np.isfinite(force[:stage2_end])):
        stage2_end = int(np.argmax(~np.isfinite(force[:stage2_end])))
        uses = [u if u.why or u.stop <= stage2_end else dataclasses.replace(
            u, why="after a gap in the force channel") for u in uses]
    return LogData(log.path, scene, fs, force, strains, gauges.names, noise, tuple(uses), stage2_end, force_source)


def _unsettled(force, strains, lo, hi, fs, frequency, settle_fraction, noise) -> str:
    """Why a level's first harmonic has not settled (empty if it has): the response over force
    phasor of the two halves of the analysis window differs by more than ``SETTLE_TOLERANCE``
    plus five times what the noise allows."""
    a = lo + int(settle_fraction * (hi - lo))
    mid = (a + hi) // 2
    omega = 2.0 * math.pi * frequency
    ratios = []
    for s0, s1 in ((a, mid), (mid, hi)):
        t = np.arange(s0, s1) / fs
        f = _phasor(force[s0:s1], t, omega)
        e = _phasor(strains[:, s0:s1].mean(axis=0), t, omega)
        ratios.append((e / f if f != 0 else 0.0, abs(e)))
    (r0, e0), (r1, _) = ratios
    if e0 == 0.0 or r0 == 0.0:
        return "never settled: no response at the drive frequency"
    allowed = SETTLE_TOLERANCE + 5.0 * float(np.mean(noise)) * math.sqrt(4.0 / max(1, mid - a)) / e0
    change = abs(r1 - r0) / abs(r0)
    if change > allowed:
        return (f"never settled: its response changes by {100 * change:.2g} % between the halves of the "
                f"window (allowed {100 * allowed:.2g} %); hold the level longer")
    return ""


# ----------------------------------------------------------------------------- stage 1


def _level_phasors(data: LogData, use: LevelUse, settle_fraction: float) -> LevelPhasors:
    oscillator, system = plant_model(data.scene.plant, data.scene.gauges)
    a = use.start + int(settle_fraction * (use.stop - use.start))
    omega = 2.0 * math.pi * use.frequency
    periods = math.floor((use.stop - a) * use.frequency / data.sample_rate)
    a = use.stop - int(round(periods * data.sample_rate / use.frequency))
    t = np.arange(a, use.stop) / data.sample_rate
    F0 = _phasor(data.force[a:use.stop], t, omega)
    strains = np.array([_phasor(row[a:use.stop], t, omega) for row in data.strains])
    factors = np.array(system.strain_factors())
    # the modal amplitudes of the scene's modes from the gauges (least squares, minimum norm when
    # there are more modes than gauges): mode 1's is U, so the higher modes' share of the strain
    # (mode 3 adds 9 times mode 1's curvature per metre) does not bias it
    _, _, projection = plant_modal_system(data.scene.plant, data.scene.gauges)
    modal = np.linalg.lstsq(projection.strain_factors.astype(complex), strains, rcond=None)[0]
    amplitude = complex(modal[0])
    return LevelPhasors(use, omega, system.drive_factor * F0, amplitude, strains, factors,
                        oscillator.modal_mass, (a, use.stop))


def _hb_rows(levels: Sequence[LevelPhasors], q: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows of Z(omega) = k + i omega c + beta_1 (i omega)^q + (3/4) gamma_1 |U|^2 in
    (k, c, beta_1, gamma_1), real and imaginary parts, each weighted by |U| (force residuals)."""
    rows, rhs = [], []
    for lv in levels:
        u = abs(lv.amplitude)
        z = lv.force / lv.amplitude + lv.modal_mass * lv.omega**2
        frac = (1j * lv.omega) ** q
        rows.append([u, 0.0, u * frac.real, 0.75 * u**3])
        rhs.append(u * z.real)
        rows.append([0.0, u * lv.omega, u * frac.imag, 0.0])
        rhs.append(u * z.imag)
    return np.array(rows), np.array(rhs)


def _hb_solve(levels, q, fixed_modal: dict[str, float]):
    """(modal coefficients, residual sum of squares, design matrix) at order q; ``fixed_modal``
    holds the coefficients not fitted (k, c, beta_1, gamma_1 by name)."""
    a, b = _hb_rows(levels, q)
    names = ("k", "c", "beta_1", "gamma_1")
    free = [i for i, name in enumerate(names) if name not in fixed_modal]
    for i, name in enumerate(names):
        if name in fixed_modal:
            b = b - a[:, i] * fixed_modal[name]
    coefficients = dict(fixed_modal)
    design = a[:, free]
    norms = np.linalg.norm(design, axis=0)
    norms[norms == 0.0] = 1.0
    sol = np.linalg.lstsq(design / norms, b, rcond=None)[0] / norms  # columns scaled: u^3 is 1e-15 of u
    for i, value in zip(free, sol):
        coefficients[names[i]] = float(value)
    residual = b - a[:, free] @ sol
    return coefficients, float(residual @ residual), a[:, free], [names[i] for i in free]


def _modal_of(system, parameters: LoadParameters) -> dict[str, float]:
    beam = system.beam
    length = beam.length
    out = {}
    if parameters.linear_stiffness is not None:
        out["k"] = (beam.bending_stiffness * math.pi**4 + parameters.linear_stiffness * length**4) / (2 * length**3)
    if parameters.modal_damping is not None:
        out["c"] = parameters.modal_damping
    if parameters.viscous_coefficient is not None:
        out["beta_1"] = parameters.viscous_coefficient * length / 2.0
    if parameters.cubic_stiffness is not None:
        out["gamma_1"] = 3.0 * length * parameters.cubic_stiffness / 8.0
    return out


def harmonic_balance(data: Sequence[LogData], fixed: LoadParameters = LoadParameters(),
                     settle_fraction: float = 0.5) -> Stage1:
    """Stage 1 (module docstring) on the settled period-1 levels of ``data``; ``fixed`` values are held."""
    start = time.perf_counter()
    levels = [_level_phasors(d, u, settle_fraction) for d in data for u in d.levels if u.in_stage1]
    if not levels:
        raise IdentificationError("no settled period-1 level in the logs for harmonic balance (see "
                                  "levels_left_out and each level's stage1_why_not): nothing to start from")
    _, system = plant_model(data[0].scene.plant, data[0].scene.gauges)
    if system.mode != 1:
        raise IdentificationError(f"the scene drives mode {system.mode}: identification uses mode 1")
    fixed_modal = _modal_of(system, fixed)
    free_count = 4 - len(fixed_modal) + (fixed.order is None)
    if 2 * len(levels) < free_count + 1:
        raise IdentificationError(f"{len(levels)} settled period-1 level(s) for {free_count} free parameters: "
                                  "harmonic balance needs more levels (docs/identify.md, designing a sweep)")

    def ssr(q: float) -> float:
        return _hb_solve(levels, q, fixed_modal)[1]

    if fixed.order is not None:
        q = fixed.order
    else:
        grid = np.linspace(ORDER_MIN + 0.01, ORDER_MAX - 0.01, 99)
        values = np.array([ssr(g) for g in grid])
        i = int(np.argmin(values))
        lo, hi = grid[max(0, i - 1)], grid[min(grid.size - 1, i + 1)]
        q = float(optimize.minimize_scalar(ssr, bounds=(lo, hi), method="bounded",
                                           options={"xatol": 1e-7}).x)
    coefficients, rss, design, names = _hb_solve(levels, q, fixed_modal)
    dof = max(1, design.shape[0] - design.shape[1] - (fixed.order is None))
    sigma2 = rss / dof
    try:
        cov = sigma2 * np.linalg.inv(design.T @ design)
    except np.linalg.LinAlgError:
        cov = np.full((len(names), len(names)), np.inf)
    q_interval = (q, q) if fixed.order is not None else _profile_1d(ssr, q, rss + CHI2_95 * sigma2)
    # the linear coefficients' errors at fixed q, and what q's own uncertainty moves them by
    # (the solution's derivative in q times q's standard error, added in quadrature)
    q_err = (q_interval[1] - q_interval[0]) / (2 * Z95)
    shift = {name: 0.0 for name in names}
    if fixed.order is None and q_err > 0.0:
        dq = 1e-6
        up, down = _hb_solve(levels, q + dq, fixed_modal)[0], _hb_solve(levels, q - dq, fixed_modal)[0]
        shift = {name: (up[name] - down[name]) / (2 * dq) * q_err for name in names}
    modal_err = {name: float(math.hypot(math.sqrt(max(cov[i, i], 0.0)), shift[name]))
                 for i, name in enumerate(names)}
    length, beam = system.beam.length, system.beam
    k, c, beta_1, gamma_1 = (coefficients[n] for n in ("k", "c", "beta_1", "gamma_1"))
    values = {"load.linear_stiffness": 2.0 * k / length - beam.bending_stiffness * math.pi**4 / length**4,
              "load.cubic_stiffness": 8.0 * gamma_1 / (3.0 * length),
              "load.order": q,
              "load.viscous_coefficient": 2.0 * beta_1 / length,
              "damping.modal": c}
    factors = {"load.linear_stiffness": ("k", 2.0 / length), "load.cubic_stiffness": ("gamma_1", 8.0 / (3 * length)),
               "load.viscous_coefficient": ("beta_1", 2.0 / length), "damping.modal": ("c", 1.0)}
    estimates = {}
    for name in PARAMETER_NAMES:
        value = values[name]
        is_fixed = getattr(fixed, FIELDS[name]) is not None
        if name == "load.order":
            err = (q_interval[1] - q_interval[0]) / (2 * Z95)
            interval = q_interval
        else:
            modal, scale = factors[name]
            err = 0.0 if is_fixed else modal_err[modal] * scale
            interval = (value - Z95 * err, value + Z95 * err)
        estimates[name] = Estimate(value, float(err), _in_domain(name, interval), not is_fixed)
    _check_order(q, "stage 1 (harmonic balance)")
    a, b = _hb_rows(levels, q)
    z_scale = np.sqrt(np.mean(b**2))
    return Stage1(estimates, {"k": k, "c": c, "beta_1": beta_1, "gamma_1": gamma_1, "q": q}, tuple(levels),
                  float(math.sqrt(rss / len(b)) / z_scale), time.perf_counter() - start)


def _profile_1d(ssr, q: float, level: float) -> tuple[float, float]:
    """Where the profiled sum of squares ``ssr`` rises to ``level`` on either side of q (bisection
    inside (1, 2); the open end when it never does)."""
    out = []
    for end in (ORDER_MIN + ORDER_MARGIN, ORDER_MAX - ORDER_MARGIN):
        if ssr(end) <= level:
            out.append(end)
            continue
        a, b = q, end
        for _ in range(60):
            mid = 0.5 * (a + b)
            if ssr(mid) > level:
                b = mid
            else:
                a = mid
            if abs(b - a) < 1e-9:
                break
        out.append(0.5 * (a + b))
    return (min(out), max(out))


def _check_order(q: float, where: str) -> None:
    if not ORDER_MIN < q < ORDER_MAX:
        raise IdentificationError(f"{where}: the order q = {q:.6g} leaves 1 < q < 2: the data does not "
                                  "fit the fractional model (docs/identify.md, when it fails)")
    if q <= ORDER_MIN + 2 * ORDER_MARGIN or q >= ORDER_MAX - 2 * ORDER_MARGIN:
        raise IdentificationError(f"{where}: the order q = {q:.6g} runs into the end of 1 < q < 2: "
                                  "the data does not fit the fractional model (docs/identify.md, when it fails)")


# ----------------------------------------------------------------------------- stage 2


def simulate_strains(data: LogData, parameters: LoadParameters, stop: int | None = None) -> np.ndarray:
    """(gauges, samples) strain of the scene's native plant with ``parameters`` (SI, all five
    given) fed the recorded force into the beam up to DAQ sample ``stop`` (the rig's beam code:
    ``NativePlant``; NaN after an escape)."""
    stop = data.stage2_end if stop is None else stop
    spec = dataclasses.replace(data.scene.plant, kind=PlantKind.NATIVE, fmu=None, order=None, damping_ratio=None,
                               fractional=None, parameters=parameters)
    plant = NativePlant(spec, data.sample_rate, data.scene.gauges)
    outputs = plant.process(data.force[:stop])
    return np.vstack(outputs.strains)


def _fit_mask(data: LogData) -> np.ndarray:
    """True on the samples the output error fits: every used level, whole."""
    mask = np.zeros(data.stage2_end, dtype=bool)
    for use in data.levels:
        if not use.why:
            mask[use.start:min(use.stop, data.stage2_end)] = True
    return mask


class _Problem:
    """The output-error least squares in scaled variables z: value = start + scale * z, scale =
    |start| (1 where it is 0), so every free parameter moves by order one."""

    def __init__(self, data: Sequence[LogData], start: dict[str, float], free: Sequence[str]) -> None:
        self.data = list(data)
        self.start = dict(start)
        self.free = list(free)
        self.scale = np.array([abs(start[n]) or 1.0 for n in self.free])
        self.masks = [_fit_mask(d) for d in self.data]
        self.measured = [d.strains[:, : d.stage2_end][:, m] for d, m in zip(self.data, self.masks)]
        self.weights = [1.0 / d.strain_noise[:, None] for d in self.data]
        self.evaluations = 0
        self.started = time.perf_counter()

    def values(self, z: np.ndarray) -> dict[str, float]:
        out = dict(self.start)
        for name, s, zi in zip(self.free, self.scale, z):
            out[name] = float(self.start[name] + s * zi)
        return out

    def parameters(self, z: np.ndarray) -> LoadParameters:
        return LoadParameters.from_values(self.values(z))

    def simulate(self, z: np.ndarray) -> list[np.ndarray]:
        self.evaluations += 1
        if self.evaluations > 10 * MAX_EVALUATIONS:
            raise IdentificationError(f"the output-error fit took more than {10 * MAX_EVALUATIONS} simulations")
        if time.perf_counter() - self.started > MAX_FIT_S:
            raise IdentificationError(f"the output-error fit took more than {MAX_FIT_S:g} s ({self.evaluations} "
                                      "simulations): fix the parameters the data cannot tell apart, or shorten the logs")
        parameters = self.parameters(z)
        return [simulate_strains(d, parameters)[:, m] for d, m in zip(self.data, self.masks)]

    def residual(self, z: np.ndarray) -> np.ndarray:
        try:
            simulated = self.simulate(z)
        except ParameterError:  # a trial value outside the model's ranges: a large residual
            return np.concatenate([(w * (10.0 * np.abs(m) + 1.0 / w)).ravel()
                                   for w, m in zip(self.weights, self.measured)])
        parts = []
        for sim, meas, w in zip(simulated, self.measured, self.weights):
            r = np.where(np.isfinite(sim), sim - meas, 10.0 * np.abs(meas) + 1.0 / w)  # escaped: large
            parts.append((w * r).ravel())
        return np.concatenate(parts)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = [], []
        for name, s in zip(self.free, self.scale):
            x0 = self.start[name]
            if name == "load.order":
                lo.append((ORDER_MIN + ORDER_MARGIN - x0) / s)
                hi.append((ORDER_MAX - ORDER_MARGIN - x0) / s)
            elif name == "load.cubic_stiffness":
                lo.append(-np.inf)
                hi.append(np.inf)
            else:  # k_L, beta_0, c >= 0
                lo.append(-x0 / s)
                hi.append(np.inf)
        return np.array(lo), np.array(hi)


def output_error(data: Sequence[LogData], start: LoadParameters, free: Sequence[str],
                 profile_order: bool = True) -> tuple[dict[str, Estimate], dict, np.ndarray, _Problem, dict]:
    """Stage 2: least squares of the gauges over ``free`` from ``start`` (all five values given).
    Returns (estimates, correlation, scaled optimum, problem, profile information)."""
    values = start.values()
    problem = _Problem(data, values, free)
    z0 = np.zeros(len(free))
    if free:
        lo, hi = problem.bounds()
        z0 = np.clip(z0, lo + 1e-9, hi - 1e-9)
        fit = optimize.least_squares(problem.residual, z0, bounds=(lo, hi), method="trf", x_scale=1.0,
                                     diff_step=1e-6, xtol=FIT_TOLERANCE, ftol=FIT_TOLERANCE, gtol=FIT_TOLERANCE,
                                     max_nfev=MAX_EVALUATIONS)
        z, jac, residual = fit.x, fit.jac, fit.fun
    else:
        z, jac, residual = z0, np.zeros((0, 0)), problem.residual(z0)
    n, p = residual.size, len(free)
    rss = float(residual @ residual)
    sigma2 = rss / max(1, n - p)
    best = problem.values(z)
    estimates: dict[str, Estimate] = {}
    correlation: dict[str, dict[str, float]] = {}
    if p:
        try:
            cov_z = sigma2 * np.linalg.pinv(jac.T @ jac)
        except np.linalg.LinAlgError:
            cov_z = np.full((p, p), np.inf)
        cov = cov_z * np.outer(problem.scale, problem.scale)
        err = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(err, err)
        correlation = {a: {b: float(corr[i, j]) for j, b in enumerate(free)} for i, a in enumerate(free)}
    profile = {}
    for name in PARAMETER_NAMES:
        value = best[name]
        if name in free:
            i = free.index(name)
            e = float(err[i])
            interval = (value - Z95 * e, value + Z95 * e)
            at_bound = [f for k, f in enumerate(free) if _at_bound(problem, z, k)]
            if name == "load.order" and profile_order and p > 0 and not at_bound:
                profiled, profile = _profile_order(problem, z, jac, rss, sigma2, i)
                if profiled[0] < value < profiled[1]:  # else the profile failed: keep the Jacobian's
                    interval = profiled
            estimates[name] = Estimate(value, e, _in_domain(name, interval), True)
        else:
            estimates[name] = Estimate(value, 0.0, (value, value), False)
    return estimates, correlation, z, problem, {"rss": rss, "sigma2": sigma2, "n": n, **profile}


def _at_bound(problem: _Problem, z: np.ndarray, k: int) -> bool:
    """Whether free parameter k sits on its bound (within 1e-5 of its scale)."""
    lo, hi = problem.bounds()
    return bool(z[k] - lo[k] < 1e-5 or hi[k] - z[k] < 1e-5)


def _in_domain(name: str, interval: tuple[float, float]) -> tuple[float, float]:
    """An interval cut to the parameter's domain (k_L, beta_0, c >= 0; 1 < q < 2)."""
    low, high = float(interval[0]), float(interval[1])
    if name == "load.order":
        return max(low, ORDER_MIN), min(high, ORDER_MAX)
    if name in ("load.linear_stiffness", "load.viscous_coefficient", "damping.modal"):
        return max(low, 0.0), max(high, 0.0)
    return low, high


def _profile_order(problem: _Problem, z: np.ndarray, jac: np.ndarray, rss: float, sigma2: float, i: int):
    """Profile interval of q: at each trial q the other free parameters move to their
    Gauss-Newton optimum (two simulations: the linear prediction from the Jacobian at the
    optimum, then one correction step on the true residual); the interval ends where the
    sum of squares has risen by chi^2_1(95 %) sigma^2 (secant on the square root, which is
    nearly linear in q)."""
    others = [j for j in range(z.size) if j != i]
    jo, jq = jac[:, others], jac[:, i]
    pinv = np.linalg.pinv(jo) if others else np.zeros((0, jac.shape[0]))
    target = rss + CHI2_95 * sigma2
    lo_b, hi_b = problem.bounds()
    scale = problem.scale[i]

    def profiled(dz: float) -> float:
        trial = z.copy()
        trial[i] = z[i] + dz
        if others:
            trial[others] = z[others] - pinv @ (jq * dz)
        r = problem.residual(trial)
        if others:
            trial[others] = trial[others] - pinv @ r
            r = problem.residual(trial)
        return float(r @ r)

    curvature = float(jq @ jq - jq @ (jo @ (pinv @ jq))) if others else float(jq @ jq)
    step = math.sqrt(CHI2_95 * sigma2 / curvature) if curvature > 0 else 1e-3
    ends = []
    evaluations = 0
    for direction in (-1.0, 1.0):
        limit = (lo_b[i] - z[i]) if direction < 0 else (hi_b[i] - z[i])
        d0, g0 = 0.0, 0.0  # sqrt(rss(d) - rss) rises nearly linearly with |d|
        d1 = direction * min(step, abs(limit))
        g1 = math.sqrt(max(profiled(d1) - rss, 0.0))
        evaluations += 1
        goal = math.sqrt(CHI2_95 * sigma2)
        for _ in range(4):
            if g1 == g0 or abs(g1 - goal) <= 0.02 * goal:
                break
            d2 = d1 + (goal - g1) * (d1 - d0) / (g1 - g0)
            d2 = direction * min(abs(d2), abs(limit) * (1 - 1e-9))
            d0, g0, d1 = d1, g1, d2
            g1 = math.sqrt(max(profiled(d1) - rss, 0.0))
            evaluations += 1
        ends.append(z[i] + d1)
    q_values = sorted(problem.start["load.order"] + scale * e for e in ends)
    return (q_values[0], q_values[1]), {"order_profile_evaluations": evaluations, "order_profile_target": target}


def calibrated_start(data: Sequence[LogData], start: LoadParameters, stage1: Stage1, free: Sequence[str],
                     held: LoadParameters, settle_fraction: float, iterations: int = CALIBRATION_STEPS) -> LoadParameters:
    """Stage 2's start: stage 1 with its own bias taken out. Harmonic balance applied to the plant's
    simulation at p gives HB(sim(p)); where the model fits, p = truth is the solution of
    HB(sim(p)) = HB(measured), which the fixed-point step p <- p + HB(measured) - HB(sim(p)) finds
    in a few simulations (the start-up transients, unsettled levels and harmonics that bias
    harmonic balance bias both sides alike). Each step's output-error cost is computed from the
    same simulation; the cheapest point met is returned (``start`` if none improves on it)."""
    target = stage1.values()
    current = start.values()
    best, best_cost = dict(current), math.inf
    for _ in range(iterations):
        parameters = LoadParameters.from_values(current)
        try:
            simulated = [simulate_strains(d, parameters) for d in data]
        except ParameterError:
            break
        cost = 0.0
        copies = []
        for d, sim in zip(data, simulated):
            mask = _fit_mask(d)
            r = (sim[:, mask] - d.strains[:, : d.stage2_end][:, mask]) / d.strain_noise[:, None]
            cost += float(np.sum(np.where(np.isfinite(r), r, 1e6) ** 2))
            full = np.full(d.strains.shape, np.nan)
            full[:, : sim.shape[1]] = sim
            copies.append(dataclasses.replace(d, strains=full))
        if cost < best_cost:  # the cost need not fall at every step: along a valley it may rise first
            best, best_cost = dict(current), cost
        try:
            again = harmonic_balance(copies, held, settle_fraction).values()
        except (IdentificationError, ParameterError):
            break
        step = {n: target[n] - again[n] for n in free}
        current = dict(current)
        for n in free:
            value = current[n] + step[n]
            if n == "load.order":
                value = min(max(value, ORDER_MIN + 10 * ORDER_MARGIN), ORDER_MAX - 10 * ORDER_MARGIN)
            elif n != "load.cubic_stiffness":
                value = max(value, 0.0)
            current[n] = value
        if max(abs(step[n]) / max(abs(current[n]), 1e-300) for n in free) < 1e-6:
            break
    return LoadParameters.from_values(best)


# ----------------------------------------------------------------------------- the whole


def scene_parameters(scene: Scene) -> LoadParameters:
    """The five values of the beam ``scene`` plays (its scaled keys turned into SI)."""
    oscillator, system = plant_model(scene.plant, scene.gauges)
    return LoadParameters(system.load.linear_stiffness, system.load.cubic_stiffness, oscillator.order,
                          2.0 * oscillator.fractional_coefficient / system.beam.length, oscillator.modal_damping)


def identify(logs: Sequence[RunLog], fixed: LoadParameters = LoadParameters(), free: Sequence[str] | None = None,
             settle_fraction: float = 0.5, stage2: bool = True) -> Identification:
    """Both stages on ``logs`` (docs/identify.md). ``fixed``: values held (``--fix``); ``free``:
    the parameters fitted (None = every one not fixed; the others keep the first log's scene
    values)."""
    start = time.perf_counter()
    data = [read_identification_data(log, settle_fraction) for log in logs]
    names = list(PARAMETER_NAMES) if free is None else list(free)
    for name in names:
        if name not in PARAMETER_NAMES:
            raise ParameterError("--free", name, ", ".join(PARAMETER_NAMES))
    fixed_names = set(fixed.values())
    clash = [n for n in names if n in fixed_names and free is not None]
    if clash:
        raise ParameterError("--free", clash[0], "a parameter not also given to --fix")
    names = [n for n in names if n not in fixed_names]
    # the values neither fitted nor given: the scene's (the recorded plant's load)
    scene_values = scene_parameters(data[0].scene).values()
    held = {n: v for n, v in scene_values.items() if n not in names}
    held.update(fixed.values())
    held_parameters = LoadParameters.from_values(held)
    stage1 = harmonic_balance(data, held_parameters, settle_fraction)
    warnings: list[str] = []
    levels_used = tuple(u for d in data for u in d.levels if not u.why)
    left_out = tuple(u for d in data for u in d.levels if u.why)
    begin2 = time.perf_counter()
    start_values = stage1.values()
    start_values.update(held)
    _check_order(start_values["load.order"], "stage 1 (harmonic balance)")
    for name in ("load.linear_stiffness", "load.viscous_coefficient", "damping.modal"):
        if start_values[name] < 0.0:  # a negative start is outside the model: start from the scene's
            warnings.append(f"stage 1 gave {SYMBOLS[name]} = {start_values[name]:.4g} < 0; stage 2 starts "
                            "from the scene's value")
            start_values[name] = scene_values[name]
    starting = LoadParameters.from_values(start_values)
    if stage2:
        starting = calibrated_start(data, starting, stage1, names, held_parameters, settle_fraction)
        estimates, correlation, z, problem, info = output_error(data, starting, names)
        _check_order(estimates["load.order"].value, "stage 2 (output error)")
        for k, name in enumerate(names):
            if _at_bound(problem, z, k):
                warnings.append(f"{SYMBOLS[name]} ends on its bound ({estimates[name].value:.4g}): this data cannot "
                                f"determine it, and the intervals assume it can; fix it with --fix {name}=VALUE")
        best = problem.parameters(z)
        evaluations = problem.evaluations
    else:
        estimates, correlation, best, evaluations = dict(stage1.estimates), {}, starting, 0
        for n in held:
            estimates[n] = Estimate(held[n], 0.0, (held[n], held[n]), False)
    stage2_wall = time.perf_counter() - begin2
    measured, fitted, residuals, level_fits = {}, {}, [], []
    for d in data:
        mask = _fit_mask(d)
        sim = simulate_strains(d, best)
        for lv in stage1.levels:
            if lv.use.log == d.name:
                a, b = lv.window
                t = np.arange(a, b) / d.sample_rate
                simulated = np.array([_phasor(row[a:b], t, lv.omega) for row in sim])
                level_fits.append(LevelFit(lv.use, lv.omega, lv.force, lv.amplitude, lv.strains, simulated))
        measured[d.name] = d.strains[:, : d.stage2_end][:, mask]
        fitted[d.name] = sim[:, mask]
        for g, name in enumerate(d.gauge_names):
            r = fitted[d.name][g] - measured[d.name][g]
            residuals.append(GaugeResidual(f"{d.name}:{name}" if len(data) > 1 else name,
                                           float(np.sqrt(np.nanmean(r**2))), float(d.strain_noise[g])))
    warnings += _identifiability_warnings(correlation, estimates)
    for r in residuals:
        if r.rms > 2.0 * r.noise and r.noise > 0:
            sensed = [d.name for d in data if d.force_source == FORCE_SENSOR]
            why = (f" (the force is the force sensor's reading in {', '.join(sensed)}: its noise drives the "
                   "simulated gauges, and the intervals leave it out)" if sensed else "")
            warnings.append(f"gauge {r.name}: the residual ({r.rms:.3g}) is {r.rms / r.noise:.3g} times the gauge "
                            "noise: the model does not explain the data to the noise" + why +
                            " (docs/identify.md, when it fails)")
            break
    return Identification(estimates, stage1, correlation, levels_used, left_out, tuple(residuals),
                          tuple(warnings), evaluations, stage2_wall, time.perf_counter() - start,
                          measured, fitted, tuple(level_fits))


ADVICE = {
    frozenset({"damping.modal", "load.viscous_coefficient"}):
        "widen the stepped sine's band (both damp, as omega and omega^q), or fix c with --fix damping.modal=VALUE "
        "(a test in air)",
    frozenset({"damping.modal", "load.order"}):
        "widen the band of the stepped sine, or fix c with --fix damping.modal=VALUE",
    frozenset({"load.order", "load.viscous_coefficient"}):
        "widen the band of the stepped sine (q shows in how beta_0's share of Z grows with omega)",
    frozenset({"load.linear_stiffness", "load.order"}):
        "add stepped-sine levels further below and above the resonance",
    frozenset({"load.linear_stiffness", "load.viscous_coefficient"}):
        "add stepped-sine levels further below and above the resonance",
    frozenset({"load.cubic_stiffness", "load.linear_stiffness"}):
        "add amplitude levels (the cubic shows as the amplitude-dependent shift), or fix k_N",
}


def _identifiability_warnings(correlation: dict[str, dict[str, float]], estimates: dict[str, Estimate]) -> list[str]:
    """A warning for each pair of free parameters correlated by at least ``CORRELATION_WARNING``
    of which one is known to worse than ``LOOSE_RELATIVE`` (a correlation of 0.998 with
    errors of 1e-5 is no problem)."""
    out = []
    names = list(correlation)

    def loose(name: str) -> bool:
        e = estimates[name]
        return not math.isfinite(e.stderr) or e.stderr > LOOSE_RELATIVE * max(abs(e.value), 1e-300)

    for i, a in enumerate(names):
        for b in names[i + 1:]:
            r = correlation[a][b]
            if math.isfinite(r) and abs(r) >= CORRELATION_WARNING and (loose(a) or loose(b)):
                advice = ADVICE.get(frozenset({a, b}), f"fix one of them with --fix {a}=VALUE")
                out.append(f"{SYMBOLS[a]} and {SYMBOLS[b]} cannot be told apart by this data (correlation "
                           f"{r:+.3f}): {advice}")
    return out
