"""Lossless JSON messages for glove frames, tracker poses and hand frames.

Floats are written with Python's shortest round-trip repr, so a float64 decodes to
the same bits. Decoding validates every field and names the message and field
that is wrong (``MessageError``).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuSample, ImuStatus, RigidBodyPose
from fsglove_sdk.hand_stream import HandFrame

GLOVE_FRAME_SCHEMA_NAME = "fsglove.GloveFrame"
RIGID_BODY_SCHEMA_NAME = "fsglove.RigidBodyPose"
HAND_POSE_SCHEMA_NAME = "fsglove.HandPose"


class MessageError(ValueError):
    """A message that does not decode; the text names where and which field."""


def _num(n: int) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n}


_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
}

_SAMPLE = {
    "type": ["object", "null"],
    "properties": {
        "imu": {"type": "integer"},
        "device_time_ns": {"type": "integer", "description": "device timestamp, ns"},
        "host_time_ns": {"type": "integer", "description": "host receive time, ns"},
        "seq": {"type": "integer"},
        "quat": {**_num(4), "description": "imuworld_q_imu, w,x,y,z"},
        "acc": {**_num(3), "description": "specific force, body frame, g"},
        "gyro": {**_num(3), "description": "angular velocity, body frame, deg/s"},
        "mag": {**_num(3), "description": "magnetic field, body frame, uT"},
        "status": {"type": "integer", "description": "ImuStatus bits: 1 stale, 2 missing, 4 interpolated"},
    },
    "required": ["imu", "device_time_ns", "host_time_ns", "seq", "quat", "acc", "gyro", "mag", "status"],
}

GLOVE_FRAME_SCHEMA: dict[str, Any] = {
    "title": GLOVE_FRAME_SCHEMA_NAME,
    "description": "One synchronized frame of the 16 IMUs of a glove, every field of every sample",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_time_ns": {"type": "integer"},
        "hand": {"type": "string", "enum": ["right", "left"]},
        "glove_id": {"type": "string"},
        "seq": {"type": "integer"},
        "clock_offset_ns": {"type": "integer"},
        "fresh": {"type": "array", "items": {"type": "boolean"}, "minItems": NUM_IMUS, "maxItems": NUM_IMUS},
        "age_ns": {"type": "array", "items": {"type": "integer"}, "minItems": NUM_IMUS, "maxItems": NUM_IMUS},
        "samples": {"type": "array", "items": _SAMPLE, "minItems": NUM_IMUS, "maxItems": NUM_IMUS},
    },
    "required": ["frame_time_ns", "hand", "glove_id", "seq", "clock_offset_ns", "fresh", "age_ns", "samples"],
}

RIGID_BODY_SCHEMA: dict[str, Any] = {
    "title": RIGID_BODY_SCHEMA_NAME,
    "description": "A dorsal tracker's rigid-body pose",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "body": {"type": "string"},
        "tracker_time_ns": {"type": "integer"},
        "host_time_ns": {"type": "integer"},
        "world_p_body": {**_num(3), "description": "m, tracker world"},
        "world_q_body": {**_num(4), "description": "w,x,y,z, tracker world"},
        "valid": {"type": "boolean"},
    },
    "required": ["body", "tracker_time_ns", "host_time_ns", "world_p_body", "world_q_body", "valid"],
}

HAND_POSE_SCHEMA: dict[str, Any] = {
    "title": HAND_POSE_SCHEMA_NAME,
    "description": "Calibrated 48-DoF MANO hand pose (MANO joint order, axis-angle relative to the parent)",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "hand": {"type": "string", "enum": ["right", "left"]},
        "glove_id": {"type": "string"},
        "seq": {"type": "integer"},
        "frame_time_ns": {"type": "integer"},
        "device_time_ns": {"type": "integer"},
        "clock_offset_ns": {"type": "integer"},
        "pose": {**_num(48), "description": "16 joints x axis-angle, rad"},
        "betas": {"type": "array", "items": {"type": "number"}},
        "world_q_wrist": {**_num(4), "description": "w,x,y,z"},
        "world_p_wrist": {**_num(3), "description": "m"},
        "keypoints": {**_num(63), "description": "21 OpenPose-order keypoints x (x,y,z), m"},
        "joint_valid": {"type": "array", "items": {"type": "boolean"}, "minItems": 16, "maxItems": 16},
        "tracked": {"type": "boolean"},
    },
    "required": ["hand", "seq", "frame_time_ns", "pose", "betas", "world_q_wrist", "world_p_wrist", "keypoints", "joint_valid"],
}


def time_of(ns: int) -> dict[str, int]:
    """Foxglove ``time`` ``{sec, nsec}`` of a non-negative ns timestamp."""
    ns = max(int(ns), 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def dumps(message: dict[str, Any]) -> bytes:
    """Compact UTF-8 JSON; NaN/inf are refused (JSON has none)."""
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()


def _floats(a: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=float).reshape(-1)]


def encode_glove_frame(frame: GloveFrame) -> dict[str, Any]:
    """The JSON object of a glove frame (every field of every sample)."""
    samples = []
    for s in frame.samples:
        if s is None:
            samples.append(None)
            continue
        samples.append({
            "imu": int(s.imu), "device_time_ns": int(s.device_time_ns), "host_time_ns": int(s.host_time_ns),
            "seq": int(s.seq), "quat": _floats(s.quat), "acc": _floats(s.acc), "gyro": _floats(s.gyro),
            "mag": _floats(s.mag), "status": int(s.status),
        })  # fmt: skip
    return {
        "timestamp": time_of(frame.frame_time_ns),
        "frame_time_ns": int(frame.frame_time_ns),
        "hand": HandSide.parse(frame.hand).value,
        "glove_id": str(frame.glove_id),
        "seq": int(frame.seq),
        "clock_offset_ns": int(frame.clock_offset_ns),
        "fresh": [bool(v) for v in frame.fresh],
        "age_ns": [int(v) for v in frame.age_ns],
        "samples": samples,
    }


def encode_rigid_body(pose: RigidBodyPose) -> dict[str, Any]:
    """The JSON object of a tracker pose."""
    return {
        "timestamp": time_of(pose.host_time_ns),
        "body": str(pose.body),
        "tracker_time_ns": int(pose.tracker_time_ns),
        "host_time_ns": int(pose.host_time_ns),
        "world_p_body": _floats(pose.world_p_body),
        "world_q_body": _floats(pose.world_q_body),
        "valid": bool(pose.valid),
    }


def encode_hand_frame(frame: HandFrame) -> dict[str, Any]:
    """The JSON object of a calibrated hand frame (the mesh is not part of it)."""
    return {
        "timestamp": time_of(frame.frame_time_ns),
        "hand": frame.hand.value,
        "glove_id": str(frame.glove_id),
        "seq": int(frame.seq),
        "frame_time_ns": int(frame.frame_time_ns),
        "device_time_ns": int(frame.device_time_ns),
        "clock_offset_ns": int(frame.clock_offset_ns),
        "pose": _floats(frame.pose),
        "betas": _floats(frame.betas),
        "world_q_wrist": _floats(frame.world_q_wrist),
        "world_p_wrist": _floats(frame.world_p_wrist),
        "keypoints": _floats(frame.keypoints),
        "joint_valid": [bool(v) for v in frame.joint_valid],
        "tracked": bool(frame.tracked),
    }


class _Fields:
    """Typed access to one decoded JSON object that names the message and field on failure."""

    def __init__(self, where: str) -> None:
        self.where = where

    def fail(self, key: str, problem: str) -> MessageError:
        return MessageError(f"{self.where}: field '{key}' {problem}")

    def get(self, d: Any, key: str, kind: type | tuple[type, ...], path: str | None = None) -> Any:
        path = path or key
        if not isinstance(d, dict) or key not in d:
            raise self.fail(path, "is missing")
        v = d[key]
        if isinstance(v, bool) and kind is not bool or not isinstance(v, kind):
            raise self.fail(path, f"must be {getattr(kind, '__name__', kind)}, got {type(v).__name__}")
        return v

    def vector(self, d: Any, key: str, n: int | None, path: str | None = None) -> np.ndarray:
        path = path or key
        v = self.get(d, key, list, path)
        if n is not None and len(v) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise self.fail(path, f"must be a list of {n if n is not None else 'any number of'} numbers")
        try:
            values = [float(x) for x in v]
        except OverflowError:
            raise self.fail(path, "contains a number too large for a float") from None
        # Plain-Python checks: these vectors hold 3 or 4 numbers, where numpy's per-call cost dominates.
        if not all(map(math.isfinite, values)):
            raise self.fail(path, "contains a non-finite number")
        return np.array(values)

    def ints(self, d: Any, key: str, n: int) -> list[int]:
        v = self.get(d, key, list)
        if len(v) != n or not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            raise self.fail(key, f"must be a list of {n} integers")
        return v

    def bools(self, d: Any, key: str, n: int) -> list[bool]:
        v = self.get(d, key, list)
        if len(v) != n or not all(isinstance(x, bool) for x in v):
            raise self.fail(key, f"must be a list of {n} booleans")
        return v

    def hand(self, d: Any) -> HandSide:
        try:
            return HandSide.parse(self.get(d, "hand", str))
        except ValueError as exc:
            raise self.fail("hand", str(exc)) from None


def loads(data: bytes, where: str) -> dict[str, Any]:
    """Parse one JSON message; ``MessageError`` naming ``where`` if it is not a JSON object."""
    try:
        obj = json.loads(data)
    except RecursionError:
        raise MessageError(f"{where}: not valid JSON (nested too deeply)") from None
    except ValueError as exc:  # UnicodeDecodeError, JSONDecodeError, integers past Python's digit limit
        raise MessageError(f"{where}: not valid JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise MessageError(f"{where}: expected a JSON object, got {type(obj).__name__}")
    return obj


def decode_glove_frame(obj: dict[str, Any], where: str) -> GloveFrame:
    """Inverse of ``encode_glove_frame``."""
    f = _Fields(where)
    raw = f.get(obj, "samples", list)
    if len(raw) != NUM_IMUS:
        raise f.fail("samples", f"must hold {NUM_IMUS} entries, has {len(raw)}")
    samples: list[ImuSample | None] = []
    for k, s in enumerate(raw):
        if s is None:
            samples.append(None)
            continue
        p = f"samples[{k}]"
        samples.append(ImuSample(
            imu=f.get(s, "imu", int, f"{p}.imu"), device_time_ns=f.get(s, "device_time_ns", int, f"{p}.device_time_ns"),
            host_time_ns=f.get(s, "host_time_ns", int, f"{p}.host_time_ns"), seq=f.get(s, "seq", int, f"{p}.seq"),
            quat=f.vector(s, "quat", 4, f"{p}.quat"), acc=f.vector(s, "acc", 3, f"{p}.acc"),
            gyro=f.vector(s, "gyro", 3, f"{p}.gyro"), mag=f.vector(s, "mag", 3, f"{p}.mag"),
            status=ImuStatus(f.get(s, "status", int, f"{p}.status") & 0x7),
        ))  # fmt: skip
    return GloveFrame(
        frame_time_ns=f.get(obj, "frame_time_ns", int),
        samples=samples,
        fresh=np.array(f.bools(obj, "fresh", NUM_IMUS), dtype=bool),
        age_ns=np.array(f.ints(obj, "age_ns", NUM_IMUS), dtype=np.int64),
        hand=f.hand(obj),
        glove_id=f.get(obj, "glove_id", str),
        seq=f.get(obj, "seq", int),
        clock_offset_ns=f.get(obj, "clock_offset_ns", int),
    )


def decode_rigid_body(obj: dict[str, Any], where: str) -> RigidBodyPose:
    """Inverse of ``encode_rigid_body``."""
    f = _Fields(where)
    return RigidBodyPose(
        body=f.get(obj, "body", str),
        tracker_time_ns=f.get(obj, "tracker_time_ns", int),
        host_time_ns=f.get(obj, "host_time_ns", int),
        world_p_body=f.vector(obj, "world_p_body", 3),
        world_q_body=f.vector(obj, "world_q_body", 4),
        valid=f.get(obj, "valid", bool),
    )


def decode_hand_frame(obj: dict[str, Any], where: str) -> HandFrame:
    """Inverse of ``encode_hand_frame`` (without vertices)."""
    f = _Fields(where)
    return HandFrame(
        hand=f.hand(obj),
        glove_id=f.get(obj, "glove_id", str),
        seq=f.get(obj, "seq", int),
        frame_time_ns=f.get(obj, "frame_time_ns", int),
        device_time_ns=f.get(obj, "device_time_ns", int),
        clock_offset_ns=f.get(obj, "clock_offset_ns", int),
        pose=f.vector(obj, "pose", 48).reshape(16, 3),
        betas=f.vector(obj, "betas", None),
        world_q_wrist=f.vector(obj, "world_q_wrist", 4),
        world_p_wrist=f.vector(obj, "world_p_wrist", 3),
        keypoints=f.vector(obj, "keypoints", 63).reshape(21, 3),
        joint_valid=np.array(f.bools(obj, "joint_valid", 16), dtype=bool),
        tracked=f.get(obj, "tracked", bool),
    )

