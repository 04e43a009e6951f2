"""The one place where the rig's Zenoh configuration is built.

Defaults keep every session on the loopback interface: peer mode, multicast
scouting and gossip off, each node listening on its own 127.0.0.1 port and
connecting explicitly to the others; blocks go over TCP, never through zenoh's
shared memory (``SHARED_MEMORY``). ``router`` switches a node to client mode
connected to a zenoh router (a rig spread over hosts); then nothing listens.

Every session authenticates (zenoh's user/password transport authentication):
it presents its identity's password and, where it listens, admits only a peer
whose user and password are in the run's dictionary. Without credentials a
session is not opened at all (``NetworkOptions(auth=False)`` runs unauthenticated,
for comparison). With ``tls_dir`` the links to a ``tls/`` router are mutually
authenticated TLS, and ``router_config`` builds the router whose access control
lets each identity publish and query only its own keys (``access_control``).
"""

from __future__ import annotations

import json
import socket
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path

import zenoh

from granbeam.fmu_model.errors import GranbeamError, ParameterError

from . import layout
from .scene import Scene
from .security import CA_FILE, OPERATOR, ROUTER, Credentials, Keyring, cert_file, inherited_credentials, key_file

LOOPBACK = "127.0.0.1"
BLOCK_PATIENCE_US = 120_000_000  # 120 s
LEASE_MS = 30_000  # a silent peer is gone after 30 s (a killed one at once: its TCP closes)
# a peer session waits this long for peers to show up before open returns (zenoh: 500 ms); the
# rig's peers are dialled explicitly and every node waits for all liveliness tokens anyway
SCOUTING_DELAY_MS = 50
# zenoh's shared-memory transport (on by default) would carry every payload over 3 KB, i.e.
# every block, through a 16 MiB /dev/shm segment a session makes at its first such message:
# that first block took 20-50 ms and the publisher's next put was held 2-20 ms, the overruns
# at the start of a real-time run. Over TCP on 127.0.0.1 the first block takes what later
# ones do (about 0.4 ms), and no segment is made.
SHARED_MEMORY = {"enabled": False}


@dataclass(frozen=True)
class NetworkOptions:
    """How nodes find and admit each other.

    ``router``: endpoint of a zenoh router ("tls/host:7447"); None = peers on loopback.
    ``connect``: extra endpoints every node connects to (e.g. a recorder elsewhere).
    ``auth``: every session presents credentials and checks its peers' (default).
    ``tls_dir``: a lab directory (``granbeam rig certs``): its CA, certificates and
    passwords are used for a router run (mutual TLS on ``tls/`` endpoints).
    ``credentials``: this session's identity and password; the run fills it in
    (``Rig``), a child process of the run inherits it (``GRANBEAM_RIG_CREDENTIALS``).
    """

    router: str | None = None
    connect: tuple[str, ...] = field(default_factory=tuple)
    auth: bool = True
    tls_dir: Path | None = None
    credentials: Credentials | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "connect", tuple(self.connect))
        for name, endpoint in [("router", self.router)] + [("connect", e) for e in self.connect]:
            if endpoint is not None and not _is_endpoint(endpoint):
                raise ParameterError(name, endpoint, "a zenoh endpoint like 'tls/127.0.0.1:7447'")
        if self.tls_dir is not None:
            object.__setattr__(self, "tls_dir", Path(self.tls_dir))
            if not (self.tls_dir / CA_FILE).is_file():
                raise ParameterError("--tls", str(self.tls_dir),
                                     f"a directory holding {CA_FILE} (make one with 'granbeam rig certs DIR')")
            if self.router is None:
                raise ParameterError("--tls", str(self.tls_dir), "only with --router (peers on 127.0.0.1 "
                                     "authenticate with the run's own secret)")
            if not self.auth:
                raise ParameterError("--tls", str(self.tls_dir), "only with authentication on")

    @property
    def tls(self) -> bool:
        """The links are TLS (to a ``tls/`` router)."""
        return self.router is not None and self.router.startswith("tls/")

    def as_identity(self, credentials: Credentials | None) -> NetworkOptions:
        """The same network for a session presenting ``credentials``."""
        return replace(self, credentials=credentials)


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


# the credentials a parent run handed to this process, read once at import
_inherited_lock = threading.Lock()
try:
    _inherited: Credentials | None = inherited_credentials()
    _inherited_error: str | None = None
except GranbeamError as _error:
    _inherited, _inherited_error = None, str(_error)


def add_process_arguments(parser) -> None:
    """The network options of a rig part run as a process of its own (a node, the recorder)."""
    parser.add_argument("--listen")
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--router")
    parser.add_argument("--no-auth", action="store_true",
                        help="no transport authentication (a rig opened with NetworkOptions(auth=False))")


def process_network(args) -> NetworkOptions:
    """The ``NetworkOptions`` of ``add_process_arguments``' values (credentials: inherited)."""
    return NetworkOptions(router=args.router, auth=not args.no_auth)


def _credentials(network: NetworkOptions) -> Credentials | None:
    if not network.auth:
        return None
    if network.credentials is not None:
        return network.credentials
    with _inherited_lock:
        if _inherited_error:
            raise GranbeamError(_inherited_error)
        if _inherited is not None:
            return _inherited
    raise GranbeamError("this session has no credentials: open it through a Rig (which makes the run's "
                        "secret) or pass NetworkOptions(auth=False) for an unauthenticated rig")


def _base_config(mode: str) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("scouting/delay", str(SCOUTING_DELAY_MS))
    # a BLOCK publisher held back longer than this closes its transport (zenoh's default is
    # 5 s): a slow peer must slow the rig, never cut a link
    config.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                        str(BLOCK_PATIENCE_US))
    config.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    config.insert_json5("transport/shared_memory", json.dumps(SHARED_MEMORY))
    return config


def _insert_credentials(config: zenoh.Config, credentials: Credentials, listening: bool, tls: bool) -> None:
    config.insert_json5("transport/auth/usrpwd/user", json.dumps(credentials.identity))
    config.insert_json5("transport/auth/usrpwd/password", json.dumps(credentials.password))
    if listening:  # what this session admits
        if credentials.dictionary is None:
            raise GranbeamError(f"{credentials.identity}: a listening session needs the run's dictionary")
        config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(credentials.dictionary)))
    if tls:
        if credentials.tls_dir is None:
            raise GranbeamError(f"{credentials.identity}: a tls/ link needs the lab's certificates (--tls DIR)")
        directory = credentials.tls_dir
        config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(directory / CA_FILE)))
        config.insert_json5("transport/link/tls/enable_mtls", "true")
        config.insert_json5("transport/link/tls/connect_certificate",
                            json.dumps(str(cert_file(directory, credentials.identity))))
        config.insert_json5("transport/link/tls/connect_private_key",
                            json.dumps(str(key_file(directory, credentials.identity))))


def session_config(network: NetworkOptions, listen: str | None, connect: list[str]) -> zenoh.Config:
    """A zenoh.Config for one node: listen on ``listen`` (peer mode) and connect to
    ``connect``; with ``network.router`` a client of that router instead."""
    credentials = _credentials(network)
    if network.router is not None:
        config = _base_config("client")
        config.insert_json5("connect/endpoints", json.dumps([network.router, *network.connect]))
        config.insert_json5("listen/endpoints", json.dumps([]))
        config.insert_json5("transport/link/protocols", json.dumps(["tls"] if network.tls else ["tcp"]))
        if credentials is not None:
            _insert_credentials(config, credentials, listening=False, tls=network.tls)
        return config
    config = _base_config("peer")
    config.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    config.insert_json5("connect/endpoints", json.dumps([*connect, *network.connect]))
    config.insert_json5("transport/link/protocols", json.dumps(["tcp"]))
    if credentials is not None:
        _insert_credentials(config, credentials, listening=bool(listen), tls=False)
    return config


def open_session(network: NetworkOptions, listen: str | None = None,
                 connect: list[str] | None = None) -> zenoh.Session:
    """Open a session configured by ``session_config``; it is closed at exit if nothing closed it."""
    session = zenoh.open(session_config(network, listen, list(connect or [])))
    with _SESSIONS_LOCK:
        _SESSIONS[:] = [s for s in _SESSIONS if not s.is_closed()]
        _SESSIONS.append(session)
    return session


# zenoh runs each callback subscriber and queryable on a non-daemon thread that ends only when its
# session closes, and the interpreter joins those threads before atexit hooks run: a session an
# error path left open would hang the process at exit. So the sessions opened here are closed
# just before that join (the hook concurrent.futures uses). Sessions are not weak-referenceable,
# so one that nothing closed stays open until exit rather than until it is collected.
_SESSIONS: list[zenoh.Session] = []
_SESSIONS_LOCK = threading.Lock()


def _close_open_sessions() -> None:
    with _SESSIONS_LOCK:
        sessions, _SESSIONS[:] = list(_SESSIONS), []
    for session in sessions:
        try:
            session.close()
        except zenoh.ZError:
            pass


threading._register_atexit(_close_open_sessions)


# -- the router of a rig spread over hosts ------------------------------------------------
PUT, SUBSCRIBE, QUERY, REPLY, QUERYABLE = "put", "declare_subscriber", "query", "reply", "declare_queryable"
TOKEN, LIVELINESS_SUB, LIVELINESS_QUERY = "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"


def access_rights(scene: Scene) -> dict[str, dict[str, dict[str, list[str]]]]:
    """What each identity may do on the router, from the scene's layout:
    identity -> flow ("ingress": from it, "egress": to it) -> message -> key expressions.

    A node publishes only its own channels and status, answers only its own control,
    reads only its sources; the recorder reads everything and owns the credit and the
    end-of-stream handshake; only the operator (and the beam, to stop the program when
    it escapes) may query the generator's control."""
    p = scene.rig.prefix
    alive = [f"{p}/alive/*"]
    rights: dict[str, dict[str, dict[str, list[str]]]] = {}

    def grant(identity: str, flow: str, message: str, keys: list[str]) -> None:
        rights.setdefault(identity, {}).setdefault(flow, {}).setdefault(message, []).extend(keys)

    def member(identity: str) -> None:  # liveliness: own token, everyone's seen
        grant(identity, "ingress", TOKEN, [layout.alive_key(p, identity)])
        grant(identity, "ingress", LIVELINESS_SUB, alive)
        grant(identity, "ingress", LIVELINESS_QUERY, alive)
        grant(identity, "egress", TOKEN, alive)
        grant(identity, "egress", REPLY, alive)

    for spec in layout.nodes(scene):
        name = spec.name
        member(name)
        grant(name, "ingress", PUT, [layout.data_key(p, c) for c in spec.outputs] + [layout.status_key(p, name)])
        sources = [layout.data_key(p, c) for c in spec.sources]
        if name == "generator":
            sources.append(layout.progress_key(p))
        if sources:
            grant(name, "ingress", SUBSCRIBE, sources)
            grant(name, "egress", PUT, sources)
        grant(name, "ingress", QUERYABLE, [layout.control_key(p, name)])
        grant(name, "egress", QUERY, [layout.control_key(p, name)])
        grant(name, "ingress", REPLY, [layout.control_key(p, name)])
        asks = [layout.eos_key(p)] + ([layout.control_key(p, "generator")] if name == "beam" else [])
        grant(name, "ingress", QUERY, asks)
        grant(name, "egress", REPLY, asks)
    recorder_keys = [layout.eos_key(p), layout.control_key(p, layout.RECORDER)]
    member(layout.RECORDER)
    grant(layout.RECORDER, "ingress", SUBSCRIBE, [f"{p}/data/**", f"{p}/status/**"])
    grant(layout.RECORDER, "egress", PUT, [f"{p}/data/**", f"{p}/status/**"])
    grant(layout.RECORDER, "ingress", PUT, [layout.progress_key(p)])
    grant(layout.RECORDER, "ingress", QUERYABLE, recorder_keys)
    grant(layout.RECORDER, "egress", QUERY, recorder_keys)
    grant(layout.RECORDER, "ingress", REPLY, recorder_keys)
    member(OPERATOR)
    grant(OPERATOR, "ingress", QUERY, [f"{p}/control/*"])
    grant(OPERATOR, "egress", REPLY, [f"{p}/control/*"])
    grant(OPERATOR, "ingress", SUBSCRIBE, [f"{p}/data/**", f"{p}/status/**"])
    grant(OPERATOR, "egress", PUT, [f"{p}/data/**", f"{p}/status/**"])
    # a client sends only what it has been told someone subscribes to or answers: it must
    # see those declarations, exact or wildcard (the recorder's P/data/**, everyone's P/alive/*)
    watchers = {PUT: (SUBSCRIBE, [f"{p}/data/**", f"{p}/status/**"]), QUERY: (QUERYABLE, []),
                TOKEN: (LIVELINESS_SUB, alive)}
    for identity, flows in rights.items():
        for sent, (declaration, wildcards) in watchers.items():
            if sent in flows["ingress"]:
                grant(identity, "egress", declaration, flows["ingress"][sent] + wildcards)
    return rights


def access_control(scene: Scene, tls: bool) -> dict:
    """zenoh's ``access_control`` section for a rig router: default deny, one subject per
    identity (user name, and with TLS also the certificate's common name: both must
    match), the rights of ``access_rights``."""
    rules, subjects, policies = [], [], []
    for identity, flows in access_rights(scene).items():
        subject = {"id": identity, "usernames": [identity]}
        if tls:
            subject["cert_common_names"] = [identity]
        subjects.append(subject)
        ids = []
        for flow, messages in flows.items():
            for message, keys in messages.items():
                rule_id = f"{identity}-{flow}-{message}"
                rules.append({"id": rule_id, "permission": "allow", "flows": [flow], "messages": [message],
                              "key_exprs": sorted(set(keys))})
                ids.append(rule_id)
        policies.append({"id": identity, "rules": ids, "subjects": [identity]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_config_dict(scene: Scene, listen: str, tls_dir: Path | None, secure: bool = True) -> dict:
    """The router's configuration as JSON (for ``zenoh.Config.from_json5`` or ``zenohd -c``):
    router mode on ``listen`` only, scouting off, the lab's password dictionary, mutual
    TLS on a ``tls/`` endpoint, and ``access_control``. ``secure = False`` (a plain tcp/
    router admitting anyone: only to measure what security costs) drops all three."""
    if not _is_endpoint(listen):
        raise ParameterError("--listen", listen, "a zenoh endpoint like 'tls/127.0.0.1:7447'")
    tls = listen.startswith("tls/")
    if not secure:
        if tls:
            raise ParameterError("--listen", listen, "a tcp/ endpoint for an unauthenticated router")
        return {"mode": "router", "listen": {"endpoints": [listen]}, "connect": {"endpoints": []},
                "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
                "transport": {"link": {"protocols": ["tcp"], "tx": _router_tx()},
                              "shared_memory": dict(SHARED_MEMORY)}}
    if tls_dir is None:
        raise ParameterError("--tls", None, "the lab directory (ca.pem, router.pem, router.key, passwords.txt)")
    keyring = Keyring.from_lab(tls_dir)
    config = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "auth": {"usrpwd": {"dictionary_file": str(keyring.dictionary)}},
            "link": {"protocols": ["tls"] if tls else ["tcp"], "tx": _router_tx()},
            "shared_memory": dict(SHARED_MEMORY),
        },
        "access_control": access_control(scene, tls),
    }
    if tls:
        directory = Path(tls_dir)
        config["transport"]["link"]["tls"] = {
            "root_ca_certificate": str(directory / CA_FILE),
            "listen_certificate": str(cert_file(directory, ROUTER)),
            "listen_private_key": str(key_file(directory, ROUTER)),
            "enable_mtls": True,
        }
    return config


def _router_tx() -> dict:
    return {"lease": LEASE_MS, "queue": {"congestion_control": {"block": {"wait_before_close": BLOCK_PATIENCE_US}}}}


def router_config(scene: Scene, listen: str, tls_dir: Path | None, secure: bool = True) -> zenoh.Config:
    """``router_config_dict`` as a zenoh.Config."""
    return zenoh.Config.from_json5(json.dumps(router_config_dict(scene, listen, tls_dir, secure)))
