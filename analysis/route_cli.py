"""``granbeam bifurcation | threshold | lyapunov``: the route to chaos (docs/model.md section 6).

See docs/route-to-chaos.md. Units are the preset's (per unit mass for
'validation'); every bad value exits with status 2 and names its option.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from granbeam.fmu_model import cli_options as opt
from granbeam.fmu_model.errors import ParameterError

# The numerics (sweep, thresholds, lyapunov, classify, modes) load inside the handlers:
# building the parser must not import numba. Keep this module's top imports light.

STUDY_ORDER_COUNT = 9  # granbeam.analysis.thresholds.STUDY_ORDERS: q = 1.1 .. 1.9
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
    opt.add_parameters(parser)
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
        subparsers, "bifurcation", handler="granbeam.analysis.route_cli:run_bifurcation",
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
    opt.add_frequency(bif, ranges=True)
    bif.add_argument("--from-rest", action="store_true", help="start every level from rest (parallel)")
    bif.add_argument("--ramp-levels", type=opt.count, default=8,
                     help="unanalysed steps raising F1 from 0 to the first level (continuation)")
    bif.add_argument("--ramp-periods", type=opt.count, default=50,
                     help=f"periods of each ramp step (<= {opt.MAX_PERIODS})")
    bif.add_argument("--workers", type=opt.count, help="processes for --from-rest (default: all cores)")
    bif.add_argument("--scheduler", metavar="ADDRESS",
                     help="Dask scheduler tcp://HOST:PORT for --from-rest (needs granbeam[dask]; default: local)")
    bif.add_argument("--out", type=Path, metavar="DIR", help="folder for bifurcation.png, .csv and sweep.json (default: no files)")
    bif.add_argument("--reference", type=opt.number, metavar="F1",
                     help="a reference threshold (e.g. a published one) to mark on bifurcation.png (default: none)")

    thr = opt.add_command(
        subparsers, "threshold", handler="granbeam.analysis.route_cli:run_threshold",
        help="chaos threshold by continuation and refinement, against Melnikov",
        description="Find the first chaotic F1 by a coarse continuation sweep refined around the "
        "first chaotic level; compare with the Melnikov threshold (docs/model.md section 5). With "
        "--frequencies (or --omegas) do it at each drive frequency of a band: the threshold against "
        "frequency (the study's figure 10). An order or frequency that escapes without chaos is "
        "explained in numbers (escape against Melnikov, the beads' scaled damping).",
        examples=["granbeam threshold --q 1.3",
                  "granbeam threshold --orders 1.2,1.5 --start 0.3 --stop 0.5 --coarse-step 0.005",
                  "granbeam threshold --orders study --out fig6/",
                  "granbeam threshold --preset experiment-h45 --frequencies 300:400:25 --out fig10/",
                  "granbeam threshold --omegas 0.76:0.84:0.02 --json"])
    _add_common(thr)
    thr.add_argument("--orders", help="comma-separated orders q, or 'study' for 1.1 .. 1.9 (figure 6) "
                     "(default: --q or the preset's)")
    opt.add_frequency(thr)
    thr.add_argument("--start", type=opt.number, help="first coarse level F1 (default: per preset, "
                     "0.36 for validation; 0.4 x the Melnikov F1 in N for a physical preset, at each "
                     "frequency of a band)")
    thr.add_argument("--stop", type=opt.number, help="last coarse level F1 (default: 0.6; 4 x the Melnikov F1)")
    thr.add_argument("--coarse-step", type=opt.number,
                     help="F1 step of the coarse sweep (default: 0.002; the Melnikov F1 / 25)")
    thr.add_argument("--fine-step", type=opt.number,
                     help="F1 step of the refinement (default: 0.0002; the Melnikov F1 / 250)")
    thr.add_argument("--fig5", metavar="LEVELS",
                     help="figure 5 levels with --out: comma-separated labels (P1, P2, chaos) or F1 "
                     "values (default: P1, P2, P4, P8, chaos as found)")
    thr.add_argument("--workers", type=opt.count, help="processes for several orders (default: all cores)")
    thr.add_argument("--scheduler", metavar="ADDRESS",
                     help="Dask scheduler tcp://HOST:PORT (needs granbeam[dask]; default: local)")
    thr.add_argument("--frequencies", metavar="START:STOP:STEP",
                     help="a band of drive frequencies (Hz; physical presets): the numerical, Melnikov and "
                     "escape thresholds at each, at one --q (figure 10; default: one frequency)")
    thr.add_argument("--omegas", metavar="START:STOP:STEP",
                     help="the same band as drive angular frequencies (dimensionless for 'validation'; "
                     "default: one frequency)")
    thr.add_argument("--measured", type=Path, metavar="FILE.csv",
                     help="measured thresholds to draw on the band's figure: a CSV with a header naming f (Hz), "
                     "F0 (N) and optionally label (default: none)")
    thr.add_argument("--out", type=Path, metavar="DIR", help="folder for figures 3-6 (or, with a band, figure 10) "
                     "and their CSV/JSON data (default: no files)")

    lya = opt.add_command(
        subparsers, "lyapunov", handler="granbeam.analysis.route_cli:run_lyapunov",
        help="Lyapunov exponents and the 0-1 test at one drive",
        description="Ramp the drive up to F1 (or start from rest), settle, then estimate the largest "
        "Lyapunov exponents (Benettin on the solver's tangent map) and the 0-1 test on the section.",
        examples=["granbeam lyapunov --F1 0.45",
                  "granbeam lyapunov --F1 0.3 --q 1.5 --count 2 --periods 800 --json",
                  "granbeam lyapunov --preset experiment-h45 --F1 5 --modes 3"])
    opt.add_preset(lya)
    opt.add_parameters(lya)
    opt.add_order(lya)
    lya.add_argument("--F1", type=opt.number, required=True,
                     help="drive amplitude (N; per unit mass for 'validation')")
    opt.add_frequency(lya)
    lya.add_argument("--settle", type=opt.count, default=200, help="forcing periods before measuring")
    lya.add_argument("--periods", type=opt.count, default=400,
                     help=f"forcing periods measured (64 .. {opt.MAX_PERIODS})")
    lya.add_argument("--count", type=opt.count, default=1,
                     help="number of exponents, the largest first (1 .. 24, and at most the tangent "
                     "dimension: 3 + memory terms a mode, 3 a mode without the beads' memory)")
    lya.add_argument("--from-rest", action="store_true", help="no ramp: F1 applied from rest")
    opt.add_step(lya)
    lya.add_argument("--modes", type=opt.count,
                     help="coupled Galerkin modes 1..12 of a physical preset's beam (default: the "
                     "single-mode model); --F1 stays the first mode's modal force, F0 = F1 / sin(pi xi/L)")
    lya.add_argument("--plot", type=Path, metavar="FILE.png",
                     help="also draw the exponents' convergence over the measured periods (default: no figure)")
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


def _omega_from_frequency(args: argparse.Namespace) -> None:
    """``--frequency HZ`` (physical presets) -> ``args.omega`` in rad/s, checked as --frequency;
    every later use reads ``args.omega`` only."""
    if getattr(args, "frequency", None) is not None:
        args.omega = opt.omega_from_args(opt.preset_from_args(args), args)
        args.frequency = None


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
                           lyapunov=not args.no_lyapunov, load=opt.load_from_args(args), **extra)


def _sweep_cost(args, levels: int, omega: float | None, ramp: int = 0) -> None:
    periods = levels * args.hold + ramp
    opt.check_steps(periods * _steps_per_period(args, omega), opt.MAX_SWEEP_STEPS,
                    f"granbeam {args.command}",
                    "sweep fewer levels, shorten --hold or --ramp-periods, or raise --step")


def run_bifurcation(args: argparse.Namespace) -> int:
    _check_counts(args)
    amplitudes = parse_range(args.F1, "--F1")
    omega_option, omegas = opt.omega_levels_from_args(opt.preset_from_args(args), args, parse_range)
    sweep_omega = omegas is not None and len(omegas) > 1
    if sweep_omega and len(amplitudes) > 1:
        raise opt.OptionError(omega_option, f"= {args.omega or args.frequency}: one value when --F1 is a "
                              "range (sweep one parameter)")
    for value in amplitudes:
        opt.check_range("--F1", value, 0.0)
    if args.out is not None:
        opt.output_dir(args.out, "--out", writes=("*.csv", "*.json", "*.png"))
    _check_scheduler(args.scheduler)
    ramp = 0 if args.from_rest else args.ramp_levels * args.ramp_periods
    _sweep_cost(args, len(omegas if sweep_omega else amplitudes), min(omegas) if omegas else None, ramp)

    from .sweep import ControlParameter, SweepMode, run_from_rest, run_sweep
    from .thresholds import write_bifurcation_csv, write_json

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
        marks = {}
        if amplitude:
            from .thresholds import melnikov_threshold

            marks = {"threshold": result.chaos_threshold, "melnikov": melnikov_threshold(config),
                     "reference": args.reference}
            report["melnikov_F1"] = marks["melnikov"]
        from .figures.route import plot_bifurcation  # matplotlib only when drawing

        plot_bifurcation(result.levels, config, out / "bifurcation.png", **marks)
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
        hertz = f" (f = {opt.fmt(level['omega'] / (2.0 * math.pi), 'Hz')})" if preset.physical else ""
        print(f"F1 = {opt.fmt(level['F1'], force)}  omega = {opt.fmt(level['omega'], wunit)}{hertz}  "
              f"{level['label']:<12}{sym:<11}{le}")
    if amplitude:
        found = f"chaos threshold F1 = {opt.fmt(result.chaos_threshold, force, none='none (no chaotic level)')}"
        found += f"; escape F1 = {opt.fmt(result.escape_value, force, none='none (no level escaped)')}"
    else:
        found = f"chaos threshold omega = {opt.fmt(result.chaos_threshold, wunit, none='none (no chaotic level)')}"
    print(f"{found}; wall time {wall:.1f} s")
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
    from granbeam.fmu_model.parameters import check_order

    return [check_order("--orders", q) for q in orders]


def _threshold_range(args, order: float, omega: float | None = None) -> tuple[float, float, float, float]:
    """(start, stop, coarse step, fine step): the options given, else the preset's defaults at
    ``order`` and ``omega`` (default ``--omega``; ``granbeam.analysis.thresholds.search_range``)."""
    from .thresholds import search_range

    preset = opt.preset_from_args(args).with_order(order)
    defaults = search_range(preset, args.omega if omega is None else omega)
    given = (args.start, args.stop, args.coarse_step, args.fine_step)
    return tuple(d if g is None else g for g, d in zip(given, defaults))


def _step_failed(result: ThresholdResult) -> LevelResult | None:
    """The first level whose step failed (the sweep stopped there), if any."""
    from granbeam.fmu_model.solver import RunStatus

    return next((lv for lv in result.all_levels() if lv.status is RunStatus.STEP_TOO_LARGE), None)


def _retry_finer(result: ThresholdResult, args, options: ThresholdOptions,
                 progress: bool, omega: float | None = None) -> tuple[ThresholdResult, dict]:
    """The order again at half the step (a step failure is numerical: a finer step may carry the
    continuation past it). Returns the result to report and what was tried."""
    from dataclasses import replace

    from .thresholds import find_threshold

    failed = _step_failed(result)
    step = result.coarse.step / 2.0
    retried = find_threshold(args.preset, result.order,
                             replace(options, template=replace(options.template, step=step)),
                             args.omega if omega is None else omega, progress=progress)
    again = _step_failed(retried)
    record = {"step": result.coarse.step, "failed_at_F1": failed.amplitude, "retry_step": retried.coarse.step,
              "retry_failed_at_F1": again.amplitude if again is not None else None}
    return retried, record


def _retry_failed_steps(results, options, args, progress: bool, by_frequency: bool) -> tuple[list, list]:
    """Each result whose step failed, again at half the step (``_retry_finer``), said on stderr
    unless --json; ``options`` one per result, ``by_frequency``: results of a band (else of
    orders). Returns (the results to report, what was retried: None where nothing was)."""
    results, retries = list(results), []
    for i, r in enumerate(results):
        retry = None
        failed = _step_failed(r)
        if failed is not None:
            if not args.json:
                where, what = (f"omega = {r.angular_frequency:.6g}", "frequency") if by_frequency \
                    else (f"q = {r.order:g}", "order")
                print(f"{where}: the step failed at F1 = {failed.amplitude:.5g}; "
                      f"retrying this {what} at step {r.coarse.step / 2:.4g}", file=sys.stderr)
            results[i], retry = _retry_finer(r, args, options[i], progress,
                                             omega=r.angular_frequency if by_frequency else None)
        retries.append(retry)
    return results, retries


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


def _band(args: argparse.Namespace) -> tuple[float, ...] | None:
    """``--frequencies`` (Hz) or ``--omegas`` as angular frequencies, checked; None without a band."""
    given = [name for name, value in (("--frequencies", args.frequencies), ("--omegas", args.omegas))
             if value is not None]
    if args.measured is not None and not given:
        raise opt.OptionError("--measured", "draws on the band's figure: give --frequencies (and --out)")
    if not given:
        return None
    option = given[0]
    if len(given) > 1:
        raise opt.OptionError("--omegas", "and --frequencies give the same band: use one")
    if args.omega is not None:
        raise opt.OptionError(option, "is a band of frequencies: leave out --omega and --frequency")
    if args.orders is not None:
        raise opt.OptionError(option, "runs at one order: give --q, not --orders")
    preset = opt.preset_from_args(args)
    text = args.frequencies if option == "--frequencies" else args.omegas
    values = parse_range(text, option)
    if option == "--frequencies" and not preset.physical:
        raise opt.OptionError("--frequencies", f"= {text} needs a physical preset ({', '.join(opt.PHYSICAL_PRESETS)}); "
                              f"'{preset.name}' is per unit mass: use --omegas")
    for value in values:
        opt.check_range(option, value, 0.0, low_open=True, unit="Hz" if option == "--frequencies" else "")
    if args.measured is not None and not preset.physical:
        raise opt.OptionError("--measured", f"holds F0 in N against f in Hz: needs a physical preset "
                              f"({', '.join(opt.PHYSICAL_PRESETS)})")
    return tuple(2.0 * math.pi * v for v in values) if option == "--frequencies" else values


def _checked_range(args, order: float, omega: float | None) -> tuple[float, float, float, float, float, float]:
    """(start, stop, coarse, fine, coarse levels, fine levels) of one search, checked."""
    start, stop, coarse, fine = _threshold_range(args, order, omega)
    if not stop > start:
        raise ParameterError("--stop", stop, f"> --start = {start:g}")
    if not fine < coarse:
        raise ParameterError("--fine-step", fine, f"< --coarse-step = {coarse:g}")
    coarse_levels = (stop - start) / coarse + 1
    fine_levels = coarse / fine + 1
    for name, levels in (("--start/--stop/--coarse-step", coarse_levels), ("--coarse-step/--fine-step", fine_levels)):
        if levels > MAX_LEVELS:
            raise opt.OptionError(name, f": {levels:.3g} levels is more than the limit of {MAX_LEVELS}")
    return start, stop, coarse, fine, coarse_levels, fine_levels


def _why_no_chaos(result: ThresholdResult, args) -> dict | None:
    """The explanation (``granbeam.analysis.explain``) of an order or frequency that escaped
    without chaos and without a failed step; None otherwise."""
    if result.threshold_F1 is not None or result.escape_F1 is None or _step_failed(result) is not None:
        return None
    from .classify import ResponseClass
    from .explain import escape_without_chaos

    preset = opt.preset_from_args(args).with_order(result.order)
    bounded = [lv for lv in result.all_levels() if lv.state is not None and lv.amplitude < result.escape_F1]
    periods = [lv.response.period for lv in bounded if lv.response.kind is ResponseClass.PERIODIC]
    why = escape_without_chaos(preset.oscillator, result.angular_frequency, result.escape_F1,
                               preset.beam_system.drive_factor if preset.physical else None,
                               highest_period=max(periods) if periods else None,
                               last_regular_F1=bounded[-1].amplitude if bounded else None)
    return {"sentence": why.sentence(), "escape": why.escape_force, "melnikov": why.melnikov_force,
            "fractional_b": why.fractional, "q": why.order, "Omega": why.scaled_frequency,
            "damping_ratio": why.damping_ratio, "fractional_damping_ratio": why.fractional_damping_ratio,
            "reference_damping": why.reference_damping, "highest_period": why.highest_period}


def _check_search_options(args: argparse.Namespace) -> None:
    """``--start``, ``--stop``, ``--coarse-step``, ``--fine-step``: each > 0 where given."""
    for name, value in (("--start", args.start), ("--stop", args.stop), ("--coarse-step", args.coarse_step),
                        ("--fine-step", args.fine_step)):
        if value is not None:
            opt.check_range(name, value, 0.0, low_open=True)


def _range_of(options) -> dict:
    """A search's F1 range (``ThresholdOptions``) as the JSON report gives it."""
    return {"start": options.start, "stop": options.stop, "coarse_step": options.coarse_step,
            "fine_step": options.fine_step}


def run_threshold(args: argparse.Namespace) -> int:
    _check_counts(args)
    _omega_from_frequency(args)
    band = _band(args)
    if band is not None:
        return _run_band(args, band)
    orders = _orders(args)
    if args.omega is not None:
        opt.check_range("--omega", args.omega, 0.0, low_open=True)
    _check_search_options(args)
    fig5 = _fig5_levels(args.fig5)
    checked = [_checked_range(args, q, args.omega) for q in orders]  # a physical preset's follow each order's Melnikov F1
    ranges = [c[:4] for c in checked]
    total_levels = sum(c[4] + c[5] for c in checked)
    if args.out is not None:
        opt.output_dir(args.out, "--out", writes=("*.csv", "*.json", "*.png"))
    _check_scheduler(args.scheduler)
    _sweep_cost(args, round(total_levels), args.omega, 8 * 50 * len(orders))

    from dataclasses import replace

    from .thresholds import ThresholdOptions, find_threshold, threshold_table

    template = _template(args, (0.0,), fixed=args.omega)  # levels come from ThresholdOptions
    with opt.named():
        for q in orders:
            replace(template, order=q)  # validates each order before any work starts
        per_order = [ThresholdOptions(start=start, stop=stop, coarse_step=coarse, fine_step=fine, template=template)
                     for start, stop, coarse, fine in ranges]
    options = per_order[0]
    began = time.perf_counter()
    progress = opt.progress_enabled(args)
    with opt.named():
        if len(orders) == 1 and args.scheduler is None:
            results = [find_threshold(args.preset, orders[0], options, args.omega, progress=progress)]
        else:
            results = threshold_table(args.preset, orders, per_order, args.omega, workers=args.workers,
                                      scheduler=args.scheduler, progress=progress)
        results, retries = _retry_failed_steps(results, per_order, args, progress, by_frequency=False)
    wall = time.perf_counter() - began
    preset = opt.preset_from_args(args)
    factor = preset.beam_system.drive_factor if preset.physical else None
    unit = " N" if preset.physical else ""
    rows = []
    for r, retry, o in zip(results, retries, per_order):
        row = r.summary()
        row.update(verdict=_verdict(r, o, retry, unit, factor), retry=retry, range=_range_of(o),
                   step_failed_F1=_step_failed(r).amplitude if _step_failed(r) is not None else None,
                   why_no_chaos=_why_no_chaos(r, args))
        rows.append(row)
    report = dict(rows[0]) if len(rows) == 1 else {"preset": args.preset}
    report.update(table=rows, wall_s=wall, range=_range_of(options))
    if args.out is not None:
        from .figures.route import write_route_outputs  # matplotlib only when drawing

        report["files"] = [str(p) for p in write_route_outputs(results, args.out, typical_order=orders[0],
                                                               typical=fig5)]
    if args.json:
        print(json.dumps(opt.json_ready(report)))
        return 0
    u = "(N)" if preset.physical else "(per unit mass)"
    if len(set(ranges)) == 1:
        print(f"{preset.name}: F1 {u} from {options.start:g} to {options.stop:g} in steps of "
              f"{options.coarse_step:g}, refined in {options.fine_step:g}")
    else:
        for q, o in zip(orders, per_order):
            print(f"{preset.name}, q = {q:g}: F1 {u} from {o.start:g} to {o.stop:g} in steps of "
                  f"{o.coarse_step:g}, refined in {o.fine_step:g}")
    print(f"{'q':>5} {'threshold F1':>13} {'Melnikov F1':>12} {'ratio':>6} {'escape F1':>10}")
    for row in rows:
        def cell(x, spec):
            return format(x, spec) if x is not None else format("-", ">" + spec.split(".")[0])
        print(f"{row['q']:5.2f} {cell(row['threshold_F1'], '13.5f')} {cell(row['melnikov_F1'], '12.5f')} "
              f"{cell(row['ratio_numerical_to_melnikov'], '6.3f')} {cell(row['escape_F1'], '10.4f')}")
    for row in rows:
        print(f"q = {row['q']:g}: {row['verdict']}")
        if row["why_no_chaos"] is not None:
            print(f"  {row['why_no_chaos']['sentence']}")
    if args.out is not None:
        print(f"figures and data: {len(report['files'])} files in {args.out}")
    print(f"wall time: {wall:.1f} s")
    return 0


def _run_band(args: argparse.Namespace, omegas: tuple[float, ...]) -> int:
    """``threshold --frequencies | --omegas``: ``granbeam.analysis.thresholds.frequency_thresholds``
    over the band at one order, its table, figure 10 and the verdict at each frequency."""
    _check_search_options(args)
    if args.fig5 is not None:
        raise opt.OptionError("--fig5", "draws figure 5 of one order at one frequency: leave out --frequencies/--omegas")
    order = _orders(args)[0]
    ranges = [_checked_range(args, order, w) for w in omegas]
    measured = ()
    if args.measured is not None:
        from .thresholds import read_measured_thresholds

        path = opt.input_file(args.measured, "--measured")
        try:
            measured = read_measured_thresholds(path)
        except ParameterError as error:
            raise opt.OptionError("--measured", str(error)) from None
        if args.out is None:
            raise opt.OptionError("--measured", "is drawn on figure 10: give --out DIR too")
    if args.out is not None:
        opt.output_dir(args.out, "--out", writes=("*.csv", "*.json", "*.png"))
    _check_scheduler(args.scheduler)
    steps = sum(((r[4] + r[5]) * args.hold + 8 * 50) * _steps_per_period(args, w) for r, w in zip(ranges, omegas))
    opt.check_steps(steps, opt.MAX_SWEEP_STEPS, "granbeam threshold",
                    "sweep fewer frequencies, shorten --hold, or raise --step or --coarse-step")

    from dataclasses import replace

    from .thresholds import ThresholdOptions, frequency_thresholds

    template = _template(args, (0.0,))
    with opt.named():
        template = replace(template, order=order)
        options = [ThresholdOptions(start=r[0], stop=r[1], coarse_step=r[2], fine_step=r[3], template=template)
                   for r in ranges]
    began = time.perf_counter()
    progress = opt.progress_enabled(args)
    with opt.named():
        band = frequency_thresholds(args.preset, omegas, options, order=order, workers=args.workers,
                                    scheduler=args.scheduler, progress=progress)
        results, retries = _retry_failed_steps(band.results, options, args, progress, by_frequency=True)
        band = replace(band, results=tuple(results))
    wall = time.perf_counter() - began
    preset = opt.preset_from_args(args)
    unit = " N" if band.physical else ""
    rows = band.rows()
    for row, r, o, retry in zip(rows, results, options, retries):
        row.update(verdict=_verdict(r, o, retry, unit, band.drive_factor), retry=retry,
                   range=_range_of(o),
                   why_no_chaos=_why_no_chaos(r, args))
    report = {"preset": args.preset, "q": band.order, "band": rows, "wall_s": wall}
    if args.out is not None:
        from .figures.frequency_band import plot_frequency_thresholds  # matplotlib only when drawing
        from .thresholds import write_frequency_table

        files = list(write_frequency_table(band, args.out))
        files.append(plot_frequency_thresholds(band, Path(args.out) / "fig10_thresholds.png", measured))
        report["files"] = [str(p) for p in files]
    if args.json:
        print(json.dumps(opt.json_ready(report)))
        return 0
    key, x_name = ("F0", "f (Hz)") if band.physical else ("F1", "omega")
    print(f"{preset.name}, q = {band.order:g}: first chaos, Melnikov threshold and escape in {key}"
          + (" (N)" if band.physical else " (per unit mass)") + f" over {len(rows)} drive frequencies")
    print(f"{x_name:>9} {'threshold':>10} {'Melnikov':>10} {'escape':>10}")
    for row in rows:
        def cell(x):
            return f"{x:10.4f}" if x is not None else f"{'-':>10}"
        x = row["frequency"] if band.physical else row["omega"]
        print(f"{x:9.4g} {cell(row[f'threshold_{key}'])} {cell(row[f'melnikov_{key}'])} {cell(row[f'escape_{key}'])}")
    for row in rows:
        x = f"f = {row['frequency']:g} Hz" if band.physical else f"omega = {row['omega']:g}"
        print(f"{x}: {row['verdict']}")
        if row["why_no_chaos"] is not None:
            print(f"  {row['why_no_chaos']['sentence']}")
    if args.out is not None:
        print(f"table and figure 10: {len(report['files'])} files in {args.out}")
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
        raise opt.OptionError("--fig5", f": expected comma-separated labels (P1, P2, chaos) or F1 values, got {text!r}")
    return items


def _lyapunov_config(args, amplitude: float):
    from .sweep import SweepConfig

    with opt.named():
        return SweepConfig(preset=args.preset, order=args.q, values=(amplitude,), fixed=args.omega,
                           step=args.step, hold_periods=max(args.settle, 65),
                           ramp_levels=0 if args.from_rest else 8, load=opt.load_from_args(args))


def _modal_lyapunov_setup(args, config):
    """``--modes N``: the first N coupled sine modes of the preset's beam (docs/model.md section 3,
    several modes) on the sweep's step; the drive is the point force F0 = F1 / sin(pi xi / L)
    at the rig's drive position. Returns (solver, config whose levels are F0)."""
    from granbeam.fmu_model.modes import ModalSystemSolver, beam_modal_system
    from granbeam.fmu_model.solver import SolverOptions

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


def _plot_convergence(args, solver, state, drive, period: float, natural_frequency: float) -> Path:
    """``--plot``: the exponents re-estimated over the same window in 32 consecutive chunks (or one
    a 2 periods), drawn as the running estimate (``granbeam.analysis.figures.response``)."""
    from .figures.response import lyapunov_convergence, plot_lyapunov_convergence

    physical = opt.preset_from_args(args).physical
    convergence = lyapunov_convergence(solver, state, args.periods * period, drive, count=args.count,
                                       chunks=max(2, min(32, args.periods // 2)))
    force = f"F1 = {args.F1:g} N, f = {drive.frequency:.5g} Hz" if physical else \
        f"F1 = {args.F1:g}, omega = {drive.angular_frequency:.5g}"
    modes = "" if args.modes is None else f", {args.modes} modes"
    title = f"Lyapunov exponents\n{args.preset}, q = {solver.order:g}, {force}{modes}"
    return plot_lyapunov_convergence(convergence, args.plot, title, "s" if physical else "time unit",
                                     natural_frequency)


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
    if args.plot is not None:
        opt.output_file(args.plot, "--plot", suffixes=(".png",))
    ramp = 0 if args.from_rest else 8 * 50
    periods = args.settle + 2 * args.periods + ramp  # the measurement runs twice: exponents, then the section
    opt.check_steps(periods * _steps_per_period(args, args.omega) * (args.modes or 1), opt.MAX_SWEEP_STEPS,
                    "--settle/--periods/--step", "measure fewer periods or raise --step")


def _lyapunov_ramp(solver, state, config, args):
    """The ramp up to --F1, its escape named as what the user can change."""
    from .sweep import RampEscape, ramp

    try:
        return ramp(solver, state, config)
    except RampEscape as error:
        raise opt.OptionError("--F1", f"= {args.F1:g}: the ramp up to it left the well at F1 = {error.escaped_at:g}; "
                              "lower --F1, or pass --from-rest") from None
    except ParameterError as error:
        raise opt.as_option(error) from None


def run_lyapunov(args: argparse.Namespace) -> int:
    _omega_from_frequency(args)
    _check_lyapunov(args)
    from dataclasses import replace

    import numpy as np

    from .sweep import build_solver, run_level

    config = _lyapunov_config(args, args.F1)
    shapes = None
    if args.modes is None:
        solver = build_solver(config)
    else:
        solver, config = _modal_lyapunov_setup(args, config)
        shapes = np.sin(np.arange(1, args.modes + 1) * math.pi / 2.0)  # w(L/2) = sum_n sin(n pi/2) U_n
    with opt.named():
        # run_level is given the settle itself (--settle 0 is allowed); hold only has to exceed the window
        config = replace(config, hold_periods=args.periods + max(args.settle, 1),
                         analysis_periods=args.periods, exponents=args.count, renorm_every=64)
    drive = config.drive(config.values[0])
    period = 2.0 * math.pi / drive.angular_frequency
    start = time.perf_counter()
    state = solver.initial_state()
    if not args.from_rest:
        state = _lyapunov_ramp(solver, state, config, args)
    with opt.named():
        level = run_level(solver, state, drive, config, shapes=shapes, settle_periods=args.settle)
    report = {"preset": args.preset, "q": solver.order, "F1": args.F1,
              "omega": drive.angular_frequency, "settle_periods": args.settle,
              "periods": args.periods, "step": solver.options.step}
    if args.modes is not None:
        report.update(modes=args.modes, F0=drive.amplitude)
    estimate, response = level.exponents, level.response
    if estimate is None:
        report.update(status=level.status.value, exponents=None, zero_one=None,
                      label="escaped" if level.status.value == "escaped" else "not settled")
    else:
        report.update(status=estimate.status.value, exponents=list(estimate.exponents),
                      sum=estimate.total, dimension=estimate.dimension, zero_one=response.zero_one,
                      label=response.label, symmetric=response.symmetric,
                      broadband_fraction=response.broadband_fraction)
        if response.label == "chaos":
            report.update(_chaos_confirmed(solver, level.state, drive, config, args.periods * period,
                                           estimate.largest, response.zero_one))
        if args.plot is not None:
            report["plot"] = str(_plot_convergence(args, solver, level.state, drive, period,
                                                   solver.natural_frequency))
    report["wall_s"] = time.perf_counter() - start
    print_lyapunov(report, args)
    return 0


CONVERGED_SPREAD = 0.25  # chaos: the exponent of a second window agrees within 25 % of the first's


def _chaos_confirmed(solver, state, drive, config, window: float, largest: float, k_value) -> dict:
    """A chaos label needs a settled orbit and a converged exponent, from two independent
    measurements: the largest exponent measured again over a second window of the same length,
    continuing from the end of the first, must stay above the chaos mark and agree with the first
    within ``CONVERGED_SPREAD``, and the 0-1 test on the section (at least 100 periods) must say
    chaotic too. A transient still decaying, or an exponent that is an artefact of the step,
    fails one of them; it is reported 'not settled' with the values."""
    from .lyapunov import lyapunov_exponents

    with opt.named():
        again = lyapunov_exponents(solver, state, window, drive=drive, count=1,
                                   renorm_every=config.renorm_every or 64)
    mark = config.classifier.chaos_exponent * solver.natural_frequency
    second = again.largest if again.status.value == "completed" else math.nan
    spread = abs(second - largest) / max(abs(largest), abs(second)) if math.isfinite(second) else math.inf
    reproduced = second > mark and spread <= CONVERGED_SPREAD
    zero_one = k_value is not None and math.isfinite(k_value) and k_value > config.classifier.zero_one_threshold
    out = {"exponent_second_window": second, "exponent_spread": spread,
           "chaos_confirmed": reproduced and zero_one}
    if not reproduced:
        out["label"] = "not settled"
        out["note"] = (f"largest exponent {largest:+.4g} did not reproduce over a second window "
                       f"({second:+.4g}, spread {spread:.0%}, limit {CONVERGED_SPREAD:.0%}): a transient "
                       "or a step artefact, not chaos; raise --settle or --periods, or lower --step")
    elif not zero_one:
        out["label"] = "not settled"
        why = ("was not computed: it needs --periods >= 100" if k_value is None or not math.isfinite(k_value)
               else f"says regular (K = {k_value:.3f} <= {config.classifier.zero_one_threshold:g})")
        out["note"] = (f"a positive exponent ({largest:+.4g}) but the 0-1 test {why}: not labelled chaos; "
                       "a settled chaotic orbit passes both (raise --settle or --periods)")
    return out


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
    if k_value is None or not math.isfinite(k_value):
        periodic = report["label"].startswith("P")
        k_text = "not computed (" + ("periodic section" if periodic else "fewer than 100 section points") + ")"
    else:
        k_text = f"{k_value:.3f}"
    print(f"F1 = {opt.fmt(args.F1, force)}{modes}, q = {opt.fmt(report['q'])}: exponents "
          + ", ".join(f"{x:+.5f}" for x in report["exponents"])
          + f" ({rate}), 0-1 test K = {k_text}, class {report['label']}")
    if report.get("note"):
        print(f"  {report['note']}")
