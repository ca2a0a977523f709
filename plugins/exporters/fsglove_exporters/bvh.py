"""BVH exporter (Blender-valid): the calibrated skeleton of one hand and its motion.

The hierarchy is the MANO tree: ROOT = wrist (position + rotation channels), one
JOINT per finger joint, an End Site at each fingertip. OFFSETs come from the
shape-aware skeleton in the model frame (right hand: fingers −x, back of the hand
+y, thumb +z; the left hand is its x-mirror), times ``scale``. Rotation channels
are in ``rotation_order`` (the multiplication order), degrees. The root position
channels carry the wrist position (the tracker's when tracked) and the root OFFSET
is zero, so ``world_p_wrist = (Xposition, Yposition, Zposition)``.

Streaming: frames go to the file as they arrive; the ``Frames:`` count is padded
and patched in place on ``flush``/``close``, so an interrupted export keeps a
readable file of what was written.

Fixed rate: BVH has one ``Frame Time`` for the whole take, so a take whose frame
intervals jitter (one differs from the mean by more than ``JITTER_TOLERANCE`` of it)
is resampled on ``close`` at uniform instants ``first + k · frame_time`` (as many
frames as came in, the last at the last frame's time): joint and root rotations by
slerp between the two source frames around each instant, the root position linearly.
The source lines are read back from the file (6 decimals of a degree, 10 nm), and
the resampled file replaces it atomically.
"""

from __future__ import annotations

import os
from array import array
from collections.abc import Mapping
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, JOINT_PARENTS
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.plugin_api import Exporter
from fsglove_sdk.rotations import matrix_to_quat, quat_slerp, quat_to_matrix

from fsglove_exporters.euler import euler_to_matrix, matrix_to_euler, parse_order
from fsglove_exporters.models import HandModels
from fsglove_exporters.skeleton import Skeleton, local_rotations

_MIXAMO_FINGER = {"thumb": "Thumb", "index": "Index", "middle": "Middle", "ring": "Ring", "little": "Pinky"}
_FRAMES_WIDTH = 12
_TIME_WIDTH = 20
"""Room for the patched ``Frame Time`` (``.12g``: at most 17 characters), so a patch never reaches the newline."""

JITTER_TOLERANCE = 0.05
"""A take is jittery when one frame interval differs from the mean interval by more than this share of it."""

RESAMPLE_MODES = ("auto", "always", "never")


def mixamo_joint_names(hand: HandSide) -> list[str]:
    """Mixamo-style names in MANO joint order: ``RightHand``, ``RightHandIndex1`` ... ``RightHandThumb3``."""
    side = "Right" if hand is HandSide.RIGHT else "Left"
    names = [f"{side}Hand"] + [""] * 15
    for finger, joints in FINGER_JOINTS.items():
        for n, j in enumerate(joints, start=1):
            names[j] = f"{side}Hand{_MIXAMO_FINGER[finger]}{n}"
    return names


def _children(j: int) -> list[int]:
    return [c for c in range(16) if JOINT_PARENTS[c] == j]


def hierarchy_text(skeleton: Skeleton, names: list[str], order: str, scale: float) -> str:
    """The HIERARCHY section for ``skeleton`` with joint ``names`` (MANO order)."""
    axes = [f"{c}rotation" for c in order.upper()]
    tip_of = {FINGER_JOINTS[f][-1]: skeleton.distal_p_tip[i] for i, f in enumerate(FINGERS)}
    lines = ["HIERARCHY"]

    def fmt(v: np.ndarray) -> str:
        return " ".join(f"{x * scale:.8f}" for x in v)

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        if j == 0:
            lines.append(f"ROOT {names[0]}")
            lines.append("{")
            lines.append(f"\tOFFSET {fmt(np.zeros(3))}")
            lines.append("\tCHANNELS 6 Xposition Yposition Zposition " + " ".join(axes))
        else:
            lines.append(f"{pad}JOINT {names[j]}")
            lines.append(f"{pad}{{")
            lines.append(f"{pad}\tOFFSET {fmt(skeleton.parent_p_joint[j])}")
            lines.append(f"{pad}\tCHANNELS 3 " + " ".join(axes))
        for c in _children(j):
            emit(c, depth + 1)
        if j in tip_of:
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {fmt(tip_of[j])}", f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    emit(0, 0)
    return "\n".join(lines) + "\n"


def joint_dfs_order() -> list[int]:
    """MANO joints in the order the hierarchy lists them (and MOTION lines carry them)."""
    out: list[int] = []

    def walk(j: int) -> None:
        out.append(j)
        for c in _children(j):
            walk(c)

    walk(0)
    return out


class BvhExporter(Exporter):
    """Writes the hand frames of one hand as a BVH file.

    Options:
        rotation_order: Euler channel order, default ``"ZXY"`` (twist about the bone, x, is the middle angle).
        joint_names: 16 names in MANO joint order (default Mixamo style for the hand).
        scale: Length unit per metre (1 = metres, 100 = centimetres), default 1.
        frame_time: Seconds per frame; default the take's mean frame interval, ``(last − first) / (frames − 1)``
            over every frame written (1/100 s for one frame), so two hands of one take get the same rate.
        resample: ``"auto"`` (default): resample a jittery take at ``frame_time`` on close;
            ``"always"``; ``"never"`` (frames as they came, labelled with ``frame_time``).
        hand: Keep only this hand's frames (default: the first frame's hand; other hands are an error).
        model, mano_dir: Hand model choice (see ``HandModels``).
    """

    name = "bvh"
    description = "BVH (Blender-valid): calibrated skeleton offsets, Euler channels, wrist translation"
    file_suffix = ".bvh"

    def __init__(self, path: str, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(str(path), options)
        o = self.options
        self.order = str(o.get("rotation_order", "ZXY")).upper()
        parse_order(self.order)
        self.scale = float(o.get("scale", 1.0))
        if not self.scale > 0:
            raise ValueError(f"bvh exporter: scale must be > 0, got {self.scale}")
        self.hand = None if o.get("hand") is None else HandSide.parse(o["hand"])
        self._names = o.get("joint_names")
        if self._names is not None and (len(self._names) != 16 or len(set(self._names)) != 16):
            raise ValueError("bvh exporter: joint_names must be 16 distinct names in MANO joint order")
        self._frame_time = o.get("frame_time")
        self.resample = str(o.get("resample", "auto"))
        if self.resample not in RESAMPLE_MODES:
            raise ValueError(f"bvh exporter: resample must be one of {', '.join(RESAMPLE_MODES)}, got {self.resample!r}")
        self._times = array("q")
        self.resampled = False
        """Whether ``close`` resampled the take to its fixed rate."""
        self._models = HandModels(o)
        self._order_dfs = joint_dfs_order()
        self._file = None
        self._frames = 0
        self._count_at = 0
        self._time_at = 0
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._closed = False

    def _open(self, frame: HandFrame) -> None:
        skeleton = self._models.skeleton(frame)
        names = list(self._names) if self._names is not None else mixamo_joint_names(frame.hand)
        self._file = open(self.path, "w", encoding="ascii", newline="\n")
        self._file.write(hierarchy_text(skeleton, names, self.order, self.scale))
        self._file.write("MOTION\nFrames: ")
        self._count_at = self._file.tell()
        self._file.write(" " * _FRAMES_WIDTH + "\nFrame Time: ")
        self._time_at = self._file.tell()
        self._file.write(" " * _TIME_WIDTH + "\n")

    def write(self, frame: Any) -> None:
        """Append one ``HandFrame`` of the exported hand."""
        if self._closed:
            raise ValueError(f"{self.path}: exporter is closed")
        if not isinstance(frame, HandFrame):
            raise TypeError(f"BvhExporter.write: expected HandFrame, got {type(frame).__name__}")
        if self.hand is None:
            self.hand = frame.hand
        if frame.hand is not self.hand:
            raise ValueError(f"{self.path}: BVH holds one hand ({self.hand.value}); got a {frame.hand.value} frame (seq {frame.seq}); "
                             "export each hand to its own file")  # fmt: skip
        if self._file is None:
            self._open(frame)
            self._first_ns = frame.frame_time_ns
        self._last_ns = frame.frame_time_ns
        self._times.append(int(frame.frame_time_ns))
        self._models.skeleton(frame)
        local = local_rotations(frame.pose)
        deg = np.rad2deg(matrix_to_euler(local, self.order))
        position = " ".join(f"{float(v) * self.scale:.8f}" for v in frame.world_p_wrist)
        angles = " ".join(f"{float(v):.6f}" for v in deg[self._order_dfs].reshape(-1))
        assert self._file is not None
        self._file.write(f"{position} {angles}\n")
        self._frames += 1
        if self._frames % 100 == 0:
            self._patch_header()

    def _patch_header(self) -> None:
        assert self._file is not None
        end = self._file.tell()
        self._file.seek(self._count_at)
        self._file.write(f"{self._frames}".ljust(_FRAMES_WIDTH))
        self._file.seek(self._time_at)
        self._file.write(f"{self.frame_time_s():.12g}".ljust(_TIME_WIDTH))
        self._file.seek(end)
        self._file.flush()

    def frame_time_s(self) -> float:
        """The ``Frame Time:`` written: the option, else the mean interval of the frames so far, s."""
        if self._frame_time is not None:
            return float(self._frame_time)
        if self._frames < 2 or self._first_ns is None or self._last_ns is None:
            return 0.01
        return max(self._last_ns - self._first_ns, 1) / 1e9 / (self._frames - 1)

    def flush(self) -> None:
        """Patch the frame count and push what was written to the OS."""
        if self._file is not None and not self._closed:
            self._patch_header()

    def close(self) -> None:
        """Finish the file. Idempotent. With no frames written there is no file."""
        if self._closed:
            return
        self._closed = True
        if self._file is not None:
            try:
                self._patch_header()
                os.fsync(self._file.fileno())
            finally:
                self._file.close()
            if self.resample == "always" or (self.resample == "auto" and self.jittery()):
                self._resample()

    def jittery(self) -> bool:
        """Whether a frame interval so far differs from the mean by more than ``JITTER_TOLERANCE`` of it."""
        if len(self._times) < 3:
            return False
        dt = np.diff(np.frombuffer(self._times, dtype=np.int64))
        mean = (self._times[-1] - self._times[0]) / (len(self._times) - 1)
        return bool(np.any(np.abs(dt - mean) > JITTER_TOLERANCE * mean))

    def _resample(self) -> None:
        """Rewrite the MOTION lines at uniform instants ``first + k · frame_time`` (see the module doc)."""
        times = np.frombuffer(self._times, dtype=np.int64)
        keep = np.concatenate([[True], np.diff(times) > 0])
        keep &= np.maximum.accumulate(times) == times  # a frame time that stepped back is left out
        if keep.sum() < 2:
            return
        with open(self.path, encoding="ascii") as f:
            text = f.read()
        head, _, motion = text.partition("MOTION\n")
        lines = motion.splitlines()[2:]  # after "Frames:" and "Frame Time:"
        values = np.array([line.split() for line in lines], dtype=float)[keep]
        t_src = times[keep]
        period_ns = self.frame_time_s() * 1e9
        count = int(np.floor((t_src[-1] - t_src[0]) / period_ns + 1e-6)) + 1
        t_new = t_src[0] + np.arange(count) * period_ns
        i = np.clip(np.searchsorted(t_src, t_new, side="right") - 1, 0, len(t_src) - 2)
        alpha = np.clip((t_new - t_src[i]) / (t_src[i + 1] - t_src[i]), 0.0, 1.0)
        position = values[i, :3] + alpha[:, None] * (values[i + 1, :3] - values[i, :3])
        q = matrix_to_quat(euler_to_matrix(np.deg2rad(values[:, 3:].reshape(len(values), 16, 3)), self.order))
        q_new = quat_slerp(q[i], q[i + 1], np.broadcast_to(alpha[:, None], (count, 16)))
        angles = np.rad2deg(matrix_to_euler(quat_to_matrix(q_new), self.order)).reshape(count, -1)
        tmp = f"{self.path}.resampling"
        with open(tmp, "w", encoding="ascii", newline="\n") as out:
            out.write(f"{head}MOTION\nFrames: {count}\nFrame Time: {self.frame_time_s():.12g}\n")
            for p, a in zip(position, angles):
                out.write(" ".join(f"{v:.8f}" for v in p) + " " + " ".join(f"{v:.6f}" for v in a) + "\n")
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, self.path)
        self._frames = count
        self.resampled = True
