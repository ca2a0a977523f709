"""Plain data carried between the driver, the synchronizer, sources and plugins.

Conventions (DESIGN §3): SI units, quaternions scalar-first ``(w, x, y, z)``,
timestamps as ``int`` nanoseconds. Each sample keeps both the device time it
was stamped with and the host time it was received.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

NUM_IMUS = 16
"""IMUs on one glove; IMU ``k`` is mounted on MANO link ``k`` (0 = dorsum)."""


class HandSide(str, enum.Enum):
    """Which hand a glove, profile or model belongs to."""

    RIGHT = "right"
    LEFT = "left"

    @classmethod
    def parse(cls, value: "str | HandSide") -> "HandSide":
        """Accept ``"right"``/``"left"`` (any case) or a ``HandSide``."""
        if isinstance(value, HandSide):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            raise ValueError(f"hand must be 'right' or 'left', got {value!r}") from None


class ImuStatus(enum.IntFlag):
    """Per-sample status bits."""

    OK = 0
    STALE = 1
    """No fresh sample for this IMU in the frame; the value is the last one seen."""
    MISSING = 2
    """Never seen, or older than the staleness limit; the value must not be used."""
    INTERPOLATED = 4


@dataclass(slots=True)
class ImuSample:
    """One reading of one HI229.

    Attributes:
        imu: IMU index 0..15 (MANO link it sits on).
        device_time_ns: Device timestamp, ns (HI229 counts ms; scaled here).
        host_time_ns: Host receive time, ns (``time.monotonic_ns`` clock unless stated).
        seq: Sequence number of this sample on its port (monotonic per IMU).
        quat: Orientation of the IMU body (FLU) in its world frame, ``(4,)`` w,x,y,z.
        acc: Specific force in the body frame, ``(3,)``, g.
        gyro: Angular velocity in the body frame, ``(3,)``, deg/s (as the device sends it).
        mag: Magnetic field in the body frame, ``(3,)``, µT.
        status: ``ImuStatus`` bits.
    """

    imu: int
    device_time_ns: int
    host_time_ns: int
    seq: int
    quat: np.ndarray
    acc: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mag: np.ndarray = field(default_factory=lambda: np.zeros(3))
    status: int = ImuStatus.OK


@dataclass(slots=True)
class GloveFrame:
    """Sixteen IMU samples grouped to one instant by the synchronizer.

    Attributes:
        frame_time_ns: Time the frame stands for, ns, on the host clock.
        samples: ``NUM_IMUS`` entries, index ``k`` = IMU ``k``; ``None`` for an IMU never seen.
        fresh: ``(16,)`` bool, True where the sample arrived for this frame.
        age_ns: ``(16,)`` int64, frame time minus the sample's host time (0 for fresh;
            ``-1`` for never seen).
        hand: Which hand the glove is on.
        glove_id: Glove identifier from config.
        seq: Frame counter of the synchronizer.
        clock_offset_ns: Estimated device→host clock offset (host = device + offset), 0 if unknown.
    """

    frame_time_ns: int
    samples: list[ImuSample | None]
    fresh: np.ndarray
    age_ns: np.ndarray
    hand: HandSide = HandSide.RIGHT
    glove_id: str = "glove"
    seq: int = 0
    clock_offset_ns: int = 0

    @property
    def stale(self) -> np.ndarray:
        """``(16,)`` bool, True where the IMU had no fresh sample."""
        return ~self.fresh

    def quaternions(self) -> np.ndarray:
        """``(16, 4)`` w,x,y,z of every IMU; NaN rows where an IMU was never seen."""
        out = np.full((NUM_IMUS, 4), np.nan)
        for k, s in enumerate(self.samples):
            if s is not None:
                out[k] = s.quat
        return out


@dataclass(slots=True)
class ImuHealth:
    """Running health of one IMU stream.

    Attributes:
        imu: IMU index.
        port: Port it is read from ("" when not from a port).
        rate_hz: Sample rate over the recent window, Hz.
        frames: Samples decoded.
        crc_errors: Frames dropped for a bad CRC.
        bytes_skipped: Bytes discarded while resynchronising.
        gaps: Missing device sequence steps (lost samples) detected.
        last_seen_ns: Host time of the last sample, ns (0 = never).
        connected: Whether the port is open.
        reconnects: How often the port was reopened.
        last_error: Last I/O error message, "" if none.
    """

    imu: int
    port: str = ""
    rate_hz: float = 0.0
    frames: int = 0
    crc_errors: int = 0
    bytes_skipped: int = 0
    gaps: int = 0
    last_seen_ns: int = 0
    connected: bool = False
    reconnects: int = 0
    last_error: str = ""


@dataclass(slots=True)
class RigidBodyPose:
    """One timestamped pose of a tracked rigid body (a dorsal tracker).

    Attributes:
        body: Rigid-body name or id as the tracker reports it.
        tracker_time_ns: Time on the tracker's clock, ns.
        host_time_ns: Host receive time, ns.
        world_p_body: Position of the body in the tracker world, ``(3,)``, m.
        world_q_body: Orientation of the body in the tracker world, ``(4,)`` w,x,y,z.
        valid: False when the tracker lost the body (position/orientation not usable).
    """

    body: str
    tracker_time_ns: int
    host_time_ns: int
    world_p_body: np.ndarray
    world_q_body: np.ndarray
    valid: bool = True


@dataclass(slots=True)
class TrackerHealth:
    """Running health of one tracker connection.

    Attributes:
        tracker: Tracker name and address, e.g. ``"natnet://127.0.0.1:1510"``.
        connected: Whether the tracker is receiving.
        rate_hz: Pose-frame rate over the recent window, Hz.
        frames: Tracker frames received.
        poses: Rigid-body poses delivered.
        invalid: Poses delivered with ``valid=False`` (body lost).
        dropouts: Tracker frames missing from the frame-number sequence.
        duplicates: Frames skipped because the tracker repeated a frame number.
        bad_packets: Packets that failed validation (counted and skipped).
        latency_ms: Mean host receive time minus tracker time over the recent window, ms
            (meaningful only when the two clocks share an epoch; 0 when unknown).
        last_seen_ns: Host time of the last pose, ns (0 = never).
        last_error: Last validation or I/O error, "" if none.
    """

    tracker: str
    connected: bool = False
    rate_hz: float = 0.0
    frames: int = 0
    poses: int = 0
    invalid: int = 0
    dropouts: int = 0
    duplicates: int = 0
    bad_packets: int = 0
    latency_ms: float = 0.0
    last_seen_ns: int = 0
    last_error: str = ""
