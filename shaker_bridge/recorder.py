"""The recorder: a Zenoh subscriber that writes every block and status of a run to its log.

Zenoh side only: the log format is ``rig_log`` (``RigLogWriter``), the channel
bookkeeping ``rig_log.accounts``, the process entry point ``recorder_process``.

    with Recorder(scene, out, network, listen, connect, pacing, duration) as recorder:
        result = recorder.wait(timeout)

``start()`` (or ``with``) opens the file, the session and the writing thread;
``close()`` (or leaving ``with``) releases them. Payloads are decoded and checked
before they are written (``Accounts.check``): whatever does not decode, comes
from a channel the scene does not have or contradicts its producer is dropped,
counted and noted once; the thread survives any message. Producers ask
``P/recorder/eos`` whether their channel is complete; the answer waits until it
is. The credit sent on ``P/recorder/progress`` counts the expected channels
only. After every channel has ended, the nodes' final statuses are awaited
(bounded) so they are in the file before it is finished. A full disk stops the
recorder at once: it drops its liveliness token and asks the generator to stop,
and the file is left salvageable.
"""

from __future__ import annotations

import collections
import json
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import orjson
import zenoh

from granbeam.fmu_model.errors import ParameterError

from . import layout
from .pacing import Pacing
from .rig_log.accounts import Accounts
from .rig_log.codec import DecodeError, decode_raw, recode
from .rig_log.mcap_file import DiskFullError
from .rig_log.writer import RigLogWriter
from .scene import Scene
from .zenoh_config import NetworkOptions, open_session

LATENCY_WINDOW = 20000  # latest end-to-end latencies kept for percentiles (bounded memory)
LINGER_S = 10.0  # a finished recorder process answers end-of-stream questions this long
POLL_S = 0.2  # how often the writing loop looks at its stop flag and deadlines
FINAL_STATUS_S = 5.0  # after the last end of stream, wait this long at most for the nodes' final statuses
FINAL_STATES = ("finished", "failed")
BATCH = 64  # messages written at most between two looks at the stop flag, credit and pending questions


@dataclass(frozen=True)
class RecorderOptions:
    """``chunk_size`` (bytes before compression), ``flush_interval`` (s),
    ``message_delay`` (s of extra work per message: a slow disk, for tests and
    benchmarks), ``timeout`` (s without completion after which the recorder gives
    up), ``replace`` (overwrite an existing file instead of refusing it)."""

    chunk_size: int = 512 * 1024
    flush_interval: float = 1.0
    message_delay: float = 0.0
    timeout: float = 3600.0
    replace: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.chunk_size, int) or not 1024 <= self.chunk_size <= 2**30:
            raise ParameterError("chunk_size", self.chunk_size, "an integer 1024 .. 2^30 bytes")
        if not 0.01 <= self.flush_interval <= 3600:
            raise ParameterError("flush_interval", self.flush_interval, "0.01 .. 3600 s")
        if not 0.0 <= self.message_delay <= 10.0:
            raise ParameterError("message_delay", self.message_delay, "0 .. 10 s")
        if not 0.0 < self.timeout <= 86400.0 * 7:
            raise ParameterError("timeout", self.timeout, "0 < timeout <= 604800 s")


@dataclass(frozen=True)
class RecorderResult:
    """What the recorder wrote. ``dropped``: messages refused by reason (``rig_log.accounts``),
    ``drop_notes`` the first of each; ``ok`` is False when the log has gaps, drops, is
    incomplete or the recorder failed (``why`` says which)."""

    out: str
    messages: int
    samples: int
    gaps: int
    gap_list: dict
    out_of_order: int
    inbox_peak: int
    complete: bool
    channels: dict
    finished_by: str
    wall_s: float
    latency_s: dict = field(default_factory=dict)
    dropped: dict = field(default_factory=dict)
    drop_notes: list = field(default_factory=list)
    previews: int = 0
    after_end: int = 0
    final_statuses: list = field(default_factory=list)
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.complete and not self.gaps and not sum(self.dropped.values()) and self.error is None

    @property
    def why(self) -> list[str]:
        out = []
        if self.error:
            out.append(f"recorder error: {self.error}")
        if not self.complete:
            out.append(f"log incomplete (finished by {self.finished_by})")
        if self.gaps:
            out.append(f"{self.gaps} block(s) missing: {self.gap_list}")
        if sum(self.dropped.values()):
            out.append(f"{sum(self.dropped.values())} message(s) dropped: "
                       + ", ".join(f"{k} {v}" for k, v in self.dropped.items() if v))
        return out

    def as_dict(self) -> dict:
        return dict(self.__dict__, ok=self.ok, why=self.why)


class Recorder:
    """Records one run of ``scene`` into ``out`` (see the module docstring)."""

    def __init__(self, scene: Scene, out: str | Path, network: NetworkOptions, listen: str | None,
                 connect: list[str], pacing: Pacing, duration: float,
                 options: RecorderOptions = RecorderOptions(), extra_metadata: dict | None = None,
                 attachments: list[tuple[str, str, bytes]] = ()) -> None:
        self.scene = scene
        self.out = Path(out)
        self.options = options
        self.prefix = scene.rig.prefix
        self._network, self._listen, self._connect = network, listen, list(connect)
        self.writer = RigLogWriter(self.out, scene, pacing, duration, extra_metadata, attachments,
                                   chunk_size=options.chunk_size, replace=options.replace,
                                   library="granbeam shaker_bridge recorder")
        self.accounts = Accounts({s.name: s.unit for s in self.writer.specs}, scene.daq.sample_interval,
                                 scene.daq.block_size)
        self.logs = self.accounts.logs
        self.nodes = [n.name for n in layout.nodes(scene)]
        self._final: dict[str, str] = {}
        self._inbox: queue.Queue = queue.Queue()
        self.inbox_peak = 0
        self.after_end = 0
        self._progress_sent = 0
        self._latency: collections.deque = collections.deque(maxlen=LATENCY_WINDOW)
        self._latency_max = 0.0
        self._pending: list[tuple[zenoh.Query, str]] = []
        self._pending_lock = threading.Lock()
        self.confirmed: set[str] = set()
        self._confirmed_changed = threading.Condition()
        self._stop = threading.Event()
        self.done = threading.Event()
        self.finished_by = ""
        self._started = 0.0
        self.result: RecorderResult | None = None
        self.error: str | None = None
        self.close_error: str | None = None
        self.session = None
        self._token = None
        self._thread: threading.Thread | None = None

    # -- life cycle -----------------------------------------------------------------
    def start(self) -> Recorder:
        """Open the file, the Zenoh session and the writing thread; the liveliness token last."""
        self._started = time.monotonic()
        self.writer.open()
        try:
            self.session = open_session(self._network, self._listen, self._connect)
            self._progress = self.session.declare_publisher(layout.progress_key(self.prefix),
                                                            reliability=zenoh.Reliability.RELIABLE)
            self._subscribers = [
                self.session.declare_subscriber(f"{self.prefix}/{part}/**",
                                                zenoh.handlers.Callback(self._on_sample, indirect=False))
                for part in ("data", "status")]
            self._eos_queryable = self.session.declare_queryable(layout.eos_key(self.prefix), self._on_eos_query)
            self._status_queryable = self.session.declare_queryable(
                layout.control_key(self.prefix, layout.RECORDER), self._on_status_query)
            self._thread = threading.Thread(target=self._main, name="recorder", daemon=True)
            self._thread.start()
            self._token = self.session.liveliness().declare_token(layout.alive_key(self.prefix, layout.RECORDER))
        except BaseException:
            self.writer.close()
            if self.session is not None:
                self.session.close()
            raise
        return self

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, kind, value, traceback) -> None:
        if not self.done.is_set():
            self.request_stop()
            self.done.wait(self.options.flush_interval + 10.0)
        self.close()

    # -- zenoh callbacks ------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Queue the message; never block (see ``nodes.Inbox``): the generator's credit
        window bounds what can be waiting here."""
        if self.done.is_set():
            self.after_end += 1  # arrived after the file was finished
            return
        self._inbox.put((str(sample.key_expr), sample.payload.to_bytes(), time.time()))
        self.inbox_peak = max(self.inbox_peak, self._inbox.qsize())

    def _on_eos_query(self, query: zenoh.Query) -> None:
        try:
            request = json.loads(query.payload.to_bytes())
            channel = str(request["channel"])
        except (ValueError, KeyError, TypeError, AttributeError):
            query.reply_err(json.dumps({"error": "payload must be {\"channel\": name, \"eos_seq\": n}"}))
            return
        if channel not in self.logs:
            query.reply_err(json.dumps({"error": f"unknown channel {channel}"}))
            return
        if self.logs[channel].complete:
            self._reply_complete(query, channel)
            return
        with self._pending_lock:
            self._pending.append((query, channel))  # answered by the writer thread when complete

    def _on_status_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.status()))

    def status(self) -> dict:
        return {"node": layout.RECORDER, "messages": sum(log.messages for log in self.logs.values()),
                "samples": sum(log.samples for log in self.logs.values()), "gaps": self.accounts.gaps,
                "complete": [name for name, log in self.logs.items() if log.complete],
                "dropped": self.accounts.dropped_total, "queued": self._inbox.qsize(),
                "inbox_peak": self.inbox_peak}

    # -- writing ------------------------------------------------------------
    def _main(self) -> None:
        last_flush = time.monotonic()
        deadline = self._started + self.options.timeout
        ended_at = None
        try:
            while True:
                if self.accounts.complete:
                    ended_at = ended_at or time.monotonic()
                    if set(self.nodes) <= set(self._final) or time.monotonic() - ended_at > FINAL_STATUS_S:
                        self.finished_by = "end of stream"
                        break
                if self._stop.is_set():
                    self.finished_by = "stop requested"
                    break
                if time.monotonic() > deadline:
                    self.finished_by = f"timeout after {self.options.timeout} s"
                    break
                try:
                    item = self._inbox.get(timeout=POLL_S)
                except queue.Empty:
                    item = None
                if item is not None:
                    items = [item]  # and what is queued already (only this thread takes): the bookkeeping once
                    items += [self._inbox.get_nowait() for _ in range(min(self._inbox.qsize(), BATCH - 1))]
                    for item in items:
                        self._take(*item)
                        if self.options.message_delay:
                            self._stop.wait(self.options.message_delay)
                    self._send_progress()
                self._answer_pending()
                if time.monotonic() - last_flush >= self.options.flush_interval:
                    self.writer.flush()
                    last_flush = time.monotonic()
            self._drain()
        except DiskFullError as error:
            self._disk_full(error)
        except Exception as error:  # noqa: BLE001 - keep the file finishable whatever went wrong
            self.error = f"{type(error).__name__}: {error}"
            self.finished_by = "error"
        finally:
            self._finish()

    def _drain(self) -> None:
        """Write what is queued already (after a stop) without waiting for more."""
        while True:
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return
            self._take(*item)

    def _take(self, key: str, payload: bytes, received: float) -> None:
        """One message: checked, then written; only a full disk gets out of here."""
        try:
            self._write(key, payload, received)
        except (DiskFullError, OSError):
            raise
        except Exception as error:  # noqa: BLE001 - no message may stop the recorder
            self.accounts.drop("error", f"{key}: {type(error).__name__}: {error}")

    def _write(self, key: str, payload: bytes, received: float) -> None:
        if key.startswith(f"{self.prefix}/status/"):
            self._write_status(key.rsplit("/", 1)[-1], payload)
            return
        channel = key[len(self.prefix) + len("/data/"):]
        try:
            raw = decode_raw(payload)
        except DecodeError as error:
            self.accounts.drop("undecodable", f"{key}: {error}")
            return
        reason = self.accounts.check(channel, raw)
        if reason is not None:
            self.accounts.drop(reason, f"{key}: seq {raw.seq}, index {raw.index}, count {raw.count}, "
                                       f"eos {raw.eos}, channel {raw.channel!r}")
            return
        coding = self.writer.codings[channel]
        values = None
        if raw.count and raw.kind is not coding.kind:  # a producer that does not code as the log does
            payload, raw, values = recode(raw, coding, payload)
        self.writer.add_block(payload, raw, values)
        self.accounts.record(channel, raw)
        if raw.origin_time:
            latency = received - raw.origin_time
            self._latency.append(latency)
            self._latency_max = max(self._latency_max, latency)

    def _write_status(self, node: str, payload: bytes) -> None:
        try:
            message = orjson.loads(payload)
            if not isinstance(message, dict) or message.get("node") != node:
                raise ValueError("not a status of this node")
            virtual_time = float(message.get("virtual_time", 0.0))
        except (ValueError, TypeError) as error:
            self.accounts.drop("bad_status", f"status/{node}: {error}")
            return
        if node not in self.nodes:
            self.accounts.drop("unexpected_channel", f"status/{node}: no such node in the scene")
            return
        self.writer.add_status(node, payload, max(0.0, virtual_time))
        if message.get("state") in FINAL_STATES:
            self._final[node] = message["state"]

    def _send_progress(self) -> None:
        """Tell the generator how many blocks of every channel are written (its credit)."""
        written = self.accounts.written()
        if written > self._progress_sent:
            self._progress_sent = written
            self._progress.put(orjson.dumps({"next_seq": written}))

    def _answer_pending(self) -> None:
        with self._pending_lock:
            ready = [(q, c) for q, c in self._pending if self.logs[c].complete]
            self._pending = [(q, c) for q, c in self._pending if not self.logs[c].complete]
        for query, channel in ready:
            self._reply_complete(query, channel)

    def _reply_complete(self, query: zenoh.Query, channel: str) -> None:
        log = self.logs[channel]
        query.reply(query.key_expr, json.dumps({"channel": channel, "complete": True,
                                               "messages": log.messages, "gaps": log.missing}))
        query.drop()
        self.confirmed.add(channel)
        with self._confirmed_changed:
            self._confirmed_changed.notify_all()

    def wait_confirmed(self, timeout: float) -> bool:
        """Wait until every channel's producer has had its end-of-stream answer."""
        deadline = time.monotonic() + timeout
        with self._confirmed_changed:
            while not set(self.logs) <= self.confirmed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._confirmed_changed.wait(min(left, POLL_S))
        return True

    def _disk_full(self, error: DiskFullError) -> None:
        """Say so at once: no more credit to wait for (token gone), and the program stops."""
        self.error = str(error)
        self.finished_by = "disk full"
        try:
            if self._token is not None:
                self._token.undeclare()
                self._token = None
            self.session.get(layout.control_key(self.prefix, "generator"),
                             payload=json.dumps({"stop": True, "reason": "recorder: disk full"}), timeout=1.0)
        except zenoh.ZError:
            pass

    def _finish(self) -> None:
        try:
            self._answer_pending()
            try:
                self.writer.write_previews()  # before the summary counts them
            except DiskFullError as error:
                if self.error is None:
                    self._disk_full(error)
            except OSError as error:
                self.error = self.error or f"finishing the file: {error}"
            summary = self._summary()
            try:
                self.writer.finish({k: v for k, v in summary.items() if k not in ("out",)})
            except DiskFullError as error:
                if self.error is None:
                    self._disk_full(error)
                summary.update(finished_by=self.finished_by, complete=False)
            except OSError as error:
                self.error = self.error or f"finishing the file: {error}"
            finally:
                self.writer.close()
            self.result = RecorderResult(out=str(self.out), error=self.error, **summary)
        finally:
            self.done.set()

    def _summary(self) -> dict:
        logs = self.logs
        channels = {name: {"messages": log.messages, "samples": log.samples, "gaps": log.missing,
                           "complete": log.complete, "dt": log.dt} for name, log in logs.items()}
        return {"messages": sum(log.messages for log in logs.values()) + self.writer.status_messages,
                "samples": sum(log.samples for log in logs.values()), "gaps": self.accounts.gaps,
                "gap_list": {name: log.gaps for name, log in logs.items() if log.gaps},
                "out_of_order": sum(log.out_of_order for log in logs.values()),
                "inbox_peak": self.inbox_peak, "complete": self.accounts.complete and self.error is None,
                "latency_s": self._latency_summary(), "channels": channels, "finished_by": self.finished_by,
                "wall_s": time.monotonic() - self._started, "dropped": dict(self.accounts.dropped),
                "drop_notes": list(self.accounts.notes), "previews": self.writer.preview_messages,
                "after_end": self.after_end, "final_statuses": sorted(self._final)}

    def _latency_summary(self) -> dict:
        """Generator release -> recorder reception of data blocks (s): the latest
        LATENCY_WINDOW messages' median and 99th percentile, and the run's maximum."""
        if not self._latency:
            return {}
        values = sorted(self._latency)
        pick = lambda q: values[min(len(values) - 1, int(q * len(values)))]  # noqa: E731
        return {"median": pick(0.5), "p99": pick(0.99), "max": self._latency_max, "count": len(values)}

    # -- control ------------------------------------------------------------
    def request_stop(self) -> None:
        """Finish the file with what has arrived (SIGINT, SIGTERM, abort)."""
        self._stop.set()

    def wait(self, timeout: float) -> RecorderResult | None:
        if not self.done.wait(timeout):
            return None
        return self.result

    def close(self) -> None:
        try:
            if self._token is not None:
                self._token.undeclare()
                self._token = None
        except zenoh.ZError:
            pass
        with self._pending_lock:
            for query, _ in self._pending:
                query.drop()
            self._pending = []
        if self.session is None:
            return
        try:
            self.session.close()
        except zenoh.ZError as error:  # the file is finished already; a slow close loses nothing
            self.close_error = str(error)
