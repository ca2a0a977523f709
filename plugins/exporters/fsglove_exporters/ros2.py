"""ROS 2 MCAP exporter: CDR-encoded ROS 2 messages, REP-103 axes.

The file has the MCAP ``ros2`` profile: ``ros2msg`` schemas (the message definitions
with their dependencies) and ``cdr`` messages, so ``ros2 bag play``, Foxglove and
``rosbags`` read it. The three fixed message types are CDR-encoded here with
``struct`` (``mcap-ros2-support``'s generic encoder takes ~0.4 ms a message; the
tests check the bytes against it and read the file back with ``rosbags``).

Topics (``<hand>`` is ``right`` or ``left``):

=================================  ===========================  ============================================
topic                              type                         content
=================================  ===========================  ============================================
``/tf``                            ``tf2_msgs/msg/TFMessage``   ``world`` → ``<hand>_wrist`` → joints → tips
``/glove/<hand>/imu<k>``           ``sensor_msgs/msg/Imu``      each fresh IMU sample (k = 0..15)
``/robot/<hand>/joint_states``     ``sensor_msgs/msg/JointState``  retargeted robot joints (option ``robot``)
=================================  ===========================  ============================================

Axes (REP-103: x forward, y left, z up): the model frame (right hand: fingers −x,
back of the hand +y, thumb +z) is turned by ``ROS_R_MODEL`` so the flat right hand
lies fingers +x, back of the hand +z, thumb +y (palm down, pointing forward). Every
TF frame is turned alike (``R' = M R Mᵀ``, ``p' = M p``): at rest all frames are
aligned with ``world``. IMU messages stay in each IMU's own frames, which the HI229
already gives as REP-103 (body FLU in an ENU-type world): orientation as measured,
angular velocity rad/s (the device's deg/s converted), linear acceleration m/s²
(its g converted); covariances all zero ("unknown"). Times: ``header.stamp`` and the log
time are the frames' host times (the SDK's monotonic clock), ns.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Mapping
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import GloveFrame, HandSide, ImuStatus
from fsglove_sdk.hand.model_data import FINGERS, JOINT_PARENTS
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.plugin_api import GROUP_RETARGETERS, Exporter
from fsglove_sdk.rotations import axis_angle_to_quat

from fsglove_exporters.hand_scene import WORLD_FRAME, joint_frame_id
from fsglove_exporters.models import HandModels
from fsglove_exporters.skeleton import TIP_PARENTS

ROS_R_MODEL = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
"""REP-103 world from the model frame: fingers (−x) → +x, thumb (+z) → +y, back of the hand (+y) → +z."""

STANDARD_GRAVITY = 9.80665
"""m/s² per g."""

_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_SEP = "=" * 80 + "\n"


def _msgdef(main: str, *deps: tuple[str, str]) -> str:
    return main + "".join(f"{_SEP}MSG: {name}\n{text}" for name, text in deps)


_VEC3 = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n")
_QUAT = ("geometry_msgs/Quaternion", "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n")
_STD_HEADER = ("std_msgs/Header", _HEADER)
_BUILTIN_TIME = ("builtin_interfaces/Time", _TIME)

TF_MESSAGE = _msgdef(
    "geometry_msgs/TransformStamped[] transforms\n",
    ("geometry_msgs/TransformStamped", "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"),
    _STD_HEADER, _BUILTIN_TIME,
    ("geometry_msgs/Transform", "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"),
    _VEC3, _QUAT,
)  # fmt: skip
IMU_MESSAGE = _msgdef(
    "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
    "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
    "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n",
    _STD_HEADER, _BUILTIN_TIME, _QUAT, _VEC3,
)  # fmt: skip
JOINT_STATE_MESSAGE = _msgdef(
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
    _STD_HEADER, _BUILTIN_TIME,
)  # fmt: skip
"""ROS 2 message definitions (Humble/Jazzy) with their dependencies, as MCAP ``ros2msg`` schemas."""

MESSAGE_DEFINITIONS = {
    "tf2_msgs/msg/TFMessage": TF_MESSAGE,
    "sensor_msgs/msg/Imu": IMU_MESSAGE,
    "sensor_msgs/msg/JointState": JOINT_STATE_MESSAGE,
}

CDR_HEADER = b"\x00\x01\x00\x00"
"""CDR little endian encapsulation, as ROS 2's rmw writes it."""


class CdrWriter:
    """Plain CDR (XCDR1, little endian) of the few field kinds these messages need; offsets align from the body start."""

    def __init__(self) -> None:
        self.buf = bytearray(CDR_HEADER)

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b"\x00" * pad

    def uint32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def stamp(self, ns: int) -> None:
        ns = max(int(ns), 0)
        self._align(4)
        self.buf += struct.pack("<iI", ns // 1_000_000_000, ns % 1_000_000_000)

    def string(self, text: str) -> None:
        data = text.encode()
        self.uint32(len(data) + 1)
        self.buf += data + b"\x00"

    def float64s(self, values: bytes) -> None:
        """Already packed ``<d`` values (fixed arrays and nested float64 structs)."""
        self._align(8)
        self.buf += values

    def float64_seq(self, values: np.ndarray) -> None:
        self.uint32(len(values))
        if len(values):
            self.float64s(np.asarray(values, dtype="<f8").tobytes())


def hand_tf_poses(frame: HandFrame, parent_p_joint: np.ndarray, distal_p_tip: np.ndarray) -> tuple[list[tuple[str, str]], np.ndarray, np.ndarray]:
    """Every TF edge of a hand frame in REP-103 axes.

    Returns:
        ``[(parent, child)]`` (21), ``(21, 3)`` parent_p_child m, ``(21, 4)`` parent_q_child x,y,z,w.
    """
    M = ROS_R_MODEL
    hand = frame.hand
    q = np.empty((21, 4))  # w, x, y, z
    q[:16] = axis_angle_to_quat(np.asarray(frame.pose, dtype=float))
    q[0] = frame.world_q_wrist
    q[16:] = (1.0, 0.0, 0.0, 0.0)
    p = np.empty((21, 3))
    p[0] = frame.world_p_wrist
    p[1:16] = parent_p_joint[1:]
    p[16:] = distal_p_tip
    # R' = M R Mᵀ for a proper rotation M keeps w and turns the vector part: q' = (w, M v).
    xyzw = np.concatenate([q[:, 1:] @ M.T, q[:, :1]], axis=1)
    names = [(WORLD_FRAME, joint_frame_id(hand, 0))]
    names += [(joint_frame_id(hand, int(JOINT_PARENTS[j])), joint_frame_id(hand, j)) for j in range(1, 16)]
    names += [(joint_frame_id(hand, int(TIP_PARENTS[f])), f"{hand.value}_{finger}_tip") for f, finger in enumerate(FINGERS)]
    return names, p @ M.T, xyzw


def encode_tf(time_ns: int, names: list[tuple[str, str]], p: np.ndarray, xyzw: np.ndarray) -> bytes:
    """``tf2_msgs/msg/TFMessage`` CDR bytes, every transform stamped ``time_ns``."""
    w = CdrWriter()
    w.uint32(len(names))
    values = np.concatenate([p, xyzw], axis=1).astype("<f8")
    for (parent, child), row in zip(names, values):
        w.stamp(time_ns)
        w.string(parent)
        w.string(child)
        w.float64s(row.tobytes())
    return bytes(w.buf)


_IMU_STAMP = struct.Struct("<iI")
_IMU_BODY = struct.Struct("<4d72x3d72x3d72x")
"""Orientation x,y,z,w, then angular velocity and linear acceleration, each followed by its zero covariance."""


@functools.lru_cache(maxsize=256)
def _imu_frame_id(frame_id: str) -> bytes:
    """The header's ``frame_id`` string after the stamp, padded so the float64 body is 8-aligned."""
    w = CdrWriter()
    w.stamp(0)
    w.string(frame_id)
    w._align(8)
    return bytes(w.buf[len(CDR_HEADER) + _IMU_STAMP.size :])


def encode_imu(time_ns: int, frame_id: str, q_wxyz: np.ndarray, gyro_rad_s: np.ndarray, acc_m_s2: np.ndarray) -> bytes:
    """``sensor_msgs/msg/Imu`` CDR bytes (covariances zero: unknown).

    Packed in one go (16 of these go out per glove frame): the layout is ``CdrWriter``'s, and
    a test compares the bytes with mcap-ros2-support's encoder.
    """
    ns = max(int(time_ns), 0)
    qw, qx, qy, qz = np.asarray(q_wxyz, dtype=float).tolist()
    values = np.asarray(gyro_rad_s, dtype=float).tolist() + np.asarray(acc_m_s2, dtype=float).tolist()
    return b"".join((CDR_HEADER, _IMU_STAMP.pack(ns // 1_000_000_000, ns % 1_000_000_000), _imu_frame_id(frame_id),
                     _IMU_BODY.pack(qx, qy, qz, qw, *values)))  # fmt: skip


def encode_joint_state(time_ns: int, names: list[str], positions: np.ndarray) -> bytes:
    """``sensor_msgs/msg/JointState`` CDR bytes (no velocity or effort)."""
    w = CdrWriter()
    w.stamp(time_ns)
    w.string("")
    w.uint32(len(names))
    for n in names:
        w.string(n)
    w.float64_seq(np.asarray(positions, dtype=float))
    w.uint32(0)
    w.uint32(0)
    return bytes(w.buf)


class Ros2Exporter(Exporter):
    """Writes hand frames (TF), glove frames (IMU) and retargeted joints as a ROS 2 MCAP.

    Options:
        robot: Also retarget each hand frame onto this robot (``leap_right`` ...) with the ``mink``
            retargeter plugin and write its ``sensor_msgs/JointState``.
        chunk_size: MCAP chunk size, bytes (default 1 MiB).
        model, mano_dir: Hand model choice (see ``HandModels``).
    """

    name = "ros2"
    description = "ROS 2 MCAP (CDR): tf2_msgs/TFMessage hand frames, sensor_msgs/Imu per IMU, sensor_msgs/JointState robot joints; REP-103"
    file_suffix = ".mcap"
    raw = True

    def __init__(self, path: str, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(str(path), options)
        from mcap.writer import CompressionType, Writer

        from fsglove_exporters import __version__

        self._models = HandModels(self.options)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=int(self.options.get("chunk_size", 1 << 20)), compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=f"fsglove-exporters {__version__}")
        self._schemas = {name: self._writer.register_schema(name, "ros2msg", text.encode()) for name, text in MESSAGE_DEFINITIONS.items()}
        self._channels: dict[str, int] = {}
        self._robot_name = self.options.get("robot")
        self._retargeters: dict[HandSide, Any] = {}
        self._sequence: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        """Messages written per topic."""
        self._closed = False

    def _write(self, topic: str, schema: str, time_ns: int, data: bytes) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = self._writer.register_channel(topic, "cdr", self._schemas[schema])
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        t = max(int(time_ns), 0)
        self._writer.add_message(channel, log_time=t, data=data, publish_time=t, sequence=seq)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _retargeter(self, frame: HandFrame) -> Any:
        r = self._retargeters.get(frame.hand)
        if r is None:
            from fsglove_sdk.registry import load

            r = self._retargeters[frame.hand] = load(GROUP_RETARGETERS, "mink")(str(self._robot_name), model=self._models.model(frame.hand))
        return r

    def write(self, frame: Any) -> None:
        """Append a ``HandFrame`` (TF, robot joints) or a ``GloveFrame`` (IMU samples)."""
        if self._closed:
            raise ValueError(f"{self.path}: exporter is closed")
        if isinstance(frame, HandFrame):
            self._write_hand(frame)
        elif isinstance(frame, GloveFrame):
            self._write_glove(frame)
        else:
            raise TypeError(f"Ros2Exporter.write: expected HandFrame or GloveFrame, got {type(frame).__name__}")

    def _write_hand(self, frame: HandFrame) -> None:
        skel = self._models.skeleton(frame)
        t = frame.frame_time_ns
        self._write("/tf", "tf2_msgs/msg/TFMessage", t, encode_tf(t, *hand_tf_poses(frame, skel.parent_p_joint, skel.distal_p_tip)))
        if self._robot_name:
            result = self._retargeter(frame).step(frame)
            self._write(f"/robot/{frame.hand.value}/joint_states", "sensor_msgs/msg/JointState", t,
                        encode_joint_state(t, list(result.joint_names), result.positions))  # fmt: skip

    def _write_glove(self, frame: GloveFrame) -> None:
        side = HandSide.parse(frame.hand).value
        fresh = frame.fresh.tolist()
        for k, s in enumerate(frame.samples):
            if s is None or not fresh[k] or s.status & ImuStatus.MISSING:
                continue
            gyro = [math.radians(v) for v in s.gyro.tolist()]
            acc = [v * STANDARD_GRAVITY for v in s.acc.tolist()]
            self._write(f"/glove/{side}/imu{k}", "sensor_msgs/msg/Imu", s.host_time_ns, encode_imu(s.host_time_ns, f"{side}_imu{k}", s.quat, gyro, acc))

    def flush(self) -> None:
        """Push what was written to the OS (the open chunk stays open)."""
        if not self._closed:
            self._file.flush()

    def close(self) -> None:
        """Write the summary and close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()
