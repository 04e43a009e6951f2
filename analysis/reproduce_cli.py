"""``granbeam reproduce --out DIR [--quick]``: the study's figures and numbers on one page
(granbeam.analysis.reproduce). Building the parser loads no numerics."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from granbeam.fmu_model import cli_options as opt


def register(subparsers) -> None:
    parser = opt.add_command(
        subparsers, "reproduce", handler="granbeam.analysis.reproduce_cli:run",
        help="every figure of the study granbeam can make, and its numbers against the study's",
        description="Run the study's sweeps, thresholds, Melnikov maps and the rig's route, draw the "
        "study's figures 2-6, 8 and 9 with their captions, and write report.md (a table of the study's "
        "numbers against granbeam's) and comparison.json into DIR. The full run takes tens of minutes on "
        "2 cores; --quick (three orders, coarser grids) under 2 minutes.",
        examples=["granbeam reproduce --quick --out study/",
                  "granbeam reproduce --out study/ --workers 2"])
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="folder for report.md, comparison.json, the PNGs and the rig's log (created)")
    parser.add_argument("--quick", action="store_true",
                        help="q = 1.1, 1.5, 1.9 on a coarser F1 grid, coarser maps (default: every order, "
                        "the threshold command's grid)")
    parser.add_argument("--workers", type=opt.count,
                        help="processes for the threshold table (default: all cores)")
    opt.add_json(parser)


def run(args: argparse.Namespace) -> int:
    out = opt.output_dir(args.out, "--out")
    if args.workers is not None:
        opt.check_count("--workers", args.workers, 1, 64)

    from .reproduce import ReproduceOptions, reproduce

    with opt.named():
        options = ReproduceOptions(quick=args.quick, workers=args.workers)
    began = time.perf_counter()

    def said(entry, seconds: float) -> None:
        if not args.json:
            print(f"figure {entry.number}: {seconds:.1f} s", file=sys.stderr)

    with opt.named():
        result = reproduce(out, options, progress=opt.progress_enabled(args), on_figure=said)
    wall = time.perf_counter() - began
    if args.json:
        print(json.dumps(opt.json_ready({"page": str(result.page), "files": [str(p) for p in result.files],
                                         "rows": [r.as_dict() for r in result.rows], "wall_s": wall})))
        return 0
    agree = sum(r.agrees is True for r in result.rows)
    differ = [r for r in result.rows if r.agrees is False]
    print(f"{len(result.files)} files in {out}; {agree} of {len(result.rows)} numbers agree with the study")
    for r in differ:
        print(f"  differs: {r.group}: {r.quantity}: study {r.study}, granbeam {r.project}")
    print(f"report: {result.page} (wall time {wall:.1f} s)")
    return 0
