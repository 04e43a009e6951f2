"""``granbeam import``: a lab's CSV recording as a rig log (docs/import.md)."""

from __future__ import annotations

import argparse
import json
import signal
from pathlib import Path

from granbeam.fmu_model import cli_options as opt

LEVEL_TOLERANCE = 1e-3  # recording_import.LEVEL_TOLERANCE (numpy-free here)


def register(subparsers) -> None:
    parser = opt.add_command(
        subparsers, "import", handler="granbeam.shaker_bridge.import_cli:import_command",
        help="turn a lab's CSV recording into a rig log (MCAP) of a scene",
        description="Turn a measured record (CSV: a header row 'time [s], force [N] or generator [V], "
        "gauge0 [strain] or [V], ...', then one row a sample at the scene's daq.sample_rate) into a rig "
        "log of SCENE, so that 'granbeam analyze' and the replay read it as a virtual run's log. "
        "The levels of the program are found in the drive column. See docs/import.md.",
        examples=["granbeam import lab.csv --scene lab-rig.toml --out lab.mcap --json",
                  "granbeam import lab.csv --scene lab-rig.toml --out lab.mcap --force && granbeam analyze lab.mcap"])
    parser.add_argument("data", type=Path, metavar="DATA.csv", help="the recording (only read)")
    parser.add_argument("--scene", type=Path, required=True, metavar="SCENE.toml",
                        help="the scene describing the lab's rig (DAQ rate, chain, gauges, program)")
    parser.add_argument("--out", type=Path, required=True, metavar="LOG.mcap", help="the log to write")
    parser.add_argument("--force", action="store_true", help="replace an existing --out file (default: refuse)")
    parser.add_argument("--level-tolerance", type=opt.number, default=LEVEL_TOLERANCE, metavar="REL",
                        help="relative change of the drive amplitude that starts a new level, 1e-6 .. 0.5 "
                        "(raise it for a measured force that drifts while the beam settles)")
    opt.add_json(parser)


def import_command(args: argparse.Namespace) -> int:
    opt.check_range("--level-tolerance", args.level_tolerance, 1e-6, 0.5)
    opt.input_file(args.scene, "--scene", "scene file")
    from .recording_import import check_input, check_output, import_recording
    from .scene import load_scene

    check_input(args.data)
    check_output(args.out, (args.data, args.scene), args.force)
    opt.output_file(args.out, "--out", suffixes=(".mcap",), force=args.force)
    scene = load_scene(args.scene)

    def on_term(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        result = import_recording(args.data, scene, args.out, force=args.force, scene_path=args.scene,
                                  tolerance=args.level_tolerance)
    finally:
        signal.signal(signal.SIGTERM, previous)
    if args.json:
        print(json.dumps(opt.json_ready(result.as_dict())))
        return 0
    print(f"{args.data}: {result.rows} rows, {result.duration:.6g} s at {scene.daq.sample_rate:g} Hz, "
          f"{len(result.levels)} level(s) found in '{result.drive}'")
    for k, s in enumerate(result.levels):
        print(f"  level {k}: from t = {s.start / scene.daq.sample_rate:.6g} s, {s.amplitude:.6g} V, "
              f"{s.frequency:.7g} Hz")
    for name, how in result.derived.items():
        print(f"  {name} derived: {how}")
    print(f"written: {Path(result.out).resolve()} (channels {', '.join(result.channels)})")
    return 0
