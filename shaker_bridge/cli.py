"""``granbeam run`` (the virtual rig) and ``granbeam mcap`` (its logs)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from fmu_model.errors import GranbeamError, ParameterError

from .pacing import Pacing
from .recorder import RecorderOptions
from .rig import Rig, RunOptions
from .scene import default_scene, load_scene
from .zenoh_config import NetworkOptions


def register(subparsers) -> None:
    run = subparsers.add_parser(
        "run", help="run a scene on the virtual shaker rig (Zenoh nodes, MCAP log)",
        description="Run a scene on the virtual shaker rig: every instrument a Zenoh node on "
        "127.0.0.1, every signal recorded to MCAP. Without SCENE the embedded default "
        "(the route to chaos) runs.")
    run.add_argument("scene", nargs="?", type=Path, help="scene TOML file (default: embedded route to chaos)")
    run.add_argument("--out", type=Path, help="MCAP file to write (default: ./<scene>-<UTC time>.mcap)")
    pacing = run.add_mutually_exclusive_group()
    pacing.add_argument("--realtime", dest="pacing", action="store_const", const=Pacing.REALTIME,
                        help="tie the virtual clock to the wall clock (reports overruns)")
    pacing.add_argument("--fast", dest="pacing", action="store_const", const=Pacing.FAST,
                        help="as fast as possible (default; same samples)")
    run.set_defaults(pacing=Pacing.FAST)
    run.add_argument("--duration", type=float, help="seconds of signal (default: the program's length)")
    run.add_argument("--router", help="connect every node to this zenoh router (tcp/host:port) "
                     "instead of peers on 127.0.0.1")
    run.add_argument("--recorder-process", action="store_true", help="record in a separate process")
    run.add_argument("--foxglove", action="store_true",
                     help="serve decimated previews to Foxglove on ws://127.0.0.1:8765 (extra 'live')")
    run.add_argument("--json", action="store_true", help="print a JSON summary only")
    run.set_defaults(handler=run_command)

    mcap = subparsers.add_parser("mcap", help="inspect or salvage rig logs",
                                 description="Inspect or salvage MCAP logs of the virtual rig.")
    actions = mcap.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    info = actions.add_parser("info", help="channels, counts, metadata, recorder summary")
    info.add_argument("file", type=Path)
    info.add_argument("--json", action="store_true")
    info.set_defaults(handler=info_command)
    salvage = actions.add_parser("salvage", help="recover every complete chunk of an unfinished file")
    salvage.add_argument("input", type=Path, metavar="IN")
    salvage.add_argument("output", type=Path, metavar="OUT")
    salvage.add_argument("--json", action="store_true")
    salvage.set_defaults(handler=salvage_command)


def _default_out(name: str) -> Path:
    return Path(f"{name}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}.mcap")


def run_command(args: argparse.Namespace) -> int:
    scene = load_scene(args.scene) if args.scene else default_scene()
    out = args.out or _default_out(scene.name)
    if out.suffix != ".mcap":
        raise ParameterError("--out", str(out), "a file name ending in .mcap")
    if args.duration is not None and not args.duration > 0:
        raise ParameterError("--duration", args.duration, "> 0 s")
    options = RunOptions(pacing=args.pacing, duration=args.duration,
                         network=NetworkOptions(router=args.router),
                         recorder_process=args.recorder_process, recorder=RecorderOptions())
    rig = Rig(scene, out, options)
    if not args.json:
        print(rig.cost_line(), file=sys.stderr)
    live = None
    bar = None
    previous = {}

    started = False

    def on_signal(signum, frame):
        name = signal.Signals(signum).name
        rig.interrupt(name)  # the second one leaves at once
        if rig.ctx.abort.is_set() and not started:  # still starting: unwind start() now
            raise GranbeamError(f"interrupted by a second {name} while the rig was starting")

    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, on_signal)
    try:
        rig.start()
        started = True
        if args.foxglove:
            from .live import FoxgloveView

            live = FoxgloveView(rig)
            if not args.json:
                print(f"Foxglove: open {live.url} (Open connection -> Foxglove WebSocket)")
        if not args.json:
            from tqdm import tqdm

            bar = tqdm(total=round(rig.duration, 3), unit="s", desc=scene.name, leave=False,
                       bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}] {postfix}")

        def tick(r: Rig) -> None:
            if bar is not None:
                bar.n = round(min(r.progress(), r.duration), 3)
                bar.set_postfix_str(r.status_line(), refresh=True)

        result = rig.wait(tick, tick=0.25)
    finally:
        if bar is not None:
            bar.close()
        if live is not None:
            live.close()
        rig.close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    report = result.as_dict()
    if args.json:
        report.pop("nodes")
        print(json.dumps(report, default=str))
    else:
        print(f"{scene.name}: {result.duration_s:.3f} s of signal in {result.wall_s:.2f} s "
              f"(real-time factor {result.realtime_factor:.2f}, {options.pacing.value}), "
              f"{result.messages} messages, {result.samples} samples, {result.gaps} gaps, "
              f"{result.overruns} overruns")
        if result.escaped:
            print(f"the beam escaped over the saddle at t = {result.t_escape:.6g} s")
        for line in result.warnings + result.errors:
            print(f"  {line}")
        print(f"log: {Path(result.out).resolve()}")
        for reason in result.exit_reasons:
            print(f"not a clean run: {reason}")
    return 1 if result.exit_reasons else 0


def info_command(args: argparse.Namespace) -> int:
    from .mcap_tools import info

    report = info(args.file)
    if args.json:
        print(json.dumps(report, default=str))
        return 0
    print(f"{report['file']}: {report['messages']} messages in {report['chunks']} chunks, "
          f"t = {report['start_s']:.4f} .. {report['end_s']:.4f} s")
    for topic, channel in sorted(report["channels"].items()):
        unit = channel.get("unit", "")
        rate = channel.get("sample_rate_hz", "")
        print(f"  {topic:40s} {channel['messages']:7d} msg  {unit:3s} {rate and rate + ' Hz'}")
    print(f"  metadata: {', '.join(report['metadata'])}")
    print(f"  attachments: {', '.join(report['attachments'])}")
    recorder = report["recorder"]
    if recorder:
        print(f"  recorder: {recorder.get('samples')} samples, {recorder.get('gaps')} gaps, "
              f"complete = {recorder.get('complete')}, finished by {recorder.get('finished_by')}")
    return 0


def salvage_command(args: argparse.Namespace) -> int:
    from .mcap_tools import salvage

    result = salvage(args.input, args.output)
    if args.json:
        print(json.dumps(result.as_dict()))
    else:
        print(f"salvaged {result.messages} messages from {result.chunks} complete chunks "
              f"({result.bad_chunks} bad), {result.channels} channels, {result.metadata} metadata, "
              f"{result.attachments} attachments; stopped by: {result.stopped_by}")
        print(f"written: {args.output.resolve()}")
    return 0
