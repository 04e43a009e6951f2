"""``granbeam identify LOG.mcap ...``: the bead load and damping from recorded periodic levels
(docs/identify.md)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from granbeam.fmu_model import cli_options as opt

# the parameters by FMU variable name (granbeam.analysis.identification.PARAMETER_NAMES; numpy-free here)
NAMES = ("load.linear_stiffness", "load.cubic_stiffness", "load.order", "load.viscous_coefficient", "damping.modal")
MAX_LOGS = 64


def register(subparsers) -> None:
    parser = opt.add_command(
        subparsers, "identify", handler="granbeam.analysis.identify_cli:run",
        help="identify the bead load (k_L, k_N, q, beta_0) and damping c from rig logs, with uncertainties",
        description="Fit the bead load and the modal damping to the gauges of recorded periodic levels: "
        "stage 1 harmonic balance on each settled level, stage 2 output error (the recorded force played "
        "again on the scene's plant, least squares on the gauges). Reports standard errors, 95 % "
        "intervals, the correlation matrix and the residual per gauge. See docs/identify.md.",
        examples=["granbeam identify sweep.mcap --fix damping.modal=5.10912 --out params.toml",
                  "granbeam run scenes/identify-sweep.toml --fast --out sweep.mcap && granbeam identify sweep.mcap",
                  "granbeam identify a.mcap b.mcap --free load.cubic_stiffness --json",
                  "granbeam identify sweep.mcap --report report/"])
    parser.add_argument("logs", type=Path, nargs="+", metavar="LOG.mcap", help="rig logs (granbeam run, import)")
    parser.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                        help=f"hold a parameter at a value (SI); NAME is one of {', '.join(NAMES)}; repeatable "
                        "(default: none fixed)")
    parser.add_argument("--free", action="append", default=None, metavar="NAME",
                        help="fit only these parameters (repeatable; the others keep the scene's values "
                        "or --fix's); default: every parameter not fixed")
    parser.add_argument("--out", type=Path, metavar="PARAMS.toml",
                        help="write the identified parameters as a parameters file (for --parameters and scenes; "
                        "default: none written)")
    parser.add_argument("--report", type=Path, metavar="DIR",
                        help="write identification.png and summary.json into this folder (created; default: no report)")
    parser.add_argument("--settle", type=opt.number, default=0.5,
                        help="fraction of each level harmonic balance leaves to the transient (0 .. 1)")
    parser.add_argument("--stage1-only", action="store_true",
                        help="stop after harmonic balance (no output-error fit)")
    opt.add_json(parser)


def _fixed(items: list[str]):
    from granbeam.fmu_model.errors import ParameterError
    from granbeam.fmu_model.parameter_file import LoadParameters

    values = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or name not in NAMES:
            raise opt.OptionError("--fix", f"{item!r}: expected NAME=VALUE with NAME one of {', '.join(NAMES)}")
        try:
            value = opt.number(text)
        except argparse.ArgumentTypeError as error:
            raise opt.OptionError("--fix", f"{name}: {error}") from None
        if name in values:
            raise opt.OptionError("--fix", f"{name} is given twice")
        values["modal_damping" if name == "damping.modal" else name.split(".", 1)[1]] = value
    try:
        return LoadParameters(**values)
    except ParameterError as error:
        raise opt.OptionError("--fix", str(error)) from None


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    if len(args.logs) > MAX_LOGS:
        raise opt.OptionError("LOG.mcap", f"{len(args.logs)} logs: at most {MAX_LOGS}")
    opt.check_range("--settle", args.settle, 0.0, 1.0, high_open=True)
    fixed = _fixed(args.fix)
    free = None
    if args.free is not None:
        for name in args.free:
            if name not in NAMES:
                raise opt.OptionError("--free", f"{name!r}: one of {', '.join(NAMES)}")
        free = list(dict.fromkeys(args.free))
        both = [n for n in free if n in fixed.values()]
        if both:
            raise opt.OptionError("--free", f"{both[0]} is also given to --fix: free or fixed, not both")
    paths = [opt.input_file(path, "LOG.mcap", "log file") for path in args.logs]
    if args.out is not None:
        out = opt.output_file(args.out, "--out", suffixes=(".toml",))
        if any(out.resolve() == p.resolve() for p in paths):
            raise opt.OptionError("--out", f"{out}: is one of the logs read; choose another name")
    if args.report is not None:
        opt.output_dir(args.report, "--report")

    from .identification import identify
    from .replay import read_log

    logs = [read_log(path) for path in paths]
    result = identify(logs, fixed, free, settle_fraction=args.settle, stage2=not args.stage1_only)
    result = _with_wall(result, time.perf_counter() - started)
    summary = result.summary()
    if args.out is not None:
        comment = (f"granbeam identify {' '.join(str(p) for p in paths)}\n"
                   f"free: {', '.join(n for n, e in result.estimates.items() if e.free) or 'none'}")
        args.out.write_text(result.parameters().to_toml(comment), encoding="utf-8")
    if args.report is not None:
        from .figures.identification import plot_identification

        figure = plot_identification(result, args.report / "identification.png")
        (args.report / "summary.json").write_text(json.dumps(opt.json_ready(summary), indent=1), encoding="utf-8")
        report = {"figure": str(figure), "summary": str(args.report / "summary.json")}
    for warning in result.warnings:
        print(f"granbeam identify: warning: {warning}", file=sys.stderr)
    if args.json:
        print(json.dumps(opt.json_ready(summary), indent=1))
        return 0
    _print_table(result)
    if args.out is not None:
        print(f"parameters: {args.out}")
    if args.report is not None:
        print(f"report: {report['figure']}")
    return 0


def _with_wall(result, wall: float):
    import dataclasses

    return dataclasses.replace(result, wall_s=wall)


def _print_table(result) -> None:
    print(f"{'parameter':<26} {'stage 1':>13} {'stage 2':>13} {'stderr':>10}  95 % interval")
    for name, e in result.estimates.items():
        s1 = result.stage1.estimates[name].value
        interval = f"[{e.interval95[0]:.6g}, {e.interval95[1]:.6g}]" if e.free else "(fixed)"
        print(f"{name:<26} {s1:>13.6g} {e.value:>13.6g} {e.stderr:>10.3g}  {interval}")
    print(f"levels used: {len(result.levels_used)}; left out: {len(result.levels_left_out)}")
    for use in result.levels_left_out:
        print(f"  left out: {Path(use.log).name} level {use.number} ({use.frequency:g} Hz): {use.why}")
    for r in result.residuals:
        print(f"residual {r.name}: {r.rms:.3g} (gauge noise {r.noise:.3g}, strain)")
    print(f"stage 1 {result.stage1.wall_s:.2f} s, stage 2 {result.stage2_wall_s:.2f} s "
          f"({result.evaluations} simulations), total {result.wall_s:.2f} s")
