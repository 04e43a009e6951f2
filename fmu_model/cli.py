"""The ``granbeam`` command line: one entry point, a subcommand per job.

Each subcommand lives in the package that owns the job and exposes
``register(subparsers)``, which adds its parser and sets ``handler`` to a
function ``(args) -> int`` (the exit code). Modules load only when needed.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import GranbeamError

# subcommand name -> module that registers it
COMMANDS = {
    "simulate": "fmu_model.simulate_cli",
    "run": "shaker_bridge.cli",
    "mcap": "shaker_bridge.cli",
    "rig": "shaker_bridge.rig_cli",
    "fmu": "fmu_model.fmu_cli",
    "melnikov": "analysis.melnikov_cli",
    "melnikov-map": "analysis.melnikov_cli",
    "bifurcation": "analysis.route_cli",
    "threshold": "analysis.route_cli",
    "lyapunov": "analysis.route_cli",
    "analyze": "analysis.replay_cli",
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """All subcommands, or with ``only`` just that one's module in full (the
    others by name, so start-up does not import every package)."""
    parser = argparse.ArgumentParser(
        prog="granbeam",
        description="Fractional granules-beam model: simulation, FMU, virtual rig, analysis.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    modules = [COMMANDS[only]] if only is not None else list(dict.fromkeys(COMMANDS.values()))
    for module in modules:
        importlib.import_module(module).register(subparsers)
    for name, module in COMMANDS.items():
        if module not in modules:
            subparsers.add_parser(name, help=f"see 'granbeam {name} --help'")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    first = next((a for a in argv if not a.startswith("-")), None)
    only = first if first in COMMANDS else None
    parser = build_parser(only)
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except GranbeamError as error:
        parser.exit(2, f"granbeam {args.command}: error: {error}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
