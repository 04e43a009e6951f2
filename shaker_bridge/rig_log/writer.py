"""The one writer of rig logs (profile granbeam-rig/2), used by the recorder and the in-process runner.

    with RigLogWriter(path, scene, pacing, duration) as log:
        log.add_block(payload)          # SampleBlock bytes, as on the wire
        log.add_status(node, payload)   # JSON status, as on the wire
        log.finish(summary)             # statuses first, then the summary and the index

What a file holds (docs/logs.md): metadata records ``log_format`` (profile and
version), ``scene`` (name, description, the TOML and ``Scene.to_dict()`` as
JSON), ``parameters`` (the plant: strain factors, gauge positions, drive
position ...), ``versions``, ``run``, and at the end ``summary`` (the
recorder's counts); the scene TOML as an attachment; per channel
``P/data/<channel>`` SampleBlock protobuf messages (log time = the first
sample's time) with unit, coding and calibration in the channel metadata;
``P/preview/<instrument>`` DoubleValue previews (about 1 kHz, their own
chunks); ``P/events/level`` a LevelChange at the start of every generator
setting; ``P/status/<node>`` JSON statuses.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .. import layout
from ..metadata import run_metadata
from ..pacing import Pacing
from ..scene import Scene
from . import channels as log_channels
from .codec import RawBlock, decode_raw, decode_samples, warm_up
from .mcap_file import McapWriter
from .preview import Decimator, double_values
from .schemas import (
    BLOCK_SCHEMA_NAME,
    LEVEL_SCHEMA_NAME,
    PREVIEW_SCHEMA_NAME,
    PROFILE,
    PROFILE_VERSION,
    STATUS_SCHEMA,
    STATUS_SCHEMA_NAME,
    message_class,
    preview_descriptor_set,
    rig_descriptor_set,
    schema_bytes,
)

PREVIEW_LANE = "preview"
PREVIEW_BATCH = 5000  # samples of a channel filtered and written as previews at once (per block: ~10x the cost)


def ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


class RigLogWriter:
    """Writes one run of ``scene`` to ``path`` (see the module docstring). Open with
    ``with`` (or ``open()``); leaving the block without ``finish`` leaves an unfinished
    file that ``granbeam mcap salvage`` recovers."""

    def __init__(self, path: str | Path, scene: Scene, pacing: Pacing, duration: float,
                 extra_metadata: dict | None = None, attachments: list[tuple[str, str, bytes]] = (),
                 chunk_size: int = 512 * 1024, replace: bool = False, library: str = "granbeam",
                 preview_rate: float | None = log_channels.PREVIEW_RATE_HZ) -> None:
        self.path = Path(path)
        self.scene = scene
        self.prefix = scene.rig.prefix
        self._pacing, self._duration = pacing, duration
        self._extra, self._attachments = extra_metadata, list(attachments)
        self.mcap = McapWriter(self.path, PROFILE, library, chunk_size=chunk_size, replace=replace)
        self.codings = log_channels.codings(scene)
        self.specs = layout.channels(scene)
        self.channel_ids: dict[str, int] = {}
        self._status_ids: dict[str, int] = {}
        self._status_seq: dict[str, int] = {}
        self._previews: dict[str, tuple[int, Decimator]] = {}
        self._pending: dict[str, list[tuple[int, float, np.ndarray]]] = {}  # channel -> blocks (index, dt, samples)
        self._preview_rate = preview_rate
        self._levels: set[int] = set()
        self._level_id = 0
        self.preview_messages = 0
        self.finished = False

    # -- life cycle ------------------------------------------------------------------
    def open(self) -> RigLogWriter:
        warm_up()
        Decimator(2.0, 1.0).process(0, np.zeros(64))  # the preview filter's kernel, loaded before the run
        records = run_metadata(self.scene, self._pacing, self._duration, self._extra)  # before the file exists
        self.mcap.open()
        try:
            self._start(records)  # the preamble in one write, with the header (McapWriter.open holds it)
            self.mcap.release()
        except BaseException:
            self.mcap.close()
            raise
        return self

    def __enter__(self) -> RigLogWriter:
        return self.open()

    def __exit__(self, kind, value, traceback) -> None:
        try:
            if kind is None and not self.finished:
                self.finish({})
        finally:
            self.mcap.close()

    def close(self) -> None:
        self.mcap.close()

    def _start(self, records: dict[str, dict[str, str]]) -> None:
        scene, mcap = self.scene, self.mcap
        records["scene"] = dict(records["scene"], data=json.dumps(scene.to_dict()))
        mcap.add_metadata("log_format", {"profile": PROFILE, "version": str(PROFILE_VERSION),
                                         "blocks": BLOCK_SCHEMA_NAME + " (protobuf, schemas/granbeam_rig.proto)",
                                         "docs": "docs/logs.md"})
        for name, record in records.items():
            mcap.add_metadata(name, record)
        now = time.time_ns()
        mcap.add_attachment(now, 0, f"{scene.name}.toml", "application/toml", scene.source.encode())
        for name, media_type, data in self._attachments:
            mcap.add_attachment(now, 0, name, media_type, data)
        block_schema = mcap.register_schema(BLOCK_SCHEMA_NAME, "protobuf", rig_descriptor_set())
        level_schema = mcap.register_schema(LEVEL_SCHEMA_NAME, "protobuf", rig_descriptor_set())
        self._status_schema = mcap.register_schema(STATUS_SCHEMA_NAME, "jsonschema", schema_bytes(STATUS_SCHEMA))
        for spec in self.specs:
            meta = {"unit": spec.unit, "node": spec.node, "means": spec.means, **dict(spec.metadata),
                    **self.codings[spec.name].as_metadata()}
            self.channel_ids[spec.name] = mcap.register_channel(layout.data_key(self.prefix, spec.name),
                                                                "protobuf", block_schema, meta)
        self._level_id = mcap.register_channel(
            log_channels.level_topic(self.prefix), "protobuf", level_schema,
            {"means": "a generator setting (program level or live change) starts: amplitude V, frequency Hz, "
                      "nominal force N"})
        if self._preview_rate is not None:
            preview_schema = mcap.register_schema(PREVIEW_SCHEMA_NAME, "protobuf", preview_descriptor_set())
            fs = scene.daq.sample_rate
            units = {s.name: s.unit for s in self.specs}
            for name in log_channels.instruments(scene):
                decimator = Decimator(fs, min(self._preview_rate, fs))
                cid = mcap.register_channel(
                    log_channels.preview_topic(self.prefix, name), "protobuf", preview_schema,
                    {"unit": units[name], "source": layout.data_key(self.prefix, name),
                     "preview_rate_hz": repr(fs / decimator.step),
                     "means": f"{name} low-passed at {0.4 * fs / decimator.step:g} Hz and decimated "
                              f"by {decimator.step} (log time = sample time; plot .value)"},
                    lane=PREVIEW_LANE)
                self._previews[name] = (cid, decimator)
        mcap.flush()

    # -- data ------------------------------------------------------------------------
    def add_block(self, payload: bytes, raw: RawBlock | None = None, values: np.ndarray | None = None) -> RawBlock:
        """Write one SampleBlock payload (decoded here unless ``raw`` is given, and its samples
        unless ``values`` are) with its previews and level changes; a channel the scene does
        not have is refused."""
        raw = raw if raw is not None else decode_raw(payload)
        cid = self.channel_ids.get(raw.channel)
        if cid is None:
            raise KeyError(raw.channel)
        t = ns(raw.index * raw.dt)
        self.mcap.add_message(cid, t, payload, t, raw.seq)
        if raw.settings:
            self._level_changes(raw)
        if raw.channel in self._previews and raw.count:
            self._queue_previews(raw, decode_samples([raw]) if values is None else values)
        return raw

    def _queue_previews(self, raw: RawBlock, samples: np.ndarray) -> None:
        """Previews go out for runs of contiguous blocks of a channel, ``PREVIEW_BATCH`` samples at
        a time (the same values as block by block: the filter carries its history either way)."""
        channel = raw.channel
        pending = self._pending.get(channel)
        if pending:
            index, _, last = pending[-1]
            if index + last.size != raw.index:  # not contiguous: the filter restarts at this block
                self._write_previews(channel)
        pending = self._pending.setdefault(channel, [])
        pending.append((raw.index, raw.dt, samples))
        if sum(block.size for _, _, block in pending) >= PREVIEW_BATCH:
            self._write_previews(channel)

    def write_previews(self) -> None:
        """The previews of every block added so far (``flush`` and ``finish`` call this)."""
        for channel in list(self._pending):
            self._write_previews(channel)

    def _write_previews(self, channel: str) -> None:
        blocks = self._pending.pop(channel, [])
        if not blocks:
            return
        index, dt, _ = blocks[0]
        samples = blocks[0][2] if len(blocks) == 1 else np.concatenate([b[2] for b in blocks])
        cid, decimator = self._previews[channel]
        indices, values = decimator.process(index, samples)
        self.mcap.add_fixed_messages(cid, np.round(indices * dt * 1e9).astype(np.uint64),
                                     indices // decimator.step, double_values(values))
        self.preview_messages += len(indices)

    def _level_changes(self, raw: RawBlock) -> None:
        LevelChange = message_class(LEVEL_SCHEMA_NAME)
        for setting in raw.settings:
            start = int(setting["start"])
            if start in self._levels:
                continue
            self._levels.add(start)
            message = LevelChange(level=len(self._levels) - 1, start=start, time=start * raw.dt,
                                  amplitude=setting["amplitude"], frequency=setting["frequency"],
                                  sweep_rate=setting["sweep_rate"], source=setting["source"],
                                  force=setting["amplitude"] * self.scene.force_per_volt)
            t = ns(start * raw.dt)
            self.mcap.add_message(self._level_id, t, message.SerializeToString(), t, len(self._levels) - 1)

    def add_status(self, node: str, payload: bytes, virtual_time: float) -> None:
        """A node's JSON status (log time = its virtual time)."""
        if node not in self._status_ids:
            self._status_ids[node] = self.mcap.register_channel(
                layout.status_key(self.prefix, node), "json", self._status_schema,
                {"node": node, "rate_hz": repr(self.scene.rig.status_rate)})
            self._status_seq[node] = 0
        seq = self._status_seq[node]
        self._status_seq[node] = seq + 1
        t = ns(virtual_time)
        self.mcap.add_message(self._status_ids[node], t, payload, t, seq)

    @property
    def status_messages(self) -> int:
        return sum(self._status_seq.values())

    def flush(self) -> None:
        """Write the pending previews and every open chunk."""
        self.write_previews()
        self.mcap.flush()

    def finish(self, summary: dict) -> None:
        """The recorder's ``summary`` (values JSON-encoded), then the MCAP summary and footer."""
        self.write_previews()
        self.mcap.add_metadata("summary", {k: json.dumps(v) for k, v in summary.items()})
        self.mcap.finish()
        self.finished = True
