"""Live view of a running rig in Foxglove (optional extra ``live``: foxglove-sdk).

A separate Zenoh session subscribes to the rig's data and status with ring
buffers (a slow viewer drops its own oldest previews and never holds the rig
back) and serves, on a Foxglove WebSocket server on 127.0.0.1, one preview
channel per signal decimated to ``preview_rate`` points per second
(``preview/<channel>``: ``{"value": v}`` at the sample's virtual time) and the
node statuses (``status/<node>``).
"""

from __future__ import annotations

import threading

import numpy as np
import orjson
import zenoh

from fmu_model.errors import GranbeamError, ParameterError

from .messages import STATUS_SCHEMA, Block
from .zenoh_config import LOOPBACK, open_session

PREVIEW_SCHEMA = {"type": "object", "title": "granbeam.Preview",
                  "properties": {"value": {"type": ["number", "null"]}, "unit": {"type": "string"}}}
RING = 64  # blocks a viewer buffers before dropping its oldest
IDLE_S = 0.01


class FoxgloveView:
    """Serves decimated previews of ``rig`` until ``close``."""

    def __init__(self, rig, port: int = 8765, preview_rate: float = 1000.0, context=None,
                 host: str = LOOPBACK) -> None:
        try:
            import foxglove
        except ImportError:
            raise GranbeamError("--foxglove needs the 'live' extra: pip install 'granbeam[live]' "
                                "(foxglove-sdk)") from None
        if not 1.0 <= preview_rate <= rig.scene.daq.sample_rate:
            raise ParameterError("preview_rate", preview_rate,
                                 f"1 .. {rig.scene.daq.sample_rate} points per second")
        self._foxglove = foxglove
        self.prefix = rig.prefix
        self.stride = max(1, round(rig.scene.daq.sample_rate / preview_rate))
        self.context = context or foxglove.Context()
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

    def _channel(self, topic: str, schema: dict):
        if topic not in self._channels:
            self._channels[topic] = self._foxglove.Channel(topic, schema=schema, context=self.context)
        return self._channels[topic]

    def _main(self) -> None:
        while not self._stop.is_set():
            busy = False
            sample = self._data.try_recv()
            if sample is not None:
                busy = True
                self._preview(Block.decode(sample.payload.to_bytes()))
            status = self._status.try_recv()
            if status is not None:
                busy = True
                message = orjson.loads(status.payload.to_bytes())
                channel = self._channel(f"status/{message.get('node', 'unknown')}", STATUS_SCHEMA)
                channel.log(message, log_time=int(float(message.get("virtual_time", 0.0)) * 1e9))
            if not busy:
                self._stop.wait(IDLE_S)

    def _preview(self, block: Block) -> None:
        if block.eos or block.count == 0:
            return
        channel = self._channel(f"preview/{block.channel}", PREVIEW_SCHEMA)
        first = (-block.index) % self.stride  # keep samples whose DAQ index is a multiple of the stride
        for k in range(first, block.count, self.stride):
            value = float(block.samples[k])
            channel.log({"value": value if np.isfinite(value) else None, "unit": block.unit},
                        log_time=int(round((block.index + k) * block.dt * 1e9)))
            self.previews += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        for subscriber in (self._data, self._status):
            subscriber.undeclare()
        self.session.close()
        self.server.stop()
