"""``granbeam analyze FILE.mcap``: replay a recorded rig run, classify each level, check the threshold."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from fmu_model.errors import ParameterError

from .replay import ReplayOptions, analyse_run, read_log


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "analyze",
        help="replay a recorded rig run (MCAP): classify each level, compare the chaos threshold",
        description="Read a granbeam MCAP log, analyse every amplitude level (spectrum, phase portrait, "
        "Poincare section, class, symmetry, gauges in phase) and compare the first chaotic F0 with "
        "the Melnikov threshold of the recorded plant. See docs/replay.md.",
    )
    parser.add_argument("file", type=Path, metavar="FILE.mcap", help="log written by 'granbeam run'")
    parser.add_argument("--report", type=Path, metavar="DIR", help="write report.md, PNG figures and summary.json here")
    parser.add_argument("--json", action="store_true", help="print the JSON summary (default: a short table)")
    parser.add_argument("--settle", type=float, default=0.5,
                        help="fraction of each level left to the transient (0 .. 1, default 0.5)")
    parser.add_argument("--workers", type=int, default=None,
                        help="processes decoding the JSON blocks (default 1)")
    parser.set_defaults(handler=run)


def run(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise ParameterError("--workers", args.workers, "an integer >= 1")
    try:
        options = ReplayOptions(settle_fraction=args.settle)
    except ParameterError as error:
        raise ParameterError("--settle", args.settle, error.allowed) from None
    log = read_log(args.file, workers=args.workers)
    result = analyse_run(log, options)
    summary = result.summary()
    if args.report is not None:
        from .replay.report import write_report

        summary["report"] = str(write_report(result, args.report))
    for warning in result.warnings:
        print(f"granbeam analyze: warning: {warning}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, indent=1))
        return 0
    print(f"{'#':>3} {'F0 (N)':>9} {'class':>12} {'sym':>5} {'K':>5} {'in phase':>8}  note")
    for s in summary["levels"]:
        k = "-" if s["zero_one_K"] is None else f"{s['zero_one_K']:.2f}"
        f0 = "-" if s["F0"] is None else f"{s['F0']:.4g}"
        print(f"{s['number']:>3} {f0:>9} {s['label']:>12} {str(s['symmetric']):>5} {k:>5} "
              f"{str(s['gauges_in_phase']):>8}  {s['note']}")
    observed, melnikov = summary["observed_threshold_F0"], summary["melnikov_threshold_F0"]
    print(f"observed threshold F0: {'none' if observed is None else f'{observed:.4g} N'}; "
          f"Melnikov threshold F0: {'none' if melnikov is None else f'{melnikov:.4g} N'}; "
          f"gaps: {len(summary['gaps'])}")
    if "report" in summary:
        print(f"report: {summary['report']}")
    return 0
