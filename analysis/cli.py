"""The ``granbeam`` command line: one entry point, a subcommand per job.

Each subcommand's parser lives with the package that owns the job (a module with
``register(subparsers)``, built on granbeam.fmu_model.cli_options) and names its handler as
'module:function', imported only when that subcommand runs: building the parser
loads no numpy, numba or scipy, and a run builds only its own command's parser. The
entry point sits in the top package, so no package imports one above it.

Exit status: 0 done, 2 a value the user can change (one line on stderr), 130
interrupted, 1 a bug (one line; ``GRANBEAM_DEBUG=1`` shows the traceback).
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import sys

from granbeam.fmu_model.errors import GranbeamError
from granbeam.fmu_model.cli_options import Parser, command_paths, one_line

# modules that register subcommands, in the order of `granbeam --help`, with the top-level
# commands each registers: a run builds only its own command's parser
COMMAND_MODULES = {
    "granbeam.fmu_model.simulate_cli": ("simulate",),
    "granbeam.analysis.melnikov_cli": ("melnikov", "melnikov-map"),
    "granbeam.analysis.route_cli": ("bifurcation", "threshold", "lyapunov"),
    "granbeam.shaker_bridge.run_cli": ("run", "mcap"),
    "granbeam.shaker_bridge.rig_cli": ("rig",),
    "granbeam.shaker_bridge.import_cli": ("import",),
    "granbeam.analysis.replay_cli": ("analyze",),
    "granbeam.analysis.reproduce_cli": ("reproduce",),
    "granbeam.analysis.identify_cli": ("identify",),
    "granbeam.fmu_model.fmu_cli": ("fmu",),
}


class _Version(argparse.Action):
    """``--version``: read when asked, so start-up does not pay for it."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from granbeam.fmu_model import __version__

        print(f"granbeam {__version__}")
        parser.exit(0)


def build_parser(command: str | None = None) -> Parser:
    """The whole parser, or with ``command`` (a top-level name) only the module registering it."""
    parser = Parser(
        prog="granbeam",
        description="Fractional-order softening Duffing beam in granular media: simulation, "
        "Melnikov threshold, route to chaos, virtual shaker rig, replay, FMU.",
        epilog="examples:\n  granbeam simulate --q 1.3 --F1 0.3\n  granbeam melnikov --preset experiment-h45\n"
        "  granbeam run --out rig.mcap && granbeam analyze rig.mcap --report report\n"
        "'granbeam COMMAND --help' shows each command's options, defaults and examples.",
    )
    parser.add_argument("--version", action=_Version, help="print the version and exit")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    subparsers.required = True
    modules = [m for m, names in COMMAND_MODULES.items() if command in names] or COMMAND_MODULES
    for module in modules:
        importlib.import_module(module).register(subparsers)
    if "simulate" in subparsers.choices:
        subparsers.choices["simulate"].set_defaults(handler=simulate)
    return parser


def simulate(args: argparse.Namespace) -> int:
    """``granbeam simulate`` with its figure drawn here, in the top package's plotting home."""
    from granbeam.fmu_model.simulate_cli import run

    def plot(trajectory, preset, drive, path):
        from granbeam.analysis.figures.response import plot_response

        return plot_response(trajectory, preset, drive, path)

    return run(args, plot=plot)


def _handler(spec):
    if callable(spec):
        return spec
    module, _, function = spec.partition(":")
    return getattr(importlib.import_module(module), function)


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; returns its exit status, or raises SystemExit (2 for a value the
    user can change, 130 on Ctrl-C, 1 for a bug) after one line on stderr."""
    program = argv is None  # the process's own command line: the process ends after this call
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser(argv[0] if argv else None).parse_args(argv)
    prog = getattr(args, "prog", f"granbeam {args.command}")
    try:
        with command_paths():
            return int(_handler(args.handler)(args) or 0)
    except GranbeamError as error:
        _fail(prog, f"error: {error}", 2)
    except OSError as error:
        where = f" {error.filename}:" if error.filename else ""
        _fail(prog, f"error:{where} {error.strerror or error}", 2)
    except KeyboardInterrupt:
        _fail(prog, "interrupted", 130)
    except Exception as error:  # a bug: one line for a user, the traceback on request
        if os.environ.get("GRANBEAM_DEBUG") == "1":
            raise
        _fail(prog, f"internal error: {type(error).__name__}: {error} (a bug in granbeam; "
              "rerun with GRANBEAM_DEBUG=1 for the traceback)", 1)
    finally:
        if program:
            # what the run built (numba's 1e5 objects) lives until the exit anyway; frozen, the
            # interpreter's exit does not traverse it in collection after collection (0.3 s)
            gc.freeze()
    return 0


def _fail(prog: str, message: str, status: int):
    print(one_line(f"{prog}: {message}"), file=sys.stderr)  # one line, never a whole input echoed
    raise SystemExit(status)


if __name__ == "__main__":
    raise SystemExit(main())
