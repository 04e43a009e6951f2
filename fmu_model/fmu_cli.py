"""``granbeam fmu build`` and ``granbeam fmu check``: the co-simulation FMU (docs/fmu.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import cli_options as opt


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "fmu", help="build or check the co-simulation FMU (FMI 2.0; --fmi 3 builds FMI 3.0)",
        description="FMI 2.0 (or, with --fmi 3, FMI 3.0) co-simulation FMU of the buried beam. The native FMU "
        "(default) is the model in C, compiled here with the system C compiler: any FMI master of its version "
        "imports it, no Python needed. "
        "--runtime python builds the pythonfmu FMU, which needs granbeam installed in the importing Python. "
        "Both have the same variables (docs/fmu.md).",
        epilog="examples:\n  granbeam fmu build --out GranularBeam.fmu\n  granbeam fmu check GranularBeam.fmu")
    commands = parser.add_subparsers(dest="fmu_command", metavar="ACTION", parser_class=opt.Parser)
    commands.required = True
    build = opt.add_command(commands, "build", handler="granbeam.fmu_model.fmu_cli:run_build", help="build the FMU",
                            description="Build GranularBeam.fmu (defaults: the experiment-h45 beam).",
                            examples=["granbeam fmu build",
                                      "granbeam fmu build --runtime python --out beam-python.fmu",
                                      "granbeam fmu build --fmi 3 --out GranularBeam3.fmu",
                                      "granbeam fmu build --out beam3.fmu --set modes=3 --set source.F0=2",
                                      "granbeam fmu build --parameters identified.toml --out lab.fmu"])
    build.add_argument("--runtime", choices=("native", "python"), default="native",
                       help="native: the model in C, compiled now, for any FMI master of --fmi's version; "
                       "python: pythonfmu, needs granbeam where it is imported")
    build.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                       help="FMI version: 2 (FMI 2.0, default) or 3 (FMI 3.0 co-simulation, native runtime only)")
    build.add_argument("--out", type=Path, default=Path("GranularBeam.fmu"), metavar="FILE.fmu",
                       help="FMU file to write (.fmu)")
    build.add_argument("--parameters", metavar="PARAMS.toml",
                       help="bead load and damping in SI ([load] linear_stiffness, cubic_stiffness, order, "
                       "viscous_coefficient; [damping] modal; e.g. from 'granbeam identify') as the start values "
                       "load.* and damping.modal of both runtimes; --set overrides them (default: the interface's)")
    build.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                       help="replace a start value, e.g. --set source.F0=2 or --set modes=3 (repeatable; SI units; "
                       "applied after --parameters; default: the start values of the interface)")
    check = opt.add_command(commands, "check", handler="granbeam.fmu_model.fmu_cli:run_check",
                            help="validate an FMU (native or python) against the Python solver; runs the FMU's code",
                            description="fmpy validation, a short fmpy run against the fast solver "
                            "called directly, and a state roll-back; for either runtime. An FMU is code: "
                            "this loads and runs its binary (in a child process, so a crash cannot take "
                            "the command down, but the binary runs with your rights); check only FMUs "
                            "you would run. The archive is checked first (member names and sizes, no DTD "
                            "in modelDescription.xml, an ELF binary) and refused before extraction.",
                            examples=["granbeam fmu check GranularBeam.fmu --json"])
    check.add_argument("path", type=Path, metavar="FILE.fmu", help="the .fmu file")
    opt.add_json(check)


def parse_settings(items: list[str]) -> dict:
    from .fmu.interface import BY_NAME, Kind

    values = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep:
            raise opt.OptionError("--set", f"= {item!r}: expected NAME=VALUE")
        if name not in BY_NAME:
            raise opt.OptionError("--set", f"{name}: no such parameter or input of the FMU; "
                                  f"valid names: {', '.join(sorted(BY_NAME))}")
        kind = BY_NAME[name].kind
        try:
            if kind is Kind.BOOLEAN:
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                values[name] = text.lower() in ("true", "1")
            elif kind is Kind.INTEGER:
                values[name] = int(text)
            else:
                values[name] = opt.number(text)
        except (ValueError, argparse.ArgumentTypeError):
            raise opt.OptionError("--set", f"{name}: expected a {kind.value} value, got {text!r}") from None
    return values


def parameter_settings(path: str | None) -> dict:
    """The start values a ``--parameters`` file gives, by FMU variable name (``load.order`` ...);
    ``damping.modal`` comes with ``damping.measured = true``, which makes the FMU use it."""
    if path is None:
        return {}
    values = opt.read_parameters_file(path).values()
    if "damping.modal" in values:
        values["damping.measured"] = True
    return values


def run_build(args: argparse.Namespace) -> int:
    settings = {**parameter_settings(args.parameters), **parse_settings(args.set)}
    opt.output_file(args.out, "--out", suffixes=(".fmu",))
    from .fmu.builder import build_fmu

    path = build_fmu(args.out, settings, runtime=args.runtime, fmi=args.fmi)
    needs = (f"any FMI {args.fmi}.0 co-simulation master imports it (binary for this platform, C sources in sources/)"
             if args.runtime == "native" else "it needs granbeam installed in the importing Python")
    print(f"built {path} ({path.stat().st_size / 1024:.0f} KiB, runtime {args.runtime}, FMI {args.fmi}.0); {needs}")
    return 0


def run_check(args: argparse.Namespace) -> int:
    opt.input_file(args.path, "FILE.fmu", "FMU file")
    from .fmu.archive import FmuArchiveError, inspect

    try:  # the zip's members, sizes, XML and binary, before anything is extracted or loaded
        inspect(args.path)
    except FmuArchiveError as error:
        raise opt.OptionError("FILE.fmu", f": {error}") from None
    from .fmu.reference_check import CHECK_TOLERANCE, check_in_child

    report = check_in_child(args.path)
    if args.json:
        print(json.dumps({"problems": list(report.problems), "runtime": report.runtime, "steps": report.steps,
                          "max_deviation": report.max_deviation,
                          "rollback_identical": report.rollback_identical,
                          "serialized_identical": report.serialized_identical, "ok": report.ok}))
    else:
        print(f"runtime: {report.runtime}")
        print(f"validation: {'no problems' if not report.problems else '; '.join(report.problems)}")
        print(f"fmpy vs the Python solver over {report.steps} steps: max deviation "
              f"{report.max_deviation:.3g} of each output's peak (allowed {CHECK_TOLERANCE:g})")
        print(f"roll-back with fmi2Get/SetFMUstate: {'identical' if report.rollback_identical else 'DIFFERENT'}")
        print(f"serialized state: {'identical' if report.serialized_identical else 'DIFFERENT'}")
        print("ok" if report.ok else "FAILED")
    return 0 if report.ok else 1
