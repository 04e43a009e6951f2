"""The instruments of the rig as Zenoh nodes (MODEL.md section 1).

Each node owns a Zenoh session, a liveliness token ``P/alive/<node>``, a
status publisher and a control queryable. A processing node subscribes to one
channel, maps each block through its signal model (``chain``, ``plant``) and
publishes one block per output channel with the same ``seq`` and ``index``.
Publishers are reliable with congestion control BLOCK, and subscribers feed a
bounded queue whose ``put`` blocks, so a slow consumer slows the producers
instead of losing data. When its source ends a node forwards the end of
stream and waits (bounded) until the recorder confirms it holds every block.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import orjson
import zenoh

from fmu_model.errors import GranbeamError, ParameterError

from . import layout
from .chain import Amplifier, Exciter, ForceSensor, Generator, StrainGauges
from .layout import NodeSpec
from .messages import Block, end_of_stream
from .pacing import Pacing, VirtualClock
from .scene import Scene
from .zenoh_config import NetworkOptions, open_session

WINDOW_BLOCKS = 32  # blocks the generator may run ahead of what the recorder has written
POLL_S = 0.2  # how often a waiting loop checks for an abort
SOURCE_GRACE_S = 5.0  # silence after the source's node vanished before the stream counts as broken


@dataclass
class NodeContext:
    """What every node needs to join a run."""

    scene: Scene
    network: NetworkOptions
    pacing: Pacing
    duration: float  # s of signal
    peers: tuple[str, ...]  # liveliness tokens to see before starting (all nodes + recorder)
    stop: threading.Event = field(default_factory=threading.Event)  # end the program early
    abort: threading.Event = field(default_factory=threading.Event)  # leave at once
    start_timeout: float = 30.0
    handshake_timeout: float = 60.0
    run_timeout: float = 3600.0
    window: int = WINDOW_BLOCKS


def publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A lossless publisher: reliable, blocking when the transport is congested."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE,
                                     priority=zenoh.Priority.DATA)


class Inbox:
    """The queue a Zenoh subscriber callback fills. It never blocks the callback: a
    callback runs on zenoh's receive threads, shared by every session of the process,
    and blocking them stalls other links (their keep-alives too). The amount in flight
    is bounded instead by the generator's credit window (``WINDOW_BLOCKS``)."""

    def __init__(self) -> None:
        self.queue: queue.Queue = queue.Queue()
        self.peak = 0  # most blocks waiting at once

    def __call__(self, sample: zenoh.Sample) -> None:
        self.queue.put((str(sample.key_expr), sample.payload.to_bytes(), time.time()))
        self.peak = max(self.peak, self.queue.qsize())

    def get(self, timeout: float):
        try:
            return self.queue.get(timeout=timeout)
        except queue.Empty:
            return None


class Node:
    """Common part of every instrument: session, token, status, handshake."""

    def __init__(self, spec: NodeSpec, ctx: NodeContext, listen: str | None, connect: list[str]) -> None:
        self.spec = spec
        self.name = spec.name
        self.ctx = ctx
        self.prefix = ctx.scene.rig.prefix
        self.dt = ctx.scene.daq.sample_interval
        self.block_duration = ctx.scene.daq.block_size * self.dt
        self.session = open_session(ctx.network, listen, connect)
        self.state = "starting"
        self.blocks = 0
        self.virtual_time = 0.0
        self.overruns = 0
        self.max_lateness = 0.0
        self.error: str | None = None
        self.warnings: list[str] = []
        self._status_seq = 0
        self._last_status = 0.0
        self._alive: set[str] = set()
        self.watched: set[str] = set()  # the producer of this node's source
        self.source_lost_at: float | None = None
        self.consumers = {n.name for n in layout.nodes(ctx.scene) if set(n.sources) & set(spec.outputs)}
        self._alive_changed = threading.Condition()
        self._status_pub = publisher(self.session, layout.status_key(self.prefix, self.name))
        self._liveliness = self.session.liveliness().declare_subscriber(
            f"{self.prefix}/alive/*", self._on_liveliness, history=True)
        self._outputs = {c: publisher(self.session, layout.data_key(self.prefix, c)) for c in spec.outputs}
        self._seq = dict.fromkeys(spec.outputs, 0)
        self._queryable = self.session.declare_queryable(layout.control_key(self.prefix, self.name),
                                                         self._on_query)
        self.thread = threading.Thread(target=self._main, name=f"node-{self.name}", daemon=True)

    # -- liveliness -------------------------------------------------------
    def declare_alive(self) -> None:
        """Declared last, after the subscriptions, so a peer that sees the token sees them too."""
        self._token = self.session.liveliness().declare_token(layout.alive_key(self.prefix, self.name))

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._alive_changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(name)
            else:
                self._alive.discard(name)
                if name in self.watched:
                    self.source_lost_at = time.monotonic()
            self._alive_changed.notify_all()

    def alive(self, name: str) -> bool:
        with self._alive_changed:
            return name in self._alive

    def wait_for_peers(self) -> None:
        deadline = time.monotonic() + self.ctx.start_timeout
        with self._alive_changed:
            while not set(self.ctx.peers) <= self._alive:
                left = deadline - time.monotonic()
                if left <= 0 or self.ctx.abort.is_set():
                    missing = sorted(set(self.ctx.peers) - self._alive)
                    raise GranbeamError(f"{self.name}: peers {missing} did not appear within "
                                        f"{self.ctx.start_timeout} s")
                self._alive_changed.wait(min(left, POLL_S))

    # -- status -----------------------------------------------------------
    def detail(self) -> dict:
        return {}

    def status(self) -> dict:
        return {"node": self.name, "seq": self._status_seq, "state": self.state,
                "virtual_time": self.virtual_time, "blocks": self.blocks, "overruns": self.overruns,
                "max_lateness_s": self.max_lateness, "error": self.error, "warnings": self.warnings,
                "detail": self.detail(), "wall_time": time.time()}

    def publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_status < 1.0 / self.ctx.scene.rig.status_rate:
            return
        self._last_status = now
        self._status_pub.put(json.dumps(self.status()))
        self._status_seq += 1

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            request = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
            if not isinstance(request, dict):
                raise ParameterError("control", request, "a JSON object")
            reply = self.control(request)
            query.reply(query.key_expr, json.dumps(reply))
        except GranbeamError as error:
            query.reply_err(json.dumps({"error": str(error)}))
        except ValueError as error:
            query.reply_err(json.dumps({"error": f"control payload: {error}"}))

    def control(self, request: dict) -> dict:
        if request:
            key = next(iter(request))
            raise ParameterError(f"control.{key}", request[key], "no settings on this node (empty query = status)")
        return self.status()

    # -- data ---------------------------------------------------------------
    def publish(self, channel: str, block: Block) -> None:
        header = block.header()
        self._outputs[channel].put(block.encode(header), attachment=orjson.dumps(header))
        self._seq[channel] = block.seq + 1

    def note_lateness(self, origin_time: float) -> None:
        if self.ctx.pacing is Pacing.REALTIME and origin_time:
            lateness = time.time() - origin_time
            self.max_lateness = max(self.max_lateness, lateness)
            if lateness > self.block_duration:
                self.overruns += 1

    def finish_streams(self, index: int) -> None:
        """End of stream on every output, then the recorder's confirmation (bounded)."""
        for channel in self.spec.outputs:
            self.publish(channel, end_of_stream(channel, self._seq[channel], index, self.dt, ""))
        for channel in self.spec.outputs:
            self._handshake(channel, self._seq[channel] - 1)
        self._wait_for_consumers()

    def _wait_for_consumers(self) -> None:
        """Close only after the nodes reading this one are gone: closing a session
        drops what its transport has not sent yet, so the chain ends downstream first."""
        deadline = time.monotonic() + self.ctx.handshake_timeout
        with self._alive_changed:
            while self.consumers & self._alive:
                left = deadline - time.monotonic()
                if left <= 0 or self.ctx.abort.is_set():
                    self.warnings.append(f"consumers {sorted(self.consumers & self._alive)} still up")
                    return
                self._alive_changed.wait(min(left, POLL_S))

    def _handshake(self, channel: str, eos_seq: int) -> None:
        if layout.RECORDER not in self.ctx.peers:
            return
        if not self.alive(layout.RECORDER):
            self.warnings.append(f"recorder gone: {channel} not confirmed")
            return
        request = json.dumps({"channel": channel, "eos_seq": eos_seq})
        replies = self.session.get(layout.eos_key(self.prefix), payload=request,
                                   timeout=self.ctx.handshake_timeout)
        for reply in replies:
            if reply.ok is not None:
                answer = json.loads(reply.ok.payload.to_bytes())
                if answer.get("complete"):
                    return
        self.warnings.append(f"recorder did not confirm {channel} within {self.ctx.handshake_timeout} s")

    # -- life cycle -----------------------------------------------------------
    def start(self) -> None:
        self.thread.start()

    def _main(self) -> None:
        try:
            self.wait_for_peers()
            self.state = "running"
            self.publish_status(force=True)
            self.loop()
            self.state = "finished"
        except GranbeamError as error:
            self.state, self.error = "failed", str(error)
            self.ctx.stop.set()
        except Exception as error:  # report any crash of a node thread instead of losing it
            self.state, self.error = "failed", f"{type(error).__name__}: {error}"
            self.ctx.stop.set()
        finally:
            try:
                self.publish_status(force=True)
            finally:
                self.close()

    def loop(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        try:
            self.session.close()
        except zenoh.ZError:
            pass

    def join(self, timeout: float) -> bool:
        self.thread.join(timeout)
        return not self.thread.is_alive()


class GeneratorNode(Node):
    """The signal generator: plays the program on the DAQ clock; takes live settings."""

    def __init__(self, spec: NodeSpec, ctx: NodeContext, listen, connect) -> None:
        self.generator = Generator(ctx.scene.program, ctx.scene.daq.sample_rate, ctx.duration)
        self._lock = threading.Lock()
        self.clock = VirtualClock(ctx.pacing, ctx.abort)
        self.stop_reason: str | None = None
        self._written = 0  # blocks of every channel the recorder has written
        self._credit = threading.Condition()
        self.credit_wait_s = 0.0
        super().__init__(spec, ctx, listen, connect)
        self._progress = self.session.declare_subscriber(layout.progress_key(self.prefix), self._on_progress)
        self.declare_alive()

    def _on_progress(self, sample: zenoh.Sample) -> None:
        written = int(orjson.loads(sample.payload.to_bytes())["next_seq"])
        with self._credit:
            self._written = max(self._written, written)
            self._credit.notify_all()

    def _wait_for_credit(self, seq: int) -> None:
        """Block ``seq`` goes out only when the recorder holds all but ``window`` earlier
        ones (flow control end to end, without blocking any zenoh thread)."""
        if layout.RECORDER not in self.ctx.peers:
            return
        started = time.monotonic()
        last_progress, last_written = started, self._written
        with self._credit:
            while seq - self._written >= self.ctx.window:
                if self.ctx.abort.is_set() or not self.alive(layout.RECORDER):
                    break
                if self._written != last_written:
                    last_progress, last_written = time.monotonic(), self._written
                elif time.monotonic() - last_progress > self.ctx.handshake_timeout:
                    raise GranbeamError(f"generator: the recorder wrote nothing for "
                                        f"{self.ctx.handshake_timeout} s (at block {self._written})")
                self._credit.wait(POLL_S)
        self.credit_wait_s += time.monotonic() - started

    def detail(self) -> dict:
        with self._lock:
            index = max(0, self.generator.position - 1)
            setting = self.generator.setting_at(index)
            return {"amplitude_V": setting.amplitude,
                    "frequency_hz": self.generator.frequency_at(index),
                    "source": setting.source, "position": self.generator.position,
                    "total": self.generator.total, "stop_reason": self.stop_reason,
                    "recorder_written": self._written, "credit_wait_s": self.credit_wait_s}

    def control(self, request: dict) -> dict:
        allowed = {"amplitude", "frequency", "stop", "reason"}
        for key in request:
            if key not in allowed:
                raise ParameterError(f"control.{key}", request[key], "one of " + ", ".join(sorted(allowed)))
        if request.get("stop"):
            self.stop_reason = str(request.get("reason", "stop requested"))
            self.ctx.stop.set()
            return self.status()
        if "amplitude" in request or "frequency" in request:
            for key in ("amplitude", "frequency"):
                if key in request and (isinstance(request[key], bool)
                                       or not isinstance(request[key], (int, float))):
                    raise ParameterError(f"control.{key}", request[key], "a number")
            with self._lock:
                setting = self.generator.override(request.get("amplitude"), request.get("frequency"))
            answer = self.status()
            answer["applied"] = setting.as_dict()
            answer["applied_at_s"] = setting.start * self.dt
            return answer
        return self.status()

    def loop(self) -> None:
        size = self.ctx.scene.daq.block_size
        self.clock.restart()
        seq = 0
        while True:
            with self._lock:
                if self.ctx.stop.is_set() or self.ctx.abort.is_set():
                    self.generator.total = self.generator.position
                if self.generator.finished:
                    break
                index, command, settings = self.generator.next_block(size)
            end_time = (index + command.size) * self.dt
            self._wait_for_credit(seq)
            self.clock.wait_until(end_time, self.block_duration)
            origin = time.time()
            block = Block("generator/command", seq, index, self.dt, "V", command,
                          settings=tuple(s.as_dict() for s in settings), origin_time=origin)
            self.publish("generator/command", block)
            seq += 1
            self.blocks = seq
            self.virtual_time = end_time
            self.overruns = self.clock.overruns
            self.max_lateness = self.clock.max_lateness
            self.publish_status()
        self.finish_streams(self.generator.position)


class ProcessorNode(Node):
    """A node mapping each block of its source channel through ``model`` (several sources:
    source i through ``model.process_one(i, ...)`` onto output i)."""

    def __init__(self, spec: NodeSpec, ctx: NodeContext, listen, connect, model,
                 units: tuple[str, ...]) -> None:
        super().__init__(spec, ctx, listen, connect)
        self.model = model
        self.units = units
        self.inbox = Inbox()
        self._subscribers = [self.session.declare_subscriber(
            layout.data_key(self.prefix, source), zenoh.handlers.Callback(self.inbox, indirect=False))
            for source in spec.sources]
        self.declare_alive()
        self.expected_seq = 0
        self._expected = dict.fromkeys(spec.sources, 0)  # next seq of each source
        self._ended: dict[str, int] = {}  # source -> sample index of its end of stream
        self.watched = {n.name for n in layout.nodes(ctx.scene) if set(spec.sources) & set(n.outputs)}

    def detail(self) -> dict:
        detail = {"inbox_peak": self.inbox.peak}
        for name in ("clipped", "limited", "saturated"):
            if hasattr(self.model, name):
                detail[name] = getattr(self.model, name)
        if getattr(self.model, "escaped", False):
            detail["escaped"] = True
            detail["t_escape"] = self.model.t_escape
        return detail

    def outputs_for(self, samples: np.ndarray) -> list[np.ndarray]:
        out = self.model.process(samples)
        return out if isinstance(out, list) else [out]

    def loop(self) -> None:
        deadline = time.monotonic() + self.ctx.run_timeout
        escaped_reported = False
        while time.monotonic() < deadline:
            if self.ctx.abort.is_set():
                raise GranbeamError(f"{self.name}: aborted")
            item = self.inbox.get(POLL_S)
            self.publish_status()
            if item is None:
                if self.source_lost_at is not None and time.monotonic() - self.source_lost_at > SOURCE_GRACE_S:
                    raise GranbeamError(f"{self.name}: lost node {sorted(self.watched)} before the end "
                                        f"of {self.spec.source}")
                continue
            block = Block.decode(item[1])
            if len(self._expected) > 1:
                if self._one_of_several(block):
                    return
                continue
            if block.seq != self.expected_seq:
                self.warnings.append(f"{block.channel}: seq {block.seq}, expected {self.expected_seq}")
            self.expected_seq = block.seq + 1
            if block.eos:
                self.watched = set()
                self.finish_streams(block.index)
                return
            outputs = self.outputs_for(block.samples)
            for channel, unit, samples in zip(self.spec.outputs, self.units, outputs):
                self.publish(channel, Block(channel, block.seq, block.index, block.dt, unit, samples,
                                            origin_time=block.origin_time))
            self.blocks += 1
            self.virtual_time = (block.index + block.count) * block.dt
            self.note_lateness(block.origin_time)
            if getattr(self.model, "escaped", False) and not escaped_reported:
                escaped_reported = True
                self.warnings.append(f"beam escaped over the saddle at t = {self.model.t_escape:.6g} s")
                self.session.get(layout.control_key(self.prefix, "generator"),
                                 payload=json.dumps({"stop": True, "reason": "beam escaped"}), timeout=5.0)
        raise GranbeamError(f"{self.name}: no end of stream within {self.ctx.run_timeout} s")

    def _one_of_several(self, block: Block) -> bool:
        """Several sources: source i's block through ``model.process_one(i, ...)`` onto
        output i, on its own (no alignment needed). True once every source has ended."""
        i = self.spec.sources.index(block.channel)
        expected = self._expected[block.channel]
        if block.seq != expected:
            self.warnings.append(f"{block.channel}: seq {block.seq}, expected {expected}")
        self._expected[block.channel] = block.seq + 1
        if block.eos:
            self._ended[block.channel] = block.index
            if len(self._ended) < len(self._expected):
                return False
            self.watched = set()
            self.finish_streams(max(self._ended.values()))
            return True
        channel = self.spec.outputs[i]
        self.publish(channel, Block(channel, block.seq, block.index, block.dt, self.units[i],
                                    self.model.process_one(i, block.samples), origin_time=block.origin_time))
        if i == 0:
            self.blocks += 1
            self.virtual_time = (block.index + block.count) * block.dt
            self.note_lateness(block.origin_time)
        return False


def build_node(spec: NodeSpec, ctx: NodeContext, listen: str | None, connect: list[str], plant=None,
               strain_factors: tuple[float, ...] = ()) -> Node:
    """The node called ``spec.name`` with its signal model from the scene."""
    scene = ctx.scene
    seed = scene.rig.seed
    if spec.name == "generator":
        return GeneratorNode(spec, ctx, listen, connect)
    fs = scene.daq.sample_rate
    if spec.name == "amplifier":
        return ProcessorNode(spec, ctx, listen, connect, Amplifier(scene.amplifier, fs), ("A",))
    # an absent part is an ideal unit transfer (1 A/V, 1 N/A): its input is used as it is
    if spec.name == "exciter":
        return ProcessorNode(spec, ctx, listen, connect, Exciter(scene.exciter), ("N",))
    if spec.name == "force_sensor":
        return ProcessorNode(spec, ctx, listen, connect, ForceSensor(scene.force_sensor, seed * 7919 + 1),
                             ("V",))
    if spec.name == "beam":
        return ProcessorNode(spec, ctx, listen, connect, plant, ("m",) + ("m/m",) * (len(spec.outputs) - 1))
    if spec.name == "gauges":
        if spec.more_sources or scene.plant.modes > 1:  # several modes: the input is strain
            strain_factors = (1.0,) * len(scene.gauges.positions)
        model = StrainGauges(scene.gauges, strain_factors, seed * 7919 + 2)
        return ProcessorNode(spec, ctx, listen, connect, model, ("V",) * len(scene.gauges.positions))
    raise ParameterError("node", spec.name, "generator, amplifier, exciter, force_sensor, beam or gauges")
