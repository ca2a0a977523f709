"""OpenXR ``XR_EXT_hand_tracking`` layout: 26 joint poses per frame as JSON Lines.

Joints in ``XrHandJointEXT`` order (``JOINT_NAMES``): 0 palm, 1 wrist, 2–5 thumb
metacarpal, proximal, distal, tip (the thumb has no intermediate), 6–10 index
metacarpal, proximal, intermediate, distal, tip, then middle, ring, little alike.

Space: OpenXR's right-handed axes, +Y up, −Z forward, +X right, metres. The model
frame (right hand: fingers −x, back of the hand +y, thumb +z) is turned by
``XR_R_MODEL`` so the flat hand points forward (−Z), palm down; the right thumb then
points left (−X). Each joint pose follows the extension's convention: −Z along the
bone toward the next joint (exactly: the axes are fixed to each bone at rest,
``rest_axes``), +Y out of the back of the finger, +X completing a right-handed frame;
the pose is ``XrPosef``-like, orientation ``(x, y, z, w)`` as ``XrQuaternionf``. Mapping from MANO: finger metacarpals start at the wrist joint and
turn with the palm; proximal, intermediate, distal = MCP, PIP, DIP; thumb
metacarpal, proximal, distal = CMC, MCP, IP; tips are the fingertip keypoints; the
palm is midway between the wrist and the middle MCP with the wrist's orientation.
Each joint's ``valid`` is False where its rotation rests on a stale or missing IMU
(``XR_SPACE_LOCATION_ORIENTATION_VALID_BIT`` would be clear), and ``tracked`` per
frame says whether the wrist position came from a tracker.

File: a header line (format, joint names, axes), then one frame per line.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.model_data import FINGER_JOINTS
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.plugin_api import Exporter
from fsglove_sdk.rotations import matrix_to_quat

from fsglove_exporters.models import HandModels
from fsglove_exporters.skeleton import Skeleton, forward_kinematics, local_rotations

FORMAT = "fsglove-openxr-hand"
FORMAT_VERSION = 1

_FINGERS = ("index", "middle", "ring", "little")
JOINT_NAMES = (
    ("palm", "wrist", "thumb_metacarpal", "thumb_proximal", "thumb_distal", "thumb_tip")
    + tuple(f"{f}_{s}" for f in _FINGERS for s in ("metacarpal", "proximal", "intermediate", "distal", "tip"))
)
"""The 26 ``XrHandJointEXT`` joints, in order (``XR_HAND_JOINT_<NAME>_EXT``)."""

XR_R_MODEL = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
"""OpenXR space from the model frame: model −x (right fingers) → −Z, +y → +Y, +z (right thumb) → −X."""


def joint_sources() -> tuple[np.ndarray, np.ndarray]:
    """Per OpenXR joint 1..25: the MANO joint whose frame it turns with, and its position's source.

    Position source ``j >= 0``: MANO joint ``j``; ``-1 - f``: fingertip ``f`` (thumb, index, ...).
    """
    rot, pos = [0], [0]
    t = FINGER_JOINTS["thumb"]
    rot += [t[0], t[1], t[2], t[2]]
    pos += [t[0], t[1], t[2], -1]
    for n, finger in enumerate(_FINGERS):
        j = FINGER_JOINTS[finger]
        rot += [0, j[0], j[1], j[2], j[2]]
        pos += [0, j[0], j[1], j[2], -2 - n]
    return np.array(rot), np.array(pos)


_ROT_SOURCE, _POS_SOURCE = joint_sources()


def _positions(world_p: np.ndarray, tips: np.ndarray) -> np.ndarray:
    """``(26, 3)`` joint positions (model frame) from MANO joint positions and fingertips."""
    p = np.empty((26, 3))
    for i in range(1, 26):
        src = _POS_SOURCE[i - 1]
        p[i] = world_p[src] if src >= 0 else tips[-1 - src]
    p[0] = 0.5 * (world_p[0] + world_p[FINGER_JOINTS["middle"][0]])
    return p


def rest_axes(skeleton: Skeleton) -> np.ndarray:
    """``(26, 3, 3)`` each OpenXR joint's axes in its MANO joint's rest frame (= the model frame at rest).

    −Z along the rest bone toward the next joint (a tip and the distal before it share one;
    the wrist and the palm take the wrist → middle knuckle direction), +Y the back of the
    hand (+y) made perpendicular to it, +X = Y × Z. Since a bone's offset turns with its
    joint, −Z then lies along the posed bone in every frame.
    """
    world_R, world_p, tips = forward_kinematics(skeleton, np.broadcast_to(np.eye(3), (16, 3, 3)), skeleton.rest_joints[0])
    p = _positions(world_p, tips)
    tips_at = (5, 10, 15, 20, 25)
    direction = np.empty((26, 3))
    for i in range(2, 26):
        direction[i] = p[i] - p[i - 1] if i in tips_at else p[i + 1] - p[i]
    direction[1] = direction[0] = p[12] - p[1]
    z = -direction / np.linalg.norm(direction, axis=1, keepdims=True)
    y = np.array([0.0, 1.0, 0.0]) - z * z[:, 1:2]
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    return np.stack([np.cross(y, z), y, z], axis=2)


def openxr_joints(world_R: np.ndarray, world_p: np.ndarray, tips: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(26, 3, 3)`` orientations and ``(26, 3)`` positions (m) in OpenXR space from MANO FK in the model frame.

    ``axes``: ``rest_axes`` of the hand's skeleton.
    """
    R = np.empty((26, 3, 3))
    R[1:] = world_R[_ROT_SOURCE] @ axes[1:]
    R[0] = world_R[0] @ axes[0]
    return XR_R_MODEL @ R, _positions(world_p, tips) @ XR_R_MODEL.T


def joint_validity(joint_valid: np.ndarray) -> np.ndarray:
    """``(26,)`` from ``(16,)`` MANO joint validity: a joint is valid when the MANO joint it turns with is."""
    valid = np.asarray(joint_valid, dtype=bool)
    return np.concatenate([[valid[0]], valid[_ROT_SOURCE]])


class OpenXrExporter(Exporter):
    """Writes hand frames (either hand, or both) as OpenXR hand-joint JSON Lines.

    Options:
        model, mano_dir: Hand model choice (see ``HandModels``).
    """

    name = "openxr"
    description = "OpenXR XR_EXT_hand_tracking 26-joint poses (OpenXR axes and joint convention) as JSON Lines"
    file_suffix = ".jsonl"

    def __init__(self, path: str, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(str(path), options)
        self._models = HandModels(self.options)
        self._axes: dict[HandSide, np.ndarray] = {}
        self._file = open(self.path, "w", encoding="utf-8", newline="\n")
        self._closed = False
        header = {
            "format": FORMAT, "version": FORMAT_VERSION, "units": "m", "quaternion_order": "xyzw",
            "axes": "OpenXR: +Y up, -Z forward, +X right; joint -Z toward the fingertip, +Y out of the back of the hand",
            "joint_names": list(JOINT_NAMES),
        }  # fmt: skip
        self._file.write(json.dumps(header) + "\n")

    def frame_object(self, frame: HandFrame) -> dict[str, Any]:
        """The JSON object of one hand frame."""
        skeleton = self._models.skeleton(frame)
        world_R, world_p, tips = forward_kinematics(skeleton, local_rotations(frame.pose), np.asarray(frame.world_p_wrist, dtype=float))
        axes = self._axes.get(frame.hand)
        if axes is None:
            axes = self._axes[frame.hand] = rest_axes(skeleton)
        R, p = openxr_joints(world_R, world_p, tips, axes)
        q = matrix_to_quat(R)
        valid = joint_validity(frame.joint_valid)
        return {
            "time_ns": int(frame.frame_time_ns), "seq": int(frame.seq), "hand": frame.hand.value, "tracked": bool(frame.tracked),
            "joints": [{"position": [float(v) for v in p[i]], "orientation": [float(q[i, 1]), float(q[i, 2]), float(q[i, 3]), float(q[i, 0])],
                        "valid": bool(valid[i])} for i in range(26)],
        }  # fmt: skip

    def write(self, frame: Any) -> None:
        """Append one ``HandFrame``."""
        if self._closed:
            raise ValueError(f"{self.path}: exporter is closed")
        if not isinstance(frame, HandFrame):
            raise TypeError(f"OpenXrExporter.write: expected HandFrame, got {type(frame).__name__}")
        self._file.write(json.dumps(self.frame_object(frame), allow_nan=False) + "\n")

    def flush(self) -> None:
        """Push what was written to the OS."""
        if not self._closed:
            self._file.flush()

    def close(self) -> None:
        """Finish the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
