"""One run of the virtual rig: start the recorder and the nodes, play, wait, report.

``Rig`` checks what the run will cost and that its router answers when it is built,
opens everything in ``start()`` (or ``with``) and releases it in ``close()``. A run's
``RunResult.exit_reasons`` says why it is not a clean run (interrupted, incomplete log,
gaps, dropped messages, errors); ``granbeam run`` exits non-zero when there is any.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import queue
import socket
import subprocess
import tempfile
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from granbeam.fmu_model.errors import GranbeamError, ParameterError

from . import layout
from .nodes import POLL_S, WINDOW_BLOCKS, NodeContext, build_node
from .pacing import Pacing
from .plant import STEP_COST_S, check_cost, check_fmu_file, make_plant
from .recorder import Recorder, RecorderOptions
from .scene import Scene
from .security import CREDENTIALS_ENV, OPERATOR, Keyring, private_directory
from .zenoh_config import NetworkOptions, free_port, loopback_endpoint, open_session

READY_TIMEOUT_S = 60.0  # a recorder process must be listening within this
ROUTER_PROBE_S = 3.0  # a router must accept a TCP connection within this
STOP_GRACE_S = 0.5  # a block of the plant in progress when a stop comes may run this much longer


@dataclass(frozen=True)
class RunOptions:
    """How to run a scene: ``pacing``, ``duration`` (s; None = the program's),
    ``network``, ``recorder_process`` (record in a separate process), recorder
    options and the bounded waits (s). A rig spread over hosts (``network.router``)
    may run only some ``nodes`` here, and ``record = False`` leaves the recorder to
    another process."""

    pacing: Pacing = Pacing.FAST
    duration: float | None = None
    network: NetworkOptions = field(default_factory=NetworkOptions)
    recorder_process: bool = False
    recorder: RecorderOptions = field(default_factory=RecorderOptions)
    start_timeout: float = 30.0
    handshake_timeout: float = 60.0
    run_timeout: float = 3600.0
    window: int = WINDOW_BLOCKS
    nodes: tuple[str, ...] | None = None  # with a router: only these nodes run in this process
    record: bool = True  # with a router: False when the recorder runs in another process
    external_nodes: tuple[str, ...] = ()  # nodes run elsewhere (``python -m granbeam.shaker_bridge.nodes``)

    def __post_init__(self) -> None:
        object.__setattr__(self, "external_nodes", tuple(self.external_nodes))
        if self.nodes is not None:
            object.__setattr__(self, "nodes", tuple(self.nodes))
        if (self.nodes is not None or not self.record) and self.network.router is None:
            raise ParameterError("nodes" if self.nodes is not None else "record",
                                 self.nodes if self.nodes is not None else self.record,
                                 "all nodes and the recorder in one process unless the rig runs "
                                 "through a router (--router)")
        if not isinstance(self.window, int) or not 1 <= self.window <= 10_000:
            raise ParameterError("window", self.window, "an integer 1 .. 10000 blocks")
        if self.duration is not None and not 0.0 < self.duration <= 86400.0:
            raise ParameterError("duration", self.duration, "0 < duration <= 86400 s")


@dataclass(frozen=True)
class RunResult:
    """What a run produced (``as_dict`` is the CLI's JSON)."""

    out: str
    messages: int
    samples: int
    gaps: int
    duration_s: float
    wall_s: float
    realtime_factor: float
    overruns: int
    max_lateness_s: float
    complete: bool
    escaped: bool
    t_escape: float | None
    warnings: list
    errors: list
    nodes: dict
    recorder: dict
    interrupted_by: str | None = None
    dropped: dict = field(default_factory=dict)  # node -> {reason: messages dropped}
    solver_steps_planned: float = 0.0
    start_overruns: int = 0  # of the overruns, those of the first nodes.START_BLOCKS blocks

    @property
    def exit_reasons(self) -> list[str]:
        """Why this is not a clean run (empty = clean): ``granbeam run`` exits 1 if any."""
        reasons = []
        if self.interrupted_by:
            reasons.append(f"interrupted by {self.interrupted_by}")
        if not self.recorder.get("complete"):
            reasons.append("the log does not hold every channel to its end of stream")
        if self.gaps:
            reasons.append(f"{self.gaps} samples missing in gaps")
        for name in ("out_of_order", "dropped", "unexpected"):
            count = self.recorder.get(name)
            if isinstance(count, (int, float)) and count:
                reasons.append(f"recorder: {count} messages {name.replace('_', ' ')}")
        for node, counts in self.dropped.items():
            reasons.append(f"{node} dropped {sum(counts.values())} messages ({', '.join(sorted(counts))})")
        if self.errors:
            reasons.append(f"{len(self.errors)} error(s)")
        return reasons

    def as_dict(self) -> dict:
        out = dict(self.__dict__)
        out["complete"] = self.complete
        out["exit_reasons"] = self.exit_reasons
        return out


class Rig:
    """The nodes of a scene, their recorder and a controller session.

    Built: the run is checked (the plant's cost against ``plant.MAX_SOLVER_STEPS``, the
    router's reachability), nothing is opened. ``start()`` opens the plant, the recorder
    (the log file) and the nodes; ``close()`` finishes and releases them."""

    def __init__(self, scene: Scene, out: str | Path, options: RunOptions = RunOptions()) -> None:
        self.scene = scene
        self.out = Path(out)
        self.options = options
        self.duration = options.duration if options.duration is not None else scene.program.duration
        self.solver_steps, self.estimated_plant_s = check_cost(scene, self.duration)
        check_fmu_file(scene.plant)
        self.prefix = scene.rig.prefix
        self.node_specs = layout.nodes(scene)
        names = {n.name for n in self.node_specs}
        for name in options.external_nodes:
            if name not in names or name == "beam":
                raise ParameterError("external_nodes", name, "nodes of the scene other than the beam: "
                                     + ", ".join(sorted(names - {"beam"})))
        network = options.network
        if network.auth and network.router is not None and network.tls_dir is None:
            raise ParameterError("--router", network.router, "with --tls DIR (the lab's certificates and "
                                 "passwords, made by 'granbeam rig certs DIR') when authentication is on")
        if network.router is not None:
            probe_router(network.router)
        peers = tuple(n.name for n in self.node_specs) + (layout.RECORDER,)
        names = [n.name for n in self.node_specs]
        for name in options.nodes or ():
            if name not in names:
                raise ParameterError("nodes", name, "nodes of this scene: " + ", ".join(names))
        self.local_specs = [n for n in self.node_specs if options.nodes is None or n.name in options.nodes]
        self.ctx = NodeContext(scene=scene, network=options.network, pacing=options.pacing,
                               duration=self.duration, peers=peers, start_timeout=options.start_timeout,
                               handshake_timeout=options.handshake_timeout, run_timeout=options.run_timeout,
                               window=options.window)
        self.nodes = []
        self.recorder: Recorder | None = None
        self._recorder_closed = False
        self._process: subprocess.Popen | None = None
        self._tmp: tempfile.TemporaryDirectory | None = None  # 0700, made in start(): the run's secrets live here
        self.keyring: Keyring | None = None
        self.plant = None
        self.session = None
        self._started = 0.0
        self._lost_nodes: list[str] = []
        self._stop_seen: float | None = None
        self.interrupted_by: str | None = None
        self.endpoints: tuple[str, ...] = ()
        self._frozen = False  # start() froze the collector's view of the process (gc.freeze)

    def _keyring(self, network: NetworkOptions) -> Keyring | None:
        """The identities' passwords: fresh ones for a run of peers on 127.0.0.1, the lab's
        (``--tls DIR``) for a run through a router, none without authentication."""
        if not network.auth:
            return None
        if network.tls_dir is not None:
            return Keyring.from_lab(network.tls_dir)
        return Keyring.for_run(Path(self._tmp.name))  # peers on 127.0.0.1 (__init__ refused a router without --tls)

    def _network(self, identity: str) -> NetworkOptions:
        network = self.options.network
        return network.as_identity(self.keyring.credentials(identity) if self.keyring else None)

    def __enter__(self) -> Rig:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def cost_line(self) -> str:
        """What the plant will cost, for the user before the run."""
        return (f"plant: {self.solver_steps:.3g} solver steps for {self.duration:g} s of signal "
                f"({self.scene.plant.modes} mode(s), plant.step = {self.scene.plant.step:g} s), "
                f"at most about {self.estimated_plant_s:.2g} s of computing (bounded at "
                f"{STEP_COST_S * 1e6:g} us a step and mode)")

    # -- start ----------------------------------------------------------------
    def start(self) -> None:
        routed = self.options.network.router is not None
        self._tmp = private_directory()
        self.keyring = self._keyring(self.options.network)
        workdir = Path(self._tmp.name)
        self.plant = make_plant(self.scene.plant, self.scene.daq.sample_rate, self.scene.gauges, workdir,
                                interrupted=self._plant_interrupted)
        attachments = list(self.plant.attachments())
        extra = {"plant": self.plant.describe()}
        recorder_port = None if routed else free_port()
        recorder_listen = None if routed else loopback_endpoint(recorder_port)
        if self.options.record and self.options.recorder_process:
            self._start_recorder_process(recorder_listen, attachments, extra)
        elif self.options.record:
            self.recorder = Recorder(self.scene, self.out, self._network(layout.RECORDER), recorder_listen, [],
                                     self.options.pacing, self.duration, self.options.recorder, extra,
                                     attachments).start()
        endpoints = [] if routed else [recorder_listen]
        for spec in self.local_specs:
            if spec.name in self.options.external_nodes:
                continue
            listen = None if routed else loopback_endpoint(free_port())
            ctx = dataclasses.replace(self.ctx, network=self._network(spec.name))  # same events, own identity
            node = build_node(spec, ctx, listen, list(endpoints), plant=self.plant)
            self.nodes.append(node)
            if listen:
                endpoints.append(listen)
            node.open()
        self.endpoints = tuple(endpoints)
        self.options = dataclasses.replace(self.options, network=self._network(OPERATOR))  # live views too
        self.session = open_session(self.options.network, None, endpoints)
        self._alive_sub = self.session.liveliness().declare_subscriber(
            f"{self.prefix}/alive/*", self._on_liveliness)
        # what the process holds before the run (numba's, zenoh's and the modules' objects,
        # about 1.5e5) stays out of the collector until close(): a full collection over it
        # takes 80-170 ms with the GIL held, every node's thread stopped, in the run's fifth
        # second or so; frozen, a collection goes over the run's own objects only
        gc.freeze()
        self._frozen = True
        self._started = time.monotonic()  # the run's wall clock: from here, sessions open
        for node in self.nodes:
            node.start()

    def _plant_interrupted(self) -> bool:
        """Asked by the plant between chunks of a block: abandon the block? Yes on an abort,
        and ``STOP_GRACE_S`` after a stop."""
        if self.ctx.abort.is_set():
            return True
        if not self.ctx.stop.is_set():
            return False
        if self._stop_seen is None:
            self._stop_seen = time.monotonic()
        return time.monotonic() - self._stop_seen > STOP_GRACE_S

    def _start_recorder_process(self, listen, attachments, extra) -> None:
        workdir = Path(self._tmp.name)
        scene_file = workdir / f"{self.scene.name}.toml"
        scene_file.write_text(self.scene.source, encoding="utf-8")
        command = [sys.executable, "-m", "granbeam.shaker_bridge.recorder_process", "--scene", str(scene_file),
                   "--out", str(self.out), "--duration", repr(self.duration),
                   "--pacing", self.options.pacing.value, "--summary", str(workdir / "recorder.json"),
                   "--extra", json.dumps(extra),
                   "--message-delay", repr(self.options.recorder.message_delay)]
        if self.options.recorder.replace:
            command.append("--force")
        if listen:
            command += ["--listen", listen]
        if self.options.network.router:
            command += ["--router", self.options.network.router]
        for name, _, data in attachments:
            path = workdir / name
            path.write_bytes(data)
            command += ["--attach", f"{name}={path}"]
        self._process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                         env=self.child_environment(layout.RECORDER))
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: lines.put(self._process.stdout.readline()), daemon=True).start()
        try:
            line = lines.get(timeout=READY_TIMEOUT_S)
        except queue.Empty:
            line = ""
        if not line.startswith("{"):
            self._process.kill()
            raise GranbeamError(f"recorder process did not start: {self._process.stderr.read()[-2000:]}")

    def child_environment(self, identity: str) -> dict[str, str]:
        """The environment for a child process of this run that joins as ``identity``: the
        path of a 0600 file in the run's 0700 directory holding that identity's credentials
        only (never the secret itself; ``zenoh_config`` reads it once at import)."""
        env = dict(os.environ)
        env.pop(CREDENTIALS_ENV, None)
        if self.keyring is not None:
            path = Path(self._tmp.name) / f"{identity}.credentials"
            env[CREDENTIALS_ENV] = str(self.keyring.credentials(identity).to_file(path))
        return env

    @property
    def recorder_pid(self) -> int | None:
        return self._process.pid if self._process else None

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self._lost_nodes.append(str(sample.key_expr).rsplit("/", 1)[-1])

    # -- during the run -------------------------------------------------------------
    def control(self, **settings) -> dict:
        """Send a live setting (amplitude V, frequency Hz, stop) to the generator; its reply."""
        return self.query(layout.control_key(self.prefix, "generator"), settings)

    def query(self, key: str, request: dict | None = None, timeout: float = 10.0) -> dict:
        payload = json.dumps(request) if request else None
        for reply in self.session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            raise GranbeamError(json.loads(reply.err.payload.to_bytes()).get("error", "query failed"))
        raise GranbeamError(f"no reply from {key} within {timeout} s")

    def progress(self) -> float:
        """Seconds of signal through the last node of the chain."""
        return min((n.virtual_time for n in self.nodes), default=0.0)

    def interrupt(self, reason: str) -> None:
        """A signal (``reason``, e.g. SIGTERM): the first ends the program early and marks the
        run incomplete; a second one leaves at once (abort), the log still finished."""
        if self.interrupted_by is not None:
            self.ctx.abort.set()
            if self.recorder is not None:
                self.recorder.request_stop()
            elif self._process is not None and self._process.poll() is None:
                self._process.terminate()
        else:
            self.interrupted_by = reason
        self.ctx.stop.set()

    def status_line(self) -> str:
        local = {n.name: n for n in self.nodes}
        wall = max(time.monotonic() - self._started, 1e-9)
        t = self.progress()
        parts = [f"t={t:7.3f}/{self.duration:.3f} s"]
        if "generator" in local:
            detail = local["generator"].detail()
            parts += [f"A={detail['amplitude_V']:.4g} V", f"f={detail['frequency_hz']:.5g} Hz"]
        parts += [f"rtf={t / wall:5.2f}", f"overruns={sum(n.overruns for n in self.nodes)}"]
        if self.recorder is not None:
            parts.append(f"rec={self.recorder.status()['messages']} msg")
        if "beam" in local and local["beam"].detail().get("escaped"):
            parts.append("ESCAPED")
        return "  ".join(parts)

    def stop(self) -> None:
        """End the program early (the streams still end cleanly and are recorded)."""
        self.ctx.stop.set()

    # -- end --------------------------------------------------------------------------
    def wait(self, on_tick=None, tick: float = 0.5) -> RunResult:
        """Wait (bounded) for every node and the recorder; ``on_tick(rig)`` every ``tick`` s."""
        budget = self.options.run_timeout + self.options.handshake_timeout + self.options.start_timeout
        if self.options.pacing is Pacing.REALTIME:
            budget = max(budget, 2 * self.duration)
        deadline = time.monotonic() + budget
        last_tick = 0.0
        while any(n.thread.is_alive() for n in self.nodes):
            if time.monotonic() > deadline:
                self.ctx.abort.set()
                break
            for node in self.nodes:
                node.join(POLL_S / len(self.nodes))
            if on_tick is not None and time.monotonic() - last_tick >= tick:
                last_tick = time.monotonic()
                on_tick(self)
        wall = time.monotonic() - self._started
        cut_short = self.ctx.abort.is_set() or any(n.state != "finished" for n in self.nodes)
        recorder = self._finish_recorder(at_once=cut_short)
        statuses = {n.name: n.status() for n in self.nodes}
        warnings = [f"{n.name}: {w}" for n in self.nodes for w in n.warnings]
        errors = [f"{n.name}: {n.error}" for n in self.nodes if n.error]
        if recorder.get("error"):
            errors.append(f"recorder: {recorder['error']}")
        if layout.RECORDER in self._lost_nodes and not recorder.get("complete"):
            warnings.append("recorder: lost during the run (its liveliness token vanished)")
        duration = self.progress()
        self.session.close()
        self.session = None
        dropped = {n.name: dict(n.dropped) for n in self.nodes if n.dropped}
        return RunResult(out=str(self.out), messages=recorder.get("messages", 0),
                         samples=recorder.get("samples", 0), gaps=recorder.get("gaps", 0),
                         duration_s=duration, wall_s=wall, realtime_factor=duration / wall if wall else 0.0,
                         overruns=sum(n.overruns for n in self.nodes),
                         max_lateness_s=max(n.max_lateness for n in self.nodes),
                         complete=bool(recorder.get("complete")) and self.interrupted_by is None,
                         escaped=self.plant.escaped, t_escape=self.plant.t_escape, warnings=warnings,
                         errors=errors, nodes=statuses, recorder=recorder, interrupted_by=self.interrupted_by,
                         dropped=dropped, solver_steps_planned=self.solver_steps,
                         start_overruns=sum(n.start_overruns for n in self.nodes))

    def _finish_recorder(self, at_once: bool = False) -> dict:
        """The recorder's summary once its file is finished; ``at_once``: the streams will
        not all end (abort, a failed node), so it finishes with what it has now."""
        timeout = self.options.handshake_timeout
        if not self.options.record:
            return {"complete": all(n.state == "finished" for n in self.nodes), "recorded_by": "another process"}
        if self.recorder is not None:
            if at_once:
                self.recorder.request_stop()
            result = self.recorder.wait(timeout)
            if result is None:
                self.recorder.request_stop()
                result = self.recorder.wait(timeout)
            self.recorder.close()
            self._recorder_closed = True
            out = result.as_dict() if result else {"error": "recorder did not finish"}
            if self.recorder.error:
                out["error"] = self.recorder.error
            return out
        if at_once and self._process.poll() is None:
            self._process.terminate()  # the recorder process finishes its file on SIGTERM
        try:
            self._process.wait(timeout)
        except subprocess.TimeoutExpired:
            self._process.terminate()
            self._process.wait(timeout)
        summary = Path(self._tmp.name) / "recorder.json"
        if summary.exists():
            return json.loads(summary.read_text())
        return {"error": f"recorder process exited with {self._process.returncode} without a summary: "
                         f"{self._process.stderr.read()[-2000:]}"}

    def close(self) -> None:
        """Leave: stop the nodes (bounded), finish the log if it is not, release everything."""
        self.ctx.abort.set()
        for node in self.nodes:
            node.close()
        if self.plant is not None:
            self.plant.close()
        if self.recorder is not None and not self._recorder_closed:
            if not self.recorder.done.is_set():
                self.recorder.request_stop()
                self.recorder.wait(self.options.handshake_timeout)
            self.recorder.close()
        if self._process is not None and self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(10)
            except subprocess.TimeoutExpired:
                self._process.kill()
        if self.session is not None:
            try:
                self.session.close()
            except zenoh.ZError:
                pass
        if self._tmp is not None:
            self._tmp.cleanup()
        if self._frozen:
            self._frozen = False
            gc.unfreeze()


def probe_router(router: str) -> None:
    """A TCP-based ``router`` endpoint must accept a connection within ``ROUTER_PROBE_S``
    (before any file is written); other transports are not probed."""
    proto, _, address = router.partition("/")
    if proto not in ("tcp", "tls"):
        return
    host, _, port = address.rpartition(":")
    try:
        number = int(port.split("#")[0])
    except ValueError:
        raise ParameterError("router", router, "an endpoint like tcp/HOST:PORT") from None
    try:
        socket.create_connection((host.strip("[]"), number), timeout=ROUTER_PROBE_S).close()
    except OSError as error:
        raise ParameterError("router", router, f"a zenoh router that accepts connections "
                             f"({error.strerror or error})") from None


def run_scene(scene: Scene, out: str | Path, options: RunOptions = RunOptions(), on_tick=None) -> RunResult:
    """Run ``scene`` to the end, recording to ``out``."""
    with Rig(scene, out, options) as rig:
        return rig.wait(on_tick)
