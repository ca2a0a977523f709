"""OpenVR-style hand skeleton JSON: 31 bones per frame, skeletal summary, an OpenGloves block.

Bones follow SteamVR's hand skeleton (``BONE_NAMES``): each has a position
``(x, y, z, 1)`` in metres in its parent bone's space and an orientation
``(w, x, y, z)`` relative to the parent. Axes are the MANO model frame's: for the
right hand fingers point along −x, the back of the hand along +y, the thumb along
+z; the left hand is the x-mirror (positions ``(−x, y, z)``, orientations
``(w, x, −y, −z)``), as SteamVR mirrors its two hands. Root is the model world
origin; each finger's metacarpal (``*Finger0``) starts at the wrist joint and
turns with the palm; ``Aux_*`` bones are children of Root holding the distal
bone of each finger in root space.

Option ``axes="steamvr"`` gives every bone SteamVR's own axes instead
(``steamvr_axes``: x along the bone, z the flexion axis, the wrist's z toward the
fingers), so a SteamVR or OpenGloves consumer can pass the bones on as its
``VRBoneTransform_t`` array without a conversion; positions and the rotations
between bones follow. Root stays the model world (the tracker's world when tracked).

Validity: each frame carries ``joint_valid`` (16 booleans, MANO joint order) and
``bone_valid`` (31 booleans, bone order): False where the rotation rests on a stale
or missing IMU (the last good rotation is held there), so a consumer can tell
held bones from measured ones.

``.json``: one document ``{header..., "frames": [...]}``. ``.jsonl`` (or option
``lines``): a header line, then one frame per line, each written as it arrives.
The document is described by ``schemas/openvr_skeleton.schema.json``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from importlib import resources
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.anatomy import BEND, JOINT_LIMITS, SPREAD, model_joint_frames, pose_to_anatomical
from fsglove_sdk.hand.model_data import FINGER_JOINTS
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.plugin_api import Exporter
from fsglove_sdk.rotations import matrix_to_quat

from fsglove_exporters.models import HandModels
from fsglove_exporters.skeleton import Skeleton, forward_kinematics, local_rotations
from fsglove_exporters.steamvr_axes import steamvr_rest_axes

FORMAT = "fsglove-openvr-skeleton"
FORMAT_VERSION = 1
SCHEMA_FILE = "openvr_skeleton.schema.json"

_DIGITS = ("Thumb", "IndexFinger", "MiddleFinger", "RingFinger", "PinkyFinger")
_DIGIT_FINGERS = ("thumb", "index", "middle", "ring", "little")

BONE_NAMES = (
    ("Root", "Wrist")
    + tuple(f"Thumb{i}" for i in range(4))
    + tuple(f"{d}{i}" for d in _DIGITS[1:] for i in range(5))
    + tuple(f"Aux_{d}" for d in _DIGITS)
)
"""The 31 bones, SteamVR order."""

BONE_PARENTS = np.array(
    [-1, 0, 1, 2, 3, 4] + [p for base in (6, 11, 16, 21) for p in (1, base, base + 1, base + 2, base + 3)] + [0] * 5
)
"""Parent bone of each bone (-1 for Root)."""

AXES = {
    "mano": "MANO model frame; right hand: fingers -x, back of hand +y, thumb +z; left hand mirrored in x",
    "steamvr": "SteamVR bone axes: x along each bone (right: next bone at -x, left: +x), z the flexion axis; "
               "wrist z toward the fingers, y toward the thumb; root: the model world",
}  # fmt: skip
"""The ``axes`` option's values and what the header says of each."""

_CURL_RANGE = {f: JOINT_LIMITS[list(j), BEND, 1].sum() for f, j in FINGER_JOINTS.items()}
_CURL_RANGE["thumb"] = JOINT_LIMITS[list(FINGER_JOINTS["thumb"][1:]), BEND, 1].sum()
SPLAY_RANGE_RAD = np.deg2rad([60.0, 25.0, 25.0, 25.0])
"""Angle between adjacent fingers' proximal bones (thumb–index, index–middle, ...) at splay 1."""


def schema() -> dict[str, Any]:
    """The JSON Schema of the exported document (and, under ``$defs``, of a header and a frame)."""
    return json.loads(resources.files("fsglove_exporters").joinpath("schemas", SCHEMA_FILE).read_text())


def bone_world_poses(world_R: np.ndarray, world_p: np.ndarray, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(31, 3, 3)`` rotations and ``(31, 3)`` positions of the bones in root space from MANO FK (m)."""
    R = np.empty((31, 3, 3))
    p = np.empty((31, 3))
    R[0], p[0] = np.eye(3), 0.0
    R[1], p[1] = world_R[0], world_p[0]
    thumb = FINGER_JOINTS["thumb"]
    R[2:5], p[2:5] = world_R[list(thumb)], world_p[list(thumb)]
    R[5], p[5] = world_R[thumb[-1]], tips[0]
    for n, finger in enumerate(_DIGIT_FINGERS[1:]):
        b = 6 + 5 * n
        joints = list(FINGER_JOINTS[finger])
        R[b], p[b] = world_R[0], world_p[0]
        R[b + 1 : b + 4], p[b + 1 : b + 4] = world_R[joints], world_p[joints]
        R[b + 4], p[b + 4] = world_R[joints[-1]], tips[n + 1]
    distal = [4] + [9 + 5 * n for n in range(4)]
    R[26:31], p[26:31] = R[distal], p[distal]
    return R, p


_BONE_JOINT = np.array(
    [0, 0] + list(FINGER_JOINTS["thumb"]) + [FINGER_JOINTS["thumb"][-1]]
    + [j for f in _DIGIT_FINGERS[1:] for j in (0, *FINGER_JOINTS[f], FINGER_JOINTS[f][-1])]
    + [FINGER_JOINTS[f][-1] for f in _DIGIT_FINGERS]
)  # fmt: skip
"""MANO joint whose rotation each bone carries (Root's entry is unused: Root is the fixed origin)."""


def bone_validity(joint_valid: np.ndarray) -> np.ndarray:
    """``(31,)`` bone validity from ``(16,)`` MANO joint validity: a bone is valid when its joint is; Root always."""
    valid = np.asarray(joint_valid, dtype=bool)[_BONE_JOINT]
    valid[0] = True
    return valid


def parent_relative(R: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bone poses in their parents' spaces: ``(31, 4)`` w,x,y,z and ``(31, 3)`` m."""
    parent = np.maximum(BONE_PARENTS, 0)
    Rp_T = np.swapaxes(R[parent], -1, -2)
    local_R = Rp_T @ R
    local_p = np.einsum("bij,bj->bi", Rp_T, p - p[parent])
    local_R[0], local_p[0] = R[0], p[0]
    return matrix_to_quat(local_R), local_p


def skeletal_summary(anat: np.ndarray, world_p: np.ndarray) -> dict[str, list[float]]:
    """SteamVR-style summary from anatomical angles ``(16, 3)`` and joint positions ``(16, 3)``.

    curl[5] (thumb..pinky): summed flexion over its range, 0 straight .. 1 curled (thumb: MCP and IP);
    splay[4]: angle between adjacent fingers' proximal bones over ``SPLAY_RANGE_RAD``, 0..1.
    """
    curl = []
    for finger in _DIGIT_FINGERS:
        joints = list(FINGER_JOINTS[finger][1:] if finger == "thumb" else FINGER_JOINTS[finger])
        curl.append(float(np.clip(anat[joints, BEND].sum() / _CURL_RANGE[finger], 0.0, 1.0)))
    dirs = [world_p[FINGER_JOINTS[f][1]] - world_p[FINGER_JOINTS[f][0]] for f in _DIGIT_FINGERS]
    dirs = [d / np.linalg.norm(d) for d in dirs]
    splay = []
    for n in range(4):
        angle = np.arccos(np.clip(np.dot(dirs[n], dirs[n + 1]), -1.0, 1.0))
        splay.append(float(np.clip(angle / SPLAY_RANGE_RAD[n], 0.0, 1.0)))
    return {"curl": curl, "splay": splay}


def opengloves_block(anat: np.ndarray) -> dict[str, list]:
    """OpenGloves-style input: flexion[5][4] 0..1 and splay[5] −1..1, thumb..pinky.

    Per finger the four flexion values are the base joint (thumb CMC, finger MCP),
    the next two joints, and the distal joint again for the tip bone; each is the
    flexion over its upper limit. Splay is the base joint's spread over its limit
    (positive toward the little finger, both hands).
    """
    flexion, splay = [], []
    for finger in _DIGIT_FINGERS:
        j = list(FINGER_JOINTS[finger])
        bend = np.clip(anat[j, BEND] / JOINT_LIMITS[j, BEND, 1], 0.0, 1.0)
        flexion.append([float(bend[0]), float(bend[1]), float(bend[2]), float(bend[2])])
        lim = JOINT_LIMITS[j[0], SPREAD]
        s = anat[j[0], SPREAD]
        splay.append(float(np.clip(s / lim[1] if s >= 0 else -s / lim[0], -1.0, 1.0)))
    return {"flexion": flexion, "splay": splay}


class OpenVrExporter(Exporter):
    """Writes hand frames (either hand, or both) as OpenVR-style skeleton JSON or JSON Lines.

    Options:
        lines: JSON Lines (default: true when the path ends in ``.jsonl``).
        motion_range: ``"without_controller"`` (default) or ``"with_controller"``.
        axes: ``"mano"`` (default: the model frame's axes for every bone) or ``"steamvr"``
            (each bone in SteamVR's own bone axes, see ``steamvr_axes``).
        model, mano_dir: Hand model choice (see ``HandModels``).
    """

    name = "openvr"
    description = "OpenVR-style 31-bone hand skeleton JSON / JSON Lines with skeletal summary and OpenGloves block"
    file_suffix = ".json"

    def __init__(self, path: str, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(str(path), options)
        o = self.options
        self.lines = bool(o.get("lines", str(path).endswith(".jsonl")))
        self.motion_range = str(o.get("motion_range", "without_controller"))
        if self.motion_range not in ("without_controller", "with_controller"):
            raise ValueError(f"openvr exporter: motion_range must be 'without_controller' or 'with_controller', got {self.motion_range!r}")
        self.axes = str(o.get("axes", "mano"))
        if self.axes not in AXES:
            raise ValueError(f"openvr exporter: axes must be one of {', '.join(AXES)}, got {self.axes!r}")
        self._models = HandModels(o)
        self._frames_cache: dict[HandSide, np.ndarray] = {}
        self._axes_cache: dict[int, tuple[Skeleton, np.ndarray]] = {}
        self._file = open(self.path, "w", encoding="utf-8", newline="\n")
        self._count = 0
        self._closed = False
        header = {
            "format": FORMAT, "version": FORMAT_VERSION, "units": "m", "quaternion_order": "wxyz",
            "axes": AXES[self.axes],
            "bone_names": list(BONE_NAMES), "bone_parents": [int(p) for p in BONE_PARENTS],
        }  # fmt: skip
        if self.lines:
            self._file.write(json.dumps(header) + "\n")
        else:
            self._file.write(json.dumps(header)[:-1] + ', "frames": [\n')

    def frame_object(self, frame: HandFrame) -> dict[str, Any]:
        """The JSON object of one hand frame."""
        skeleton = self._models.skeleton(frame)
        local = local_rotations(frame.pose)
        world_R, world_p, tips = forward_kinematics(skeleton, local, np.asarray(frame.world_p_wrist, dtype=float))
        bone_R, bone_p = bone_world_poses(world_R, world_p, tips)
        if self.axes == "steamvr":
            bone_R = bone_R @ self._steamvr_axes(skeleton)
        q, p = parent_relative(bone_R, bone_p)
        frames = self._frames_cache.get(frame.hand)
        if frames is None:
            frames = self._frames_cache[frame.hand] = model_joint_frames(self._models.model(frame.hand))
        anat = pose_to_anatomical(frame.pose, frames, frame.hand)
        return {
            "time_ns": int(frame.frame_time_ns),
            "time": frame.frame_time_ns / 1e9,
            "seq": int(frame.seq),
            "hand": frame.hand.value,
            "motion_range": self.motion_range,
            "tracked": bool(frame.tracked),
            "joint_valid": [bool(v) for v in frame.joint_valid],
            "bone_valid": [bool(v) for v in bone_validity(frame.joint_valid)],
            "bones": [
                {"position": [float(p[b, 0]), float(p[b, 1]), float(p[b, 2]), 1.0], "orientation": [float(v) for v in q[b]]}
                for b in range(31)
            ],
            "skeletal_summary": skeletal_summary(anat, world_p),
            "opengloves": opengloves_block(anat),
        }

    def _steamvr_axes(self, skeleton: Skeleton) -> np.ndarray:
        """``(31, 3, 3)`` SteamVR axes of ``skeleton``'s bones at rest (computed once per skeleton)."""
        cached = self._axes_cache.get(id(skeleton))
        if cached is None or cached[0] is not skeleton:
            rest = forward_kinematics(skeleton, np.tile(np.eye(3), (16, 1, 1)), skeleton.rest_joints[0])
            cached = self._axes_cache[id(skeleton)] = (skeleton, steamvr_rest_axes(skeleton.hand, bone_world_poses(*rest)[1]))
        return cached[1]

    def write(self, frame: Any) -> None:
        """Append one ``HandFrame``."""
        if self._closed:
            raise ValueError(f"{self.path}: exporter is closed")
        if not isinstance(frame, HandFrame):
            raise TypeError(f"OpenVrExporter.write: expected HandFrame, got {type(frame).__name__}")
        text = json.dumps(self.frame_object(frame), allow_nan=False)
        if self.lines:
            self._file.write(text + "\n")
        else:
            self._file.write(("" if self._count == 0 else ",\n") + text)
        self._count += 1

    def flush(self) -> None:
        """Push what was written to the OS."""
        if not self._closed:
            self._file.flush()

    def close(self) -> None:
        """Finish the document. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if not self.lines:
                self._file.write("\n]}\n")
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
