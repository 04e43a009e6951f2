"""``granbeam bifurcation | threshold | lyapunov``: the route to chaos (MODEL.md section 6).

See docs/route-to-chaos.md. Units are the preset's (per unit mass for
'validation'); every bad value exits with status 2 and names its option.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from fmu_model.errors import ParameterError
from fmu_model.modes import ModalSystemSolver, beam_modal_system
from fmu_model.presets import PRESETS, get_preset
from fmu_model.solver import SolverOptions

from .sweep import (ControlParameter, SweepConfig, SweepMode, build_solver, levels, ramp,
                    run_from_rest, run_level, run_sweep, sweep_step)
from .thresholds import (STUDY_ORDERS, ThresholdOptions, find_threshold, plot_bifurcation,
                         threshold_table, write_bifurcation_csv, write_json, write_route_outputs)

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
    bif.set_defaults(handler=run_bifurcation)

    thr = subparsers.add_parser(
        "threshold", help="chaos threshold by continuation and refinement, against Melnikov",
        description="Find the first chaotic F1 by a coarse continuation sweep refined around the "
        "first chaotic level; compare with the Melnikov threshold (MODEL.md section 5).")
    _add_common(thr)
    thr.add_argument("--orders", help="comma-separated orders q, or 'study' for 1.1 .. 1.9 (figure 6)")
    thr.add_argument("--omega", type=float, help="drive angular frequency (default: the preset's)")
    thr.add_argument("--start", type=float, default=0.36, help="first coarse level F1 (default 0.36)")
    thr.add_argument("--stop", type=float, default=0.6, help="last coarse level F1 (default 0.6)")
    thr.add_argument("--coarse-step", type=float, default=0.002)
    thr.add_argument("--fine-step", type=float, default=0.0002)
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
        tag = "F1" if parameter is ControlParameter.AMPLITUDE else "omega"
        plot_bifurcation(result.levels, result.order, out / "bifurcation.png", parameter=tag)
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


def run_threshold(args: argparse.Namespace) -> int:
    orders = _orders(args)
    template = _template(args, (0.0,), fixed=args.omega)  # levels come from ThresholdOptions
    try:
        options = ThresholdOptions(start=args.start, stop=args.stop, coarse_step=args.coarse_step,
                                   fine_step=args.fine_step, template=template)
        for q in orders:
            replace(template, order=q)  # validates each order before any work starts
    except ParameterError as error:
        raise _flag(error) from None
    if args.workers is not None and args.workers < 1:
        raise ParameterError("--workers", args.workers, "an integer >= 1")
    start = time.perf_counter()
    if len(orders) == 1 and args.scheduler is None:
        results = [find_threshold(args.preset, orders[0], options, args.omega, progress=not args.json)]
    else:
        results = threshold_table(args.preset, orders, options, args.omega, workers=args.workers,
                                  scheduler=args.scheduler, progress=not args.json)
    wall = time.perf_counter() - start
    rows = [r.summary() for r in results]
    report = dict(rows[0]) if len(rows) == 1 else {"preset": args.preset}
    report.update(table=rows, wall_s=wall)
    if args.out is not None:
        report["files"] = [str(p) for p in write_route_outputs(results, args.out, typical_order=orders[0])]
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{'q':>5} {'threshold F1':>13} {'Melnikov F1':>12} {'ratio':>6} {'escape F1':>10}")
        for row in rows:
            def fmt(x, spec):
                return format(x, spec) if x is not None else "-"
            print(f"{row['q']:5.2f} {fmt(row['threshold_F1'], '13.5f')} {fmt(row['melnikov_F1'], '12.5f')} "
                  f"{fmt(row['ratio_numerical_to_melnikov'], '6.3f')} {fmt(row['escape_F1'], '10.4f')}")
        print(f"{wall:.1f} s")
    return 0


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


def run_lyapunov(args: argparse.Namespace) -> int:
    for name, value, least in (("--settle", args.settle, 0), ("--periods", args.periods, 64),
                               ("--count", args.count, 1)):
        if value < least:
            raise ParameterError(name, value, f"an integer >= {least}")
    config = _lyapunov_config(args, args.F1)
    shapes = None
    if args.modes is None:
        solver = build_solver(config)
    else:
        solver, config = _modal_lyapunov_setup(args, config)
        shapes = np.sin(np.arange(1, args.modes + 1) * math.pi / 2.0)  # w(L/2) = sum_n sin(n pi/2) U_n
    try:
        # run_level is given the settle itself (--settle 0 is allowed); hold only has to exceed the window
        config = replace(config, hold_periods=args.periods + max(args.settle, 1),
                         analysis_periods=args.periods, exponents=args.count, renorm_every=64)
    except ParameterError as error:
        raise _flag(error) from None
    drive = config.drive(config.values[0])
    start = time.perf_counter()
    state = solver.initial_state()
    if not args.from_rest:
        state = ramp(solver, state, config)
    try:
        level = run_level(solver, state, drive, config, shapes=shapes, settle_periods=args.settle)
    except ParameterError as error:
        raise _flag(error) from None
    report = {"preset": args.preset, "q": solver.order, "F1": args.F1,
              "omega": drive.angular_frequency, "settle_periods": args.settle,
              "periods": args.periods, "step": solver.options.step}
    if args.modes is not None:
        report.update(modes=args.modes, F0=drive.amplitude)
    estimate, response = level.exponents, level.response
    if estimate is None:
        report.update(status="escaped", exponents=None, zero_one=None, label="escaped")
    else:
        report.update(status=estimate.status.value, exponents=list(estimate.exponents),
                      sum=estimate.total, dimension=estimate.dimension, zero_one=response.zero_one,
                      label=response.label, symmetric=response.symmetric,
                      broadband_fraction=response.broadband_fraction)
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
