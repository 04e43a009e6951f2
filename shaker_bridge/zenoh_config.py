"""The one place where the rig's Zenoh configuration is built.

Defaults keep every session on the loopback interface: peer mode, multicast
scouting and gossip off, each node listening on its own 127.0.0.1 port and
connecting explicitly to the others. ``router`` switches a node to client mode
connected to a zenoh router (a rig spread over hosts); then nothing listens.
"""

from __future__ import annotations

import json
import socket
from dataclasses import dataclass, field

import zenoh

from fmu_model.errors import ParameterError

LOOPBACK = "127.0.0.1"
BLOCK_PATIENCE_US = 120_000_000  # 120 s
LEASE_MS = 30_000  # a silent peer is gone after 30 s (a killed one at once: its TCP closes)


@dataclass(frozen=True)
class NetworkOptions:
    """How nodes find each other.

    ``router``: endpoint of a zenoh router ("tcp/host:7447"); None = peers on loopback.
    ``connect``: extra endpoints every node connects to (e.g. a recorder elsewhere).
    """

    router: str | None = None
    connect: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        object.__setattr__(self, "connect", tuple(self.connect))
        for name, endpoint in [("router", self.router)] + [("connect", e) for e in self.connect]:
            if endpoint is not None and not _is_endpoint(endpoint):
                raise ParameterError(name, endpoint, "a zenoh endpoint like 'tcp/127.0.0.1:7447'")


def _is_endpoint(endpoint: str) -> bool:
    proto, _, address = endpoint.partition("/")
    return proto in ("tcp", "udp", "quic", "tls", "unixsock-stream") and bool(address)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((LOOPBACK, 0))
        return probe.getsockname()[1]


def loopback_endpoint(port: int) -> str:
    return f"tcp/{LOOPBACK}:{port}"


def session_config(network: NetworkOptions, listen: str | None, connect: list[str]) -> zenoh.Config:
    """A zenoh.Config for one node: listen on ``listen`` (peer mode) and connect to
    ``connect``; with ``network.router`` a client of that router instead."""
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    # a BLOCK publisher held back longer than this closes its transport (zenoh's default is
    # 5 s): a slow peer must slow the rig, never cut a link
    config.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                        str(BLOCK_PATIENCE_US))
    config.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    if network.router is not None:
        config.insert_json5("mode", json.dumps("client"))
        config.insert_json5("connect/endpoints", json.dumps([network.router, *network.connect]))
        config.insert_json5("listen/endpoints", json.dumps([]))
        return config
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    config.insert_json5("connect/endpoints", json.dumps([*connect, *network.connect]))
    return config


def open_session(network: NetworkOptions, listen: str | None = None,
                 connect: list[str] | None = None) -> zenoh.Session:
    """Open a session configured by ``session_config``."""
    return zenoh.open(session_config(network, listen, list(connect or [])))
