"""``granbeam fmu build`` and ``granbeam fmu check``: the co-simulation FMU (docs/fmu.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .errors import ParameterError


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "fmu", help="build or check the FMI 2.0 co-simulation FMU",
        description="FMI 2.0 co-simulation FMU of the buried beam. The native FMU (default) is the model in C, "
        "compiled here with the system C compiler: any FMI 2.0 master imports it, no Python needed. "
        "--runtime python builds the pythonfmu FMU, which needs granbeam installed in the importing Python. "
        "Both have the same variables (docs/fmu.md).")
    commands = parser.add_subparsers(dest="fmu_command", metavar="ACTION")
    commands.required = True
    build = commands.add_parser("build", help="build the FMU",
                                description="Build GranularBeam.fmu (defaults: the experiment-h45 beam).")
    build.add_argument("--runtime", choices=("native", "python"), default="native",
                       help="native: C, compiled now (default); python: pythonfmu, needs granbeam where imported")
    build.add_argument("--out", type=Path, default=Path("GranularBeam.fmu"), help="FMU file to write (.fmu)")
    build.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                       help="replace a start value, e.g. --set source.F0=2 or --set modes=3 (repeatable; SI units)")
    build.set_defaults(handler=run_build)
    check = commands.add_parser("check", help="validate an FMU (native or python) against the Python solver",
                                description="fmpy validation, a short fmpy run against the fast solver "
                                "called directly, and a state roll-back; for either runtime.")
    check.add_argument("path", type=Path, help="the .fmu file")
    check.add_argument("--json", action="store_true", help="print a JSON report only")
    check.set_defaults(handler=run_check)


def parse_settings(items: list[str]) -> dict:
    from .fmu.interface import BY_NAME, Kind

    values = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in BY_NAME:
            raise ParameterError("--set", item, "NAME=VALUE with NAME a parameter or input of the FMU")
        kind = BY_NAME[name].kind
        try:
            if kind is Kind.BOOLEAN:
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                values[name] = text.lower() in ("true", "1")
            elif kind is Kind.INTEGER:
                values[name] = int(text)
            else:
                values[name] = float(text)
        except ValueError:
            raise ParameterError(name, text, f"a {kind.value} value") from None
    return values


def run_build(args: argparse.Namespace) -> int:
    from .fmu.builder import build_fmu

    path = build_fmu(args.out, parse_settings(args.set), runtime=args.runtime)
    needs = ("any FMI 2.0 co-simulation master imports it (linux64 binary, C sources in sources/)"
             if args.runtime == "native" else "it needs granbeam installed in the importing Python")
    print(f"built {path} ({path.stat().st_size / 1024:.0f} KiB, runtime {args.runtime}); {needs}")
    return 0


def run_check(args: argparse.Namespace) -> int:
    from .fmu.checks import CHECK_TOLERANCE, check_fmu

    if not args.path.is_file():
        raise ParameterError("path", str(args.path), "an existing .fmu file")
    report = check_fmu(args.path)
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
