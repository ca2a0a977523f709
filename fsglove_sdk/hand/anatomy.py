"""Anatomical joint frames (twist / spread / bend) and joint limits.

Each MANO joint gets a rest frame ``model_R_joint`` whose columns are, in the
model frame: x = twist axis (along the bone, distal), y = spread axis, z = bend
axis (positive bend = flexion, the fingertip moving toward the palm). A joint's
anatomical angles ``(twist, spread, bend)`` in radians define its rotation
relative to its parent as

    parent_R_child = model_R_joint @ Rz(bend) @ Ry(spread) @ Rx(twist) @ model_R_joint.T

i.e. flexion first, then spread about the flexed segment, then twist (ISB-style;
spread is the middle angle because it stays far from ±90°). In MANO's
flat-hand-mean convention all rest link rotations are identity, so these axes
are plain model-frame axes at rest.

Left hands are handled by mirroring: the same angles give the x-mirror pose of
the right hand, so ``bend`` means flexion and ``spread`` moves toward the little
finger on both hands. Joint 0 (wrist) has the identity frame and no limits.
"""

from __future__ import annotations

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, JOINT_PARENTS, NUM_JOINTS, HandModelData
from fsglove_sdk.rotations import axis_angle_to_matrix, matrix_to_axis_angle

TWIST, SPREAD, BEND = 0, 1, 2

_D = np.deg2rad
JOINT_LIMITS = np.array(
    [
        [[-np.inf, np.inf]] * 3,  # wrist: global orientation, unlimited
        *[
            lim
            for _ in range(4)
            for lim in (
                [[_D(-10), _D(10)], [_D(-20), _D(20)], [_D(-30), _D(90)]],  # MCP
                [[_D(-5), _D(5)], [_D(-5), _D(5)], [_D(0), _D(100)]],  # PIP
                [[_D(-5), _D(5)], [_D(-5), _D(5)], [_D(-5), _D(80)]],  # DIP
            )
        ],
        [[_D(-45), _D(45)], [_D(-15), _D(45)], [_D(-15), _D(45)]],  # thumb CMC
        [[_D(-10), _D(10)], [_D(-10), _D(10)], [_D(0), _D(55)]],  # thumb MCP
        [[_D(-5), _D(5)], [_D(-5), _D(5)], [_D(-15), _D(80)]],  # thumb IP
    ]
)
"""``(16, 3, 2)`` lower/upper limit of (twist, spread, bend) per MANO joint, radians (DESIGN §7)."""

THUMB_PRONATION = np.deg2rad(45.0)
"""How far the thumb's flexion direction turns from the palm normal toward the little finger."""


def _frame_from_directions(distal: np.ndarray, palmar: np.ndarray) -> np.ndarray:
    """Right-handed frame with x = distal, z = axis whose +rotation moves x toward ``palmar``."""
    x = distal / np.linalg.norm(distal)
    p = palmar - np.dot(palmar, x) * x
    p = p / np.linalg.norm(p)
    z = np.cross(x, p)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def joint_frames_from_skeleton(rest_joints: np.ndarray, tips: np.ndarray) -> np.ndarray:
    """Anatomical rest frames of a right hand's joints.

    Args:
        rest_joints: ``(16, 3)`` rest joint positions, model frame (right hand), m.
        tips: ``(5, 3)`` fingertip positions (``FINGERS`` order: thumb, index, middle, ring, little), m.

    Returns:
        ``(16, 3, 3)`` ``model_R_joint``: columns twist, spread, bend axes. The palm
        normal is taken as model −y (DESIGN §3: the back of the hand is +y).
    """
    palm = np.array([0.0, -1.0, 0.0])
    ulnar = np.array([0.0, 0.0, -1.0])
    thumb_palmar = np.cos(THUMB_PRONATION) * palm + np.sin(THUMB_PRONATION) * ulnar
    frames = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
    for f, finger in enumerate(FINGERS):
        chain = FINGER_JOINTS[finger]
        points = [rest_joints[j] for j in chain] + [tips[f]]
        palmar = thumb_palmar if finger == "thumb" else palm
        for i, j in enumerate(chain):
            frames[j] = _frame_from_directions(points[i + 1] - points[i], palmar)
    return frames


def nominal_joint_frames() -> np.ndarray:
    """``(16, 3, 3)`` frames of an idealised right hand: fingers along −x, thumb 45° toward +z.

    For use before a hand model is loaded (the simulator's defaults); a loaded
    model's own frames come from ``joint_frames_from_skeleton``.
    """
    frames = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
    palm = np.array([0.0, -1.0, 0.0])
    thumb_palmar = np.cos(THUMB_PRONATION) * palm + np.sin(THUMB_PRONATION) * np.array([0.0, 0.0, -1.0])
    for finger, chain in FINGER_JOINTS.items():
        distal = np.array([-1.0, 0.0, 1.0]) if finger == "thumb" else np.array([-1.0, 0.0, 0.0])
        for j in chain:
            frames[j] = _frame_from_directions(distal, thumb_palmar if finger == "thumb" else palm)
    return frames


def _euler_zyx_to_matrix(angles: np.ndarray) -> np.ndarray:
    """``Rz(bend) Ry(spread) Rx(twist)`` for ``(..., 3)`` (twist, spread, bend), radians."""
    t, s, b = np.moveaxis(np.asarray(angles, dtype=float), -1, 0)
    ct, st, cs, ss, cb, sb = np.cos(t), np.sin(t), np.cos(s), np.sin(s), np.cos(b), np.sin(b)
    return np.stack(
        [
            np.stack([cb * cs, cb * ss * st - sb * ct, cb * ss * ct + sb * st], -1),
            np.stack([sb * cs, sb * ss * st + cb * ct, sb * ss * ct - cb * st], -1),
            np.stack([-ss, cs * st, cs * ct], -1),
        ],
        axis=-2,
    )


def _matrix_to_euler_zyx(R: np.ndarray) -> np.ndarray:
    """Inverse of ``_euler_zyx_to_matrix``: ``(..., 3, 3)`` → ``(..., 3)`` (twist, spread, bend)."""
    spread = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    twist = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    bend = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([twist, spread, bend], axis=-1)


_MIRROR_AA = np.array([1.0, -1.0, -1.0])
"""Axis-angle of the x-mirrored rotation ``M R M`` (M = diag(-1, 1, 1)) is ``(ax, -ay, -az)``."""


def anatomical_to_pose(angles: np.ndarray, frames: np.ndarray, hand: HandSide | str = HandSide.RIGHT) -> np.ndarray:
    """48-DoF MANO pose from anatomical angles.

    Args:
        angles: ``(..., 16, 3)`` (twist, spread, bend) per joint, radians; joint 0's
            entries are the wrist's own Z-Y-X angles in the model frame.
        frames: ``(16, 3, 3)`` right-hand ``model_R_joint`` frames.
        hand: The pose is mirrored for a left hand.

    Returns:
        ``(..., 16, 3)`` axis-angle, each joint relative to its parent, model-frame axes.
    """
    local = _euler_zyx_to_matrix(angles)
    parent_R_child = frames @ local @ np.swapaxes(frames, -1, -2)
    pose = matrix_to_axis_angle(parent_R_child)
    return pose * _MIRROR_AA if HandSide.parse(hand) is HandSide.LEFT else pose


def pose_to_anatomical(pose: np.ndarray, frames: np.ndarray, hand: HandSide | str = HandSide.RIGHT) -> np.ndarray:
    """Anatomical angles ``(..., 16, 3)`` (twist, spread, bend) from a ``(..., 16, 3)`` axis-angle pose."""
    pose = np.asarray(pose, dtype=float)
    if HandSide.parse(hand) is HandSide.LEFT:
        pose = pose * _MIRROR_AA
    parent_R_child = axis_angle_to_matrix(pose)
    local = np.swapaxes(frames, -1, -2) @ parent_R_child @ frames
    return _matrix_to_euler_zyx(local)


def limit_excess(angles, limits: np.ndarray = JOINT_LIMITS):
    """How far each anatomical angle lies outside its limits (0 inside), same shape as ``angles``.

    Written with arithmetic only so it works on numpy arrays and torch tensors alike
    (the calibration differentiates it).
    """
    lo = limits[..., 0]
    hi = limits[..., 1]
    lo = np.where(np.isfinite(lo), lo, -1e9)
    hi = np.where(np.isfinite(hi), hi, 1e9)
    if not isinstance(angles, np.ndarray):
        lo = angles.new_tensor(lo)
        hi = angles.new_tensor(hi)
    below = lo - angles
    above = angles - hi
    return (below + abs(below)) / 2 + (above + abs(above)) / 2


def soft_limit_penalty(angles, limits: np.ndarray = JOINT_LIMITS):
    """Sum of squared limit excess over the last two axes (rad²): a smooth penalty for optimisers."""
    excess = limit_excess(angles, limits)
    return (excess**2).sum(-1).sum(-1)


def clamp_to_limits(angles: np.ndarray, limits: np.ndarray = JOINT_LIMITS) -> np.ndarray:
    """Anatomical angles ``(..., 16, 3)`` clipped into ``limits``."""
    return np.clip(angles, limits[..., 0], limits[..., 1])


def link_rotations(pose: np.ndarray) -> np.ndarray:
    """Global link rotations ``model_R_link`` ``(..., 16, 3, 3)`` from a ``(..., 16, 3)`` pose.

    Forward kinematics of rotations only along ``JOINT_PARENTS``; the wrist's entry is
    the global orientation. At zero pose every link rotation is identity.
    """
    local = axis_angle_to_matrix(pose)
    out = np.empty_like(local)
    for j in range(NUM_JOINTS):
        p = JOINT_PARENTS[j]
        out[..., j, :, :] = local[..., j, :, :] if p < 0 else out[..., p, :, :] @ local[..., j, :, :]
    return out


def pose_from_link_rotations(model_R_link: np.ndarray) -> np.ndarray:
    """Inverse of ``link_rotations``: ``(..., 16, 3, 3)`` global rotations → ``(..., 16, 3)`` pose."""
    local = np.empty_like(model_R_link)
    local[..., 0, :, :] = model_R_link[..., 0, :, :]
    parents = JOINT_PARENTS[1:]
    local[..., 1:, :, :] = np.swapaxes(model_R_link[..., parents, :, :], -1, -2) @ model_R_link[..., 1:, :, :]
    return matrix_to_axis_angle(local)


def model_joint_frames(model: HandModelData) -> np.ndarray:
    """Right-hand anatomical frames ``(16, 3, 3)`` from a model's mean-shape rest skeleton.

    A left model is mirrored back to right-hand coordinates first, so the frames
    suit ``anatomical_to_pose(..., hand="left")`` too.
    """
    v = np.asarray(model.v_template, dtype=float)
    if HandSide.parse(model.hand) is HandSide.LEFT:
        v = v * np.array([-1.0, 1.0, 1.0])
    return joint_frames_from_skeleton(model.J_regressor @ v, v[model.tip_vertices()])
