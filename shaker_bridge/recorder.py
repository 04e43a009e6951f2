"""The recorder: a Zenoh subscriber writing every block and status to MCAP.

Messages are written as they arrive (JSON, with a JSON schema per kind) into
zstd-compressed chunks; the file is written without a user-space buffer and
flushed at least every ``flush_interval`` s, so after a SIGKILL every complete
chunk is on disk (``granbeam mcap salvage``). Sequence numbers are checked per
channel; gaps are reported, never filled. Producers ask ``P/recorder/eos``
whether their channel is complete; the answer waits until it is. SIGINT and
SIGTERM (in a recorder process) finish the file with its summary.

Run as a process: ``python -m shaker_bridge.recorder --scene S --out F ...``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import orjson
import zenoh
from mcap.writer import CompressionType, Writer

from fmu_model.errors import GranbeamError, ParameterError

from . import layout
from .messages import BLOCK_SCHEMA, BLOCK_SCHEMA_NAME, STATUS_SCHEMA, STATUS_SCHEMA_NAME, schema_bytes
from .metadata import run_metadata
from .nodes import POLL_S
from .pacing import Pacing
from .scene import Scene, load_scene
from .zenoh_config import NetworkOptions, open_session

PROFILE = "granbeam-rig"
LATENCY_WINDOW = 20000  # latest end-to-end latencies kept for percentiles (bounded memory)
LINGER_S = 10.0  # a finished recorder process answers end-of-stream questions this long


@dataclass(frozen=True)
class RecorderOptions:
    """``chunk_size`` (bytes before compression), ``flush_interval`` (s),
    ``inbox`` (messages buffered before back-pressure), ``message_delay`` (s of
    extra work per message: a slow disk, for tests and benchmarks), ``timeout``
    (s without completion after which the recorder gives up)."""

    chunk_size: int = 512 * 1024
    flush_interval: float = 1.0
    message_delay: float = 0.0
    timeout: float = 3600.0

    def __post_init__(self) -> None:
        if not isinstance(self.chunk_size, int) or not 1024 <= self.chunk_size <= 2**30:
            raise ParameterError("chunk_size", self.chunk_size, "an integer 1024 .. 2^30 bytes")
        if not 0.01 <= self.flush_interval <= 3600:
            raise ParameterError("flush_interval", self.flush_interval, "0.01 .. 3600 s")
        if not 0.0 <= self.message_delay <= 10.0:
            raise ParameterError("message_delay", self.message_delay, "0 .. 10 s")


class _UnbufferedFile:
    """The stream the MCAP writer writes to: every write goes to the OS at once."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._position = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        self._position += len(data)
        return len(data)

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        pass

    def close(self) -> None:
        os.close(self._fd)


@dataclass
class ChannelLog:
    """What arrived on one channel."""

    channel_id: int
    messages: int = 0
    samples: int = 0
    next_seq: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (first missing seq, count)
    out_of_order: int = 0
    eos_seq: int | None = None
    dt: float | None = None

    @property
    def complete(self) -> bool:
        return self.eos_seq is not None and self.next_seq >= self.eos_seq + 1


@dataclass(frozen=True)
class RecorderResult:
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

    def as_dict(self) -> dict:
        return dict(self.__dict__)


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
        self.expected = layout.channels(scene)
        self._file = _UnbufferedFile(self.out)
        self.writer = Writer(self._file, chunk_size=options.chunk_size, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library="granbeam shaker_bridge")
        for name, record in run_metadata(scene, pacing, duration, extra_metadata).items():
            self.writer.add_metadata(name, record)
        now = time.time_ns()
        self.writer.add_attachment(now, 0, f"{scene.name}.toml", "application/toml", scene.source.encode())
        for name, media_type, data in attachments:
            self.writer.add_attachment(now, 0, name, media_type, data)
        self._block_schema = self.writer.register_schema(BLOCK_SCHEMA_NAME, "jsonschema",
                                                         schema_bytes(BLOCK_SCHEMA))
        self._status_schema = self.writer.register_schema(STATUS_SCHEMA_NAME, "jsonschema",
                                                          schema_bytes(STATUS_SCHEMA))
        self.logs: dict[str, ChannelLog] = {}
        for spec in self.expected:
            meta = {"unit": spec.unit, "node": spec.node, "means": spec.means, **dict(spec.metadata)}
            cid = self.writer.register_channel(layout.data_key(self.prefix, spec.name), "json",
                                               self._block_schema, meta)
            self.logs[spec.name] = ChannelLog(cid)
        self._status_channels: dict[str, int] = {}
        self._status_seq: dict[str, int] = {}
        self.writer.flush()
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
        self._started = time.monotonic()
        self.result: RecorderResult | None = None
        self.error: str | None = None
        self.close_error: str | None = None
        self.session = open_session(network, listen, connect)
        self._progress = self.session.declare_publisher(layout.progress_key(self.prefix),
                                                        reliability=zenoh.Reliability.RELIABLE)
        callback = zenoh.handlers.Callback(self._on_sample, indirect=False)
        self._subscribers = [self.session.declare_subscriber(f"{self.prefix}/data/**", callback),
                             self.session.declare_subscriber(f"{self.prefix}/status/**",
                                                             zenoh.handlers.Callback(self._on_sample,
                                                                                     indirect=False))]
        self._eos_queryable = self.session.declare_queryable(layout.eos_key(self.prefix), self._on_eos_query)
        self._status_queryable = self.session.declare_queryable(
            layout.control_key(self.prefix, layout.RECORDER), self._on_status_query)
        self._thread = threading.Thread(target=self._main, name="recorder", daemon=True)
        self._thread.start()
        self._token = self.session.liveliness().declare_token(layout.alive_key(self.prefix, layout.RECORDER))

    # -- zenoh callbacks ------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Queue the message; never block (see ``nodes.Inbox``): the generator's credit
        window bounds what can be waiting here."""
        if self.done.is_set():
            self.after_end += 1  # arrived after the file was finished (final status messages)
            return
        attachment = sample.attachment
        self._inbox.put((str(sample.key_expr), sample.payload.to_bytes(), time.time(),
                         attachment.to_bytes() if attachment is not None else None))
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
        log = self.logs[channel]
        if log.complete:
            self._reply_complete(query, channel)
            return
        with self._pending_lock:
            self._pending.append((query, channel))  # answered by the writer thread when complete

    def _on_status_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.status()))

    def status(self) -> dict:
        return {"node": layout.RECORDER, "messages": sum(log.messages for log in self.logs.values()),
                "samples": sum(log.samples for log in self.logs.values()),
                "gaps": sum(n for log in self.logs.values() for _, n in log.gaps),
                "complete": [name for name, log in self.logs.items() if log.complete],
                "queued": self._inbox.qsize(), "inbox_peak": self.inbox_peak}

    # -- writing ------------------------------------------------------------
    def _main(self) -> None:
        last_flush = time.monotonic()
        deadline = self._started + self.options.timeout
        try:
            while True:
                if all(log.complete for log in self.logs.values()):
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
                    self._write(*item)
                    if self.options.message_delay:
                        self._stop.wait(self.options.message_delay)
                    self._send_progress()
                self._answer_pending()
                if time.monotonic() - last_flush >= self.options.flush_interval:
                    self.writer.flush()
                    last_flush = time.monotonic()
            self._drain()
        except Exception as error:  # keep the file finishable whatever went wrong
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
            self._write(*item)

    def _write(self, key: str, payload: bytes, received: float, header: bytes | None = None) -> None:
        message = orjson.loads(header if header is not None else payload)
        if key.startswith(f"{self.prefix}/status/"):
            node = key.rsplit("/", 1)[-1]
            if node not in self._status_channels:
                self._status_channels[node] = self.writer.register_channel(
                    key, "json", self._status_schema, {"node": node, "rate_hz": repr(self.scene.rig.status_rate)})
                self._status_seq[node] = 0
            seq = self._status_seq[node]
            self._status_seq[node] = seq + 1
            t = int(round(float(message.get("virtual_time", 0.0)) * 1e9))
            self.writer.add_message(self._status_channels[node], t, payload, t, seq)
            return
        channel = key[len(self.prefix) + len("/data/"):]
        log = self.logs.get(channel)
        if log is None:
            cid = self.writer.register_channel(key, "json", self._block_schema, {"unexpected": "true"})
            log = self.logs[channel] = ChannelLog(cid)
        seq = int(message["seq"])
        if seq > log.next_seq:
            log.gaps.append((log.next_seq, seq - log.next_seq))
        elif seq < log.next_seq:
            log.out_of_order += 1
        log.next_seq = max(log.next_seq, seq + 1)
        t = int(round(int(message["index"]) * float(message["dt"]) * 1e9))
        self.writer.add_message(log.channel_id, t, payload, t, seq)
        log.messages += 1
        log.dt = float(message["dt"])
        if message.get("eos"):
            log.eos_seq = seq
        else:
            log.samples += int(message["count"])
        origin = message.get("origin_time")
        if origin:
            self._latency.append(received - float(origin))
            self._latency_max = max(self._latency_max, received - float(origin))

    def _send_progress(self) -> None:
        """Tell the generator how many blocks of every channel are written (its credit)."""
        written = min((log.next_seq for log in self.logs.values()), default=0)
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
                                               "messages": log.messages,
                                               "gaps": sum(n for _, n in log.gaps)}))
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

    def _finish(self) -> None:
        try:
            self._answer_pending()
            summary = self._summary()
            self.writer.add_metadata("summary", {k: json.dumps(v) for k, v in summary.items()
                                                 if k not in ("out",)})
            self.writer.finish()
            self._file.close()
            self.result = RecorderResult(out=str(self.out), **summary)
        finally:
            self.done.set()

    def _summary(self) -> dict:
        channels = {name: {"messages": log.messages, "samples": log.samples,
                           "gaps": sum(n for _, n in log.gaps), "complete": log.complete,
                           "dt": log.dt} for name, log in self.logs.items()}
        return {"messages": sum(log.messages for log in self.logs.values())
                + sum(self._status_seq.values()),
                "samples": sum(log.samples for log in self.logs.values()),
                "gaps": sum(n for log in self.logs.values() for _, n in log.gaps),
                "gap_list": {name: log.gaps for name, log in self.logs.items() if log.gaps},
                "out_of_order": sum(log.out_of_order for log in self.logs.values()),
                "inbox_peak": self.inbox_peak, "complete": all(log.complete for log in self.logs.values()),
                "latency_s": self._latency_summary(),
                "channels": channels, "finished_by": self.finished_by,
                "wall_s": time.monotonic() - self._started}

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
            self._token.undeclare()
        except zenoh.ZError:
            pass
        with self._pending_lock:
            for query, _ in self._pending:
                query.drop()
            self._pending = []
        try:
            self.session.close()
        except zenoh.ZError as error:  # the file is finished already; a slow close loses nothing
            self.close_error = str(error)


# -- as a process -------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m shaker_bridge.recorder",
                                     description="Record one rig run to MCAP.")
    parser.add_argument("--scene", required=True, help="scene TOML file")
    parser.add_argument("--out", required=True)
    parser.add_argument("--duration", type=float, required=True)
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="fast")
    parser.add_argument("--listen")
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--router")
    parser.add_argument("--summary", help="write the result as JSON here")
    parser.add_argument("--attach", action="append", default=[], help="NAME=PATH to attach")
    parser.add_argument("--extra", help="JSON object added to the run metadata")
    parser.add_argument("--message-delay", type=float, default=0.0)
    parser.add_argument("--timeout", type=float, default=3600.0)
    args = parser.parse_args(argv)
    scene = load_scene(args.scene)
    attachments = []
    for item in args.attach:
        name, _, path = item.partition("=")
        attachments.append((name, "application/xml" if name.endswith(".xml") else "application/octet-stream",
                            Path(path).read_bytes()))
    network = NetworkOptions(router=args.router)
    recorder = Recorder(scene, args.out, network, args.listen, args.connect, Pacing(args.pacing),
                        args.duration, RecorderOptions(message_delay=args.message_delay, timeout=args.timeout),
                        json.loads(args.extra) if args.extra else None, attachments)

    def on_signal(signum, frame):
        recorder.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(json.dumps({"ready": True, "pid": os.getpid()}), flush=True)
    while recorder.wait(POLL_S) is None:
        pass
    result = recorder.result
    if result.complete:  # stay for the producers' last end-of-stream questions
        recorder.wait_confirmed(LINGER_S)
    recorder.close()
    if args.summary:
        Path(args.summary).write_text(json.dumps(result.as_dict()))
    print(json.dumps({"finished": result.finished_by, "messages": result.messages, "gaps": result.gaps}),
          flush=True)
    return 0 if result.complete else 1


if __name__ == "__main__":
    try:
        sys.exit(main())
    except GranbeamError as error:
        print(f"recorder: error: {error}", file=sys.stderr)
        sys.exit(2)
