"""Rewrite a damaged or unfinished MCAP file so seeking readers (``mcap``, Foxglove) open it.

A recorder killed mid-write leaves chunks but no summary and no footer; the
seeking readers refuse such a file and only stream readers get its contents.
``recover`` streams every record that survives (skipping damaged chunks, as
``Recording`` does) into a new file with a fresh summary, chunk indexes and
statistics. Message bytes, times, sequences, channels, schemas, metadata and
attachments are copied unchanged.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from fsglove_exporters.mcap_reader import Damage, Recording


@dataclass
class RecoverReport:
    """What ``recover`` found and wrote."""

    truncated: bool
    """The input had no footer (its writer did not finish)."""
    messages: int = 0
    metadata: int = 0
    attachments: int = 0
    damage: list[Damage] = field(default_factory=list)
    """Damaged records skipped."""
    skipped_messages: int = 0
    """Messages on a channel that was never declared (their channel record was lost)."""


def recover(path: str | os.PathLike, out: str | os.PathLike) -> RecoverReport:
    """Write what ``path`` holds to ``out`` (a different file) as a complete MCAP file.

    Raises:
        RecordingError: ``path`` is not an MCAP file.
    """
    from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    recording = Recording(path)
    report = RecoverReport(truncated=recording.truncated)
    schema_ids: dict[int, int] = {0: 0}
    channel_ids: dict[int, int] = {}
    with open(out, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        started = False
        for record in recording.records():
            if isinstance(record, Header):
                writer.start(profile=record.profile, library=record.library)
                started = True
                continue
            if not started:
                writer.start()
                started = True
            if isinstance(record, Schema):
                if record.id not in schema_ids:
                    schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel):
                if record.id not in channel_ids and record.schema_id in schema_ids:
                    channel_ids[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                                     schema_ids[record.schema_id], dict(record.metadata))  # fmt: skip
            elif isinstance(record, Message):
                cid = channel_ids.get(record.channel_id)
                if cid is None:
                    report.skipped_messages += 1
                    continue
                writer.add_message(cid, log_time=record.log_time, data=record.data, publish_time=record.publish_time,
                                   sequence=record.sequence)  # fmt: skip
                report.messages += 1
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
                report.metadata += 1
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
                report.attachments += 1
        if not started:
            writer.start()
        writer.finish()
    report.damage = recording.damage
    return report
