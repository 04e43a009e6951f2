"""``granbeam run`` (the virtual rig) and ``granbeam mcap`` (its logs)."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from granbeam.fmu_model import cli_options as opt
from granbeam.fmu_model.errors import GranbeamError

LOOPBACK = "127.0.0.1"  # granbeam.shaker_bridge.zenoh_config.LOOPBACK (zenoh-free here)
FOXGLOVE_PORT = 8765
MAX_DURATION_S = 86400.0  # RunOptions' limit


def register(subparsers) -> None:
    run = opt.add_command(
        subparsers, "run", handler="granbeam.shaker_bridge.run_cli:run_command",
        help="run a scene on the virtual shaker rig (Zenoh nodes, MCAP log)",
        description="Run a scene on the virtual shaker rig: every instrument a Zenoh node on "
        "127.0.0.1, every signal recorded to MCAP. Without SCENE the embedded default "
        "(the route to chaos) runs.",
        examples=["granbeam run                                       # default scene, ./<scene>-<UTC time>-<pid>.mcap",
                  "granbeam run scenes/off-centre-modes.toml --out off.mcap --force",
                  "granbeam run --realtime --foxglove --foxglove-port 8766 --duration 5"])
    run.add_argument("scene", nargs="?", type=Path, help="scene TOML file (default: the embedded route to chaos)")
    run.add_argument("--out", type=Path, metavar="FILE.mcap",
                     help="MCAP file to write (default: ./<scene>-<UTC time>-<pid>.mcap, never an existing file)")
    run.add_argument("--force", action="store_true", help="replace an existing --out file, and run even when the "
                     "log's estimated size exceeds the free disk (default: refuse both)")
    pacing = run.add_mutually_exclusive_group()
    pacing.add_argument("--realtime", dest="pacing", action="store_const", const="realtime",
                        help="tie the virtual clock to the wall clock (reports overruns)")
    pacing.add_argument("--fast", dest="pacing", action="store_const", const="fast",
                        help="as fast as possible (the default; the same samples)")
    run.set_defaults(pacing="fast")
    run.add_argument("--duration", type=opt.number,
                     help=f"seconds of signal, 0 < s <= {MAX_DURATION_S:g} (default: the program's length)")
    run.add_argument("--router", metavar="tls/HOST:PORT",
                     help="connect every node to this zenoh router (default: peers on 127.0.0.1)")
    run.add_argument("--tls", type=Path, metavar="DIR",
                     help="with --router: the lab's certificates and passwords (granbeam rig certs DIR; default: none)")
    run.add_argument("--nodes", help="with --router: run only these nodes here (comma-separated); "
                     "the others run in another process (default: every node)")
    run.add_argument("--no-record", dest="record", action="store_false",
                     help="with --router: the recorder runs in another process")
    run.add_argument("--recorder-process", action="store_true", help="record in a separate process")
    run.add_argument("--foxglove", action="store_true",
                     help="serve decimated previews to Foxglove over WebSocket (extra 'live')")
    run.add_argument("--foxglove-host", default=LOOPBACK, metavar="HOST",
                     help="address the Foxglove server listens on")
    run.add_argument("--foxglove-port", type=opt.count, default=FOXGLOVE_PORT, metavar="PORT",
                     help="TCP port of the Foxglove server (1 .. 65535)")
    opt.add_json(run)

    mcap = subparsers.add_parser("mcap", help="inspect or salvage rig logs",
                                 description="Inspect or salvage MCAP logs of the virtual rig.",
                                 epilog="examples:\n  granbeam mcap info rig.mcap\n"
                                 "  granbeam mcap salvage broken.mcap recovered.mcap")
    actions = mcap.add_subparsers(dest="action", metavar="ACTION", parser_class=opt.Parser)
    actions.required = True
    info = opt.add_command(actions, "info", handler="granbeam.shaker_bridge.run_cli:info_command",
                           help="channels, counts, metadata, recorder summary",
                           description="Channels, message counts, metadata and the recorder's summary of a log.",
                           examples=["granbeam mcap info rig.mcap", "granbeam mcap info rig.mcap --json"])
    info.add_argument("file", type=Path, metavar="FILE.mcap", help="the log")
    opt.add_json(info)
    salvage = opt.add_command(actions, "salvage", handler="granbeam.shaker_bridge.run_cli:salvage_command",
                              help="recover every complete chunk of an unfinished file",
                              description="Copy every intact chunk of a damaged or unfinished log into a "
                              "new, finished file.",
                              examples=["granbeam mcap salvage broken.mcap recovered.mcap"])
    salvage.add_argument("input", type=Path, metavar="IN", help="the damaged log (only read)")
    salvage.add_argument("output", type=Path, metavar="OUT", help="the new log (.mcap)")
    salvage.add_argument("--force", action="store_true", help="replace an existing OUT")
    opt.add_json(salvage)


def _default_out(name: str) -> Path:
    """./<scene>-<UTC time>-<pid>.mcap, with -2, -3 ... if that name is taken: the pid keeps two
    runs started in the same second apart, and the recorder creates the file exclusively."""
    stem = f"{name}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{os.getpid()}"
    path, n = Path(f"{stem}.mcap"), 1
    while path.exists():
        n += 1
        path = Path(f"{stem}-{n}.mcap")
    return path


def _tcp_endpoint(text: str, option: str, scheme: str) -> tuple[str, int]:
    """HOST and PORT of '<scheme>HOST:PORT'."""
    body = text[len(scheme):] if text.startswith(scheme) else None
    host, sep, port = (body or "").rpartition(":")
    if body is None or not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise opt.OptionError(option, f"= {text!r}: expected {scheme}HOST:PORT")
    return host.strip("[]"), int(port)


def _check_port_free(host: str, port: int) -> None:
    """The Foxglove server's port must be free before the rig starts (nothing half-written)."""
    import socket

    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.bind((host, port))
    except OSError as error:
        raise opt.OptionError("--foxglove-port", f"= {port}: cannot listen on {host}:{port} "
                              f"({error.strerror or error}); choose another --foxglove-port") from None


def _check_run(args: argparse.Namespace):
    """Every run option and path, before a node starts. Returns (scene, out)."""
    from .scene import default_scene, load_scene

    if args.duration is not None:
        opt.check_range("--duration", args.duration, 0.0, MAX_DURATION_S, low_open=True, unit="s")
    if args.router is not None:  # its form here; that it answers, where the Rig takes it (rig.probe_router)
        _tcp_endpoint(args.router, "--router", "tcp/" if args.router.startswith("tcp/") else "tls/")
    opt.check_count("--foxglove-port", args.foxglove_port, 1, 65535)
    if args.foxglove:
        try:
            import foxglove  # noqa: F401
        except ImportError:
            raise opt.OptionError("--foxglove", "needs the 'live' extra: pip install 'granbeam[live]'") from None
        _check_port_free(args.foxglove_host, args.foxglove_port)
    if args.tls is not None:  # the lab files the run reads (a FIFO would block it)
        for name in ("ca.pem", "passwords.txt"):
            if (args.tls / name).exists():
                opt.input_file(args.tls / name, "--tls", f"lab file ({name})")
    if args.scene is not None:
        opt.input_file(args.scene, "SCENE", "scene file")
        scene = load_scene(args.scene)  # bounded in size, UTF-8 and nesting
    else:
        scene = default_scene()
    if scene.plant.fmu is not None:
        opt.input_file(scene.plant.fmu, "plant.fmu", "FMU file")
        from granbeam.fmu_model.fmu.archive import FmuArchiveError, inspect

        try:  # the archive's checks before the rig is built (the plant repeats them before loading it)
            inspect(scene.plant.fmu)
        except FmuArchiveError as error:
            raise opt.OptionError("plant.fmu", f": {error}") from None
    if args.out is None:
        out = _default_out(scene.name)
        opt.output_file(out, "--out", suffixes=(".mcap",), force=False)
    else:
        out = opt.output_file(args.out, "--out", suffixes=(".mcap",), force=args.force)
    if out.is_symlink():  # the recorder streams into the file: a link would be written through
        raise opt.OptionError("--out", f"{out}: is a symbolic link (to {os.path.realpath(out)}); "
                              "give the file itself or a new name")
    return scene, out


def _size(n: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def _check_disk(scene, duration: float, out: Path, force: bool) -> str:
    """The log's estimated size and the free space on its disk, refused (naming both) when
    the log would not fit, unless ``force``; the line the user sees before the run."""
    import shutil

    from .layout import estimated_log_bytes

    estimate = estimated_log_bytes(scene, duration)
    free = shutil.disk_usage(out.parent if str(out.parent) else ".").free
    if estimate > free and not force:
        raise opt.OptionError("--out", f"{out}: the log would take up to about {_size(estimate)} and its disk "
                              f"has {_size(free)} free; free some space, shorten --duration, or pass --force "
                              "to run anyway")
    return f"log: up to about {_size(estimate)} into {out}; {_size(free)} free on its disk"


def run_command(args: argparse.Namespace) -> int:
    scene, out = _check_run(args)
    from granbeam.fmu_model.lazy import load_numba_target_without_extras

    load_numba_target_without_extras()
    from .pacing import Pacing
    from .recorder import RecorderOptions
    from .rig import Rig, RunOptions
    from .zenoh_config import NetworkOptions

    nodes = tuple(n.strip() for n in args.nodes.split(",") if n.strip()) if args.nodes else None
    with opt.named(duration="--duration", router="--router", tls_dir="--tls"):
        options = RunOptions(pacing=Pacing(args.pacing), duration=args.duration,
                             network=NetworkOptions(router=args.router, tls_dir=args.tls),
                             recorder_process=args.recorder_process,
                             recorder=RecorderOptions(replace=args.force), nodes=nodes, record=args.record)
    with opt.named(router="--router"):
        rig = Rig(scene, out, options)
    disk_line = _check_disk(scene, rig.duration, out, args.force)
    if not args.json:
        print(rig.cost_line(), file=sys.stderr)
        print(disk_line, file=sys.stderr)
    live = None
    bar = None
    previous = {}

    started = False

    def on_signal(signum, frame):
        name = signal.Signals(signum).name
        rig.interrupt(name)  # the second one leaves at once
        if rig.ctx.abort.is_set() and not started:  # still starting: unwind start() now
            raise GranbeamError(f"interrupted by a second {name} while the rig was starting")

    progress = opt.progress_enabled(args)
    if progress:
        from tqdm import tqdm  # before the nodes start: importing it holds the GIL for about 10 ms

    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, on_signal)
    try:
        rig.start()
        started = True
        if args.foxglove:
            from .live import FoxgloveView

            live = FoxgloveView(rig, host=args.foxglove_host, port=args.foxglove_port)
            if not args.json:
                print(f"Foxglove: open {live.url} (Open connection -> Foxglove WebSocket)")
        if progress:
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
        if options.record:
            print(f"log: {Path(result.out).resolve()}")
        else:
            print("log: none written here (--no-record: the recorder runs in another process)")
        for reason in result.exit_reasons:
            print(f"not a clean run: {reason}")
    return 1 if result.exit_reasons else 0


def _unreadable(path: Path, error: Exception, option: str) -> GranbeamError:
    detail = (str(error) or type(error).__name__).splitlines()[0]
    if "magic" in detail or path.stat().st_size < 8:
        return opt.OptionError(option, f"{path}: not an MCAP file ({detail})")
    return opt.OptionError(option, f"{path}: a damaged MCAP log ({detail}); "
                           "'granbeam mcap salvage' recovers what is intact")


def info_command(args: argparse.Namespace) -> int:
    opt.input_file(args.file, "FILE.mcap", "log file")
    import struct

    from mcap.exceptions import McapError

    from .mcap_tools import info

    try:
        report = info(args.file)
    except GranbeamError:
        raise
    except (McapError, struct.error, EOFError, ValueError, KeyError, IndexError) as error:
        raise _unreadable(args.file, error, "FILE.mcap") from None
    if args.json:
        print(json.dumps(opt.json_ready(report), default=str))
        return 0
    print(f"{report['file']}: {report['messages']} messages in {report['chunks']} chunks, "
          f"t = {opt.fmt(report['start_s'], 's')} .. {opt.fmt(report['end_s'], 's')}")
    for topic, channel in sorted(report["channels"].items()):
        unit = channel.get("unit", "")
        rate = channel.get("sample_rate_hz", "")
        print(f"  {topic:40s} {channel['messages']:7d} msg  {unit:3s} {rate and rate + ' Hz'}")
    print(f"  metadata: {', '.join(report['metadata']) or 'none'}")
    print(f"  attachments: {', '.join(report['attachments']) or 'none'}")
    recorder = report["recorder"]
    if recorder:
        complete = {True: "yes", False: "no"}.get(recorder.get("complete"), "unknown")
        print(f"  recorder: {recorder.get('samples', 'unknown')} samples, {recorder.get('gaps', 'unknown')} gaps, "
              f"complete: {complete}, finished by {recorder.get('finished_by') or 'unknown'}")
    return 0


def salvage_command(args: argparse.Namespace) -> int:
    opt.input_file(args.input, "IN", "log file")
    opt.output_file(args.output, "OUT", suffixes=(".mcap",), force=args.force)
    import struct

    from mcap.exceptions import McapError

    from .mcap_tools import salvage

    try:
        result = salvage(args.input, args.output)
    except GranbeamError:
        raise
    except (McapError, struct.error, EOFError, ValueError, KeyError, IndexError) as error:
        raise _unreadable(args.input, error, "IN") from None
    if args.json:
        print(json.dumps(opt.json_ready(result.as_dict())))
    else:
        print(f"salvaged {result.messages} messages from {result.chunks} complete chunks "
              f"({result.bad_chunks} bad), {result.channels} channels, {result.metadata} metadata, "
              f"{result.attachments} attachments; lost: {result.bad_records} damaged records, "
              f"{result.skipped_bytes} bytes passed over, {result.orphans} messages without a channel; "
              f"stopped by: {result.stopped_by}")
        print(f"written: {args.output.resolve()}")
    return 0
