"""Read fsglove MCAP recordings back: decoded messages, profiles, and a clear word on damage.

The file is walked record by record. A file that ends inside a record or without
a footer (a writer that was killed) is *truncated*: everything up to the last
complete record is read and ``truncated`` is set, or ``RecordingError`` is raised
with ``strict=True``. A damaged chunk (bad CRC, undecodable data) or a message
that does not decode is skipped and listed in ``damage`` (file offset and
reason), so one bad chunk costs only its own messages; with ``strict=True`` it is
a ``RecordingError`` naming the file and byte offset. A record whose framing is
damaged ends reading there, like a truncation.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from fsglove_sdk.calibration.profile import CalibrationProfile, ProfileError, profile_from_dict
from fsglove_sdk.datamodel import GloveFrame, HandSide, RigidBodyPose

from fsglove_exporters.codec import (
    GLOVE_FRAME_SCHEMA_NAME,
    HAND_POSE_SCHEMA_NAME,
    RIGID_BODY_SCHEMA_NAME,
    MessageError,
    decode_glove_frame,
    decode_hand_frame,
    decode_rigid_body,
    loads,
)
from fsglove_exporters.mcap_writer import PROFILE_METADATA_PREFIX, topic_for

MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER = 0x02
_OP_CHUNK = 0x06
_OP_METADATA = 0x0C
_OP_DATA_END = 0x0F
_RECORD_HEADER = struct.Struct("<BQ")
_DECODERS = {GLOVE_FRAME_SCHEMA_NAME: decode_glove_frame, RIGID_BODY_SCHEMA_NAME: decode_rigid_body,
             HAND_POSE_SCHEMA_NAME: decode_hand_frame}  # fmt: skip


class RecordingError(ValueError):
    """A recording that cannot be read; the message names the file and where it went wrong."""


@dataclass(frozen=True)
class RecordedMessage:
    """One message: ``topic``, ``schema`` name, ``log_time_ns`` and the decoded ``value``.

    ``value`` is a ``GloveFrame``, ``RigidBodyPose`` or ``HandFrame`` for the fsglove
    schemas and the parsed JSON object for the others (Foxglove's).
    """

    topic: str
    schema: str
    log_time_ns: int
    sequence: int
    value: Any


def scan_records(path: str) -> tuple[int, bool]:
    """``(end of the last complete record, has_footer)`` from the record framing alone."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (bad magic at byte 0)")
        pos = len(MAGIC)
        while pos + _RECORD_HEADER.size <= size:
            f.seek(pos)
            opcode, length = _RECORD_HEADER.unpack(f.read(_RECORD_HEADER.size))
            end = pos + _RECORD_HEADER.size + length
            if end > size:
                return pos, False
            if opcode == _OP_FOOTER:
                f.seek(end)
                # A footer without the closing magic after it is a cut file: its summary cannot be trusted.
                return (end, True) if f.read(len(MAGIC) + 1) == MAGIC else (pos, False)
            pos = end
        return pos, False


@dataclass(frozen=True)
class Damage:
    """Something skipped while reading: ``offset`` (file byte of the record) and ``reason``."""

    offset: int
    reason: str


def _parse_record(raw: bytes) -> Any:
    """One framed record (opcode, length, body) → the mcap library's record object (chunks not opened)."""
    import io

    from mcap.stream_reader import StreamReader

    reader = StreamReader(io.BytesIO(raw), skip_magic=True, emit_chunks=True, record_size_limit=None)
    return next(iter(reader.records), None)


class Recording:
    """An fsglove MCAP file opened for reading.

    Attributes:
        path: The file.
        truncated: True when the file ends early (killed writer); what precedes is read.
        complete_bytes: Bytes up to the last complete record.
        strict: Damage and truncation raise ``RecordingError`` instead of being skipped.
        damage / skipped_messages: What the reads so far skipped (properties).
    """

    def __init__(self, path: str | os.PathLike, strict: bool = False) -> None:
        self.path = str(path)
        if not os.path.isfile(self.path):
            raise RecordingError(f"{self.path}: no such recording")
        self.complete_bytes, has_footer = scan_records(self.path)
        self.truncated = not has_footer
        self.strict = strict
        self._damage: dict[int, str] = {}
        if self.truncated and strict:
            raise RecordingError(
                f"{self.path}: truncated: the file ends at byte {os.path.getsize(self.path)} without an MCAP footer "
                f"(last complete record ends at byte {self.complete_bytes}); the writer did not finish"
            )
        self._skipped: dict[str, None] = {}
        self._metadata: dict[str, dict[str, str]] | None = None

    @property
    def damage(self) -> list[Damage]:
        """Damaged records skipped by the reads so far, in file order; empty for an intact file."""
        return [Damage(offset, reason) for offset, reason in sorted(self._damage.items())]

    @property
    def skipped_messages(self) -> list[str]:
        """Messages that did not decode in the reads so far, each with the reason."""
        return list(self._skipped)

    def _damaged(self, offset: int, reason: str) -> None:
        if self.strict:
            raise RecordingError(f"{self.path}: corrupt record at byte {offset}: {reason}")
        self._damage[offset] = reason

    def records(self) -> Iterator[Any]:
        """Every record of the data section (up to Data End), chunks opened and CRCs checked.

        The summary section after it only repeats schemas and channels and indexes the data.

        A damaged chunk or record is skipped and listed in ``damage`` (``RecordingError``
        when ``strict``); a record that cannot be framed or parsed ends the walk there.
        """
        from mcap.stream_reader import breakup_chunk

        with open(self.path, "rb") as f:
            for pos, opcode, length, header in self._framed_records(f):
                raw = header + f.read(length)
                try:
                    record = _parse_record(raw)
                    inner = breakup_chunk(record, validate_crc=True) if opcode == _OP_CHUNK else None
                except Exception as exc:  # any decoding failure of the mcap library is damage in the file
                    self._damaged(pos, f"{type(exc).__name__}: {exc}")
                    if opcode != _OP_CHUNK:
                        break  # the framing itself may be wrong: nothing after it can be trusted
                    continue
                if inner is not None:
                    yield from inner
                elif record is not None:
                    yield record

    def _framed_records(self, f: Any) -> Iterator[tuple[int, int, int, bytes]]:
        """``(offset, opcode, body length, header)`` of each data-section record, in file order, to the data end.

        ``f`` is left at the record's body; the next record is found from the framing alone.
        """
        pos = len(MAGIC)
        while pos + _RECORD_HEADER.size <= self.complete_bytes:
            f.seek(pos)
            header = f.read(_RECORD_HEADER.size)
            opcode, length = _RECORD_HEADER.unpack(header)
            yield pos, opcode, length, header
            if opcode in (_OP_DATA_END, _OP_FOOTER):
                return
            pos += _RECORD_HEADER.size + length

    def messages(self, topics: set[str] | None = None) -> Iterator[RecordedMessage]:
        """Messages in file order, decoded; ``topics`` limits them."""
        from mcap.records import Channel, Message, Schema

        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        for record in self.records():
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
            elif isinstance(record, Message):
                if record.channel_id not in channels:
                    self._skip_message(f"{self.path}: message at {record.log_time} ns on unknown channel {record.channel_id}")
                    continue
                topic, schema = channels[record.channel_id]
                if topics is not None and topic not in topics:
                    continue
                where = f"{self.path}: {topic} message #{record.sequence} at {record.log_time} ns"
                try:
                    obj = loads(record.data, where)
                    decode = _DECODERS.get(schema)
                    value = decode(obj, where) if decode else obj
                except MessageError as exc:
                    self._skip_message(str(exc))
                    continue
                yield RecordedMessage(topic, schema, record.log_time, record.sequence, value)

    def _skip_message(self, reason: str) -> None:
        if self.strict:
            raise RecordingError(reason)
        self._skipped[reason] = None

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name."""
        if self._metadata is None:
            self._metadata = {r.name: dict(r.metadata) for r in self._metadata_records()}
        return self._metadata

    def _metadata_records(self) -> Iterator[Any]:
        """The data section's Metadata records, read from the record framing alone.

        MCAP never puts Metadata inside a chunk, so chunks are stepped over unopened: the
        profiles of a long recording cost a walk of its record headers, not a decompression of
        every message (the message walks open the chunks, check their CRCs and list damage).
        """
        with open(self.path, "rb") as f:
            for pos, opcode, length, header in self._framed_records(f):
                if opcode == _OP_METADATA:
                    raw = header + f.read(length)
                    try:
                        record = _parse_record(raw)
                    except Exception as exc:  # any decoding failure of the mcap library is damage in the file
                        self._damaged(pos, f"{type(exc).__name__}: {exc}")
                        break  # the framing itself may be wrong: nothing after it can be trusted
                    if record is not None:
                        yield record

    def profiles(self) -> dict[HandSide, CalibrationProfile]:
        """Calibration profiles stored in the file, by hand."""
        out = {}
        for name, data in self.metadata().items():
            if not name.startswith(PROFILE_METADATA_PREFIX):
                continue
            where = f"{self.path}: metadata '{name}'"
            try:
                profile = profile_from_dict(json.loads(data.get("profile", "")), where)
            except json.JSONDecodeError as exc:
                raise RecordingError(f"{where}: not valid JSON ({exc.msg})") from None
            except ProfileError as exc:
                raise RecordingError(str(exc)) from None
            out[profile.hand] = profile
        return out

    def glove_frames(self, hand: HandSide | str | None = None) -> Iterator[GloveFrame]:
        """Raw glove frames (one hand, or all in file order).

        One hand's frames are read from its own topic (``/glove/<hand>/imu``): the other hand's
        messages are left undecoded, which halves the decoding of a two-hand recording.
        """
        side = None if hand is None else HandSide.parse(hand)
        topics = None if side is None else {topic_for("imu", side.value)}
        for m in self.messages(topics):
            if isinstance(m.value, GloveFrame) and (side is None or m.value.hand is side):
                yield m.value

    def tracker_poses(self) -> Iterator[RigidBodyPose]:
        """Tracker samples in file order."""
        for m in self.messages():
            if isinstance(m.value, RigidBodyPose):
                yield m.value

    def message_counts(self) -> dict[str, int]:
        """Messages per topic (counted by reading the file)."""
        counts: dict[str, int] = {}
        for m in self.messages():
            counts[m.topic] = counts.get(m.topic, 0) + 1
        return counts

    def glove_frame_count(self, hand: HandSide | str | None = None) -> int | None:
        """Glove frames in the file (of ``hand``, or all) from its summary statistics.

        ``None`` when the file is truncated or its summary is unreadable (``RecordingError`` then when ``strict``).
        """
        if self.truncated:
            return None
        from mcap.reader import make_reader

        with open(self.path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except Exception as exc:  # a footer that points at garbage
                if self.strict:
                    raise RecordingError(f"{self.path}: unreadable summary section: {type(exc).__name__}: {exc}") from None
                return None
        if summary is None or summary.statistics is None:
            return None
        topic = None if hand is None else f"/glove/{HandSide.parse(hand).value}/imu"
        ids = {cid for cid, ch in summary.channels.items() if summary.schemas.get(ch.schema_id) is not None
               and summary.schemas[ch.schema_id].name == GLOVE_FRAME_SCHEMA_NAME
               and (topic is None or ch.topic == topic)}  # fmt: skip
        return sum(n for cid, n in summary.statistics.channel_message_counts.items() if cid in ids)
