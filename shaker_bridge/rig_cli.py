"""``granbeam rig``: the lab's certificates and the router of a rig spread over hosts."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from granbeam.fmu_model import cli_options as opt

from .security import CERT_DAYS, IDENTITIES, make_lab


def register(subparsers) -> None:
    rig = subparsers.add_parser("rig", help="certificates and router for a rig spread over hosts",
                                description="Security of the virtual rig across hosts: a lab's test "
                                "certificates and a zenoh router with access control.",
                                epilog="examples:\n  granbeam rig certs lab/\n"
                                "  granbeam rig router --listen tls/127.0.0.1:7447 --tls lab/")
    actions = rig.add_subparsers(dest="action", metavar="ACTION", parser_class=opt.Parser)
    actions.required = True
    certs = opt.add_command(
        actions, "certs", handler="granbeam.shaker_bridge.rig_cli:certs_command",
        help="make a test CA, router and node certificates and passwords in DIR",
        examples=["granbeam rig certs lab/", "granbeam rig certs lab/ --host rig-host.local --days 30"],
        description="Make a test certificate authority, a router certificate for --host, a certificate "
        f"and key per identity ({', '.join(IDENTITIES)}; common name = identity) and a password "
        "dictionary in DIR (0700; keys and passwords 0600). For a lab, not production: the CA key "
        "stays in DIR. Copy to each host only ca.pem and the files of the identities it runs.")
    certs.add_argument("dir", type=Path, metavar="DIR", help="a new or empty directory")
    certs.add_argument("--host", action="append", dest="hosts",
                       help="router host name or IP address in its certificate (repeatable; "
                       "default 127.0.0.1 and localhost)")
    certs.add_argument("--days", type=opt.count, default=CERT_DAYS, help="validity of the certificates (days)")
    opt.add_json(certs)
    router = opt.add_command(
        actions, "router", handler="granbeam.shaker_bridge.rig_cli:router_command",
        examples=["granbeam rig router --tls lab/",
                  "granbeam rig router scenes/route-to-chaos.toml --listen tls/127.0.0.1:7447 --tls lab/"],
        help="serve a zenoh router for a scene's rig (mutual TLS, passwords, access control)",
        description="Serve a zenoh router for a scene's rig until SIGINT/SIGTERM: only the lab's "
        "identities are admitted (mutual TLS on a tls/ endpoint and the lab's passwords) and each may "
        "publish and query only its own keys. Nodes join with 'granbeam run --router ENDPOINT --tls DIR'.")
    router.add_argument("scene", nargs="?", type=Path, help="scene TOML file (default: the embedded one)")
    router.add_argument("--listen", default="tls/127.0.0.1:7447", help="endpoint the router listens on")
    router.add_argument("--tls", type=Path, required=True, metavar="DIR", help="the lab directory (rig certs)")
    router.add_argument("--timeout", type=opt.number, default=86400.0, help="serve at most this long (s)")
    router.add_argument("--print-config", action="store_true",
                        help="print the router's configuration as JSON (for zenohd -c) and exit")


def certs_command(args: argparse.Namespace) -> int:
    written = make_lab(args.dir, tuple(args.hosts or ("127.0.0.1", "localhost")), days=args.days)
    if args.json:
        print(json.dumps({"dir": str(args.dir), "files": [p.name for p in written]}))
    else:
        print(f"lab certificates and passwords in {args.dir.resolve()}: {len(written)} files "
              f"(ca.pem, router, {', '.join(IDENTITIES)})")
    return 0


def router_command(args: argparse.Namespace) -> int:
    from .router import run
    from .scene import default_scene, load_scene
    from .zenoh_config import router_config_dict

    if args.scene:
        opt.input_file(args.scene, "SCENE", "scene file")
    scene = load_scene(args.scene) if args.scene else default_scene()
    if args.print_config:
        print(json.dumps(router_config_dict(scene, args.listen, args.tls), indent=1))
        return 0
    return run(scene, args.listen, args.tls, args.timeout)
