"""A zenoh router for a rig spread over hosts (``granbeam rig router``).

A zenoh session in router mode configured by ``zenoh_config.router_config``:
it admits only the lab's identities (mutual TLS on a ``tls/`` endpoint and the
lab's password dictionary) and lets each publish and query only its own keys.
It serves until SIGINT or SIGTERM (or ``timeout`` s), printing one JSON line
``{"ready": true, ...}`` once it listens.

Run as a process: ``python -m granbeam.shaker_bridge.router --scene S --listen EP --tls DIR``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path

import zenoh

from granbeam.fmu_model.errors import GranbeamError, ParameterError

from .scene import Scene, default_scene, load_scene
from .zenoh_config import router_config

DEFAULT_LISTEN = "tls/127.0.0.1:7447"


def serve(scene: Scene, listen: str, tls_dir: Path | None, stop: threading.Event, timeout: float = 86400.0,
          on_ready=None, secure: bool = True) -> None:
    """Route ``scene``'s rig on ``listen`` until ``stop`` is set or ``timeout`` s pass
    (``secure = False``: a plain router, for benchmarks only)."""
    if not 0 < timeout <= 30 * 86400:
        raise ParameterError("--timeout", timeout, "0 < timeout <= 2592000 s")
    try:
        session = zenoh.open(router_config(scene, listen, tls_dir, secure))
    except zenoh.ZError as error:
        raise GranbeamError(f"router: cannot listen on {listen}: {error}") from None
    try:
        if on_ready is not None:
            on_ready(session)
        stop.wait(timeout)
    finally:
        session.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m granbeam.shaker_bridge.router", description=__doc__.split("\n")[0])
    parser.add_argument("--scene", type=Path, help="scene TOML file (default: the embedded one)")
    parser.add_argument("--listen", default=DEFAULT_LISTEN)
    parser.add_argument("--tls", type=Path, help="lab directory (granbeam rig certs)")
    parser.add_argument("--timeout", type=float, default=86400.0)
    parser.add_argument("--insecure", action="store_true",
                        help="no authentication or access control (benchmarks only)")
    args = parser.parse_args(argv)
    return run(load_scene(args.scene) if args.scene else default_scene(), args.listen, args.tls, args.timeout,
               secure=not args.insecure)


def run(scene: Scene, listen: str, tls_dir: Path | None, timeout: float, secure: bool = True) -> int:
    """Serve with signal handling and the ready line (the CLI and ``main``)."""
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda signum, frame: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}

    def ready(session: zenoh.Session) -> None:
        print(json.dumps({"ready": True, "pid": os.getpid(), "listen": listen, "zid": str(session.zid()),
                          "prefix": scene.rig.prefix}), flush=True)

    try:
        serve(scene, listen, tls_dir, stop, timeout, ready, secure)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except GranbeamError as error:
        print(f"router: error: {error}", file=sys.stderr)
        sys.exit(2)
