"""The instruments of the rig as Zenoh nodes (docs/model.md section 1).

Each node owns a Zenoh session, a liveliness token ``P/alive/<node>``, a
status publisher and a control queryable, opened by ``start()`` (or ``with``) and
closed by ``close()``. A processing node subscribes to its source channels, maps
each block (one of every source with the same ``seq``) through its chain element
(``chain.ChainElement``: the instruments, ``plant.PlantElement``: the beam) and
publishes one block per output channel with the same ``seq`` and ``index``.
Publishers are reliable with congestion control BLOCK, and subscribers feed a
bounded queue whose ``put`` blocks, so a slow consumer slows the producers
instead of losing data. When its source ends a node forwards the end of
stream and waits (bounded) until the recorder confirms it holds every block.

Whatever arrives, a subscriber takes only the blocks its producer would send: a
message that does not decode, arrives on a key it did not subscribe to, names
another channel, or claims a ``seq``, ``index`` or end of stream other than the
next one of its source is dropped, counted in the status (``detail.dropped``)
and logged once per reason; no message ends a node's thread.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import queue
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import orjson
import zenoh

from granbeam.fmu_model.errors import GranbeamError, ParameterError

from . import layout
from .chain import ChainElement, Generator, build_element
from .layout import NodeRole, NodeSpec
from .messages import Block, end_of_stream
from .pacing import Pacing, VirtualClock
from .plant import PlantInterrupted
from .plant_protocol import Plant
from .scene import Scene, load_scene
from .zenoh_config import NetworkOptions, add_process_arguments, open_session, process_network

log = logging.getLogger(__name__)

WINDOW_BLOCKS = 32  # blocks the generator may run ahead of what the recorder has written
POLL_S = 0.2  # how often a waiting loop checks for an abort
SOURCE_GRACE_S = 5.0  # silence after the source's node vanished before the stream counts as broken
START_BLOCKS = 8  # a run's first blocks: their overruns (start-up costs) are also counted apart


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
    """Common part of every instrument: session, token, status, handshake.

    The constructor only keeps the configuration; ``start()`` opens the session, declares
    the node's keys and starts its thread; ``close()`` (or leaving ``with``) stops and
    releases them."""

    def __init__(self, spec: NodeSpec, ctx: NodeContext, listen: str | None, connect: list[str]) -> None:
        self.spec = spec
        self.name = spec.name
        self.ctx = ctx
        self.listen = listen
        self.connect = list(connect)
        self.prefix = ctx.scene.rig.prefix
        self.dt = ctx.scene.daq.sample_interval
        self.block_duration = ctx.scene.daq.block_size * self.dt
        self.session: zenoh.Session | None = None
        self.state = "starting"
        self.blocks = 0
        self.virtual_time = 0.0
        self.overruns = 0
        self.start_overruns = 0  # of them, among the first START_BLOCKS blocks
        self.max_lateness = 0.0
        self.error: str | None = None
        self.warnings: list[str] = []
        self.dropped: dict[str, int] = {}  # reason -> messages dropped
        self._status_seq = 0
        self._last_status = 0.0
        self._alive: set[str] = set()
        self.watched: set[str] = set()  # the producers of this node's sources
        self.source_lost_at: float | None = None
        self.consumers = {n.name for n in layout.nodes(ctx.scene) if set(n.sources) & set(spec.outputs)}
        self._alive_changed = threading.Condition()
        self._seq = dict.fromkeys(spec.outputs, 0)
        self.thread = threading.Thread(target=self._main, name=f"node-{self.name}", daemon=True)
        self._closed = False

    # -- resources ----------------------------------------------------------
    def start(self) -> Node:
        """``open()`` and run the node's thread."""
        if self.session is None:
            self.open()
        self.thread.start()
        return self

    def open(self) -> None:
        """Open the session, declare status, outputs, control and the subscriptions, then
        the liveliness token (last: a peer that sees it sees the rest)."""
        self.session = open_session(self.ctx.network, self.listen, self.connect)
        self._status_pub = publisher(self.session, layout.status_key(self.prefix, self.name))
        self._liveliness = self.session.liveliness().declare_subscriber(
            f"{self.prefix}/alive/*", self._on_liveliness, history=True)
        self._outputs = {c: publisher(self.session, layout.data_key(self.prefix, c)) for c in self.spec.outputs}
        self._queryable = self.session.declare_queryable(layout.control_key(self.prefix, self.name),
                                                         self._on_query)
        self.declare()
        self._token = self.session.liveliness().declare_token(layout.alive_key(self.prefix, self.name))

    def declare(self) -> None:
        """The node's own subscriptions (before its token is declared)."""

    def __enter__(self) -> Node:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self, timeout: float = 10.0) -> None:
        """Ask the thread to leave (abort), wait for it (bounded) and close the session."""
        if self.thread.is_alive() and threading.current_thread() is not self.thread:
            self.ctx.abort.set()
            self.thread.join(timeout)
        self._close_session()

    def _close_session(self) -> None:
        if self._closed or self.session is None:
            return
        self._closed = True
        try:
            self.session.close()
        except zenoh.ZError:
            pass

    # -- dropped messages ---------------------------------------------------------
    def drop(self, reason: str, detail: str) -> None:
        """Count a message this node refuses; the first of each ``reason`` is logged."""
        count = self.dropped.get(reason, 0)
        self.dropped[reason] = count + 1
        if count == 0:
            message = f"dropped a message: {reason} ({detail}); further ones are counted"
            self.warnings.append(message)
            log.warning("%s: %s", self.name, message)

    # -- liveliness -------------------------------------------------------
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
        detail = self.detail()
        if self.dropped:
            detail["dropped"] = dict(self.dropped)
        if self.ctx.pacing is Pacing.REALTIME:
            detail["start_overruns"] = self.start_overruns
        return {"node": self.name, "seq": self._status_seq, "state": self.state,
                "virtual_time": self.virtual_time, "blocks": self.blocks, "overruns": self.overruns,
                "max_lateness_s": self.max_lateness, "error": self.error, "warnings": list(self.warnings),
                "detail": detail, "wall_time": time.time()}

    def publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_status < 1.0 / self.ctx.scene.rig.status_rate:
            return
        self._last_status = now
        self._status_pub.put(json.dumps(self.status()))
        self._status_seq += 1

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = json.loads(payload) if payload else {}
            if not isinstance(request, dict):
                raise ParameterError("control", request, "a JSON object")
            reply = self.control(request)
            query.reply(query.key_expr, json.dumps(reply))
        except GranbeamError as error:
            query.reply_err(json.dumps({"error": str(error)}))
        except Exception as error:  # a query must never reach zenoh's thread as an exception
            self.drop("bad control query", f"{type(error).__name__}: {error}")
            query.reply_err(json.dumps({"error": f"control payload: {type(error).__name__}: {error}"}))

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
                if self.blocks <= START_BLOCKS:
                    self.start_overruns += 1

    def finish_streams(self, index: int) -> None:
        """End of stream on every output, then the recorder's confirmation (bounded)."""
        for channel in self.spec.outputs:
            self.publish(channel, end_of_stream(channel, self._seq[channel], index, self.dt, ""))
        self._confirm_streams()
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

    def _confirm_streams(self) -> None:
        """Ask the recorder whether it holds each output to its end, every question at once (one
        after another they took 1.5-6 ms each); polled, so an abort is honoured within ``POLL_S``."""
        if layout.RECORDER not in self.ctx.peers:
            return
        if not self.alive(layout.RECORDER):
            self.warnings.extend(f"recorder gone: {channel} not confirmed" for channel in self.spec.outputs)
            return
        pending = {channel: self.session.get(
            layout.eos_key(self.prefix), payload=json.dumps({"channel": channel, "eos_seq": self._seq[channel] - 1}),
            timeout=self.ctx.handshake_timeout) for channel in self.spec.outputs}
        unanswered = []  # queries that ended without a complete answer
        deadline = time.monotonic() + self.ctx.handshake_timeout
        while pending and time.monotonic() < deadline and not self.ctx.abort.is_set():
            answered = False
            for channel, replies in list(pending.items()):
                try:
                    reply = replies.try_recv()
                except zenoh.ZError:  # the query ended without (more) replies
                    del pending[channel]
                    unanswered.append(channel)
                    continue
                if reply is None:
                    continue
                answered = True
                if reply.ok is not None:
                    try:
                        if json.loads(reply.ok.payload.to_bytes()).get("complete"):
                            del pending[channel]
                    except (ValueError, AttributeError):
                        self.drop("bad recorder reply", "end-of-stream answer is not a JSON object")
            if not answered:
                self.ctx.abort.wait(0.001)
        self.warnings.extend(f"recorder did not confirm {channel}" for channel in self.spec.outputs
                             if channel in pending or channel in unanswered)

    # -- life cycle -----------------------------------------------------------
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
            except zenoh.ZError:
                pass
            finally:
                self._close_session()

    def loop(self) -> None:
        raise NotImplementedError

    def join(self, timeout: float) -> bool:
        self.thread.join(timeout)
        return not self.thread.is_alive()


class GeneratorNode(Node):
    """The signal generator: plays the program on the DAQ clock; takes live settings."""

    def __init__(self, spec: NodeSpec, ctx: NodeContext, listen, connect) -> None:
        super().__init__(spec, ctx, listen, connect)
        self.generator = Generator(ctx.scene.program, ctx.scene.daq.sample_rate, ctx.duration)
        self._lock = threading.Lock()
        self.clock = VirtualClock(ctx.pacing, ctx.abort)
        self.stop_reason: str | None = None
        self._written = 0  # blocks of every channel the recorder has written
        self._credit = threading.Condition()
        self.credit_wait_s = 0.0

    def declare(self) -> None:
        self._progress = self.session.declare_subscriber(layout.progress_key(self.prefix), self._on_progress)

    def _on_progress(self, sample: zenoh.Sample) -> None:
        try:
            written = orjson.loads(sample.payload.to_bytes())["next_seq"]
            if isinstance(written, bool) or not isinstance(written, int):
                raise TypeError("next_seq is not an integer")
        except (orjson.JSONDecodeError, KeyError, TypeError) as error:
            self.drop("bad recorder progress", f"{type(error).__name__}: {error}")
            return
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
            if seq <= START_BLOCKS:
                self.start_overruns = self.overruns
            self.max_lateness = self.clock.max_lateness
            self.publish_status()
        self.finish_streams(self.generator.position)


class ProcessorNode(Node):
    """A node mapping the blocks of its sources (one of each, same ``seq``) through a
    chain element onto its outputs (see the module docstring)."""

    def __init__(self, spec: NodeSpec, ctx: NodeContext, listen, connect, element: ChainElement,
                 units: tuple[str, ...]) -> None:
        super().__init__(spec, ctx, listen, connect)
        self.element = element
        self.units = units
        self.inbox = Inbox()
        self._source_of = {layout.data_key(self.prefix, s): s for s in spec.sources}
        self._next = {s: (0, 0) for s in spec.sources}  # source -> (seq, index) it must send next
        self._pending: dict[str, deque] = {s: deque() for s in spec.sources}
        self.next_index = 0  # first sample index of this node's next output block
        self.watched = {layout.producer(ctx.scene, s) for s in spec.sources}
        self._halted = False

    def declare(self) -> None:
        self._subscribers = [self.session.declare_subscriber(
            key, zenoh.handlers.Callback(self.inbox, indirect=False)) for key in self._source_of]

    def detail(self) -> dict:
        return {"inbox_peak": self.inbox.peak, **self.element.counters()}

    def accept(self, key: str, payload: bytes) -> Block | None:
        """The block in ``payload`` if it is the next one its source sends, else None (dropped)."""
        source = self._source_of.get(key)
        if source is None:
            self.drop("unexpected key", key)
            return None
        try:
            block = Block.decode(payload)
        except GranbeamError as error:
            self.drop("undecodable", f"on {key}: {error}")
            return None
        seq, index = self._next[source]
        if block.channel != source:
            self.drop("channel does not match its key", f"{block.channel!r} on {key}")
        elif not math.isclose(block.dt, self.dt, rel_tol=1e-12):
            self.drop("wrong sample interval", f"{source}: dt = {block.dt!r} s, the DAQ's is {self.dt!r} s")
        elif block.seq != seq or block.index != index:
            what = "end of stream" if block.eos else "block"
            self.drop(f"{what} out of sequence", f"{source}: seq {block.seq} at sample {block.index}, "
                      f"expected seq {seq} at sample {index}")
        elif block.eos and block.count:
            self.drop("end of stream with samples", f"{source}: seq {block.seq}")
        elif block.count > self.ctx.scene.daq.block_size:
            self.drop("block too long", f"{source}: {block.count} samples > daq.block_size")
        else:
            self._next[source] = (seq + 1, index + block.count)
            return block
        return None

    def wait_time(self) -> float:
        """How long the loop may wait for the next message (s)."""
        return POLL_S

    def on_idle(self) -> None:
        """Called when no message came within ``wait_time``."""

    def loop(self) -> None:
        deadline = time.monotonic() + self.ctx.run_timeout
        while time.monotonic() < deadline:
            if self.ctx.abort.is_set():
                raise GranbeamError(f"{self.name}: aborted")
            item = self.inbox.get(self.wait_time())
            self.publish_status()
            if item is None:
                self.on_idle()
                if self.source_lost_at is not None and time.monotonic() - self.source_lost_at > SOURCE_GRACE_S:
                    self.watched = set()
                    self.finish_streams(self.next_index)
                    raise GranbeamError(f"{self.name}: lost node(s) before the end of "
                                        f"{', '.join(self.spec.sources)} (streams ended at sample "
                                        f"{self.next_index})")
                continue
            block = self.accept(item[0], item[1])
            if block is None:
                continue
            self._pending[block.channel].append(block)
            while all(self._pending.values()):
                group = tuple(self._pending[s].popleft() for s in self.spec.sources)
                if any(b.eos for b in group):
                    if not all(b.eos for b in group):
                        self.drop("end of stream on some sources only",
                                  ", ".join(b.channel for b in group if b.eos))
                    self.watched = set()
                    self.finish_streams(self.next_index)
                    return
                if not self.handle(group):
                    return
        raise GranbeamError(f"{self.name}: no end of stream within {self.ctx.run_timeout} s")

    def handle(self, group: tuple[Block, ...]) -> bool:
        """Map one block of every source onto the outputs; False once the node has ended."""
        first = group[0]
        try:
            outputs = self.element.transform(tuple(b.samples for b in group))
        except PlantInterrupted as error:
            self.warnings.append(str(error))
            self.watched = set()
            self.finish_streams(self.next_index)
            return False
        self.emit(outputs, first.origin_time)
        self.note_lateness(first.origin_time)
        reason = self.element.halt_reason()
        if reason is not None and not self._halted:
            self._halted = True
            self.warnings.append(reason)
            self.session.get(layout.control_key(self.prefix, "generator"),
                             payload=json.dumps({"stop": True, "reason": reason}), timeout=5.0)
        return True

    def emit(self, outputs: tuple[np.ndarray, ...], origin_time: float) -> None:
        """One block per output channel at ``next_index``, with the outputs' next ``seq``
        (the inputs' own, unless the exciter's watchdog put a block of its own in)."""
        count = 0
        seq = self._seq[self.spec.outputs[0]]
        for channel, unit, samples in zip(self.spec.outputs, self.units, outputs, strict=True):
            self.publish(channel, Block(channel, seq, self.next_index, self.dt, unit, samples,
                                        origin_time=origin_time))
            count = samples.size
        self.next_index += count
        self.blocks += 1
        self.virtual_time = self.next_index * self.dt


class ExciterNode(ProcessorNode):
    """The exciter, with a watchdog: in real time, when no command block has come for
    ``exciter.watchdog_timeout`` s (the generator stopped or stalled), the force ramps to
    zero over one block and the exciter stays off to the end of the run (a tripped
    interlock is reset by a new run, as on a real shaker); its status says so
    (``detail.watchdog``). Later input is still read and its force is zero."""

    def __init__(self, spec: NodeSpec, ctx: NodeContext, listen, connect, element: Exciter,
                 timeout: float | None) -> None:
        super().__init__(spec, ctx, listen, connect, element, ("N",))
        self.exciter = element
        self.timeout = timeout if ctx.pacing is Pacing.REALTIME else None
        self._last_input: float | None = None  # monotonic time of the last command block
        self.tripped: dict | None = None

    def detail(self) -> dict:
        detail = super().detail()
        detail["watchdog"] = self.tripped or {"timeout_s": self.timeout, "tripped": False}
        return detail

    def handle(self, group: tuple[Block, ...]) -> bool:
        self._last_input = time.monotonic()
        return super().handle(group)

    def wait_time(self) -> float:
        if self.timeout is None or self._last_input is None or self.tripped is not None:
            return POLL_S
        return min(POLL_S, max(0.001, self._last_input + self.timeout - time.monotonic()))

    def on_idle(self) -> None:
        if self.timeout is None or self._last_input is None or self.tripped is not None:
            return
        silent = time.monotonic() - self._last_input
        if silent < self.timeout:
            return
        held = self.exciter.last_force
        index = self.next_index
        self.emit((self.exciter.ramp_down(self.ctx.scene.daq.block_size),), time.time())
        self.tripped = {"timeout_s": self.timeout, "tripped": True, "silent_s": silent,
                        "held_force_N": held, "ramp_from_sample": index, "off_from_sample": self.next_index,
                        "wall_time": time.time()}
        self.warnings.append(f"watchdog: no command for {silent:.3f} s (> {self.timeout} s): force "
                             f"ramped from {held:.4g} N to zero over samples {index}..{self.next_index}; "
                             "exciter off")
        log.warning("%s: %s", self.name, self.warnings[-1])
        self.publish_status(force=True)


UNITS = {NodeRole.AMPLIFIER: "A", NodeRole.EXCITER: "N", NodeRole.FORCE_SENSOR: "V", NodeRole.GAUGES: "V"}


def build_node(spec: NodeSpec, ctx: NodeContext, listen: str | None, connect: list[str],
               plant: Plant | None = None) -> Node:
    """The node of ``spec`` with its signal model from the scene (``plant`` for the beam)."""
    if spec.role is NodeRole.GENERATOR:
        return GeneratorNode(spec, ctx, listen, connect)
    element = build_element(spec.role, ctx.scene, plant)
    if spec.role is NodeRole.EXCITER:
        return ExciterNode(spec, ctx, listen, connect, element, ctx.scene.exciter.watchdog_timeout)
    if spec.role is NodeRole.BEAM:
        units = ("m",) + ("m/m",) * (len(spec.outputs) - 1)
    else:
        units = (UNITS[spec.role],) * len(spec.outputs)
    return ProcessorNode(spec, ctx, listen, connect, element, units)


# -- one node as a process ------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    """Run one node of a scene in this process (the rest of the rig elsewhere): the node
    joins the peers at ``--connect`` and plays until its stream ends."""
    parser = argparse.ArgumentParser(prog="python -m granbeam.shaker_bridge.nodes",
                                     description="Run one node of a rig scene in this process.")
    parser.add_argument("--scene", required=True, help="scene TOML file")
    parser.add_argument("--node", required=True, choices=[r.value for r in NodeRole if r is not NodeRole.BEAM])
    parser.add_argument("--duration", type=float, required=True, help="s of signal")
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="fast")
    add_process_arguments(parser)
    args = parser.parse_args(argv)
    scene = load_scene(args.scene)
    specs = layout.nodes(scene)
    spec = next((s for s in specs if s.name == args.node), None)
    if spec is None:
        raise ParameterError("--node", args.node, "a node of the scene: " + ", ".join(s.name for s in specs))
    peers = tuple(n.name for n in specs) + (layout.RECORDER,)
    ctx = NodeContext(scene=scene, network=process_network(args), pacing=Pacing(args.pacing),
                      duration=args.duration, peers=peers)
    node = build_node(spec, ctx, args.listen, args.connect)
    gc.freeze()  # as Rig.start: no full collection over the process's modules during the run
    with node:
        print(json.dumps({"ready": True, "node": node.name}), flush=True)
        while not node.join(POLL_S):
            pass
    print(json.dumps({"node": node.name, "state": node.state, "error": node.error}), flush=True)
    return 0 if node.state == "finished" else 1


if __name__ == "__main__":
    try:
        sys.exit(main())
    except GranbeamError as error:
        print(f"node: error: {error}", file=sys.stderr)
        sys.exit(2)
