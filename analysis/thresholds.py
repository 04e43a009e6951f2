"""Chaos thresholds per order q, numerical against Melnikov (docs/model.md sections 5-6).

``find_threshold`` raises F1 by continuation in coarse steps from ``start`` (the
run is ramped up from rest) until the beam escapes, then refines the first
bracket (last non-chaotic level, first chaotic one) with fine steps continued
from the last non-chaotic state. The threshold is the first chaotic fine level:
an upper bound, within ``fine_step``, of where chaos sets in along this path.
``threshold_table`` does this for several q in parallel and joins the Melnikov
threshold of ``granbeam.analysis.melnikov`` (the study's figure 6); ``frequency_thresholds``
does it for several drive frequencies at one q, with the Melnikov threshold and the escape
amplitude at each (the study's figure 10). The second half of
the module writes the data of the figures (CSV, JSON) and continues the typical
levels of figure 5; ``granbeam.analysis.figures.route`` draws the figures.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from granbeam.fmu_model.errors import ParameterError, check_positive
from granbeam.fmu_model.parameter_file import LoadParameters
from granbeam.fmu_model.presets import Preset
from granbeam.fmu_model.output_files import replacing, write_text
from granbeam.fmu_model.solver import RunStatus

from .classify import ResponseClass
from .spectra import welch_spectrum
from .sweep import (LevelResult, RampEscape, SweepConfig, SweepMode, SweepResult, build_solver, levels,
                    map_parallel, run_sweep)

STUDY_ORDERS = (1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9)
VALIDATION_RANGE = (0.36, 0.6, 0.002, 0.0002)  # F1 per unit mass around the study's 0.451
PHYSICAL_RANGE = (0.4, 4.0, 1.0 / 25.0, 1.0 / 250.0)  # x the Melnikov F1 (N) at the drive frequency


def search_range(preset: Preset, angular_frequency: float | None = None) -> tuple[float, float, float, float]:
    """The default (start, stop, coarse_step, fine_step) of a threshold search in F1: for the
    validation preset 0.36 .. 0.6 in 0.002, refined in 0.0002 (around the study's 0.451); for a
    physical preset 0.4 .. 4 times its Melnikov F1 (N) at ``angular_frequency`` (rad/s; default
    the preset's), in 1/25 of it, refined in 1/250, each to 2 significant digits."""
    if not preset.physical:
        return VALIDATION_RANGE
    from .melnikov import preset_threshold

    scale = preset_threshold(preset, angular_frequency).modal_force
    return tuple(float(f"{scale * x:.2g}") for x in PHYSICAL_RANGE)


@dataclass(frozen=True)
class ThresholdOptions:
    """How a threshold is searched (F1 in the preset's force unit).

    Coarse continuation from ``start`` in ``coarse_step`` up to ``stop`` (or the
    escape), refined with ``fine_step``; ``template``: the level settings (hold,
    window, Lyapunov, classifier) of both sweeps.
    """

    start: float = 0.36
    stop: float = 0.6
    coarse_step: float = 0.002
    fine_step: float = 0.0002
    template: SweepConfig = field(default_factory=lambda: SweepConfig(values=(0.0,)))

    def __post_init__(self) -> None:
        check_positive("start", self.start)
        if not self.stop > self.start:
            raise ParameterError("stop", self.stop, f"> start = {self.start}")
        check_positive("coarse_step", self.coarse_step)
        check_positive("fine_step", self.fine_step)
        if self.fine_step >= self.coarse_step:
            raise ParameterError("fine_step", self.fine_step, f"< coarse_step = {self.coarse_step}")


@dataclass(frozen=True, eq=False)
class ThresholdResult:
    """Numerical threshold of one order (None if the beam escaped without chaos),
    the bracket refined, the first escape amplitude, the Melnikov threshold (None if
    granbeam.analysis.melnikov is unavailable), and the sweeps."""

    preset: str
    order: float
    angular_frequency: float
    threshold_F1: float | None
    bracket: tuple[float, float] | None
    escape_F1: float | None
    melnikov_F1: float | None
    coarse: SweepResult = field(repr=False)
    note: str = ""
    fine: SweepResult | None = field(repr=False, default=None)

    def all_levels(self) -> list[LevelResult]:
        """Coarse and fine levels together, sorted by F1."""
        items = list(self.coarse.levels) + (list(self.fine.levels) if self.fine else [])
        return sorted(items, key=lambda lv: lv.amplitude)

    def summary(self) -> dict:
        ratio = None
        if self.threshold_F1 is not None and self.melnikov_F1:
            ratio = self.threshold_F1 / self.melnikov_F1
        return {"preset": self.preset, "q": self.order, "omega": self.angular_frequency,
                "threshold_F1": self.threshold_F1,
                "bracket": list(self.bracket) if self.bracket else None,
                "escape_F1": self.escape_F1, "melnikov_F1": self.melnikov_F1,
                "ratio_numerical_to_melnikov": ratio, "note": self.note}


def melnikov_threshold(config: SweepConfig) -> float | None:
    """F1 of the Melnikov criterion (granbeam.analysis.melnikov) for the sweep's preset, order and
    drive frequency; None if the module or its applicability is missing."""
    try:
        from .melnikov import preset_threshold
    except ImportError:
        return None
    preset = config.build_preset()
    omega = config.drive(config.values[0]).angular_frequency
    try:
        return float(preset_threshold(preset, omega).modal_force)
    except ParameterError:
        return None


def find_threshold(preset: str, order: float, options: ThresholdOptions = ThresholdOptions(),
                   omega: float | None = None, progress: bool = False) -> ThresholdResult:
    """Coarse continuation sweep then refinement of the first chaotic bracket
    (``progress``: tqdm bars for both sweeps)."""
    config = replace(options.template, preset=preset, order=order, fixed=omega,
                     mode=SweepMode.CONTINUATION,
                     values=levels(options.start, options.stop, options.coarse_step))
    try:
        coarse = run_sweep(config, progress=progress or None)
    except RampEscape as error:
        w = config.drive(config.values[0]).angular_frequency
        where = f"f = {w / (2.0 * math.pi):.6g} Hz" if config.build_preset().physical else f"omega = {w:.6g}"
        raise ParameterError("start", options.start, f"a first level the drive reaches in the well at {where} "
                             f"(the ramp up to it escaped at F1 = {error.escaped_at:g}); give a lower start, or "
                             "a drive frequency nearer the resonance") from None
    fine = None
    bracket = None
    threshold = coarse.chaos_threshold
    found = coarse.levels
    target = next((i for i, lv in enumerate(found) if lv.response.kind is ResponseClass.CHAOTIC), None)
    if target is None:  # a chaos window may hide between the last bounded level and the stop
        target = next((i for i, lv in enumerate(found) if lv.state is None), None)
    if target is not None and target > 0:
        below = found[target - 1]
        hi = found[target].amplitude
        bracket = (below.amplitude, hi)
        count = max(1, round((hi - below.amplitude) / options.fine_step) - 1)
        values = tuple(round(below.amplitude + k * options.fine_step, 12) for k in range(1, count + 1))
        if values:
            fine = run_sweep(replace(config, values=values), start=below.state, progress=progress or None)
            first = fine.chaos_threshold
            if first is not None:
                threshold = first
            elif found[target].response.kind is not ResponseClass.CHAOTIC:
                threshold = None
    stopped = (fine.stopped if fine is not None and fine.stopped is not None else coarse.stopped)
    message = "" if stopped is None or stopped.status is RunStatus.ESCAPED else stopped.message
    escape = coarse.escape_value
    if fine is not None and fine.escape_value is not None:
        escape = min(escape, fine.escape_value) if escape is not None else fine.escape_value
    return ThresholdResult(preset=preset, order=float(order),
                           angular_frequency=config.drive(config.values[0]).angular_frequency,
                           threshold_F1=threshold, bracket=bracket, escape_F1=escape,
                           melnikov_F1=melnikov_threshold(config), coarse=coarse, fine=fine,
                           note=message)


def _threshold_task(args) -> ThresholdResult:
    preset, order, options, omega = args
    return find_threshold(preset, order, options, omega)


def threshold_table(preset: str = "validation", orders: Sequence[float] = STUDY_ORDERS,
                    options: ThresholdOptions | Sequence[ThresholdOptions] = ThresholdOptions(),
                    omega: float | None = None, workers: int | None = None, scheduler: str | None = None,
                    progress: bool = False) -> list[ThresholdResult]:
    """``find_threshold`` for each order q, in parallel (local processes or Dask); ``options``
    one for every order, or one per order (a physical preset's range follows each order's
    Melnikov threshold)."""
    per_order = [options] * len(orders) if isinstance(options, ThresholdOptions) else list(options)
    if len(per_order) != len(orders):
        raise ParameterError("options", len(per_order), f"one ThresholdOptions or {len(orders)}, one per order")
    tasks = [(preset, float(q), o, omega) for q, o in zip(orders, per_order)]
    return map_parallel(_threshold_task, tasks, workers, scheduler, progress, "thresholds")


# ----------------------------------------------------------------------------- against frequency


@dataclass(frozen=True, eq=False)
class FrequencyThresholds:
    """The chaos threshold against the drive frequency at one order q (the study's figure 10).

    ``results[i]``: ``find_threshold`` at ``angular_frequencies[i]`` (rad/s; dimensionless for
    the validation preset), the numerical first-chaos threshold and the escape amplitude in F1;
    ``melnikov[i]``: the Melnikov threshold there (``granbeam.analysis.melnikov.chaos_threshold``,
    docs/model.md section 5). ``drive_factor`` F1 / F0 of a physical preset (None for the
    validation preset, which has no point force), so F0 = F1 / drive_factor (N).
    """

    preset: str
    order: float
    angular_frequencies: tuple[float, ...]
    results: tuple[ThresholdResult, ...]
    melnikov: tuple[object, ...]  # granbeam.analysis.melnikov.ChaosThreshold, one per frequency
    drive_factor: float | None = None
    load: LoadParameters | None = None

    def __post_init__(self) -> None:
        count = len(self.angular_frequencies)
        if not count or len(self.results) != count or len(self.melnikov) != count:
            raise ParameterError("results", len(self.results),
                                 f"one result and one Melnikov threshold per frequency ({count})")

    @property
    def physical(self) -> bool:
        return self.drive_factor is not None

    @property
    def frequencies(self) -> tuple[float, ...]:
        """f = omega / (2 pi): Hz for a physical preset, cycles per time unit otherwise."""
        return tuple(w / (2.0 * math.pi) for w in self.angular_frequencies)

    def point_force(self, f1: float | None) -> float | None:
        """F0 (N) of a modal force F1 (N); F1 itself for the validation preset; None stays None."""
        if f1 is None:
            return None
        return f1 / abs(self.drive_factor) if self.physical else f1

    def rows(self) -> list[dict]:
        """One plain dict per frequency: ``frequency``, ``omega``, ``threshold_F1``, ``melnikov_F1``,
        ``escape_F1`` (and the same as ``*_F0`` in N for a physical preset), ``bracket``, ``note``."""
        rows = []
        for f, w, r, m in zip(self.frequencies, self.angular_frequencies, self.results, self.melnikov):
            row = {"frequency": f, "omega": w, "threshold_F1": r.threshold_F1,
                   "melnikov_F1": float(m.modal_force), "escape_F1": r.escape_F1,
                   "bracket": list(r.bracket) if r.bracket else None, "note": r.note}
            if self.physical:
                row.update(threshold_F0=self.point_force(r.threshold_F1), melnikov_F0=m.drive_force,
                           escape_F0=self.point_force(r.escape_F1))
            rows.append(row)
        return rows


def frequency_thresholds(preset: str, angular_frequencies: Sequence[float],
                         options: ThresholdOptions | Sequence[ThresholdOptions] | None = None,
                         order: float | None = None, load: LoadParameters | None = None,
                         workers: int | None = None, scheduler: str | None = None,
                         progress: bool = False) -> FrequencyThresholds:
    """The numerical first-chaos threshold, the Melnikov threshold and the escape amplitude at
    each drive frequency (rad/s), at one order (the study's figure 10).

    Each frequency is ``find_threshold(preset, order, options_i, omega_i)``, so a point equals
    ``granbeam threshold --omega omega_i`` with the same settings; the frequencies run in
    parallel on ``workers`` local processes or on the Dask cluster at ``scheduler``.
    ``options``: one ``ThresholdOptions`` for every frequency, one per frequency, or None for
    ``search_range`` at each frequency with the default level settings; ``order``: q (default
    the preset's, after ``load``); ``load``: a bead load and damping for a physical preset
    (``--parameters``), placed in each options' template.
    """
    omegas = tuple(check_positive("omega", float(w)) for w in angular_frequencies)
    if not omegas:
        raise ParameterError("angular_frequencies", (), "at least one drive frequency")
    if options is None:
        template = SweepConfig(preset=preset, order=order, values=(0.0,), load=load)
        model = template.build_preset()
        per_frequency = []
        for w in omegas:
            start, stop, coarse, fine = search_range(model, w)
            per_frequency.append(ThresholdOptions(start=start, stop=stop, coarse_step=coarse,
                                                  fine_step=fine, template=template))
    elif isinstance(options, ThresholdOptions):
        per_frequency = [options] * len(omegas)
    else:
        per_frequency = list(options)
        if len(per_frequency) != len(omegas):
            raise ParameterError("options", len(per_frequency), f"one ThresholdOptions per frequency ({len(omegas)})")
    if load is not None:
        per_frequency = [replace(o, template=replace(o.template, load=load)) for o in per_frequency]
    model = replace(per_frequency[0].template, preset=preset, order=order).build_preset()
    q = float(model.oscillator.order)
    tasks = [(preset, q, o, w) for o, w in zip(per_frequency, omegas)]
    results = map_parallel(_threshold_task, tasks, workers, scheduler, progress, "frequencies")
    from .melnikov import preset_threshold

    factor = model.beam_system.drive_factor if model.physical else None
    return FrequencyThresholds(preset=preset, order=q, angular_frequencies=omegas, results=tuple(results),
                               melnikov=tuple(preset_threshold(model, w) for w in omegas),
                               drive_factor=factor, load=per_frequency[0].template.load)


@dataclass(frozen=True)
class MeasuredThreshold:
    """A measured chaos threshold: drive frequency ``frequency`` (Hz), point force ``force`` F0
    (N) at the first chaotic level, and a ``label`` for the legend (e.g. the bead depth)."""

    frequency: float
    force: float
    label: str = "measured"

    def __post_init__(self) -> None:
        check_positive("f", self.frequency)
        if not (math.isfinite(self.force) and self.force >= 0.0):
            raise ParameterError("F0", self.force, "a finite force >= 0 N")


MAX_MEASURED_ROWS = 10_000


def read_measured_thresholds(path: str | Path) -> tuple[MeasuredThreshold, ...]:
    """Measured thresholds from a CSV with a header row naming columns ``f`` (Hz) and ``F0``
    (N), and optionally ``label``; a bad file raises ``ParameterError`` naming the file, the row
    (1 = the header) and the column."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as error:
        raise ParameterError(str(path), "(unreadable)", f"a UTF-8 CSV file ({error})") from None
    try:
        rows = list(csv.reader(text.splitlines()))
    except csv.Error as error:  # a cell past the csv module's field limit
        raise ParameterError(str(path), "(not CSV)", f"a CSV file of columns f, F0[, label] ({error})") from None
    rows = [(i + 1, r) for i, r in enumerate(rows) if any(cell.strip() for cell in r)]
    if not rows:
        raise ParameterError(f"{path}: row 1", "(empty)", "a header row with columns f, F0[, label]")
    header_row, header = rows[0]
    names = [cell.strip() for cell in header]
    for needed in ("f", "F0"):
        if needed not in names:
            raise ParameterError(f"{path}: row {header_row}", ",".join(names),
                                 f"a header row naming column {needed} (columns f, F0[, label])")
    if len(rows) - 1 > MAX_MEASURED_ROWS:
        raise ParameterError(str(path), len(rows) - 1, f"at most {MAX_MEASURED_ROWS} rows")
    index = {name: names.index(name) for name in ("f", "F0", "label") if name in names}
    measured = []
    for number, row in rows[1:]:
        values = {}
        for name in ("f", "F0"):
            cell = row[index[name]].strip() if index[name] < len(row) else ""
            try:
                values[name] = float(cell)
            except ValueError:
                raise ParameterError(f"{path}: row {number}, column {name}", cell or "(empty)",
                                     "a number" + (" in Hz" if name == "f" else " in N")) from None
        label = row[index["label"]].strip() if "label" in index and index["label"] < len(row) else ""
        try:
            measured.append(MeasuredThreshold(values["f"], values["F0"], label or "measured"))
        except ParameterError as error:
            raise ParameterError(f"{path}: row {number}, column {error.name}", error.value,
                                 error.allowed) from None
    if not measured:
        raise ParameterError(str(path), "(no rows)", "at least one row of f, F0 under the header")
    return tuple(measured)


def write_frequency_table(band: FrequencyThresholds, directory: Path) -> tuple[Path, Path]:
    """frequency_thresholds.csv and .json (figure 10 data) in ``directory``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    rows = band.rows()
    columns = ["frequency", "omega", "threshold_F1", "melnikov_F1", "escape_F1"]
    if band.physical:
        columns += ["threshold_F0", "melnikov_F0", "escape_F0"]
    csv_path = directory / "frequency_thresholds.csv"
    with replacing(csv_path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in rows:
            writer.writerow(["" if row[c] is None else repr(float(row[c])) for c in columns])
    units = ({"frequency": "Hz", "omega": "rad/s", "F1": "N (modal force)", "F0": "N (at the drive point)"}
             if band.physical else {"frequency": "cycles per time unit", "omega": "1/time unit",
                                    "F1": "per unit mass"})
    data = {"preset": band.preset, "q": band.order, "units": units,
            "parameters": band.load.values() if band.load is not None else None, "rows": rows}
    return csv_path, write_json(data, directory / "frequency_thresholds.json")


# ----------------------------------------------------------------------------- figures and data


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(type(value))


def write_json(data, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(data, indent=2, default=_json_default))
    return path


def write_table(results: Sequence[ThresholdResult], directory: Path) -> tuple[Path, Path]:
    """thresholds.csv and thresholds.json (figure 6 data)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    rows = [r.summary() for r in results]
    csv_path = directory / "thresholds.csv"
    with replacing(csv_path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["q", "omega", "threshold_F1", "bracket_low", "bracket_high", "escape_F1",
                         "melnikov_F1", "ratio_numerical_to_melnikov"])
        for row in rows:
            low, high = row["bracket"] or (None, None)
            writer.writerow([row["q"], row["omega"], row["threshold_F1"], low, high, row["escape_F1"],
                             row["melnikov_F1"], row["ratio_numerical_to_melnikov"]])
    return csv_path, write_json({"thresholds": rows}, directory / "thresholds.json")


def write_bifurcation_csv(levels_: Sequence[LevelResult], path: Path) -> Path:
    """One row per Poincare point: F1, omega, x, v, class label, Lyapunov exponent."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["F1", "omega", "section_x", "section_v", "label", "lyapunov", "symmetric"])
        for lv in levels_:
            r = lv.response
            le = "" if r.lyapunov is None else repr(r.lyapunov)
            if lv.section.size == 0:
                writer.writerow([lv.drive.amplitude, lv.drive.angular_frequency, "", "", r.label, le, ""])
            for x, v in lv.section:
                writer.writerow([lv.drive.amplitude, lv.drive.angular_frequency, repr(float(x)),
                                 repr(float(v)), r.label, le, r.symmetric])
    return path


TYPICAL = ("P1", "P2", "P4", "P8", "chaos")


def typical_levels(levels_: Sequence[LevelResult], labels: Sequence[str] = TYPICAL) -> dict[str, LevelResult]:
    """A representative level of each label that ended in the well: the middle one (by F1)
    of the first run of that label for a period-n, the first one for chaos (at the threshold)."""
    ordered = [lv for lv in sorted(levels_, key=lambda lv: lv.amplitude) if lv.state is not None]
    chosen = {}
    for label in labels:
        run = []
        for lv in ordered:
            if lv.response.label == label:
                run.append(lv)
            elif run:
                break
        if run:
            chosen[label] = run[0] if label == "chaos" else run[len(run) // 2]
    return chosen


@dataclass(frozen=True, eq=False)
class TypicalResponse:
    """A level continued ``periods`` forcing periods from its end state (figure 5): ``x``, ``v``
    (preset units) at ``samples_per_period`` points a period, their Welch ``spectrum`` (frequency
    in cycles per time unit), the drive frequency ``f_drive`` (same unit) and the ``rate`` of the
    samples (per time unit)."""

    label: str
    level: LevelResult
    x: np.ndarray
    v: np.ndarray
    spectrum: object
    f_drive: float
    rate: float = 0.0

    def as_dict(self) -> dict:
        lv = self.level
        return {"F1": lv.drive.amplitude, "lyapunov": lv.response.lyapunov,
                "symmetric": lv.response.symmetric,
                "frequency_over_drive": (self.spectrum.frequency / self.f_drive).tolist(),
                "psd": self.spectrum.power.tolist()}


def typical_responses(chosen: dict[str, LevelResult], config: SweepConfig, periods: int = 256,
                      samples_per_period: int = 64) -> list[TypicalResponse]:
    """Each chosen level continued ``periods`` forcing periods from the state at its end, with
    the Welch spectrum of the displacement (4 segments of ``periods``/2.5 periods), in the order
    given."""
    if not chosen:
        raise ParameterError("levels", 0, "at least one level of P1, P2, P4, P8 or chaos")
    solver = build_solver(config)
    out = []
    for label, lv in chosen.items():
        drive = lv.drive
        period = 2.0 * math.pi / drive.angular_frequency
        steps = round(period / solver.options.step)
        every = max(1, steps // samples_per_period)
        traj = solver.run(lv.state, periods * period, drive=drive, record_every=every)
        x, v = traj.displacement, traj.velocity
        rate = samples_per_period / period if steps % samples_per_period == 0 else 1.0 / (every * solver.options.step)
        out.append(TypicalResponse(label=label, level=lv, x=x, v=v,
                                   spectrum=welch_spectrum(x, rate, segments=4), f_drive=1.0 / period,
                                   rate=rate))
    return out
