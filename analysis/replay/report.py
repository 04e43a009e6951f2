"""The page a person reads first: a Markdown report of a replayed run, with its figures."""

from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from granbeam.fmu_model.output_files import write_text

from ..figures.replay import level_figure, overview_figure, run_figure
from .levels import ReplayResult

_SHARED: dict = {}  # the result being drawn, inherited by forked figure workers (never pickled)


def _draw_level(job: tuple[int, str]) -> str:
    index, path = job
    result = _SHARED["result"]
    return str(level_figure(result, result.levels[index], Path(path)))


def level_figures(result: ReplayResult, out: Path, workers: int | None = None) -> list[Path]:
    """One PNG per analysed level, drawn by ``workers`` forked processes (default 1;
    matplotlib spends 0.3-0.9 s a figure, and 2 processes helped only on an idle machine,
    benchmarks/RESULTS-replay.md)."""
    jobs = [(i, str(out / f"level-{item.level.number:02d}.png"))
            for i, item in enumerate(result.levels) if item.spectrum is not None]
    workers = 1 if workers is None else workers
    if workers <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [level_figure(result, result.levels[i], Path(p)) for i, p in jobs]
    _SHARED["result"] = result
    try:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
            return [Path(p) for p in pool.map(_draw_level, jobs)]
    finally:
        _SHARED.clear()


def _f(x, fmt: str = ".4g") -> str:
    return "-" if x is None else format(x, fmt)


def _percent(x) -> str:
    return "-" if x is None else f"{100.0 * x:.2g} %"


def _readings(result: ReplayResult) -> list[str]:
    """The verdict lines comparing the gauges' classes with the noise-free plant channel's."""
    pairs = [(item.label, item.plant_response.label) for item in result.levels
             if item.plant_response is not None and item.response is not None]
    if not pairs:
        return []
    gauges = ", ".join(g for g, _ in pairs)
    plant = ", ".join(p for _, p in pairs)
    lines = [f"- Read from the gauges: {gauges}.",
             f"- Read from the plant's own displacement channel (no measurement noise): {plant}."]
    differ = [item for item in result.levels if item.plant_response is not None and item.response is not None
              and item.plant_response.label != item.label]
    if differ:
        where = "; ".join(f"level {item.level.number}: gauges {item.label}, plant {item.plant_response.label} "
                          f"(period tolerance {_percent(item.period_tolerance)} of the amplitude)"
                          for item in differ)
        lines.append(f"- **The readings differ** ({where}): a splitting of the stroboscopic points smaller than "
                     "the tolerance the gauge noise allows is read as the lower period. The plant's reading is "
                     "what the beam did; the gauges' is what the rig's instruments can tell.")
    else:
        lines.append("- The two readings agree on every level.")
    return lines


def write_report(result: ReplayResult, directory: str | Path, workers: int | None = None) -> Path:
    """Figures (PNG) and ``report.md`` into ``directory``; also ``summary.json``. Returns the page.
    ``workers``: processes drawing the level figures (see ``level_figures``)."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    summary = result.summary()
    run_png = run_figure(result, out / "run.png")
    overview_png = overview_figure(result, out / "levels.png")
    level_pngs = level_figures(result, out, workers)
    write_text(out / "summary.json", json.dumps(summary, indent=1))
    log = result.log
    scene = log.scene
    lines = [f"# Replay of `{Path(log.path).name}`", ""]
    if scene is not None:
        lines += [f"Scene **{scene.name}**: {scene.description}".rstrip(": "), ""]
    observed, melnikov = result.observed_threshold_F0, result.melnikov_threshold_F0
    verdict = []
    if observed is not None:
        bracket = (f" (the last regular level below it: {_f(result.below_threshold_F0)} N)"
                   if result.below_threshold_F0 is not None else "")
        verdict.append(f"- First chaotic level: **F0 = {_f(observed)} N**{bracket}.")
    else:
        verdict.append("- No level of this run was chaotic.")
        if result.why_no_chaos is not None:
            sentence = result.why_no_chaos.sentence()
            verdict.append(f"- **Why no chaos**: {sentence.removeprefix('why no chaos: ')}.")
    if melnikov is not None:
        m = result.melnikov
        verdict.append(f"- Melnikov threshold (docs/model.md section 5) of the recorded plant at "
                       f"f = {m.frequency:g} Hz: **F0 = {_f(melnikov)} N** "
                       f"(q = {m.order:g}, F1 = {_f(m.modal_force)} N modal).")
        if observed is not None:
            ratio = observed / melnikov
            agree = ("above the Melnikov bound, as a first-order criterion predicts (necessary, "
                     "not sufficient)" if ratio >= 1.0 else
                     "BELOW the Melnikov bound: not what the criterion predicts; check the run")
            verdict.append(f"- Observed / Melnikov = {ratio:.3g}: the onset is {agree}.")
    elif scene is None:
        verdict.append("- No Melnikov threshold: the log carries no scene to rebuild the plant from.")
    elif not any(item.level.sweep_rate == 0.0 for item in result.levels):
        verdict.append("- No Melnikov threshold: the drive frequency was swept, and the threshold depends on "
                       "it (`granbeam melnikov --frequency F` gives it at any f).")
    else:
        verdict.append("- No Melnikov threshold: the criterion does not apply to the recorded plant "
                       "(see the warnings below).")
    if log.gaps:
        verdict.append(f"- **{len(log.gaps)} gap(s)** in the recording (listed below); the affected "
                       "levels were analysed on their gap-free part.")
    if log.salvaged:
        verdict.append("- **The file was cut short or damaged**: only its intact part was read.")
    readings = _readings(result)
    if readings:
        verdict += readings
    lines += ["## Verdict", "", *verdict, ""]
    lines += ["## Levels", "",
              "| # | t (s) | V | F0 (N) | class (gauges) | plant, noise-free | symmetric | K (0-1) | "
              "broadband (Hz) | gauges in phase | period tolerance | note |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summary["levels"]:
        band = "-" if not s["broadband_band_hz"] else f"{s['broadband_band_hz'][0]:.0f}-{s['broadband_band_hz'][1]:.0f}"
        lines.append(f"| {s['number']} | {_f(s['start_s'], '.3g')}-{_f(s['stop_s'], '.3g')} | "
                     f"{s['amplitude_V']:.4g} | {_f(s['F0'])} | {s['label']} | {s['plant_label'] or '-'} | "
                     f"{_f(s['symmetric'], '')} | {_f(s['zero_one_K'], '.2f')} | {band} | "
                     f"{_f(s['gauges_in_phase'], '')} | {_percent(s['period_tolerance'])} | {s['note']} |")
    source = (f"the centre gauge ({result.centre_gauge})" if result.centre_gauge is not None else
              "the plant's `beam/displacement` channel (the scene has no gauges)")
    lines += ["", f"Class: period n (Pn) or chaos from the stroboscopic section of {source} "
              "with `granbeam.analysis.classify`; tolerances are raised to the measured "
              "noise (column `period tolerance`, in % of the amplitude). Plant, noise-free: the same "
              "classifier on the plant's `beam/displacement` channel, which has no measurement noise. Symmetric: x(t + T/2) = -x(t) on the "
              "synchronous average. K: the 0-1 test for chaos (about 1 = chaotic). Gauges in phase: each "
              f"gauge correlates with the centre one at >= {result.options.in_phase_correlation} and its "
              f"fundamental is within {result.options.in_phase_degrees:g} degrees (single-mode assumption, "
              "docs/model.md section 3).", ""]
    lines += ["## Figures", "", f"![run]({run_png.name})", "", f"![levels]({overview_png.name})", ""]
    for png in level_pngs:
        lines += [f"![{png.stem}]({png.name})", ""]
    lines += ["## Recording", "", "| channel | unit | dt (s) | samples | blocks | ended |", "|---|---|---|---|---|---|"]
    for name, c in summary["channels"].items():
        lines.append(f"| {name} | {c['unit']} | {c['sample_interval_s']:.6g} | {c['samples']} | "
                     f"{c['blocks']} | {c['ended']} |")
    if log.gaps:
        lines += ["", "| gap in | first missing seq | blocks | samples | from t (s) | span (s) |",
                  "|---|---|---|---|---|---|"]
        for g in log.gaps:
            lines.append(f"| {g.channel} | {g.first_seq} | {g.missing_blocks} | {g.missing_samples} | "
                         f"{g.start_time:.6g} | {g.duration:.6g} |")
    if result.warnings:
        lines += ["", "### Warnings", ""] + [f"- {w}" for w in result.warnings]
    page = out / "report.md"
    write_text(page, "\n".join(lines) + "\n")
    return page
