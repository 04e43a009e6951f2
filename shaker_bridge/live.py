"""Live view of a running rig in Foxglove (optional extra ``live``: foxglove-sdk).

A separate Zenoh session subscribes to the rig's data and status with ring
buffers (a slow viewer drops its own oldest blocks and never holds the rig
back) and serves, on a Foxglove WebSocket server on 127.0.0.1, what the log
holds for viewing, under the same topics and schemas, so one Foxglove layout
(``rig_log/foxglove-layout.json``, docs/logs.md) serves both: the decimated,
anti-aliased previews of the instruments (``P/preview/<channel>``,
``google.protobuf.DoubleValue`` at the sample's virtual time), the level
changes (``P/events/level``) and the node statuses (``P/status/<node>``, JSON).
"""

from __future__ import annotations

import threading

import numpy as np
import orjson
import zenoh

from granbeam.fmu_model.errors import GranbeamError, ParameterError

from .messages import Block
from .rig_log import channels as log_channels
from .rig_log.preview import Decimator, double_value
from .rig_log.schemas import (
    LEVEL_SCHEMA_NAME,
    PREVIEW_SCHEMA_NAME,
    STATUS_SCHEMA,
    message_class,
    preview_descriptor_set,
    rig_descriptor_set,
)
from .zenoh_config import LOOPBACK, open_session

RING = 64  # blocks a viewer buffers before dropping its oldest
IDLE_S = 0.01


class FoxgloveView:
    """Serves the previews, level changes and statuses of ``rig`` until ``close``."""

    def __init__(self, rig, port: int = 8765, preview_rate: float = log_channels.PREVIEW_RATE_HZ,
                 context=None, host: str = LOOPBACK) -> None:
        try:
            import foxglove
        except ImportError:
            raise GranbeamError("--foxglove needs the 'live' extra: pip install 'granbeam[live]' "
                                "(foxglove-sdk)") from None
        fs = rig.scene.daq.sample_rate
        if not 1.0 <= preview_rate <= fs:
            raise ParameterError("preview_rate", preview_rate, f"1 .. {fs} points per second")
        self._foxglove = foxglove
        self.prefix = rig.prefix
        self.scene = rig.scene
        self.context = context or foxglove.Context()
        self._preview_schema = foxglove.Schema(name=PREVIEW_SCHEMA_NAME, encoding="protobuf",
                                               data=preview_descriptor_set())
        self._level_schema = foxglove.Schema(name=LEVEL_SCHEMA_NAME, encoding="protobuf", data=rig_descriptor_set())
        self._decimators = {name: Decimator(fs, preview_rate) for name in log_channels.instruments(rig.scene)}
        self._levels: set[int] = set()
        self.server = foxglove.start_server(name=f"granbeam rig {rig.scene.name}", host=host, port=port,
                                            context=self.context)
        self.host = host
        self._channels: dict[str, object] = {}
        self.previews = 0
        self._stop = threading.Event()
        self.session = open_session(rig.options.network, None, list(rig.endpoints))
        self._data = self.session.declare_subscriber(f"{self.prefix}/data/**", zenoh.handlers.RingChannel(RING))
        self._status = self.session.declare_subscriber(f"{self.prefix}/status/**",
                                                       zenoh.handlers.RingChannel(RING))
        self._thread = threading.Thread(target=self._main, name="foxglove-view", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.server.port}"

    def _channel(self, topic: str, schema, encoding: str | None = None):
        if topic not in self._channels:
            self._channels[topic] = self._foxglove.Channel(topic, schema=schema, message_encoding=encoding,
                                                           context=self.context)
        return self._channels[topic]

    def _main(self) -> None:
        while not self._stop.is_set():
            busy = False
            sample = self._data.try_recv()
            if sample is not None:
                busy = True
                try:
                    self._show(Block.decode(sample.payload.to_bytes()))
                except GranbeamError:
                    pass  # not a block: the recorder counts those, the view skips them
            status = self._status.try_recv()
            if status is not None:
                busy = True
                try:
                    message = orjson.loads(status.payload.to_bytes())
                    channel = self._channel(f"{self.prefix}/status/{message.get('node', 'unknown')}", STATUS_SCHEMA)
                    channel.log(message, log_time=int(float(message.get("virtual_time", 0.0)) * 1e9))
                except (orjson.JSONDecodeError, AttributeError, TypeError, ValueError):
                    pass
            if not busy:
                self._stop.wait(IDLE_S)

    def _show(self, block: Block) -> None:
        if block.eos or block.count == 0:
            return
        for setting in block.settings:
            self._level(setting, block.dt)
        decimator = self._decimators.get(block.channel)
        if decimator is None:
            return
        channel = self._channel(log_channels.preview_topic(self.prefix, block.channel), self._preview_schema,
                                "protobuf")
        indices, values = decimator.process(block.index, block.samples)
        for index, value in zip(indices.tolist(), values.tolist()):
            channel.log(double_value(value if np.isfinite(value) else float("nan")),
                        log_time=int(round(index * block.dt * 1e9)))
        self.previews += len(indices)

    def _level(self, setting: dict, dt: float) -> None:
        start = int(setting["start"])
        if start in self._levels:
            return
        self._levels.add(start)
        message = message_class(LEVEL_SCHEMA_NAME)(
            level=len(self._levels) - 1, start=start, time=start * dt, amplitude=setting["amplitude"],
            frequency=setting["frequency"], sweep_rate=setting.get("sweep_rate", 0.0),
            source=setting.get("source", "program"), force=setting["amplitude"] * self.scene.force_per_volt)
        self._channel(log_channels.level_topic(self.prefix), self._level_schema, "protobuf").log(
            message.SerializeToString(), log_time=int(round(start * dt * 1e9)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        for subscriber in (self._data, self._status):
            subscriber.undeclare()
        self.session.close()
        self.server.stop()
