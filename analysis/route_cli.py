"""``granbeam bifurcation | threshold | lyapunov``: the route to chaos (MODEL.md section 6).

See docs/route-to-chaos.md. Units are the preset's (per unit mass for
'validation'); every bad value exits with status 2 and names its option.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from fmu_model.errors import ParameterError
from fmu_model.modes import ModalSystemSolver, beam_modal_system
from fmu_model.presets import PRESETS, get_preset
from fmu_model.solver import RunStatus, SolverOptions

from .classify import ClassifierOptions, classify
from .lyapunov import lyapunov_exponents
from .sweep import (ControlParameter, LevelResult, SweepConfig, SweepMode, build_solver, levels, ramp,
                    run_from_rest, run_sweep, sweep_step)
from .thresholds import (STUDY_ORDERS, ThresholdOptions, ThresholdResult, find_threshold,
                         melnikov_threshold, threshold_table, write_bifurcation_csv, write_json)

OPTION_OF = {  # dataclass field -> command-line option, for error messages
    "order": "--q", "values": "--F1", "F1": "--F1", "omega": "--omega", "fixed": "--omega",
    "hold_periods": "--hold", "analysis_periods": "--window", "samples_per_period": "--samples",
    "step": "--step", "ramp_levels": "--ramp-levels", "ramp_periods": "--ramp-periods",
    "preset": "--preset", "amplitude": "--F1", "angular_frequency": "--omega",
    "start": "--start", "stop": "--stop", "coarse_step": "--coarse-step", "fine_step": "--fine-step",
    "workers": "--workers", "count": "--count", "duration": "--periods", "renorm_every": "--renorm",
    "n_modes": "--modes",
}


def _flag(error: ParameterError) -> ParameterError:
    """The same error, named by its command-line option."""
    name = OPTION_OF.get(error.name, error.name)
    if name.startswith("--"):
        return ParameterError(name, error.value, error.allowed)
    return error


def parse_range(text: str, option: str) -> tuple[float, ...]:
    """'START:STOP:STEP' (inclusive) or one value."""
    parts = text.split(":")
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        raise ParameterError(option, text, "a number or START:STOP:STEP") from None
    if len(numbers) == 1:
        return (numbers[0],)
    if len(numbers) != 3:
        raise ParameterError(option, text, "a number or START:STOP:STEP")
    try:
        return levels(*numbers)
    except ParameterError as error:
        raise ParameterError(option, text, f"START:STOP:STEP with {error.name} {error.allowed}") from None


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", choices=sorted(PRESETS), default="validation")
    parser.add_argument("--q", type=float, help="order of the Caputo derivative, 1 < q < 2")
    parser.add_argument("--hold", type=int, default=200, help="forcing periods a level (default 200)")
    parser.add_argument("--window", type=int, default=64,
                        help="last periods of a level that are classified (default 64)")
    parser.add_argument("--samples", type=int, default=32, help="samples a period (even, default 32)")
    parser.add_argument("--step", type=float, help="target time step (default: the preset's)")
    parser.add_argument("--no-lyapunov", action="store_true", help="skip the exponent (0-1 test decides)")
    parser.add_argument("--json", action="store_true", help="print JSON only")


def register(subparsers) -> None:
    bif = subparsers.add_parser(
        "bifurcation", help="continuation (or from-rest) sweep of F1 or omega, classified",
        description="Sweep the drive amplitude F1 (or omega) level by level, carrying the full "
        "state and memory across levels, and classify each level (period-n, chaotic, escaped).")
    _add_common(bif)
    bif.add_argument("--F1", required=True, help="START:STOP:STEP (or one value with --omega START:STOP:STEP)")
    bif.add_argument("--omega", help="drive angular frequency, or START:STOP:STEP to sweep it")
    bif.add_argument("--from-rest", action="store_true", help="start every level from rest (parallel)")
    bif.add_argument("--ramp-levels", type=int, default=8,
                     help="unanalysed steps raising F1 from 0 to the first level (continuation)")
    bif.add_argument("--ramp-periods", type=int, default=50, help="periods of each ramp step")
    bif.add_argument("--workers", type=int, help="processes for --from-rest (default: all cores)")
    bif.add_argument("--scheduler", help="Dask scheduler address for --from-rest (needs granbeam[dask])")
    bif.add_argument("--out", type=Path, help="directory for bifurcation.png, .csv and sweep.json")
    bif.add_argument("--reference", type=float, metavar="F1",
                     help="a reference threshold (e.g. a published one) to mark on bifurcation.png")
    bif.set_defaults(handler=run_bifurcation)

    thr = subparsers.add_parser(
        "threshold", help="chaos threshold by continuation and refinement, against Melnikov",
        description="Find the first chaotic F1 by a coarse continuation sweep refined around the "
        "first chaotic level; compare with the Melnikov threshold (MODEL.md section 5).")
    _add_common(thr)
    thr.add_argument("--orders", help="comma-separated orders q, or 'study' for 1.1 .. 1.9 (figure 6)")
    thr.add_argument("--omega", type=float, help="drive angular frequency (default: the preset's)")
    thr.add_argument("--start", type=float, help="first coarse level F1 (default: per preset, "
                     "0.36 for validation; 0.4 x the Melnikov F1 in N for a physical preset)")
    thr.add_argument("--stop", type=float, help="last coarse level F1 (default 0.6; 4 x Melnikov F1)")
    thr.add_argument("--coarse-step", type=float, help="coarse level step (default 0.002; Melnikov F1 / 25)")
    thr.add_argument("--fine-step", type=float, help="refinement step (default 0.0002; Melnikov F1 / 250)")
    thr.add_argument("--fig5", metavar="LEVELS",
                     help="figure 5 levels with --out: comma-separated labels (P1, P2, chaos) or F1 "
                     "values (default: P1, P2, P4, P8, chaos as found)")
    thr.add_argument("--workers", type=int, help="processes for several orders (default: all cores)")
    thr.add_argument("--scheduler", help="Dask scheduler address (needs granbeam[dask])")
    thr.add_argument("--out", type=Path, help="directory for figures 3-6 and their CSV/JSON data")
    thr.set_defaults(handler=run_threshold)

    lya = subparsers.add_parser(
        "lyapunov", help="Lyapunov exponents and the 0-1 test at one drive",
        description="Ramp the drive up to F1 (or start from rest), settle, then estimate the largest "
        "Lyapunov exponents (Benettin on the solver's tangent map) and the 0-1 test on the section.")
    lya.add_argument("--preset", choices=sorted(PRESETS), default="validation")
    lya.add_argument("--q", type=float, help="order of the Caputo derivative, 1 < q < 2")
    lya.add_argument("--F1", type=float, required=True, help="drive amplitude")
    lya.add_argument("--omega", type=float, help="drive angular frequency (default: the preset's)")
    lya.add_argument("--settle", type=int, default=200, help="forcing periods before measuring")
    lya.add_argument("--periods", type=int, default=400, help="forcing periods measured")
    lya.add_argument("--count", type=int, default=1, help="number of exponents (default 1)")
    lya.add_argument("--from-rest", action="store_true", help="no ramp: F1 applied from rest")
    lya.add_argument("--step", type=float, help="target time step (default: the preset's)")
    lya.add_argument("--modes", type=int,
                     help="coupled Galerkin modes 1..12 of a physical preset's beam (default: the "
                     "single-mode model); --F1 stays the first mode's modal force, F0 = F1 / sin(pi xi/L)")
    lya.add_argument("--plot", type=Path, metavar="FILE.png",
                     help="also draw the exponents' convergence over the measured periods")
    lya.add_argument("--json", action="store_true", help="print JSON only")
    lya.set_defaults(handler=run_lyapunov)


def _template(args, values, parameter=ControlParameter.AMPLITUDE, fixed=None, mode=SweepMode.CONTINUATION,
              **extra) -> SweepConfig:
    try:
        return SweepConfig(preset=args.preset, order=args.q, parameter=parameter, values=values,
                           fixed=fixed, mode=mode, hold_periods=args.hold, analysis_periods=args.window,
                           samples_per_period=args.samples, step=args.step,
                           lyapunov=not args.no_lyapunov, **extra)
    except ParameterError as error:
        raise _flag(error) from None


def run_bifurcation(args: argparse.Namespace) -> int:
    amplitudes = parse_range(args.F1, "--F1")
    omegas = parse_range(args.omega, "--omega") if args.omega is not None else None
    if omegas is not None and len(omegas) > 1:
        if len(amplitudes) > 1:
            raise ParameterError("--omega", args.omega, "one value when --F1 is a range (sweep one parameter)")
        parameter, values, fixed = ControlParameter.FREQUENCY, omegas, amplitudes[0]
    else:
        parameter, values = ControlParameter.AMPLITUDE, amplitudes
        fixed = omegas[0] if omegas else None
    if fixed is not None and not fixed >= 0:
        raise ParameterError("--F1" if parameter is ControlParameter.FREQUENCY else "--omega", fixed, ">= 0")
    mode = SweepMode.FROM_REST if args.from_rest else SweepMode.CONTINUATION
    config = _template(args, values, parameter, fixed, mode, ramp_levels=args.ramp_levels,
                       ramp_periods=args.ramp_periods)
    if args.workers is not None and args.workers < 1:
        raise ParameterError("--workers", args.workers, "an integer >= 1")
    start = time.perf_counter()
    try:
        if mode is SweepMode.FROM_REST:
            result = run_from_rest(config, workers=args.workers, scheduler=args.scheduler,
                                   progress=not args.json)
        else:
            result = run_sweep(config, progress=not args.json)
    except ParameterError as error:
        raise _flag(error) from None
    wall = time.perf_counter() - start
    report = {
        "preset": args.preset, "q": result.order, "parameter": parameter.value, "mode": mode.value,
        "step": result.step, "hold_periods": config.hold_periods, "window_periods": config.analysis_periods,
        "levels": [lv.summary() for lv in result.levels],
        "chaos_threshold_F1": result.chaos_threshold if parameter is ControlParameter.AMPLITUDE else None,
        "chaos_threshold_omega": result.chaos_threshold if parameter is ControlParameter.FREQUENCY else None,
        "escape_F1": result.escape_value if parameter is ControlParameter.AMPLITUDE else None,
        "wall_s": wall,
    }
    if args.out is not None:
        out = Path(args.out)
        marks = {}
        if parameter is ControlParameter.AMPLITUDE:
            marks = {"threshold": result.chaos_threshold, "melnikov": melnikov_threshold(config),
                     "reference": args.reference}
            report["melnikov_F1"] = marks["melnikov"]
        from .figures.route import plot_bifurcation  # matplotlib only when drawing

        plot_bifurcation(result.levels, config, out / "bifurcation.png", **marks)
        write_bifurcation_csv(result.levels, out / "bifurcation.csv")
        write_json(report, out / "sweep.json")
        report["out"] = str(out)
    if args.json:
        print(json.dumps(report))
    else:
        for level in report["levels"]:
            le = "" if level["lyapunov"] is None else f"  LE = {level['lyapunov']:+.4f}"
            sym = {True: "symmetric", False: "asymmetric", None: ""}[level["symmetric"]]
            print(f"F1 = {level['F1']:.6g}  omega = {level['omega']:.6g}  {level['label']:<12}{sym:<11}{le}")
        print(f"chaos threshold: {report['chaos_threshold_F1'] or report['chaos_threshold_omega']}; "
              f"escape: {report['escape_F1']}; {wall:.1f} s")
    return 0


def _orders(args) -> list[float]:
    if args.orders is None:
        return [args.q if args.q is not None else get_preset(args.preset).oscillator.order]
    if args.orders.strip() == "study":
        return list(STUDY_ORDERS)
    try:
        return [float(x) for x in args.orders.split(",") if x.strip()]
    except ValueError:
        raise ParameterError("--orders", args.orders, "comma-separated numbers in (1, 2) or 'study'") from None


VALIDATION_RANGE = (0.36, 0.6, 0.002, 0.0002)  # F1 per unit mass around the study's 0.451
PHYSICAL_RANGE = (0.4, 4.0, 1.0 / 25.0, 1.0 / 250.0)  # x the Melnikov F1 (N) of the first order


def _threshold_range(args, order: float) -> tuple[float, float, float, float]:
    """(start, stop, coarse step, fine step): the options given, else the preset's defaults; for
    a physical preset those follow its Melnikov F1 (N) at ``order``, 2 significant digits."""
    preset = get_preset(args.preset, order)
    if preset.physical:
        from .melnikov import preset_threshold

        scale = preset_threshold(preset, args.omega).modal_force
        defaults = tuple(float(f"{scale * x:.2g}") for x in PHYSICAL_RANGE)
    else:
        defaults = VALIDATION_RANGE
    given = (args.start, args.stop, args.coarse_step, args.fine_step)
    return tuple(d if g is None else g for g, d in zip(given, defaults))


def _step_failed(result: ThresholdResult) -> LevelResult | None:
    """The first level whose step failed (the sweep stopped there), if any."""
    return next((lv for lv in result.all_levels() if lv.status is RunStatus.STEP_TOO_LARGE), None)


def _retry_finer(result: ThresholdResult, args, options: ThresholdOptions) -> tuple[ThresholdResult, dict]:
    """The order again at half the step (a step failure is numerical: a finer step may carry the
    continuation past it). Returns the result to report and what was tried."""
    failed = _step_failed(result)
    step = result.coarse.step / 2.0
    retried = find_threshold(args.preset, result.order,
                             replace(options, template=replace(options.template, step=step)),
                             args.omega, progress=not args.json)
    again = _step_failed(retried)
    record = {"step": result.coarse.step, "failed_at_F1": failed.amplitude, "retry_step": retried.coarse.step,
              "retry_failed_at_F1": again.amplitude if again is not None else None}
    return retried, record


def _unit(args) -> str:
    return " N" if get_preset(args.preset).physical else ""


def _verdict(result: ThresholdResult, options: ThresholdOptions, retry: dict | None, unit: str,
             drive_factor: float | None) -> str:
    """What happened at one order, in a sentence (console and JSON ``verdict``)."""
    def force(f1: float) -> str:
        if drive_factor is not None and abs(drive_factor - 1.0) > 1e-12:
            return f"F1 = {f1:.5g}{unit} (F0 = {f1 / drive_factor:.5g}{unit})"
        return f"F0 = {f1:.5g}{unit}" if drive_factor is not None else f"F1 = {f1:.5g}{unit}"

    parts = []
    failed = _step_failed(result)
    if retry is not None:
        if retry["retry_failed_at_F1"] is None:
            parts.append(f"the step {retry['step']:.4g} failed at {force(retry['failed_at_F1'])}; "
                         f"retried at step {retry['retry_step']:.4g}, which carried the sweep on")
        else:
            parts.append(f"the step failed at {force(retry['failed_at_F1'])} at step {retry['step']:.4g} "
                         f"and again at {force(retry['retry_failed_at_F1'])} at step {retry['retry_step']:.4g}: "
                         "the sweep stops there (marked on figure 6); try a smaller --step or a lower --stop")
    elif failed is not None:
        parts.append(f"the step failed at {force(failed.amplitude)}: the sweep stops there")
    if result.threshold_F1 is not None:
        parts.insert(0, f"chaos from {force(result.threshold_F1)}")
    elif result.escape_F1 is not None:
        parts.insert(0, f"no chaotic level before escape at {force(result.escape_F1)}")
    elif failed is None:
        parts.insert(0, f"no chaotic level and no escape up to {force(options.stop)}: raise --stop")
    else:
        parts.insert(0, "no chaotic level")
    return "; ".join(parts)


def run_threshold(args: argparse.Namespace) -> int:
    orders = _orders(args)
    template = _template(args, (0.0,), fixed=args.omega)  # levels come from ThresholdOptions
    try:
        for q in orders:
            replace(template, order=q)  # validates each order before any work starts
        start, stop, coarse, fine = _threshold_range(args, orders[0])
        options = ThresholdOptions(start=start, stop=stop, coarse_step=coarse, fine_step=fine,
                                   template=template)
    except ParameterError as error:
        raise _flag(error) from None
    if args.workers is not None and args.workers < 1:
        raise ParameterError("--workers", args.workers, "an integer >= 1")
    fig5 = _fig5_levels(args.fig5)
    began = time.perf_counter()
    if len(orders) == 1 and args.scheduler is None:
        results = [find_threshold(args.preset, orders[0], options, args.omega, progress=not args.json)]
    else:
        results = threshold_table(args.preset, orders, options, args.omega, workers=args.workers,
                                  scheduler=args.scheduler, progress=not args.json)
    retries: list[dict | None] = []
    for i, r in enumerate(results):
        retry = None
        if _step_failed(r) is not None:
            if not args.json:
                print(f"q = {r.order:g}: the step failed at F1 = {_step_failed(r).amplitude:.5g}; "
                      f"retrying this order at step {r.coarse.step / 2:.4g}", file=sys.stderr)
            results[i], retry = _retry_finer(r, args, options)
        retries.append(retry)
    wall = time.perf_counter() - began
    preset = get_preset(args.preset)
    factor = preset.beam_system.drive_factor if preset.physical else None
    unit = _unit(args)
    rows = []
    for r, retry in zip(results, retries):
        row = r.summary()
        row.update(verdict=_verdict(r, options, retry, unit, factor), retry=retry,
                   step_failed_F1=_step_failed(r).amplitude if _step_failed(r) is not None else None)
        rows.append(row)
    report = dict(rows[0]) if len(rows) == 1 else {"preset": args.preset}
    report.update(table=rows, wall_s=wall, range={"start": start, "stop": stop, "coarse_step": coarse,
                                                   "fine_step": fine})
    if args.out is not None:
        from .figures.route import write_route_outputs  # matplotlib only when drawing

        report["files"] = [str(p) for p in write_route_outputs(results, args.out, typical_order=orders[0],
                                                               typical=fig5)]
    if args.json:
        print(json.dumps(report))
    else:
        u = f" ({unit.strip()})" if unit else ""
        print(f"{preset.name}: F1{u} from {start:g} to {stop:g} in steps of {coarse:g}, refined in {fine:g}")
        print(f"{'q':>5} {'threshold F1':>13} {'Melnikov F1':>12} {'ratio':>6} {'escape F1':>10}")
        for row in rows:
            def fmt(x, spec):
                return format(x, spec) if x is not None else "-"
            print(f"{row['q']:5.2f} {fmt(row['threshold_F1'], '13.5f')} {fmt(row['melnikov_F1'], '12.5f')} "
                  f"{fmt(row['ratio_numerical_to_melnikov'], '6.3f')} {fmt(row['escape_F1'], '10.4f')}")
        for row in rows:
            print(f"q = {row['q']:g}: {row['verdict']}")
        if args.out is not None:
            print(f"figures and data: {len(report['files'])} files in {args.out}")
        print(f"{wall:.1f} s")
    return 0


def _fig5_levels(text: str | None) -> list[str | float] | None:
    """--fig5 'P1,P2,0.4505,chaos' -> ['P1', 'P2', 0.4505, 'chaos']."""
    if text is None:
        return None
    items: list[str | float] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            items.append(float(part))
        except ValueError:
            items.append(part)
    if not items:
        raise ParameterError("--fig5", text, "comma-separated labels (P1, P2, chaos) or F1 values")
    return items


def _lyapunov_config(args, amplitude: float) -> SweepConfig:
    try:
        return SweepConfig(preset=args.preset, order=args.q, values=(amplitude,), fixed=args.omega,
                           step=args.step, hold_periods=max(args.settle, 65),
                           ramp_levels=0 if args.from_rest else 8)
    except ParameterError as error:
        raise _flag(error) from None


def _modal_lyapunov_setup(args, config: SweepConfig):
    """``--modes N``: the first N coupled sine modes of the preset's beam (MODEL.md section 3,
    several modes) on the sweep's step; the drive is the point force F0 = F1 / sin(pi xi / L)
    at the rig's drive position. Returns (solver, config whose levels are F0)."""
    preset = config.build_preset()
    if not preset.physical:
        physical = ", ".join(name for name in sorted(PRESETS) if get_preset(name).physical)
        raise ParameterError("--modes", args.modes,
                             f"only with a physical preset ({physical}); '{args.preset}' has no beam")
    if preset.beam_system.mode != 1:
        raise ParameterError("--modes", args.modes, "a preset projected on the first mode")
    try:
        system = beam_modal_system(preset.beam_system, args.modes)
    except ParameterError as error:
        raise _flag(error) from None
    point_force = args.F1 / preset.beam_system.drive_factor
    config = _lyapunov_config(args, point_force)
    solver = ModalSystemSolver(system, SolverOptions(step=sweep_step(config), tolerance=config.tolerance))
    return solver, config


def _midspan(solver, modal: np.ndarray) -> np.ndarray:
    """w(L/2) = sum_n sin(n pi / 2) U_n (m) from modal amplitudes (samples, N); U itself for one mode."""
    if modal.ndim == 1:
        return modal
    n = np.arange(1, modal.shape[1] + 1)
    return modal @ np.sin(n * math.pi / 2.0)


def _plot_convergence(args, solver, state, drive, period: float, natural_frequency: float) -> Path:
    """``--plot``: the exponents re-estimated over the same window in 32 consecutive chunks (or one
    a 2 periods), drawn as the running estimate (``analysis.figures.response``)."""
    from .figures.response import lyapunov_convergence, plot_lyapunov_convergence

    physical = get_preset(args.preset).physical
    convergence = lyapunov_convergence(solver, state, args.periods * period, drive, count=args.count,
                                       chunks=max(2, min(32, args.periods // 2)))
    force = f"F1 = {args.F1:g} N, f = {drive.frequency:.5g} Hz" if physical else \
        f"F1 = {args.F1:g}, omega = {drive.angular_frequency:.5g}"
    modes = "" if args.modes is None else f", {args.modes} modes"
    title = f"Lyapunov exponents: {args.preset}, q = {solver.oscillator.order:g}, {force}{modes}"
    return plot_lyapunov_convergence(convergence, args.plot, title, "s" if physical else "time unit",
                                     natural_frequency)


def run_lyapunov(args: argparse.Namespace) -> int:
    for name, value, least in (("--settle", args.settle, 0), ("--periods", args.periods, 64),
                               ("--count", args.count, 1)):
        if value < least:
            raise ParameterError(name, value, f"an integer >= {least}")
    config = _lyapunov_config(args, args.F1)
    if args.modes is None:
        solver = build_solver(config)
        natural_frequency = solver.oscillator.natural_frequency
    else:
        solver, config = _modal_lyapunov_setup(args, config)
        natural_frequency = float(solver.system.natural_frequencies[0])
    drive = config.drive(config.values[0])
    period = 2.0 * math.pi / drive.angular_frequency
    state = solver.initial_state()
    start = time.perf_counter()
    if not args.from_rest:
        state = ramp(solver, state, config)
    escaped = False
    if args.settle:
        traj = solver.run(state, args.settle * period, drive=drive,
                          record_every=round(args.settle * period / solver.options.step))
        escaped = traj.escaped or traj.status.value != "completed"
        state = traj.state
    report = {"preset": args.preset, "q": solver.oscillator.order, "F1": args.F1,
              "omega": drive.angular_frequency, "settle_periods": args.settle,
              "periods": args.periods, "step": solver.options.step}
    if args.modes is not None:
        report.update(modes=args.modes, F0=drive.amplitude)
    if escaped:
        report.update(status="escaped", exponents=None, zero_one=None, label="escaped")
    else:
        try:
            estimate = lyapunov_exponents(solver, state, args.periods * period, drive=drive,
                                          count=args.count, renorm_every=64)
        except ParameterError as error:
            raise _flag(error) from None
        steps = round(period / solver.options.step)
        sp = config.samples_per_period
        traj = solver.run(state, args.periods * period, drive=drive, record_every=steps // sp)
        x = _midspan(solver, traj.displacement)  # U, or w(L/2) over several modes
        section = np.column_stack([x[sp - 1::sp], _midspan(solver, traj.velocity)[sp - 1::sp]])
        comparable = section / np.array([1.0, drive.angular_frequency])
        response = classify(comparable, x, sp, escaped=traj.escaped, lyapunov=estimate.largest,
                            natural_frequency=natural_frequency,
                            options=ClassifierOptions())
        k_value = response.zero_one  # computed for aperiodic sections of >= 100 points
        report.update(status=estimate.status.value, exponents=list(estimate.exponents),
                      sum=estimate.total, dimension=estimate.dimension, zero_one=k_value,
                      label=response.label, symmetric=response.symmetric,
                      broadband_fraction=response.broadband_fraction)
        if args.plot is not None:
            report["plot"] = str(_plot_convergence(args, solver, state, drive, period, natural_frequency))
    report["wall_s"] = time.perf_counter() - start
    if args.json:
        print(json.dumps(report))
    else:
        if report["exponents"] is None:
            print(f"F1 = {args.F1:g}: escaped before the measurement")
        else:
            modes = "" if args.modes is None else f", {args.modes} modes (F0 = {drive.amplitude:g})"
            print(f"F1 = {args.F1:g}{modes}, q = {report['q']:g}: exponents "
                  + ", ".join(f"{x:+.5f}" for x in report["exponents"])
                  + f" (1/time unit), 0-1 test K = {report['zero_one']}, class {report['label']}")
    return 0
