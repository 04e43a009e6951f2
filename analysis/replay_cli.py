"""``granbeam analyze FILE.mcap``: replay a recorded rig run, classify each level, check the threshold."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from granbeam.fmu_model import cli_options as opt

MAX_WORKERS = 64
REPORT_FILES = ("report.md", "summary.json", "*.png")  # what write_report puts in --report


def register(subparsers) -> None:
    parser = opt.add_command(
        subparsers, "analyze", handler="granbeam.analysis.replay_cli:run",
        help="replay a recorded rig run (MCAP): classify each level, compare the chaos threshold",
        description="Read a granbeam MCAP log, analyse every amplitude level (spectrum, phase portrait, "
        "Poincare section, class, symmetry, gauges in phase) and compare the first chaotic F0 with "
        "the Melnikov threshold of the recorded plant. See docs/replay.md.",
        examples=["granbeam analyze rig.mcap",
                  "granbeam analyze rig.mcap --report report/ --settle 0.6",
                  "granbeam analyze rig.mcap --json > summary.json"])
    parser.add_argument("file", type=Path, metavar="FILE.mcap", help="log written by 'granbeam run'")
    parser.add_argument("--report", type=Path, metavar="DIR",
                        help="write report.md, PNG figures and summary.json into this folder (created; default: no report)")
    parser.add_argument("--json", action="store_true", help="print the JSON summary (default: a short table)")
    parser.add_argument("--settle", type=opt.number, default=0.5,
                        help="fraction of each level left to the transient (0 .. 1)")
    parser.add_argument("--workers", type=opt.count, default=None,
                        help=f"processes analysing the levels, each reading its own part of the log "
                        f"(1 .. {MAX_WORKERS}; default: the cores)")


def run(args: argparse.Namespace) -> int:
    if args.workers is not None:
        opt.check_count("--workers", args.workers, 1, MAX_WORKERS)
    opt.check_range("--settle", args.settle, 0.0, 1.0, high_open=True)
    opt.input_file(args.file, "FILE.mcap", "log file")
    if args.report is not None:
        opt.output_dir(args.report, "--report", writes=REPORT_FILES)

    from .replay.log import read_log

    log = read_log(args.file, workers=args.workers)  # refused before the analysis's imports if not a log
    from .replay.levels import ReplayOptions, analyse_run

    with opt.named(settle_fraction="--settle"):
        options = ReplayOptions(settle_fraction=args.settle)
    result = analyse_run(log, options, workers=args.workers)
    summary = result.summary()
    if args.report is not None:
        from .replay.report import write_report

        summary["report"] = str(write_report(result, args.report))
    for warning in result.warnings:
        print(f"granbeam analyze: warning: {warning}", file=sys.stderr)
    if args.json:
        print(json.dumps(opt.json_ready(summary), indent=1))
        return 0
    yes_no = {True: "yes", False: "no", None: "-"}
    print(f"{'#':>3} {'F0 (N)':>9} {'class':>12} {'sym':>5} {'K':>5} {'in phase':>8}  note")
    for s in summary["levels"]:
        k = "-" if s["zero_one_K"] is None else f"{s['zero_one_K']:.2f}"
        f0 = "-" if s["F0"] is None else f"{s['F0']:.4g}"
        print(f"{s['number']:>3} {f0:>9} {s['label']:>12} {yes_no.get(s['symmetric'], '-'):>5} {k:>5} "
              f"{yes_no.get(s['gauges_in_phase'], '-'):>8}  {s['note'] or ''}")
    observed, melnikov = summary["observed_threshold_F0"], summary["melnikov_threshold_F0"]
    print(f"observed threshold F0: {opt.fmt(observed, 'N', 4, 'none (no chaotic level)')}; "
          f"Melnikov threshold F0: {opt.fmt(melnikov, 'N', 4, 'none')}; "
          f"gaps: {len(summary['gaps'])}")
    if summary["why_no_chaos"] is not None:
        print(summary["why_no_chaos"])
    if "report" in summary:
        print(f"report: {summary['report']}")
    return 0
