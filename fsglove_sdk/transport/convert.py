"""Glove frames and health ↔ ``fsglove.v1`` protobuf messages, with validation of what arrives.

Times on the wire are on the server's clock. ``frame_from_message`` moves them
onto the receiver's clock by adding ``shift_ns`` (receiver = server + shift),
so every host time a client sees is on one clock; device times pass unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuHealth, ImuSample, ImuStatus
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


def frame_from_message(
    msg: pb.GloveFrame,
    glove_id: str,
    hand: HandSide,
    shift_ns: int = 0,
) -> GloveFrame:
    """A ``GloveFrame`` from its wire form, host times moved by ``shift_ns`` onto the receiver's clock.

    Raises:
        MessageError: an IMU index outside 0..15 or repeated, a missing, non-finite or
            non-unit quaternion, unknown status bits, non-finite vectors.
    """
    where = f"frame seq {msg.seq}"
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


def _varint(n: int) -> bytes:
    out = bytearray()
    while n > 0x7F:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)
