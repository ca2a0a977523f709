"""Glove frames and health ↔ ``fsglove.v1`` protobuf messages, with validation of what arrives.

Times on the wire are on the server's clock. ``frame_from_message`` moves them
onto the receiver's clock by adding ``shift_ns`` (receiver = server + shift),
so every host time a client sees is on one clock; device times pass unchanged.

A frame travels in one of two forms: ``imus`` (one ``ImuState`` message per
IMU, what every client understands) or ``packed`` (``PackedImus``: parallel
arrays). ``packed_frame_bytes`` writes the packed form straight from a
``PackedFrame``'s raw IMUSOL items, without building protobuf objects per IMU:
each array is one length-delimited run of float32 / fixed64 / one-byte values
on the wire, which is exactly how protobuf encodes packed repeated fields, so
any protobuf library reads it. ``frame_from_message`` decodes either form.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuHealth, ImuSample, ImuStatus
from fsglove_sdk.sync import PackedFrame
from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2 as pb

QUAT_NORM_TOL = 1e-2
"""Largest ``| |q| - 1 |`` accepted for a quaternion on the wire (float32 device output is ~1e-6)."""

_STATUS_MASK = int(ImuStatus.STALE | ImuStatus.MISSING | ImuStatus.INTERPOLATED)

HAND_TO_PB = {HandSide.RIGHT: pb.HAND_RIGHT, HandSide.LEFT: pb.HAND_LEFT}
PB_TO_HAND = {pb.HAND_RIGHT: HandSide.RIGHT, pb.HAND_LEFT: HandSide.LEFT}


class MessageError(ValueError):
    """A received message that cannot be turned into a frame; the text names the field and the problem."""


def hand_from_pb(value: int, where: str = "hand") -> HandSide:
    """``HandSide`` for a wire ``Hand`` value; ``MessageError`` for unspecified or unknown values."""
    try:
        return PB_TO_HAND[value]
    except KeyError:
        raise MessageError(f"{where}: hand value {value} is not HAND_RIGHT or HAND_LEFT") from None


def frame_to_message(frame: GloveFrame) -> pb.GloveFrame:
    """Wire form of ``frame``; IMUs never seen (``samples[k] is None``) are left out."""
    imus = []
    for k, s in enumerate(frame.samples):
        if s is None:
            continue
        q, a, g, m = s.quat, s.acc, s.gyro, s.mag
        imus.append(
            pb.ImuState(
                imu=k,
                status=int(s.status),
                fresh=bool(frame.fresh[k]),
                age_ns=int(frame.age_ns[k]),
                device_time_ns=s.device_time_ns,
                host_time_ns=s.host_time_ns,
                seq=s.seq,
                quat=pb.Quaternion(w=q[0], x=q[1], y=q[2], z=q[3]),
                acc=pb.Vector3(x=a[0], y=a[1], z=a[2]),
                gyro=pb.Vector3(x=g[0], y=g[1], z=g[2]),
                mag=pb.Vector3(x=m[0], y=m[1], z=m[2]),
            )
        )
    return pb.GloveFrame(
        seq=frame.seq,
        frame_time_ns=frame.frame_time_ns,
        clock_offset_ns=frame.clock_offset_ns,
        imus=imus,
    )


# Field tags (field number << 3 | wire type 2, length-delimited) of PackedImus and GloveFrame.packed.
_T_IMU, _T_STATUS, _T_FRESH, _T_AGE, _T_DEV, _T_HOST, _T_SEQ, _T_QUAT, _T_ACC, _T_GYRO, _T_MAG = (
    bytes(((f << 3) | 2,)) for f in range(1, 12)
)
_T_PACKED = bytes(((5 << 3) | 2,))
_ALL = tuple(range(NUM_IMUS))
_ALL_BYTES = bytes(_ALL)
_I64 = [struct.Struct(f"<{n}q") for n in range(NUM_IMUS + 1)]
_U64 = [struct.Struct(f"<{n}Q") for n in range(NUM_IMUS + 1)]


def _varint(n: int) -> bytes:
    out = bytearray()
    while n > 0x7F:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _prefixes(n: int) -> tuple[bytes, ...]:
    """Tag and length of each PackedImus field for ``n`` IMUs, in field order."""
    sizes = (n, n, n, 8 * n, 8 * n, 8 * n, 8 * n, 16 * n, 12 * n, 12 * n, 12 * n)
    tags = (_T_IMU, _T_STATUS, _T_FRESH, _T_AGE, _T_DEV, _T_HOST, _T_SEQ, _T_QUAT, _T_ACC, _T_GYRO, _T_MAG)
    return tuple(tag + _varint(size) for tag, size in zip(tags, sizes))


_PREFIXES = [_prefixes(n) for n in range(NUM_IMUS + 1)]
# Fresh flags of 8 IMUs (one byte of the fresh mask) as 8 bytes of 0/1.
_FRESH8 = [bytes(b >> j & 1 for j in range(8)) for b in range(256)]
_RAW = {bytes}


def packed_frame_bytes(frame: PackedFrame | GloveFrame) -> bytes:
    """Serialized ``GloveFrame`` message in the packed form; IMUs never seen are left out.

    A ``PackedFrame`` from raw IMUSOL items is written from their bytes (the server's
    path: one pass over the 16 items, no protobuf object per IMU); any other frame is
    converted through its ``ImuSample``s.
    """
    if not isinstance(frame, PackedFrame):
        return _packed_from_glove_frame(frame)
    entries = frame.entries
    bits = frame.fresh
    if None in entries:
        present = [k for k in _ALL if entries[k] is not None]
        imus = bytes(present)
        status = bytes([frame.status[k] for k in present])
        fresh = bytes([bits >> k & 1 for k in present])
        ages = [frame.age_ns[k] for k in present]
        rows = [entries[k] for k in present]
    else:
        imus, status, ages, rows = _ALL_BYTES, frame.status, frame.age_ns, entries
        fresh = _FRESH8[bits & 0xFF] + _FRESH8[bits >> 8]
    n = len(rows)
    head = pb.GloveFrame(seq=frame.seq, frame_time_ns=frame.frame_time_ns, clock_offset_ns=frame.clock_offset_ns)
    if n == 0:
        return head.SerializeToString() + _T_PACKED + b"\x00"
    hosts, devs, seqs, items, _ = zip(*rows)
    if set(map(type, items)) != _RAW:
        return _packed_from_glove_frame(frame.to_glove_frame())
    # The items side by side: columns 12..24 are acc, 24..36 gyro, 36..48 mag, 60..76 quat.
    table = np.frombuffer(b"".join(items), dtype=np.uint8).reshape(n, -1)
    i64 = _I64[n].pack
    p = _PREFIXES[n]
    inner = b"".join(
        (
            p[0], imus,
            p[1], status,
            p[2], fresh,
            p[3], i64(*ages),
            p[4], i64(*devs),
            p[5], i64(*hosts),
            p[6], _U64[n].pack(*seqs),
            p[7], table[:, 60:76].tobytes(),
            p[8], table[:, 12:24].tobytes(),
            p[9], table[:, 24:36].tobytes(),
            p[10], table[:, 36:48].tobytes(),
        )
    )  # fmt: skip
    return head.SerializeToString() + _T_PACKED + _varint(len(inner)) + inner


def _packed_from_glove_frame(frame: GloveFrame) -> bytes:
    present = [k for k, s in enumerate(frame.samples) if s is not None]
    samples = [frame.samples[k] for k in present]
    f32 = np.float32
    packed = pb.PackedImus(
        imu=present,
        status=[int(s.status) for s in samples],
        fresh=[bool(frame.fresh[k]) for k in present],
        age_ns=[int(frame.age_ns[k]) for k in present],
        device_time_ns=[s.device_time_ns for s in samples],
        host_time_ns=[s.host_time_ns for s in samples],
        seq=[s.seq for s in samples],
        quat=np.asarray([s.quat for s in samples], dtype=f32).ravel().tolist(),
        acc=np.asarray([s.acc for s in samples], dtype=f32).ravel().tolist(),
        gyro=np.asarray([s.gyro for s in samples], dtype=f32).ravel().tolist(),
        mag=np.asarray([s.mag for s in samples], dtype=f32).ravel().tolist(),
    )
    msg = pb.GloveFrame(seq=frame.seq, frame_time_ns=frame.frame_time_ns, clock_offset_ns=frame.clock_offset_ns)
    msg.packed.CopyFrom(packed)
    return msg.SerializeToString()


def frame_bytes(frame: PackedFrame | GloveFrame) -> bytes:
    """Serialized ``GloveFrame`` message in the ``imus`` form (what clients that do not ask for packed get)."""
    if isinstance(frame, PackedFrame):
        frame = frame.to_glove_frame()
    return frame_to_message(frame).SerializeToString()


def frame_from_message(
    msg: pb.GloveFrame,
    glove_id: str,
    hand: HandSide,
    shift_ns: int = 0,
) -> GloveFrame:
    """A ``GloveFrame`` from its wire form (either form), host times moved by ``shift_ns`` onto the receiver's clock.

    Raises:
        MessageError: an IMU index outside 0..15 or repeated, a missing, non-finite or
            non-unit quaternion, unknown status bits, non-finite vectors; in the packed
            form also arrays whose lengths disagree, and a frame carrying both forms.
    """
    where = f"frame seq {msg.seq}"
    if msg.HasField("packed"):
        if len(msg.imus):
            raise MessageError(f"{where}: carries both imus and packed")
        return _frame_from_packed(msg, glove_id, hand, shift_ns)
    samples: list[ImuSample | None] = [None] * NUM_IMUS
    fresh = np.zeros(NUM_IMUS, dtype=bool)
    age = np.full(NUM_IMUS, -1, dtype=np.int64)
    for i, st in enumerate(msg.imus):
        at = f"{where}: imus[{i}]"
        k = st.imu
        if k >= NUM_IMUS:
            raise MessageError(f"{at}: IMU index {k} outside 0..{NUM_IMUS - 1}")
        if samples[k] is not None:
            raise MessageError(f"{at}: IMU {k} appears twice")
        if not st.HasField("quat"):
            raise MessageError(f"{at}: IMU {k} has no quaternion")
        quat = np.array((st.quat.w, st.quat.x, st.quat.y, st.quat.z))
        if not np.all(np.isfinite(quat)):
            raise MessageError(f"{at}: IMU {k} quaternion {quat.tolist()} is not finite")
        norm = math.sqrt(float(quat @ quat))
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise MessageError(f"{at}: IMU {k} quaternion norm {norm:.4g} is not 1 (tolerance {QUAT_NORM_TOL})")
        if st.status & ~_STATUS_MASK:
            raise MessageError(f"{at}: IMU {k} status {st.status:#x} has unknown bits")
        vectors = []
        for name in ("acc", "gyro", "mag"):
            v = getattr(st, name)
            arr = np.array((v.x, v.y, v.z))
            if not np.all(np.isfinite(arr)):
                raise MessageError(f"{at}: IMU {k} {name} {arr.tolist()} is not finite")
            vectors.append(arr)
        samples[k] = ImuSample(
            imu=k,
            device_time_ns=st.device_time_ns,
            host_time_ns=st.host_time_ns + shift_ns,
            seq=st.seq,
            quat=quat / norm,
            acc=vectors[0],
            gyro=vectors[1],
            mag=vectors[2],
            status=st.status,
        )
        fresh[k] = st.fresh
        age[k] = st.age_ns
    return _glove_frame(msg, samples, fresh, age, glove_id, hand, shift_ns)


def _frame_from_packed(msg: pb.GloveFrame, glove_id: str, hand: HandSide, shift_ns: int) -> GloveFrame:
    where = f"frame seq {msg.seq}: packed"
    p = msg.packed
    n = len(p.imu)
    for name, per in (("status", 1), ("fresh", 1), ("age_ns", 1), ("device_time_ns", 1), ("host_time_ns", 1),
                      ("seq", 1), ("quat", 4), ("acc", 3), ("gyro", 3), ("mag", 3)):  # fmt: skip
        got = len(getattr(p, name))
        if got != per * n:
            raise MessageError(f"{where}: {name} holds {got} values, expected {per * n} ({per} for each of {n} IMUs)")
    imus = list(p.imu)
    quat = np.array(p.quat, dtype=np.float64).reshape(n, 4)
    vectors = {name: np.array(getattr(p, name), dtype=np.float64).reshape(n, 3) for name in ("acc", "gyro", "mag")}
    status = list(p.status)
    fresh_in = list(p.fresh)
    age_in = list(p.age_ns)
    dev, host_in, seqs = list(p.device_time_ns), list(p.host_time_ns), list(p.seq)
    norms = np.sqrt(np.einsum("ij,ij->i", quat, quat))
    samples: list[ImuSample | None] = [None] * NUM_IMUS
    fresh = np.zeros(NUM_IMUS, dtype=bool)
    age = np.full(NUM_IMUS, -1, dtype=np.int64)
    for i, k in enumerate(imus):
        at = f"{where}[{i}]"
        if k >= NUM_IMUS:
            raise MessageError(f"{at}: IMU index {k} outside 0..{NUM_IMUS - 1}")
        if samples[k] is not None:
            raise MessageError(f"{at}: IMU {k} appears twice")
        q = quat[i]
        if not np.all(np.isfinite(q)):
            raise MessageError(f"{at}: IMU {k} quaternion {q.tolist()} is not finite")
        norm = float(norms[i])
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise MessageError(f"{at}: IMU {k} quaternion norm {norm:.4g} is not 1 (tolerance {QUAT_NORM_TOL})")
        if status[i] & ~_STATUS_MASK:
            raise MessageError(f"{at}: IMU {k} status {status[i]:#x} has unknown bits")
        for name, v in vectors.items():
            if not np.all(np.isfinite(v[i])):
                raise MessageError(f"{at}: IMU {k} {name} {v[i].tolist()} is not finite")
        samples[k] = ImuSample(
            imu=k,
            device_time_ns=dev[i],
            host_time_ns=host_in[i] + shift_ns,
            seq=seqs[i],
            quat=q / norm,
            acc=vectors["acc"][i],
            gyro=vectors["gyro"][i],
            mag=vectors["mag"][i],
            status=status[i],
        )
        fresh[k] = fresh_in[i]
        age[k] = age_in[i]
    return _glove_frame(msg, samples, fresh, age, glove_id, hand, shift_ns)


def health_to_message(h: ImuHealth) -> pb.ImuHealth:
    """Wire form of one IMU's health (``last_seen_ns`` on the server clock)."""
    return pb.ImuHealth(
        imu=h.imu,
        port=h.port,
        rate_hz=h.rate_hz,
        frames=h.frames,
        crc_errors=h.crc_errors,
        bytes_skipped=h.bytes_skipped,
        gaps=h.gaps,
        last_seen_ns=h.last_seen_ns,
        connected=h.connected,
        reconnects=h.reconnects,
        last_error=h.last_error,
    )


def health_from_message(msg: pb.ImuHealth, shift_ns: int = 0) -> ImuHealth:
    """``ImuHealth`` from its wire form, ``last_seen_ns`` moved onto the receiver's clock."""
    if msg.imu >= NUM_IMUS:
        raise MessageError(f"health: IMU index {msg.imu} outside 0..{NUM_IMUS - 1}")
    if not math.isfinite(msg.rate_hz) or msg.rate_hz < 0:
        raise MessageError(f"health: IMU {msg.imu} rate {msg.rate_hz} Hz is not a finite non-negative number")
    return ImuHealth(
        imu=msg.imu,
        port=msg.port,
        rate_hz=msg.rate_hz,
        frames=msg.frames,
        crc_errors=msg.crc_errors,
        bytes_skipped=msg.bytes_skipped,
        gaps=msg.gaps,
        last_seen_ns=msg.last_seen_ns + shift_ns if msg.last_seen_ns else 0,
        connected=msg.connected,
        reconnects=msg.reconnects,
        last_error=msg.last_error,
    )


def encode_batch(frames: list[bytes], header: pb.FrameBatch) -> bytes:
    """Serialized ``FrameBatch``: ``header``'s fields plus already-serialized ``GloveFrame``s.

    Each frame is serialized once on the server and spliced into every client's
    batch (field 1, length-delimited), so the cost per frame does not grow with clients.
    """
    parts = [header.SerializeToString()]
    for f in frames:
        parts.append(b"\x0a")
        parts.append(_varint(len(f)))
        parts.append(f)
    return b"".join(parts)


def _glove_frame(msg: pb.GloveFrame, samples: list, fresh: np.ndarray, age: np.ndarray, glove_id: str,
                 hand: HandSide, shift_ns: int) -> GloveFrame:  # fmt: skip
    """The decoded frame, its times moved onto the local clock by ``shift_ns``."""
    return GloveFrame(
        frame_time_ns=msg.frame_time_ns + shift_ns,
        samples=samples,
        fresh=fresh,
        age_ns=age,
        hand=hand,
        glove_id=glove_id,
        seq=msg.seq,
        clock_offset_ns=msg.clock_offset_ns + shift_ns,
    )
