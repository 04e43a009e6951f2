"""``granbeam reproduce``: every figure of the study the project can make, with its caption, and one
table of the study's numbers against the project's, as a report page (Markdown and PNGs).

Nothing is computed here: the sweeps, thresholds, Melnikov maps, the rig run and its replay are
those of ``granbeam.analysis.sweep``, ``.thresholds``, ``.melnikov``, ``granbeam.shaker_bridge.rig`` and
``.replay``, drawn by ``granbeam.analysis.figures``. ``StudyRun`` computes each shared result once,
when a figure or the table first asks for it. The figures are a table (``FIGURES``) of entries
(number, caption, function drawing it): one more entry adds a figure. The reference numbers and
their sources are ``granbeam.analysis.study_reference``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.presets import get_preset

from . import study_reference as ref
from .sweep import SweepConfig, SweepResult, levels, run_sweep
from .thresholds import STUDY_ORDERS, ThresholdOptions, ThresholdResult, threshold_table

QUICK_ORDERS = (1.1, 1.5, 1.9)  # the ends and the middle of the study's q = 1.1 .. 1.9


@dataclass(frozen=True)
class ReproduceOptions:
    """How much to compute. ``quick``: three orders (``QUICK_ORDERS``) on a coarser F1 grid,
    coarser Melnikov maps and experiment levels (under 2 minutes on 2 cores); else every order of
    the study on the ``granbeam threshold`` defaults. ``workers``: processes of the threshold
    table (default all cores). F1 in the validation preset's units (per unit mass)."""

    quick: bool = False
    workers: int | None = None

    def __post_init__(self) -> None:
        if self.workers is not None and (not isinstance(self.workers, int) or self.workers < 1):
            raise ParameterError("workers", self.workers, "an integer >= 1")

    @property
    def orders(self) -> tuple[float, ...]:
        return QUICK_ORDERS if self.quick else STUDY_ORDERS

    @property
    def thresholds(self) -> ThresholdOptions:
        """The ``granbeam threshold`` defaults; quick: 0.40 .. 0.47 in 0.005, refined in 0.0005."""
        if self.quick:
            return ThresholdOptions(start=0.40, stop=0.47, coarse_step=0.005, fine_step=0.0005)
        return ThresholdOptions()

    @property
    def map_points(self) -> tuple[int, int]:
        """(parameter values, frequencies) of each Melnikov map (``granbeam melnikov-map`` defaults)."""
        return (31, 41) if self.quick else (121, 161)

    @property
    def band(self) -> tuple[float, ...]:
        """Figure 10: drive frequencies (Hz) of the rig's threshold band; quick: three."""
        return (320.0, 350.0, 380.0) if self.quick else tuple(300.0 + 10.0 * k for k in range(11))

    @property
    def experiment_step(self) -> float:
        """F0 step (N) of the experiment's continuation above the study's levels, up to escape."""
        return 1.0 if self.quick else 0.5


EXPERIMENT_STOP = 40.0  # N: above the escape of the identified load (about 31 N at 350 Hz)


class StudyRun:
    """The results the figures and the table share, each computed on first use."""

    def __init__(self, options: ReproduceOptions, out: Path, progress: bool = False):
        self.options = options
        self.out = Path(out)
        self.progress = progress

    @cached_property
    def thresholds(self) -> list[ThresholdResult]:
        """Figure 6: the numerical threshold per order by continuation and refinement."""
        return threshold_table("validation", self.options.orders, self.options.thresholds,
                               workers=self.options.workers, progress=self.progress)

    @property
    def first_order(self) -> ThresholdResult:
        """The threshold search at q = 1.1 (figures 4 and 5)."""
        return next(r for r in self.thresholds if abs(r.order - ref.ROUTE_ORDER) < 1e-9)

    @cached_property
    def route(self) -> SweepResult:
        """The continuation through the route's reference levels at q = 1.1."""
        return run_sweep(SweepConfig(order=ref.ROUTE_ORDER, values=tuple(lv.force for lv in ref.ROUTE_LEVELS)))

    @cached_property
    def experiment(self) -> SweepResult:
        """The identified load at 350 Hz, continued through the study's levels, then up to escape."""
        preset = get_preset("experiment-h45")
        study = tuple(lv.force for lv in ref.EXPERIMENT_LEVELS)
        above = levels(study[-1] + self.options.experiment_step, EXPERIMENT_STOP, self.options.experiment_step)
        omega = 2.0 * math.pi * ref.EXPERIMENT_FREQUENCY
        factor = preset.beam_system.drive_factor  # the levels are F0; the sweep's are F1 = F0 factor
        return run_sweep(SweepConfig(preset="experiment-h45", fixed=omega,
                                     values=tuple(round(f * factor, 12) for f in study + above)))

    @cached_property
    def frequency_band(self):
        """Figure 10: the threshold search of ``granbeam threshold --frequencies`` over ``band`` with
        the identified load (each frequency's default search range)."""
        from .thresholds import frequency_thresholds

        return frequency_thresholds("experiment-h45", [2.0 * math.pi * f for f in self.options.band],
                                    workers=self.options.workers, progress=self.progress)

    @cached_property
    def maps(self):
        """Figure 9: the Melnikov maps of the rig's preset over four planes."""
        import numpy as np

        from .melnikov import FREQUENCY_BAND, preset_maps

        count, nf = self.options.map_points
        return preset_maps(get_preset("experiment-h45"), frequencies=np.linspace(*FREQUENCY_BAND, nf), count=count)

    @cached_property
    def rig(self):
        """The default scene run on the virtual rig (recorded into the report's folder), replayed."""
        from granbeam.shaker_bridge.recorder import RecorderOptions
        from granbeam.shaker_bridge.rig import RunOptions, run_scene
        from granbeam.shaker_bridge.scene import default_scene

        from .replay import analyse_run, read_log

        path = self.out / "study-rig.mcap"
        run_scene(default_scene(), path, RunOptions(recorder=RecorderOptions(replace=True)))
        return analyse_run(read_log(path))


# ----------------------------------------------------------------------------- the figures


@dataclass(frozen=True)
class FigureEntry:
    """One of the study's figures: its ``number``, a ``caption`` saying what to look at, and
    ``draw(run, out)`` writing its PNG file(s) into ``out`` and returning their paths."""

    number: int
    caption: str
    draw: Callable[[StudyRun, Path], Sequence[Path]]


def _fig2(run: StudyRun, out: Path) -> list[Path]:
    from .figures.melnikov_figures import plot_phase_portrait

    return [plot_phase_portrait(get_preset("experiment-h45"), out / "fig2_phase_portrait.png")]


def _fig3(run: StudyRun, out: Path) -> list[Path]:
    from .figures.route import plot_bifurcation_stack

    return [plot_bifurcation_stack(run.thresholds, out / "fig3_bifurcation.png")]


def _fig4(run: StudyRun, out: Path) -> list[Path]:
    from .figures.route import plot_bifurcation

    r = run.first_order
    return [plot_bifurcation(r.all_levels(), r.coarse.config, out / "fig4_bifurcation_q1_1.png",
                             threshold=r.threshold_F1, melnikov=r.melnikov_F1,
                             reference=ref.ROUTE_THRESHOLD.value)]


def _fig5(run: StudyRun, out: Path) -> list[Path]:
    from .figures.route import plot_typical, select_levels
    from .thresholds import typical_responses

    r = run.first_order
    chosen = select_levels(r.all_levels())
    if not chosen:
        return []
    return [plot_typical(typical_responses(chosen, r.coarse.config), r.coarse.config, out / "fig5_typical.png")]


def _fig6(run: StudyRun, out: Path) -> list[Path]:
    from .figures.route import plot_thresholds

    return [plot_thresholds(run.thresholds, out / "fig6_thresholds.png")]


def _fig8(run: StudyRun, out: Path) -> list[Path]:
    from .figures.replay import level_figure, overview_figure

    result = run.rig
    paths = [overview_figure(result, out / "fig8_levels.png")]
    for item in result.levels:
        if item.spectrum is not None:
            paths.append(level_figure(result, item, out / f"fig8_level_{item.level.number:02d}.png"))
    return paths


def _fig9(run: StudyRun, out: Path) -> list[Path]:
    from .figures.melnikov_figures import plot_threshold_maps

    preset = get_preset("experiment-h45")
    return [plot_threshold_maps(run.maps, out / "fig9_melnikov_maps.png",
                                f"{preset.name}: Melnikov threshold F0 over four planes "
                                f"(q = {preset.oscillator.order:g})")]


def _fig10(run: StudyRun, out: Path) -> list[Path]:
    from .figures.frequency_band import plot_frequency_thresholds
    from .thresholds import MeasuredThreshold

    measured = [MeasuredThreshold(ref.EXPERIMENT_FREQUENCY, ref.EXPERIMENT_LEVELS[-1].force, "study, H = 45 mm")]
    return [plot_frequency_thresholds(run.frequency_band, out / "fig10_thresholds.png", measured,
                                      "experiment-h45: chaos threshold F0 against the drive frequency")]


FIGURES: tuple[FigureEntry, ...] = (
    FigureEntry(2, "The unperturbed oscillator of the rig's first mode (H = 45 mm): energy levels, the "
                "centre, the two saddles and the heteroclinic orbits joining them, along which the "
                "Melnikov function is integrated (docs/model.md section 5).", _fig2),
    FigureEntry(3, "Bifurcation diagrams of the validation preset (omega = 0.8), one panel per order q: "
                "the Poincare displacement against F1 by continuation, each panel on its own F1 range; "
                "red points chaotic, dashed the numerical threshold, dotted (or an arrow with its value "
                "when off the panel) the Melnikov threshold.", _fig3),
    FigureEntry(4, "The route at q = 1.1 with the largest Lyapunov exponent underneath: symmetric P1, "
                "symmetry breaking, period doubling into chaos; the exponent turns clearly positive at "
                "the first chaotic level (dashed), near the study's 0.451 (dash-dot).", _fig4),
    FigureEntry(5, "Typical responses at q = 1.1 (P1, P2, P4, P8, chaos as found): time history, phase "
                "portrait with the Poincare points and the spectrum in multiples of the drive frequency; "
                "subharmonics appear at each doubling, a broadband floor in chaos.", _fig5),
    FigureEntry(6, "Chaos threshold against q: numerical (first chaotic level) above the Melnikov "
                "criterion at every order, as the study finds; the escape amplitude above both.", _fig6),
    FigureEntry(8, "The experiment on the virtual rig (the default scene, 260 Hz, where the model's route "
                "lies below escape): the three gauges per level, spectrum, phase portrait and Poincare "
                "section of the centre gauge; the gauges stay in phase when chaotic, as in the study.", _fig8),
    FigureEntry(9, "Melnikov threshold F0 (N) of the rig over the drive frequency and one parameter of the "
                "granular load at a time (q, beta_0, k_L, k_N), the identified load marked.", _fig9),
    FigureEntry(10, "Chaos threshold F0 against the drive frequency with the load identified at H = 45 mm: "
                "the Melnikov threshold rises with the frequency, as the study's measured thresholds do; "
                "the model finds no chaos before escape at these frequencies (circles: the escape "
                "amplitude, about 2.6 times the Melnikov value), while the study measured chaos at "
                "9.5 N at 350 Hz (docs/model.md section 10 says why they differ).", _fig10),
)


# ----------------------------------------------------------------------------- the table


@dataclass(frozen=True)
class Row:
    """One line of the comparison: the study's (or reference) value, the project's, whether they
    agree (None: nothing to agree on, a model result the study has no number for)."""

    group: str
    quantity: str
    study: str
    project: str
    agrees: bool | None
    source: str
    value: float | None = None  # the project's number, when the row has one

    def as_dict(self) -> dict:
        return {"group": self.group, "quantity": self.quantity, "study": self.study, "project": self.project,
                "agrees": self.agrees, "source": self.source, "value": self.value}


def _label(level) -> str:
    r = level.response
    if r.label.startswith("P") and r.symmetric is not None:
        return f"{r.label} {'symmetric' if r.symmetric else 'asymmetric'}"
    return r.label


def _level_text(lv: ref.LevelReference) -> str:
    if lv.symmetric is None:
        return lv.label
    return f"{lv.label} {'symmetric' if lv.symmetric else 'asymmetric'}"


def comparison(run: StudyRun) -> list[Row]:
    """The study's numbers against the project's: the route at q = 1.1, the Melnikov thresholds
    and numerical thresholds of figure 6, the experiment's levels at 350 Hz, the rig's route."""
    rows: list[Row] = []
    for lv, got in zip(ref.ROUTE_LEVELS, run.route.levels):
        same = got.response.label == lv.label and (lv.symmetric is None or got.response.symmetric == lv.symmetric)
        rows.append(Row("route at q = 1.1", f"class at F1 = {lv.force:g}", _level_text(lv), _label(got), same,
                        ref.ROUTE_SOURCE))
    first = run.first_order
    t = ref.ROUTE_THRESHOLD
    rows.append(Row("route at q = 1.1", t.name, f"about {t.value:g} ({t.low:g} .. {t.high:g})",
                    _num(first.threshold_F1), t.holds(first.threshold_F1), t.source, first.threshold_F1))
    for r in run.thresholds:
        m = ref.melnikov_reference(r.order)
        rows.append(Row("figure 6", m.name, f"{m.value:.6f}", _num(r.melnikov_F1, ".6f"), m.holds(r.melnikov_F1),
                        m.source, r.melnikov_F1))
    for r in run.thresholds:
        below = r.threshold_F1 is not None and r.melnikov_F1 is not None and r.melnikov_F1 < r.threshold_F1
        ratio = "" if not below else f" (ratio {r.threshold_F1 / r.melnikov_F1:.3f})"
        rows.append(Row("figure 6", f"numerical threshold F1 at q = {r.order:g}", "above the Melnikov threshold",
                        f"{_num(r.threshold_F1)}{ratio}", below, ref.MELNIKOV_BELOW, r.threshold_F1))
    preset = get_preset("experiment-h45")
    from .melnikov import preset_threshold

    melnikov = preset_threshold(preset, 2.0 * math.pi * ref.EXPERIMENT_FREQUENCY).drive_force
    e = ref.EXPERIMENT_MELNIKOV
    rows.append(Row("experiment, H = 45 mm", e.name, f"{e.value:g} N", f"{melnikov:.4f} N", e.holds(melnikov),
                    e.source, melnikov))
    experiment = run.experiment
    factor = preset.beam_system.drive_factor
    for lv, got in zip(ref.EXPERIMENT_LEVELS, experiment.levels):
        rows.append(Row("experiment, H = 45 mm", f"class at F0 = {lv.force:g} N", f"{lv.label} (measured)",
                        f"{_label(got)} (model)", got.response.label == lv.label, ref.EXPERIMENT_SOURCE))
    chaos = experiment.chaos_threshold
    escape = experiment.escape_value
    x = ref.EXPERIMENT_ESCAPE
    escape_f0 = None if escape is None else escape / factor
    rows.append(Row("experiment, H = 45 mm", "model: first chaotic level at 350 Hz", "chaos at 9.5 N (measured)",
                    "none before escape" if chaos is None else f"{chaos / factor:.4g} N", chaos is not None,
                    "granbeam.analysis.sweep continuation of the experiment-h45 preset; why they differ: "
                    "docs/model.md section 10", None if chaos is None else chaos / factor))
    rows.append(Row("experiment, H = 45 mm", x.name, f"about {x.value:g} N ({x.low:g} .. {x.high:g})",
                    _num(escape_f0, ".4g", " N"), x.holds(escape_f0), x.source, escape_f0))
    band = run.frequency_band
    melnikov_f0 = [m.drive_force for m in band.melnikov]
    rows.append(Row("threshold against frequency (figure 10)", "Melnikov F0 over the band",
                    "rises with f (measured)",
                    ", ".join(f"{f:g} Hz: {v:.4g} N" for f, v in zip(run.options.band, melnikov_f0)),
                    all(b > a for a, b in zip(melnikov_f0, melnikov_f0[1:])), ref.FREQUENCY_SOURCE))
    rig = run.rig
    labels = [item.label for item in rig.levels if item.response is not None]
    route = " -> ".join(dict.fromkeys(labels))
    rows.append(Row("rig (default scene)", "classes along the level program (gauges)",
                    "P1 -> P2 -> P4 -> chaos", route,
                    all(x in labels for x in ("P1", "P2", "P4", "chaos")),
                    f"{ref.STUDY}, experiment (the route as measured); the default scene puts it below escape"))
    chaotic = [item for item in rig.levels if item.label == "chaos"]
    in_phase = [item.coherence.in_phase for item in chaotic if getattr(item, "coherence", None) is not None]
    rows.append(Row("rig (default scene)", "gauges in phase when chaotic", "yes",
                    "-" if not in_phase else ("yes" if all(in_phase) else "no"),
                    bool(in_phase) and all(in_phase) if in_phase else None,
                    f"{ref.STUDY}, experiment: the evidence for a single-mode model"))
    observed, bound = rig.observed_threshold_F0, rig.melnikov_threshold_F0
    rows.append(Row("rig (default scene)", "first chaotic level against the Melnikov threshold",
                    "above it (a necessary condition)",
                    f"{_num(observed, '.4g', ' N')} against {_num(bound, '.4g', ' N')}",
                    None if observed is None or bound is None else observed >= bound,
                    "docs/model.md section 5 (first-order criterion)", observed))
    return rows


def _num(x, spec: str = ".5g", unit: str = "") -> str:
    return "-" if x is None else f"{format(x, spec)}{unit}"


# ----------------------------------------------------------------------------- the page


@dataclass(frozen=True)
class ReproduceResult:
    """The page, the table and every file written, with the seconds each figure took."""

    page: Path
    rows: tuple[Row, ...]
    files: tuple[Path, ...]
    seconds: dict = field(default_factory=dict)


def reproduce(out: str | Path, options: ReproduceOptions = ReproduceOptions(),
              figures: Sequence[FigureEntry] = FIGURES, progress: bool = False,
              on_figure: Callable[[FigureEntry, float], None] | None = None,
              table: bool = True) -> ReproduceResult:
    """Draw ``figures`` and (``table``) the comparison into ``out``: report.md, comparison.json and
    the PNGs. ``on_figure(entry, seconds)`` is called after each figure."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    run = StudyRun(options, out, progress)
    files: list[Path] = []
    drawn: list[tuple[FigureEntry, list[Path]]] = []
    seconds = {}
    for entry in sorted(figures, key=lambda e: e.number):
        began = time.perf_counter()
        paths = [Path(p) for p in entry.draw(run, out)]
        seconds[entry.number] = time.perf_counter() - began
        files += paths
        drawn.append((entry, paths))
        if on_figure is not None:
            on_figure(entry, seconds[entry.number])
    began = time.perf_counter()
    rows = comparison(run) if table else []
    seconds["table"] = time.perf_counter() - began
    table = out / "comparison.json"
    table.write_text(json.dumps({"quick": options.quick, "orders": list(options.orders),
                                 "rows": [r.as_dict() for r in rows]}, indent=1))
    page = out / "report.md"
    page.write_text(_page(run, drawn, rows))
    return ReproduceResult(page=page, rows=tuple(rows), files=tuple(files + [table, page]), seconds=seconds)


def _cell(text: str) -> str:
    return str(text).replace("|", "/").replace("\n", " ")


def _page(run: StudyRun, drawn, rows: Sequence[Row]) -> str:
    o = run.options
    thr = o.thresholds
    mode = "quick: coarser sweeps" if o.quick else "full sweeps"
    lines = [f"# The study reproduced by granbeam ({mode})", "",
             f"{ref.STUDY}: the figures granbeam makes and its numbers against the study's. "
             "The physics is docs/model.md; the commands behind each figure are in docs/route-to-chaos.md, "
             "docs/melnikov.md and docs/replay.md.", "",
             f"Validation preset (per unit mass, omega = {ref.ROUTE_OMEGA:g}): orders q = "
             f"{', '.join(f'{q:g}' for q in o.orders)}; F1 from {thr.start:g} to {thr.stop:g} in {thr.coarse_step:g} "
             f"by continuation, the first chaotic bracket refined in {thr.fine_step:g}.", ""]
    if rows:
        lines += _table(rows)
    lines += ["## Figures", ""]
    for entry, paths in drawn:
        lines += [f"### Figure {entry.number}", "", entry.caption, ""]
        if not paths:
            lines += ["(no level of this kind was found, so nothing to draw)", ""]
        for p in paths:
            lines += [f"![figure {entry.number}]({p.name})", ""]
    return "\n".join(lines) + "\n"


def _table(rows: Sequence[Row]) -> list[str]:
    lines = ["## The study against granbeam", "",
             "| | quantity | study (or reference) | granbeam | agrees | source |", "|---|---|---|---|---|---|"]
    group = None
    sources: dict[str, int] = {}
    for r in rows:
        mark = {True: "yes", False: "**no**", None: "-"}[r.agrees]
        head = f"**{r.group}**" if r.group != group else ""
        group = r.group
        number = sources.setdefault(r.source, len(sources) + 1)
        lines.append(f"| {head} | {_cell(r.quantity)} | {_cell(r.study)} | {_cell(r.project)} | {mark} | "
                     f"[{number}] |")
    lines += ["", "Sources:", ""] + [f"{n}. {_cell(text)}" for text, n in sources.items()]
    lines += ["", "Where the experiment and the model disagree (the identified load stays period 1 up to "
              "escape at 350 Hz, while the study measured chaos at 9.5 N) docs/model.md section 10 says why: "
              "the load was identified under periodic motion, and the Melnikov value is a first-order bound.", ""]
    return lines
