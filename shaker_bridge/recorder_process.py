"""The recorder as a process of its own: ``python -m granbeam.shaker_bridge.recorder_process --scene S --out F ...``.

It prints ``{"ready": true, "pid": N}`` once it listens, and finishes its file
with the summary on SIGINT or SIGTERM and when its parent dies (Linux: the
kernel sends SIGTERM through PR_SET_PDEATHSIG; elsewhere a watch on the parent
pid notices within ``PARENT_POLL_S``), so an orphaned recorder never waits for
its timeout. Exit status 0 when the log is complete without gaps or drops,
1 otherwise, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import signal
import sys
import threading
from pathlib import Path

from granbeam.fmu_model.errors import GranbeamError

from .pacing import Pacing
from .recorder import LINGER_S, POLL_S, Recorder, RecorderOptions
from .scene import load_scene
from .zenoh_config import add_process_arguments, process_network

PR_SET_PDEATHSIG = 1
PARENT_POLL_S = 0.5


def die_with_parent(on_orphaned) -> None:
    """Call ``on_orphaned()`` when the parent process ends (SIGTERM from the kernel on
    Linux, and a pid watch everywhere, for the race where the parent died before)."""
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass  # not Linux: the watch below does it

    def watch() -> None:
        stop = threading.Event()
        while not stop.wait(PARENT_POLL_S):
            if os.getppid() != parent:
                on_orphaned()
                return

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m granbeam.shaker_bridge.recorder_process", description="Record one rig run to MCAP.")
    parser.add_argument("--scene", required=True, help="scene TOML file")
    parser.add_argument("--out", required=True)
    parser.add_argument("--duration", type=float, required=True)
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="fast")
    add_process_arguments(parser)
    parser.add_argument("--summary", help="write the result as JSON here")
    parser.add_argument("--attach", action="append", default=[], help="NAME=PATH to attach")
    parser.add_argument("--extra", help="JSON object added to the run metadata")
    parser.add_argument("--message-delay", type=float, default=0.0)
    parser.add_argument("--timeout", type=float, default=3600.0)
    parser.add_argument("--force", action="store_true", help="replace an existing --out file")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    scene = load_scene(args.scene)
    attachments = []
    for item in args.attach:
        name, _, path = item.partition("=")
        attachments.append((name, "application/xml" if name.endswith(".xml") else "application/octet-stream",
                            Path(path).read_bytes()))
    options = RecorderOptions(message_delay=args.message_delay, timeout=args.timeout, replace=args.force)
    recorder = Recorder(scene, args.out, process_network(args), args.listen, args.connect,
                        Pacing(args.pacing), args.duration, options,
                        json.loads(args.extra) if args.extra else None, attachments)

    def on_signal(signum, frame):
        recorder.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    die_with_parent(recorder.request_stop)
    gc.freeze()  # as Rig.start and a node's process: no full collection over the modules during the run
    with recorder:
        print(json.dumps({"ready": True, "pid": os.getpid()}), flush=True)
        while recorder.wait(POLL_S) is None:
            pass
        result = recorder.result
        if result.complete:  # stay for the producers' last end-of-stream questions
            recorder.wait_confirmed(LINGER_S)
    if args.summary:
        Path(args.summary).write_text(json.dumps(result.as_dict()))
    print(json.dumps({"finished": result.finished_by, "messages": result.messages, "gaps": result.gaps,
                      "dropped": sum(result.dropped.values())}), flush=True)
    return 0 if result.ok else 1


def run() -> None:
    try:
        sys.exit(main())
    except GranbeamError as error:
        print(f"recorder: error: {error}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    run()
