"""``granbeam bifurcation | threshold | lyapunov``: the route to chaos (MODEL.md section 6).

See docs/route-to-chaos.md. Units are the preset's (per unit mass for
'validation'); every bad value exits with status 2 and names its option.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from fmu_model import options as opt
from fmu_model.errors import ParameterError

# The numerics (sweep, thresholds, lyapunov, classify, modes) load inside the handlers:
# building the parser must not import numba. Keep this module's top imports light.

STUDY_ORDER_COUNT = 9  # analysis.thresholds.STUDY_ORDERS: q = 1.1 .. 1.9
MAX_LEVELS = 10_000  # levels of one sweep (a range's START:STOP:STEP)


def parse_range(text: str, option: str) -> tuple[float, ...]:
    """'START:STOP:STEP' (inclusive) or one value."""
    parts = text.split(":")
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        raise opt.OptionError(option, f": expected a number or START:STOP:STEP, got {text!r}") from None
    if not all(math.isfinite(x) for x in numbers):
        raise opt.OptionError(option, f": expected finite numbers, got {text!r}")
    if len(numbers) == 1:
        return (numbers[0],)
    if len(numbers) != 3:
        raise opt.OptionError(option, f": expected a number or START:STOP:STEP, got {text!r}")
    start, stop, step = numbers
    if step > 0 and stop >= start and (stop - start) / step + 1 > MAX_LEVELS:
        raise opt.OptionError(option, f"= {text}: {(stop - start) / step + 1:.3g} levels is more than the "
                              f"limit of {MAX_LEVELS}; use a larger STEP")
    from .sweep import levels

    try:
        return levels(*numbers)
    except ParameterError as error:
        raise ParameterError(option, text, f"START:STOP:STEP with {error.name} {error.allowed}") from None


def _add_common(parser: argparse.ArgumentParser) -> None:
    opt.add_preset(parser)
    opt.add_order(parser)
    parser.add_argument("--hold", type=opt.count, default=200,
                        help=f"forcing periods a level (> --window, <= {opt.MAX_PERIODS})")
    parser.add_argument("--window", type=opt.count, default=64,
                        help="last periods of a level that are classified (>= 16, < --hold)")
    parser.add_argument("--samples", type=opt.count, default=32,
                        help=f"samples a period (even, 8 .. {opt.MAX_SAMPLES_PER_PERIOD})")
    opt.add_step(parser)
    parser.add_argument("--no-lyapunov", action="store_true", help="skip the exponent (the 0-1 test decides)")
    opt.add_json(parser)


def register(subparsers) -> None:
    bif = opt.add_command(
        subparsers, "bifurcation", handler="analysis.route_cli:run_bifurcation",
        help="continuation (or from-rest) sweep of F1 or omega, classified",
        description="Sweep the drive amplitude F1 (or omega) level by level, carrying the full "
        "state and memory across levels, and classify each level (period-n, chaotic, escaped). "
        "Units are the preset's (per unit mass and dimensionless for 'validation').",
        examples=["granbeam bifurcation --F1 0.30:0.40:0.01 --out route/",
                  "granbeam bifurcation --F1 0.35 --omega 0.6:1.0:0.02 --no-lyapunov",
                  "granbeam bifurcation --F1 0.2:0.5:0.05 --from-rest --workers 2 --json"])
    _add_common(bif)
    bif.add_argument("--F1", required=True, metavar="F1|START:STOP:STEP",
                     help="drive amplitude, or a range to sweep (one value with an --omega range)")
    bif.add_argument("--omega", metavar="OMEGA|START:STOP:STEP",
                     help="drive angular frequency, or a range to sweep (default: the preset's)")
    bif.add_argument("--from-rest", action="store_true", help="start every level from rest (parallel)")
    bif.add_argument("--ramp-levels", type=opt.count, default=8,
                     help="unanalysed steps raising F1 from 0 to the first level (continuation)")
    bif.add_argument("--ramp-periods", type=opt.count, default=50,
                     help=f"periods of each ramp step (<= {opt.MAX_PERIODS})")
    bif.add_argument("--workers", type=opt.count, help="processes for --from-rest (default: all cores)")
    bif.add_argument("--scheduler", metavar="ADDRESS",
                     help="Dask scheduler tcp://HOST:PORT for --from-rest (needs granbeam[dask]; default: local)")
    bif.add_argument("--out", type=Path, metavar="DIR", help="folder for bifurcation.png, .csv and sweep.json (default: no files)")

    thr = opt.add_command(
        subparsers, "threshold", handler="analysis.route_cli:run_threshold",
        help="chaos threshold by continuation and refinement, against Melnikov",
        description="Find the first chaotic F1 by a coarse continuation sweep refined around the "
        "first chaotic level; compare with the Melnikov threshold (MODEL.md section 5).",
        examples=["granbeam threshold --q 1.3",
                  "granbeam threshold --orders 1.2,1.5 --start 0.3 --stop 0.5 --coarse-step 0.005",
                  "granbeam threshold --orders study --out fig6/"])
    _add_common(thr)
    thr.add_argument("--orders", help="comma-separated orders q, or 'study' for 1.1 .. 1.9 (figure 6) "
                     "(default: --q or the preset's)")
    thr.add_argument("--omega", type=opt.number, help="drive angular frequency (default: the preset's)")
    thr.add_argument("--start", type=opt.number, default=0.36, help="first coarse level F1")
    thr.add_argument("--stop", type=opt.number, default=0.6, help="last coarse level F1")
    thr.add_argument("--coarse-step", type=opt.number, default=0.002, help="F1 step of the coarse sweep")
    thr.add_argument("--fine-step", type=opt.number, default=0.0002, help="F1 step of the refinement")
    thr.add_argument("--workers", type=opt.count, help="processes for several orders (default: all cores)")
    thr.add_argument("--scheduler", metavar="ADDRESS",
                     help="Dask scheduler tcp://HOST:PORT (needs granbeam[dask]; default: local)")
    thr.add_argument("--out", type=Path, metavar="DIR", help="folder for figures 3-6 and their CSV/JSON data (default: no files)")

    lya = opt.add_command(
        subparsers, "lyapunov", handler="analysis.route_cli:run_lyapunov",
        help="Lyapunov exponents and the 0-1 test at one drive",
        description="Ramp the drive up to F1 (or start from rest), settle, then estimate the largest "
        "Lyapunov exponents (Benettin on the solver's tangent map) and the 0-1 test on the section.",
        examples=["granbeam lyapunov --F1 0.45",
                  "granbeam lyapunov --F1 0.3 --q 1.5 --count 2 --periods 800 --json",
                  "granbeam lyapunov --preset experiment-h45 --F1 5 --modes 3"])
    opt.add_preset(lya)
    opt.add_order(lya)
    lya.add_argument("--F1", type=opt.number, required=True,
                     help="drive amplitude (N; per unit mass for 'validation')")
    lya.add_argument("--omega", type=opt.number, help="drive angular frequency (default: the preset's)")
    lya.add_argument("--settle", type=opt.count, default=200, help="forcing periods before measuring")
    lya.add_argument("--periods", type=opt.count, default=400,
                     help=f"forcing periods measured (64 .. {opt.MAX_PERIODS})")
    lya.add_argument("--count", type=opt.count, default=1, help="number of exponents (1 .. 2 x modes)")
    lya.add_argument("--from-rest", action="store_true", help="no ramp: F1 applied from rest")
    opt.add_step(lya)
    lya.add_argument("--modes", type=opt.count,
                     help="coupled Galerkin modes 1..12 of a physical preset's beam (default: the "
                     "single-mode model); --F1 stays the first mode's modal force, F0 = F1 / sin(pi xi/L)")
    opt.add_json(lya)


def _check_scheduler(address: str | None) -> None:
    """A Dask scheduler must answer now, not after the sweep has been set up."""
    if address is None:
        return
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if parts.scheme not in ("tcp", "tls") or not host or port is None:
        raise opt.OptionError("--scheduler", f"= {address!r}: expected tcp://HOST:PORT")
    try:
        with socket.create_connection((host, port), timeout=3.0):
            pass
    except OSError as error:
        raise opt.OptionError("--scheduler", f"{address}: no Dask scheduler answers there "
                              f"({error.strerror or error}); start one or leave --scheduler out") from None
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise opt.OptionError("--scheduler", "needs the Dask extra: pip install 'granbeam[dask]'") from None


def _check_counts(args: argparse.Namespace) -> None:
    if args.hold > opt.MAX_PERIODS:
        raise ParameterError("--hold", args.hold, f"<= {opt.MAX_PERIODS} periods")
    if args.samples > opt.MAX_SAMPLES_PER_PERIOD:
        raise ParameterError("--samples", args.samples, f"<= {opt.MAX_SAMPLES_PER_PERIOD}")
    if getattr(args, "ramp_periods", 0) > opt.MAX_PERIODS:
        raise ParameterError("--ramp-periods", args.ramp_periods, f"<= {opt.MAX_PERIODS} periods")
    if getattr(args, "ramp_levels", 0) > 1000:
        raise ParameterError("--ramp-levels", args.ramp_levels, "<= 1000")
    if args.workers is not None and args.workers < 1:
        raise ParameterError("--workers", args.workers, "an integer >= 1")
    if args.step is not None:
        opt.check_range("--step", args.step, 0.0, low_open=True)


def _steps_per_period(args: argparse.Namespace, omega: float | None) -> float:
    """Integration steps a forcing period at the step the sweep will use."""
    preset = opt.preset_from_args(args)
    omega = preset.drive.angular_frequency if omega is None else omega
    step = preset.step if args.step is None else args.step
    if not omega > 0.0:
        return 1.0
    return max(1.0, 2.0 * math.pi / omega / step)


def _template(args, values, parameter=None, fixed=None, mode=None, **extra):
    from .sweep import ControlParameter, SweepConfig, SweepMode

    with opt.named():
        return SweepConfig(preset=args.preset, order=args.q, parameter=parameter or ControlParameter.AMPLITUDE,
                           values=values, fixed=fixed, mode=mode or SweepMode.CONTINUATION,
                           hold_periods=args.hold, analysis_periods=args.window,
                           samples_per_period=args.samples, step=args.step,
                           lyapunov=not args.no_lyapunov, **extra)


def _sweep_cost(args, levels: int, omega: float | None, ramp: int = 0) -> None:
    periods = levels * args.hold + ramp
    opt.check_steps(periods * _steps_per_period(args, omega), opt.MAX_SWEEP_STEPS,
                    f"granbeam {args.command}",
                    "sweep fewer levels, shorten --hold or --ramp-periods, or raise --step")


def run_bifurcation(args: argparse.Namespace) -> int:
    _check_counts(args)
    amplitudes = parse_range(args.F1, "--F1")
    omegas = parse_range(args.omega, "--omega") if args.omega is not None else None
    sweep_omega = omegas is not None and len(omegas) > 1
    if sweep_omega and len(amplitudes) > 1:
        raise opt.OptionError("--omega", f"= {args.omega}: one value when --F1 is a range (sweep one parameter)")
    for value in amplitudes:
        opt.check_range("--F1", value, 0.0)
    for value in omegas or ():
        opt.check_range("--omega", value, 0.0, low_open=True)
    if args.out is not None:
        opt.output_dir(args.out, "--out")
    _check_scheduler(args.scheduler)
    ramp = 0 if args.from_rest else args.ramp_levels * args.ramp_periods
    _sweep_cost(args, len(omegas if sweep_omega else amplitudes), min(omegas) if omegas else None, ramp)

    from .sweep import ControlParameter, SweepMode, run_from_rest, run_sweep
    from .thresholds import plot_bifurcation, write_bifurcation_csv, write_json

    if sweep_omega:
        parameter, values, fixed = ControlParameter.FREQUENCY, omegas, amplitudes[0]
    else:
        parameter, values = ControlParameter.AMPLITUDE, amplitudes
        fixed = omegas[0] if omegas else None
    mode = SweepMode.FROM_REST if args.from_rest else SweepMode.CONTINUATION
    config = _template(args, values, parameter, fixed, mode, ramp_levels=args.ramp_levels,
                       ramp_periods=args.ramp_periods)
    start = time.perf_counter()
    progress = opt.progress_enabled(args)
    with opt.named():
        if mode is SweepMode.FROM_REST:
            result = run_from_rest(config, workers=args.workers, scheduler=args.scheduler, progress=progress)
        else:
            result = run_sweep(config, progress=progress)
    wall = time.perf_counter() - start
    amplitude = parameter is ControlParameter.AMPLITUDE
    report = {
        "preset": args.preset, "q": result.order, "parameter": parameter.value, "mode": mode.value,
        "step": result.step, "hold_periods": config.hold_periods, "window_periods": config.analysis_periods,
        "levels": [lv.summary() for lv in result.levels],
        "chaos_threshold_F1": result.chaos_threshold if amplitude else None,
        "chaos_threshold_omega": None if amplitude else result.chaos_threshold,
        "escape_F1": result.escape_value if amplitude else None,
        "wall_s": wall,
    }
    if args.out is not None:
        out = Path(args.out)
        tag = "F1" if amplitude else "omega"
        plot_bifurcation(result.levels, result.order, out / "bifurcation.png", parameter=tag)
        write_bifurcation_csv(result.levels, out / "bifurcation.csv")
        write_json(report, out / "sweep.json")
        report["out"] = str(out)
    if args.json:
        print(json.dumps(opt.json_ready(report)))
        return 0
    preset = opt.preset_from_args(args)
    force, _, wunit = ("N", "s", "rad/s") if preset.physical else ("", "", "")
    rate = "1/s" if preset.physical else "per time unit"
    print(f"{args.preset}, q = {opt.fmt(result.order)}"
          + ("" if preset.physical else " (per unit mass, dimensionless time)"))
    for level in report["levels"]:
        le = "" if level["lyapunov"] is None else f"  LE = {level['lyapunov']:+.4f} {rate}"
        sym = {True: "symmetric", False: "asymmetric", None: ""}[level["symmetric"]]
        print(f"F1 = {opt.fmt(level['F1'], force)}  omega = {opt.fmt(level['omega'], wunit)}  "
              f"{level['label']:<12}{sym:<11}{le}")
    if amplitude:
        found = f"chaos threshold F1 = {opt.fmt(result.chaos_threshold, force, none='none (no chaotic level)')}"
        found += f"; escape F1 = {opt.fmt(result.escape_value, force, none='none (no level escaped)')}"
    else:
        found = f"chaos threshold omega = {opt.fmt(result.chaos_threshold, wunit, none='none (no chaotic level)')}"
    print(f"{found}; {wall:.1f} s")
    return 0


def _orders(args) -> list[float]:
    if args.orders is None:
        return [args.q if args.q is not None else opt.preset_from_args(args).oscillator.order]
    if args.orders.strip() == "study":
        from .thresholds import STUDY_ORDERS

        return list(STUDY_ORDERS)
    try:
        orders = [float(x) for x in args.orders.split(",") if x.strip()]
    except ValueError:
        raise opt.OptionError("--orders", f": expected comma-separated numbers in (1, 2) or 'study', "
                              f"got {args.orders!r}") from None
    if not orders:
        raise opt.OptionError("--orders", ": expected at least one order, got ''")
    from fmu_model.parameters import check_order

    return [check_order("--orders", q) for q in orders]


def run_threshold(args: argparse.Namespace) -> int:
    _check_counts(args)
    orders = _orders(args)
    if args.omega is not None:
        opt.check_range("--omega", args.omega, 0.0, low_open=True)
    for name, value in (("--start", args.start), ("--coarse-step", args.coarse_step),
                        ("--fine-step", args.fine_step)):
        opt.check_range(name, value, 0.0, low_open=True)
    if not args.stop > args.start:
        raise ParameterError("--stop", args.stop, f"> --start = {args.start:g}")
    if not args.fine_step < args.coarse_step:
        raise ParameterError("--fine-step", args.fine_step, f"< --coarse-step = {args.coarse_step:g}")
    coarse = (args.stop - args.start) / args.coarse_step + 1
    fine = args.coarse_step / args.fine_step + 1
    for name, levels in (("--start/--stop/--coarse-step", coarse), ("--coarse-step/--fine-step", fine)):
        if levels > MAX_LEVELS:
            raise opt.OptionError(name, f": {levels:.3g} levels is more than the limit of {MAX_LEVELS}")
    if args.out is not None:
        opt.output_dir(args.out, "--out")
    _check_scheduler(args.scheduler)
    _sweep_cost(args, round(len(orders) * (coarse + fine)), args.omega, 8 * 50 * len(orders))

    from dataclasses import replace

    from .thresholds import ThresholdOptions, find_threshold, threshold_table, write_route_outputs

    template = _template(args, (0.0,), fixed=args.omega)  # levels come from ThresholdOptions
    with opt.named():
        options = ThresholdOptions(start=args.start, stop=args.stop, coarse_step=args.coarse_step,
                                   fine_step=args.fine_step, template=template)
        for q in orders:
            replace(template, order=q)  # validates each order before any work starts
    start = time.perf_counter()
    progress = opt.progress_enabled(args)
    with opt.named():
        if len(orders) == 1 and args.scheduler is None:
            results = [find_threshold(args.preset, orders[0], options, args.omega, progress=progress)]
        else:
            results = threshold_table(args.preset, orders, options, args.omega, workers=args.workers,
                                      scheduler=args.scheduler, progress=progress)
    wall = time.perf_counter() - start
    rows = [r.summary() for r in results]
    report = dict(rows[0]) if len(rows) == 1 else {"preset": args.preset}
    report.update(table=rows, wall_s=wall)
    if args.out is not None:
        report["files"] = [str(p) for p in write_route_outputs(results, args.out, typical_order=orders[0])]
    if args.json:
        print(json.dumps(opt.json_ready(report)))
        return 0
    physical = opt.preset_from_args(args).physical
    unit = "(N)" if physical else "(per unit mass)"
    print(f"{args.preset}: thresholds F1 {unit}")
    print(f"{'q':>5} {'threshold F1':>13} {'Melnikov F1':>12} {'ratio':>6} {'escape F1':>10}  note")
    for row in rows:
        def cell(x, spec):
            return format(x, spec) if x is not None else format("-", ">" + spec.split(".")[0])
        print(f"{row['q']:5.2f} {cell(row['threshold_F1'], '13.5f')} {cell(row['melnikov_F1'], '12.5f')} "
              f"{cell(row['ratio_numerical_to_melnikov'], '6.3f')} {cell(row['escape_F1'], '10.4f')}  "
              f"{row.get('note') or ''}")
    print(f"{wall:.1f} s")
    return 0


def _lyapunov_config(args, amplitude: float):
    from .sweep import SweepConfig

    with opt.named():
        return SweepConfig(preset=args.preset, order=args.q, values=(amplitude,), fixed=args.omega,
                           step=args.step, hold_periods=max(args.settle, 65),
                           ramp_levels=0 if args.from_rest else 8)


def _modal_lyapunov_setup(args, config):
    """``--modes N``: the first N coupled sine modes of the preset's beam (MODEL.md section 3,
    several modes) on the sweep's step; the drive is the point force F0 = F1 / sin(pi xi / L)
    at the rig's drive position. Returns (solver, config whose levels are F0)."""
    from fmu_model.modes import ModalSystemSolver, beam_modal_system
    from fmu_model.solver import SolverOptions

    from .sweep import sweep_step

    preset = config.build_preset()
    if not preset.physical:
        raise opt.OptionError("--modes", f"= {args.modes} needs a physical preset "
                              f"({', '.join(opt.PHYSICAL_PRESETS)}); '{args.preset}' has no beam")
    if preset.beam_system.mode != 1:
        raise opt.OptionError("--modes", f"= {args.modes} needs a preset projected on the first mode")
    with opt.named():
        system = beam_modal_system(preset.beam_system, args.modes)
    point_force = args.F1 / preset.beam_system.drive_factor
    config = _lyapunov_config(args, point_force)
    solver = ModalSystemSolver(system, SolverOptions(step=sweep_step(config), tolerance=config.tolerance))
    return solver, config


def _midspan(solver, modal):
    """w(L/2) = sum_n sin(n pi / 2) U_n (m) from modal amplitudes (samples, N); U itself for one mode."""
    import numpy as np

    if modal.ndim == 1:
        return modal
    n = np.arange(1, modal.shape[1] + 1)
    return modal @ np.sin(n * math.pi / 2.0)


def _check_lyapunov(args: argparse.Namespace) -> None:
    """Every lyapunov option, before the numerics load."""
    opt.preset_from_args(args)
    opt.check_range("--F1", args.F1, 0.0)
    if args.omega is not None:
        opt.check_range("--omega", args.omega, 0.0, low_open=True)
    if args.step is not None:
        opt.check_range("--step", args.step, 0.0, low_open=True)
    opt.check_count("--settle", args.settle, 0, opt.MAX_PERIODS)
    opt.check_count("--periods", args.periods, 64, opt.MAX_PERIODS)
    opt.check_count("--count", args.count, 1, 24)
    if args.modes is not None:
        opt.check_count("--modes", args.modes, 1, 12)
    ramp = 0 if args.from_rest else 8 * 50
    periods = args.settle + 2 * args.periods + ramp  # the measurement runs twice: exponents, then the section
    opt.check_steps(periods * _steps_per_period(args, args.omega) * (args.modes or 1), opt.MAX_SWEEP_STEPS,
                    "--settle/--periods/--step", "measure fewer periods or raise --step")


def _lyapunov_ramp(solver, state, config, args):
    """The ramp up to --F1, its escape named as what the user can change."""
    from .sweep import ramp

    try:
        return ramp(solver, state, config)
    except ParameterError as error:
        if error.name != "ramp_levels":
            raise opt.as_option(error) from None
        raise opt.OptionError("--F1", f"= {args.F1:g}: the ramp up to it left the well ({error.allowed}); "
                              "lower --F1, or pass --from-rest") from None


def run_lyapunov(args: argparse.Namespace) -> int:
    _check_lyapunov(args)
    from .classify import ClassifierOptions, classify
    from .lyapunov import lyapunov_exponents
    from .sweep import build_solver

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
        state = _lyapunov_ramp(solver, state, config, args)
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
        import numpy as np

        with opt.named():
            estimate = lyapunov_exponents(solver, state, args.periods * period, drive=drive,
                                          count=args.count, renorm_every=64)
        steps = round(period / solver.options.step)
        sp = config.samples_per_period
        traj = solver.run(state, args.periods * period, drive=drive, record_every=steps // sp)
    if not escaped and (traj.escaped or traj.status.value != "completed"):
        escaped = True  # left the well (or the step failed) during the measurement
        report.update(status=traj.status.value, exponents=None, zero_one=None,
                      label="escaped" if traj.escaped else "not settled")
    elif not escaped:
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
    report["wall_s"] = time.perf_counter() - start
    print_lyapunov(report, args)
    return 0


def print_lyapunov(report: dict, args: argparse.Namespace) -> None:
    if args.json:
        print(json.dumps(opt.json_ready(report)))
        return
    physical = opt.preset_from_args(args).physical
    force = "N" if physical else "(per unit mass)"
    rate = "1/s" if physical else "per time unit"
    if report["exponents"] is None:
        what = "escaped over the saddle" if report["label"] == "escaped" else f"stopped ({report['status']})"
        print(f"F1 = {opt.fmt(args.F1, force)}: {what}; no exponent measured")
        return
    modes = "" if args.modes is None else f", {args.modes} modes (F0 = {opt.fmt(report['F0'], 'N')})"
    k_value = report["zero_one"]
    k_text = "not computed (periodic section)" if k_value is None or not math.isfinite(k_value) else f"{k_value:.3f}"
    print(f"F1 = {opt.fmt(args.F1, force)}{modes}, q = {opt.fmt(report['q'])}: exponents "
          + ", ".join(f"{x:+.5f}" for x in report["exponents"])
          + f" ({rate}), 0-1 test K = {k_text}, class {report['label']}")
