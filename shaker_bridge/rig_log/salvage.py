"""Salvage: every intact message of a cut or damaged MCAP file into a new, finished file.

The input is only read. The output is written to a temporary file beside it and
renamed at the end, so a failure leaves no partial output; an output that is
the input (same path, hard link or symbolic link: same device and inode) is
refused. Schemas and channels come from the summary when the footer survived
and from every chunk (version 2 repeats them in each chunk), so any intact
chunk is recovered whatever else is damaged. Input that is not MCAP, is empty
or yields nothing is refused (``NotMcapError``, exit 2 in the CLI).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.output_files import same_file, temporary_path

from .mcap_file import McapWriter, NotMcapError, Scanner
from .schemas import PROFILE_NAME


@dataclass(frozen=True)
class SalvageResult:
    """``messages`` copied from ``chunks`` intact chunks; ``bad_chunks`` and ``bad_records``
    skipped, ``skipped_bytes`` passed over while resynchronising, ``orphans`` messages
    whose channel was defined nowhere intact, ``stopped_by`` why the walk ended."""

    messages: int
    chunks: int
    bad_chunks: int
    channels: int
    metadata: int
    attachments: int
    stopped_by: str
    bad_records: int = 0
    skipped_bytes: int = 0
    resyncs: int = 0
    orphans: int = 0
    definitions_from_summary: bool = False

    def as_dict(self) -> dict:
        return dict(self.__dict__)

    @property
    def lost_something(self) -> bool:
        return bool(self.bad_chunks or self.bad_records or self.skipped_bytes or self.orphans)


def salvage(source: str | Path, target: str | Path) -> SalvageResult:
    """Copy every intact record of ``source`` into a finished MCAP file ``target``."""
    source, target = Path(source), Path(target)
    if not source.is_file():
        raise ParameterError("IN", str(source), "an existing MCAP file")
    if source.resolve() == target.resolve() or same_file(source, target):
        raise ParameterError("OUT", str(target), f"a file other than IN ({source}: same file)")
    if target.is_dir():
        raise ParameterError("OUT", str(target), "a file path, not a directory")
    scanner = Scanner(source)
    with temporary_path(target) as temporary:
        return _copy(scanner, source, temporary)


def _copy(scanner: Scanner, source: Path, temporary: Path) -> SalvageResult:
    messages = orphans = 0
    out = None
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    for message in scanner.messages():
        if out is None:
            profile = scanner.report.profile or PROFILE_NAME
            out = McapWriter(temporary, profile, "granbeam mcap salvage", replace=True).open()
            out.release()  # chunks go to the file as they fill: the output is never held whole
        channel = scanner.channels.get(message.channel_id)
        if channel is None:
            orphans += 1
            continue
        cid = channel_ids.get(channel.id)
        if cid is None:
            sid = 0
            schema = scanner.schemas.get(channel.schema_id)
            if schema is not None:
                sid = schema_ids.get(schema.id) or out.register_schema(schema.name, schema.encoding, schema.data)
                schema_ids[schema.id] = sid
            cid = channel_ids[channel.id] = out.register_channel(
                channel.topic, channel.message_encoding, sid, dict(channel.metadata),
                lane="preview" if "/preview/" in channel.topic else "data")
        out.add_message(cid, message.log_time, bytes(message.data), message.publish_time, message.sequence)
        messages += 1
    report = scanner.report
    if messages == 0 and not scanner.metadata:
        if out is not None:
            out.close()
        raise NotMcapError(f"{source}: nothing to salvage ({report.chunks} intact chunks, {report.bad_chunks} "
                           f"damaged, stopped by {report.stopped_by})")
    if out is None:
        out = McapWriter(temporary, report.profile or PROFILE_NAME, "granbeam mcap salvage", replace=True).open()
        out.release()
    for record in scanner.metadata:
        out.add_metadata(record.name, dict(record.metadata))
    for attachment in scanner.attachments:
        out.add_attachment(attachment.create_time, attachment.log_time, attachment.name, attachment.media_type,
                           bytes(attachment.data))
    out.add_metadata("salvage", {"source": str(source), "stopped_by": report.stopped_by,
                                 "messages": str(messages), "bad_chunks": str(report.bad_chunks),
                                 "bad_records": str(report.bad_records),
                                 "skipped_bytes": str(report.skipped_bytes)})
    out.finish()
    out.close()
    return SalvageResult(messages=messages, chunks=report.chunks, bad_chunks=report.bad_chunks,
                         channels=len(channel_ids), metadata=len(scanner.metadata),
                         attachments=len(scanner.attachments), stopped_by=report.stopped_by,
                         bad_records=report.bad_records, skipped_bytes=report.skipped_bytes,
                         resyncs=report.resyncs, orphans=orphans, definitions_from_summary=report.summary_read)
