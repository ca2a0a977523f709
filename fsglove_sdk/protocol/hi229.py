"""HI229 (HiPNUC) binary protocol: incremental decoder and frame encoders (DESIGN §4).

Frame: ``0x5A 0xA5``, payload length u16 LE, CRC u16 LE, payload (1..506 bytes).
The CRC is CRC-16/XMODEM (``binascii.crc_hqx(data, 0)``) over the sync bytes, the
length and the payload. The payload is a sequence of items, each starting with a
tag byte:

=====  =======  ==========================================================
tag    bytes    content
=====  =======  ==========================================================
0x90   2        id u8
0xA0   7        acc 3×i16 / 1000 → g
0xB0   7        gyro 3×i16 / 10 → deg/s
0xC0   7        mag 3×i16 / 10 → µT
0xD0   7        euler 3×i16: roll, pitch / 100, yaw / 10 → deg
0xD1   17       quaternion 4×f32 (w, x, y, z)
0xF0   5        pressure f32
0x91   76       IMUSOL: +1 id u8, +2 reserved u16, +4 pressure f32,
                +8 timestamp u32 (ms), +12 acc 3×f32 (g), +24 gyro 3×f32
                (deg/s), +36 mag 3×f32 (µT), +48 euler 3×f32 (deg: roll,
                pitch, yaw), +60 quaternion 4×f32 (w, x, y, z)
0x62   8+76·N   GWSOL (wireless gateway): +1 gateway id u8, +2 node count
                N u8, +3..7 reserved, then N IMUSOL blocks (each a complete
                0x91 item, tag included)
=====  =======  ==========================================================

Each 0x91 item, and each IMUSOL block of a 0x62 item, decodes to one
:class:`Hi229Record`. A run of consecutive short items (0x90..0xF0) decodes to one
record holding the fields it carried. An unknown tag ends the payload; an item
cut short by the end of the payload is dropped. Both are counted.

Only the standard library and numpy are imported: this runs on the glove's SBC.
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fsglove_sdk.rotations import quat_to_euler_xyz

__all__ = [
    "GWSOL_HEADER_SIZE",
    "HEADER_SIZE",
    "IMUSOL_DTYPE",
    "IMUSOL_FRAME_SIZE",
    "IMUSOL_SIZE",
    "IMUSOL_TIME_QUAT",
    "MAX_GWSOL_NODES",
    "MAX_PAYLOAD",
    "SYNC",
    "TAG_ACC",
    "TAG_EULER",
    "TAG_GWSOL",
    "TAG_GYRO",
    "TAG_ID",
    "TAG_IMUSOL",
    "TAG_MAG",
    "TAG_PRESSURE",
    "TAG_QUAT",
    "Hi229Decoder",
    "Hi229Record",
    "encode_frame",
    "encode_gwsol",
    "encode_imusol",
    "encode_items",
]

SYNC = b"\x5a\xa5"
HEADER_SIZE = 6
MAX_PAYLOAD = 506
IMUSOL_SIZE = 76
IMUSOL_FRAME_SIZE = HEADER_SIZE + IMUSOL_SIZE
GWSOL_HEADER_SIZE = 8
MAX_GWSOL_NODES = (MAX_PAYLOAD - GWSOL_HEADER_SIZE) // IMUSOL_SIZE

TAG_ID = 0x90
TAG_ACC = 0xA0
TAG_GYRO = 0xB0
TAG_MAG = 0xC0
TAG_EULER = 0xD0
TAG_QUAT = 0xD1
TAG_PRESSURE = 0xF0
TAG_IMUSOL = 0x91
TAG_GWSOL = 0x62

_HEADER = struct.Struct("<HH")
_IMUSOL = struct.Struct("<BBHfI16f")
_GWSOL_HEADER = struct.Struct("<BBB5x")
_I16X3 = struct.Struct("<3h")
_F32X4 = struct.Struct("<4f")
_F32 = struct.Struct("<f")

IMUSOL_TIME_QUAT = struct.Struct("<8xI48x4f")
"""``unpack_from(item)`` of a raw 76-byte IMUSOL item → ``(timestamp_ms, w, x, y, z)``."""

IMUSOL_DTYPE = np.dtype(
    [
        ("tag", "u1"),
        ("id", "u1"),
        ("reserved", "<u2"),
        ("pressure", "<f4"),
        ("timestamp", "<u4"),
        ("data", "<f4", (16,)),
    ]
)
"""One raw IMUSOL item as a numpy record; ``data`` is acc, gyro, mag, euler, quat (float32)."""
assert IMUSOL_DTYPE.itemsize == IMUSOL_SIZE == _IMUSOL.size

_ITEM_SIZE = {TAG_ID: 2, TAG_ACC: 7, TAG_GYRO: 7, TAG_MAG: 7, TAG_EULER: 7, TAG_QUAT: 17, TAG_PRESSURE: 5}
_I16_MAX = 32767
_IMUSOL_TAGS = (TAG_IMUSOL,)
# CRC over the 4 header bytes depends only on the length, so it is computed once per length.
_HEADER_CRC = tuple(binascii.crc_hqx(SYNC + length.to_bytes(2, "little"), 0) for length in range(MAX_PAYLOAD + 1))
_IMUSOL_HEAD = SYNC + IMUSOL_SIZE.to_bytes(2, "little")
_IMUSOL_HEAD_CRC = _HEADER_CRC[IMUSOL_SIZE]
# Below this many IMUSOL items per feed() the per-item path beats numpy's call overhead.
_SCALAR_MAX = 5
# Bounds the temporary index array when one feed() carries megabytes.
_BATCH = 4096


def _arrays_equal(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is b
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def _floats_equal(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return a == b or (a != a and b != b)


@dataclass(slots=True, eq=False)
class Hi229Record:
    """One IMU's data decoded from one frame (a 0x62 gateway frame yields several).

    Fields a frame did not carry are ``None``. Arrays are float64 of the stated shape.
    Records from 0x91/0x62 items share one batch array per ``feed`` call (their fields
    are views into it), so keeping one record keeps that batch alive.

    Values are passed through as received: a CRC-valid frame can carry non-finite
    floats (NaN, inf), and the codec does not judge them; consumers validate.

    Attributes:
        imu_id: Id from 0x91 / 0x90; -1 if the frame had no id.
        timestamp_ms: 0x91 u32 device timestamp, ms; ``None`` when absent.
        quat: ``(4,)`` w, x, y, z.
        acc: ``(3,)`` specific force, body frame (FLU), g.
        gyro: ``(3,)`` angular velocity, body frame, deg/s.
        mag: ``(3,)`` magnetic field, body frame, µT.
        euler: ``(3,)`` roll, pitch, yaw, deg, with ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
        pressure: Barometric pressure, Pa, as sent (f32).
        tags: Item tags this record was decoded from, in payload order.
    """

    imu_id: int
    timestamp_ms: int | None
    quat: np.ndarray | None
    acc: np.ndarray | None
    gyro: np.ndarray | None
    mag: np.ndarray | None
    euler: np.ndarray | None
    pressure: float | None
    tags: tuple[int, ...] = ()

    def __eq__(self, other: object) -> bool:
        """Exact equality; arrays compared element-wise with NaN equal to NaN."""
        if not isinstance(other, Hi229Record):
            return NotImplemented
        if (self.imu_id, self.timestamp_ms, self.tags) != (other.imu_id, other.timestamp_ms, other.tags):
            return False
        if not _floats_equal(self.pressure, other.pressure):
            return False
        return all(
            _arrays_equal(a, b)
            for a, b in (
                (self.quat, other.quat),
                (self.acc, other.acc),
                (self.gyro, other.gyro),
                (self.mag, other.mag),
                (self.euler, other.euler),
            )
        )

    __hash__ = None  # type: ignore[assignment]


class Hi229Decoder:
    """Incremental decoder: feed byte chunks of any size (1 byte .. MBs), get records.

    Never raises on any byte content. Bytes that are not part of a CRC-valid frame are
    discarded and counted in ``bytes_skipped``, so after any input
    ``bytes fed == frame bytes decoded + bytes_skipped + buffered``. A frame whose
    header has arrived waits for the rest of its payload. One decoder per serial port,
    used from one thread.

    Counters (public ints, kept across :meth:`reset`):
        frames: Valid (CRC-checked) frames decoded.
        crc_errors: Frames dropped for a CRC mismatch.
        bytes_skipped: Bytes discarded while resynchronising (garbage, bad frames).
        unknown_tags: Payloads cut short by an unknown tag (or a 0x62 block not
            tagged 0x91); records before it are still returned.
        truncated_items: Payloads that ended in the middle of an item; the partial
            item is dropped, records before it are still returned.
        bad_length: Headers with payload length 0 or > 506.
    """

    __slots__ = ("_buf", "frames", "crc_errors", "bytes_skipped", "unknown_tags", "truncated_items", "bad_length")

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames = 0
        self.crc_errors = 0
        self.bytes_skipped = 0
        self.unknown_tags = 0
        self.truncated_items = 0
        self.bad_length = 0

    @property
    def buffered(self) -> int:
        """Bytes held back, waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop buffered bytes (the port was reopened); counters are kept."""
        self._buf.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Hi229Record]:
        """Append ``data`` to the stream and return the records of every frame it completes, in order."""
        buf = self._buf
        buf += data
        imusol_at, others, off = self._scan(buf)
        if len(imusol_at) > _SCALAR_MAX:
            records = _imusol_records(buf, imusol_at)
        else:
            records = [_imusol_record(buf, at) for at in imusol_at]
        del buf[:off]
        if not others:
            return records
        return _merge(records, others)

    def feed_items(self, data: bytes) -> "list[bytes | Hi229Record]":
        """Like :meth:`feed`, but each IMUSOL comes back as its raw 76-byte item (tag included, ``bytes``).

        The serial reader's path: at 100 Hz a read holds one 82-byte 0x91 frame, and
        its item goes on to the synchronizer and the wire as bytes, never becoming
        numpy arrays. Records of short items (0x90..0xF0) are :class:`Hi229Record`s,
        in stream order with the items.
        """
        buf = self._buf
        if (
            not buf
            and len(data) == IMUSOL_FRAME_SIZE
            and data[:4] == _IMUSOL_HEAD
            and data[6] == TAG_IMUSOL
            and binascii.crc_hqx(data[HEADER_SIZE:], _IMUSOL_HEAD_CRC) == data[4] | data[5] << 8
        ):
            self.frames += 1
            return [data[HEADER_SIZE:]]
        buf += data
        imusol_at, others, off = self._scan(buf)
        items: list[bytes | Hi229Record] = [bytes(buf[at : at + IMUSOL_SIZE]) for at in imusol_at]
        del buf[:off]
        if not others:
            return items
        return _merge(items, others)  # type: ignore[arg-type]

    def _scan(self, buf: bytearray) -> tuple[list[int], list[tuple[int, Hi229Record]], int]:
        """Find the frames in ``buf``: IMUSOL item offsets, short-item records, bytes consumed."""
        n = len(buf)
        imusol_at: list[int] = []
        # (number of IMUSOL records before it, record) for records from short items.
        others: list[tuple[int, Hi229Record]] = []
        crc_hqx = binascii.crc_hqx
        header_crc = _HEADER_CRC
        unpack_header = _HEADER.unpack_from
        find = buf.find
        off = 0
        frames = crc_errors = skipped = bad_length = 0
        while True:
            if n - off < HEADER_SIZE or buf[off] != 0x5A or buf[off + 1] != 0xA5:
                at = find(SYNC, off)
                if at < 0:
                    # A trailing 0x5A may be the first half of the next sync.
                    keep = 1 if off < n and buf[n - 1] == 0x5A else 0
                    skipped += n - keep - off
                    off = n - keep
                    break
                skipped += at - off
                off = at
                if n - off < HEADER_SIZE:
                    break
            length, crc = unpack_header(buf, off + 2)
            if length == 0 or length > MAX_PAYLOAD:
                bad_length += 1
                skipped += 1
                off += 1
                continue
            start = off + HEADER_SIZE
            end = start + length
            if end > n:
                break
            if crc_hqx(buf[start:end], header_crc[length]) != crc:
                crc_errors += 1
                # The byte after 0x5A is 0xA5, so no frame can start there either.
                skipped += 2
                off += 2
                continue
            frames += 1
            if length == IMUSOL_SIZE and buf[start] == TAG_IMUSOL:
                imusol_at.append(start)
            else:
                self._parse_payload(buf, start, end, imusol_at, others)
            off = end
        self.frames += frames
        self.crc_errors += crc_errors
        self.bytes_skipped += skipped
        self.bad_length += bad_length
        return imusol_at, others, off

    def _parse_payload(
        self,
        buf: bytearray,
        start: int,
        end: int,
        imusol_at: list[int],
        others: list[tuple[int, Hi229Record]],
    ) -> None:
        """Split one CRC-valid payload ``buf[start:end]`` into IMUSOL offsets and short-item records."""
        fields: dict[int, object] = {}
        tags: list[int] = []
        p = start
        while p < end:
            tag = buf[p]
            if tag == TAG_IMUSOL or tag == TAG_GWSOL:
                if tag == TAG_IMUSOL:
                    blocks = [p]
                    size = IMUSOL_SIZE
                elif p + GWSOL_HEADER_SIZE <= end:
                    first = p + GWSOL_HEADER_SIZE
                    blocks = list(range(first, first + IMUSOL_SIZE * buf[p + 2], IMUSOL_SIZE))
                    size = GWSOL_HEADER_SIZE + IMUSOL_SIZE * len(blocks)
                else:
                    blocks, size = [], GWSOL_HEADER_SIZE
                if p + size > end:
                    self.truncated_items += 1
                    break
                if tags:
                    others.append((len(imusol_at), _short_record(fields, tags)))
                    fields, tags = {}, []
                for block in blocks:
                    if buf[block] != TAG_IMUSOL:
                        self.unknown_tags += 1
                        return
                    imusol_at.append(block)
                p += size
                continue
            size = _ITEM_SIZE.get(tag)
            if size is None:
                self.unknown_tags += 1
                break
            if p + size > end:
                self.truncated_items += 1
                break
            fields[tag] = _decode_short(tag, buf, p + 1)
            tags.append(tag)
            p += size
        if tags:
            others.append((len(imusol_at), _short_record(fields, tags)))


def _decode_short(tag: int, buf: bytearray, at: int) -> object:
    """Value of the short item with ``tag`` whose body starts at ``buf[at]``."""
    if tag == TAG_ID:
        return buf[at]
    if tag == TAG_ACC:
        return np.array(_I16X3.unpack_from(buf, at), dtype=np.float64) / 1000.0
    if tag == TAG_GYRO or tag == TAG_MAG:
        return np.array(_I16X3.unpack_from(buf, at), dtype=np.float64) / 10.0
    if tag == TAG_EULER:
        return np.array(_I16X3.unpack_from(buf, at), dtype=np.float64) / (100.0, 100.0, 10.0)
    if tag == TAG_QUAT:
        return np.array(_F32X4.unpack_from(buf, at), dtype=np.float64)
    return _F32.unpack_from(buf, at)[0]


def _short_record(fields: Mapping[int, object], tags: Sequence[int]) -> Hi229Record:
    return Hi229Record(
        imu_id=fields.get(TAG_ID, -1),  # type: ignore[arg-type]
        timestamp_ms=None,
        quat=fields.get(TAG_QUAT),  # type: ignore[arg-type]
        acc=fields.get(TAG_ACC),  # type: ignore[arg-type]
        gyro=fields.get(TAG_GYRO),  # type: ignore[arg-type]
        mag=fields.get(TAG_MAG),  # type: ignore[arg-type]
        euler=fields.get(TAG_EULER),  # type: ignore[arg-type]
        pressure=fields.get(TAG_PRESSURE),  # type: ignore[arg-type]
        tags=tuple(tags),
    )


def _imusol_record(buf: bytearray, at: int) -> Hi229Record:
    """Record of the 76-byte IMUSOL item at byte offset ``at`` of ``buf``."""
    item = _IMUSOL.unpack_from(buf, at)
    data = np.array(item[5:], dtype=np.float64)
    return Hi229Record(item[1], item[4], data[12:16], data[0:3], data[3:6], data[6:9], data[9:12], item[3], _IMUSOL_TAGS)


def _imusol_records(buf: bytearray, imusol_at: list[int]) -> list[Hi229Record]:
    """Records of the 76-byte IMUSOL items at byte offsets ``imusol_at`` of ``buf``, vectorised."""
    # ``raw`` exports ``buf``; it must be gone before the caller resizes ``buf``.
    raw = np.frombuffer(buf, dtype=np.uint8)
    span = np.arange(IMUSOL_SIZE)
    records: list[Hi229Record] = []
    for lo in range(0, len(imusol_at), _BATCH):
        starts = np.array(imusol_at[lo : lo + _BATCH])
        items = raw[starts[:, None] + span].view(IMUSOL_DTYPE)[:, 0]
        data = items["data"].astype(np.float64)
        count = len(starts)
        records += map(
            Hi229Record,
            items["id"].tolist(),
            items["timestamp"].tolist(),
            data[:, 12:16],
            data[:, 0:3],
            data[:, 3:6],
            data[:, 6:9],
            data[:, 9:12],
            items["pressure"].astype(np.float64).tolist(),
            (_IMUSOL_TAGS,) * count,
        )
    del raw
    return records


def _merge(imusol: list[Hi229Record], others: list[tuple[int, Hi229Record]]) -> list[Hi229Record]:
    """Interleave short-item records into the IMUSOL records at the positions they arrived."""
    out: list[Hi229Record] = []
    taken = 0
    for before, record in others:
        out += imusol[taken:before]
        taken = before
        out.append(record)
    out += imusol[taken:]
    return out


def encode_frame(payload: bytes) -> bytes:
    """A complete frame: ``0x5A 0xA5``, length u16 LE, CRC u16 LE, ``payload`` (1..506 bytes)."""
    if not 0 < len(payload) <= MAX_PAYLOAD:
        raise ValueError(f"HI229 payload must be 1..{MAX_PAYLOAD} bytes, got {len(payload)}")
    head = SYNC + len(payload).to_bytes(2, "little")
    crc = binascii.crc_hqx(payload, binascii.crc_hqx(head, 0))
    return head + crc.to_bytes(2, "little") + payload


def _vector(name: str, value: Iterable[float], size: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {array.shape}")
    return array


def _u8(name: str, value: int) -> int:
    if not 0 <= int(value) <= 0xFF:
        raise ValueError(f"{name} must be 0..255, got {value}")
    return int(value)


def _imusol_item(
    imu_id: int,
    timestamp_ms: int,
    quat: Iterable[float],
    acc: Iterable[float] = (0.0, 0.0, 0.0),
    gyro: Iterable[float] = (0.0, 0.0, 0.0),
    mag: Iterable[float] = (0.0, 0.0, 0.0),
    euler: Iterable[float] | None = None,
    pressure: float = 0.0,
) -> bytes:
    q = _vector("quat", quat, 4)
    if not 0 <= int(timestamp_ms) <= 0xFFFFFFFF:
        raise ValueError(f"timestamp_ms must fit u32 (0..4294967295), got {timestamp_ms}")
    if euler is None:
        e = np.degrees(quat_to_euler_xyz(q))
    else:
        e = _vector("euler", euler, 3)
    values = np.concatenate([_vector("acc", acc, 3), _vector("gyro", gyro, 3), _vector("mag", mag, 3), e, q])
    return _IMUSOL.pack(TAG_IMUSOL, _u8("imu_id", imu_id), 0, float(pressure), int(timestamp_ms), *values.tolist())


def encode_imusol(
    imu_id: int,
    timestamp_ms: int,
    quat: Iterable[float],
    acc: Iterable[float] = (0.0, 0.0, 0.0),
    gyro: Iterable[float] = (0.0, 0.0, 0.0),
    mag: Iterable[float] = (0.0, 0.0, 0.0),
    euler: Iterable[float] | None = None,
    pressure: float = 0.0,
) -> bytes:
    """A complete 82-byte 0x91 frame.

    Args:
        imu_id: 0..255.
        timestamp_ms: Device time, ms, 0..2³²-1.
        quat: ``(4,)`` w, x, y, z, sent as given (not normalised).
        acc: ``(3,)`` g. gyro: ``(3,)`` deg/s. mag: ``(3,)`` µT.
        euler: ``(3,)`` roll, pitch, yaw, deg; computed from ``quat`` when ``None``
            (``R = Rz(yaw) Ry(pitch) Rx(roll)``).
        pressure: Sent as f32.

    Floats are rounded to float32 on the wire.
    """
    return encode_frame(_imusol_item(imu_id, timestamp_ms, quat, acc, gyro, mag, euler, pressure))


def encode_gwsol(gateway_id: int, imusols: Sequence[Mapping[str, object]]) -> bytes:
    """A 0x62 gateway frame carrying one IMUSOL block per dict (keys = :func:`encode_imusol`'s arguments).

    Header: tag 0x62, gateway id u8, node count u8, 5 reserved zero bytes. At most
    ``MAX_GWSOL_NODES`` (6) blocks fit in a 506-byte payload.
    """
    if len(imusols) > MAX_GWSOL_NODES:
        raise ValueError(f"a 0x62 frame carries at most {MAX_GWSOL_NODES} IMUSOL blocks, got {len(imusols)}")
    blocks = [_imusol_item(**node) for node in imusols]  # type: ignore[arg-type]
    header = _GWSOL_HEADER.pack(TAG_GWSOL, _u8("gateway_id", gateway_id), len(blocks))
    return encode_frame(header + b"".join(blocks))


def _i16x3(name: str, value: np.ndarray, scale: np.ndarray | float) -> bytes:
    counts = np.round(_vector(name, value, 3) * scale)
    if not np.all(np.abs(counts) <= _I16_MAX):
        raise ValueError(f"{name} {value.tolist()} does not fit the i16 wire encoding (scale {scale})")
    return _I16X3.pack(*counts.astype(np.int64).tolist())


def encode_items(record: Hi229Record) -> bytes:
    """A frame of the short items 0x90 0xA0 0xB0 0xC0 0xD0 0xD1 0xF0 for the fields present (non-None) in ``record``.

    ``imu_id`` is sent (0x90) when ``>= 0``. ``timestamp_ms`` has no short item and
    is not sent. Values are quantised to each item's resolution (acc 1 mg, gyro
    0.1 deg/s, mag 0.1 µT, roll/pitch 0.01 deg, yaw 0.1 deg, quat/pressure f32).
    """
    parts: list[bytes] = []
    if record.imu_id >= 0:
        parts.append(bytes((TAG_ID, _u8("imu_id", record.imu_id))))
    if record.acc is not None:
        parts.append(bytes((TAG_ACC,)) + _i16x3("acc", record.acc, 1000.0))
    if record.gyro is not None:
        parts.append(bytes((TAG_GYRO,)) + _i16x3("gyro", record.gyro, 10.0))
    if record.mag is not None:
        parts.append(bytes((TAG_MAG,)) + _i16x3("mag", record.mag, 10.0))
    if record.euler is not None:
        parts.append(bytes((TAG_EULER,)) + _i16x3("euler", record.euler, np.array([100.0, 100.0, 10.0])))
    if record.quat is not None:
        parts.append(bytes((TAG_QUAT,)) + _F32X4.pack(*_vector("quat", record.quat, 4).tolist()))
    if record.pressure is not None:
        parts.append(bytes((TAG_PRESSURE,)) + _F32.pack(float(record.pressure)))
    if not parts:
        raise ValueError("record has no fields to encode (imu_id < 0 and every field None)")
    return encode_frame(b"".join(parts))
