"""``granbeam mcap``: signals, metadata and the summary of a rig log; salvage after a crash.

Reading goes through the log package's one reader (``rig_log.reader``); ``info``
reads the MCAP summary section alone (its records parsed by the mcap library's
record classes), never the chunks. Every failure is a ``GranbeamError`` with one line: the CLI
prints it and exits 2.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from granbeam.fmu_model.errors import GranbeamError, ParameterError

from .rig_log import read_attachments, read_metadata, read_run, salvage
from .rig_log.mcap_file import MAGIC, SummaryError, read_summary

__all__ = ["Signal", "info", "read_attachments", "read_metadata", "read_signals", "salvage"]


@dataclass(frozen=True, eq=False)
class Signal:
    """One channel read back: ``time`` (s, virtual), ``samples``, ``unit``, the
    block ``seq`` list (end of stream included), the command channel's ``settings``
    and channel metadata."""

    name: str
    time: np.ndarray
    samples: np.ndarray
    unit: str
    dt: float
    seqs: list
    settings: list
    metadata: dict

    @property
    def sample_rate(self) -> float:
        return 1.0 / self.dt


def read_signals(path: str | Path, prefix: str = "granbeam/rig") -> dict[str, Signal]:
    """Every data channel of a log (under ``prefix``), NaN where blocks are missing."""
    run = read_run(path, prefix)
    return {name: Signal(name, c.time, c.samples, c.unit, c.sample_interval, list(c.seqs), list(c.settings),
                         c.metadata) for name, c in run.channels.items()}


def _check_magic(path: Path) -> None:
    if not path.is_file():
        raise ParameterError("FILE", str(path), "an existing MCAP file")
    with path.open("rb") as handle:
        head = handle.read(8)
        handle.seek(0, 2)
        size = handle.tell()
    if size == 0:
        raise GranbeamError(f"{path}: empty file, not an MCAP log")
    if head != MAGIC:
        raise GranbeamError(f"{path}: not an MCAP file ({size} bytes, no MCAP magic)")


def info(path: str | Path) -> dict:
    """Channels with counts and rates, metadata names, attachments, the recorder's summary:
    from the summary section alone (``mcap_file.read_summary``: nothing inflated, every offset
    checked against the file), so its time and memory do not grow with the log."""
    path = Path(path)
    _check_magic(path)
    try:
        summary = read_summary(path)
    except SummaryError as error:
        raise GranbeamError(f"{error}: try 'granbeam mcap salvage'") from None
    stats = summary.statistics
    if stats is None:
        raise GranbeamError(f"{path}: no statistics in the summary: try 'granbeam mcap salvage'")
    channels = {}
    for cid, channel in summary.channels.items():
        channels[channel.topic] = {"messages": stats.channel_message_counts.get(cid, 0),
                                   "schema": summary.schemas[channel.schema_id].name
                                   if channel.schema_id in summary.schemas else "",
                                   **dict(channel.metadata)}
    metadata = {record.name: dict(record.metadata) for record in summary.metadata}
    attachments = [a.name for a in summary.attachment_indexes]
    recorded = {}
    for key, value in metadata.get("summary", {}).items():
        try:
            recorded[key] = json.loads(value)
        except ValueError:
            recorded[key] = value
    return {"file": str(path), "messages": stats.message_count, "chunks": stats.chunk_count,
            "start_s": stats.message_start_time / 1e9, "end_s": stats.message_end_time / 1e9,
            "channels": channels, "metadata": sorted(metadata), "attachments": attachments,
            "recorder": recorded}
