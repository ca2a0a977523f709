"""What the viewer draws of the human hand: joint frames and bones, from a ``HandFrame``.

Pure functions over numpy arrays; every position is in the MANO model world, metres.
"""

from __future__ import annotations

import numpy as np

from fsglove_sdk.hand.anatomy import link_rotations
from fsglove_sdk.hand.model_data import KEYPOINT_FROM_JOINT, NUM_JOINTS, NUM_KEYPOINTS
from fsglove_sdk.rotations import matrix_to_quat

JOINT_KEYPOINT = np.array([int(np.flatnonzero(KEYPOINT_FROM_JOINT == j)[0]) for j in range(NUM_JOINTS)])
"""``(16,)`` the OpenPose keypoint at each MANO joint."""

KEYPOINT_PARENTS = np.array([-1] + [0 if (k - 1) % 4 == 0 else k - 1 for k in range(1, NUM_KEYPOINTS)])
"""``(21,)`` parent keypoint along each finger chain (the wrist for each chain's first keypoint)."""


def joint_frames(pose: np.ndarray, keypoints: np.ndarray, model_R_rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posed anatomical joint frames.

    Args:
        pose: ``(16, 3)`` MANO axis-angle pose.
        keypoints: ``(21, 3)`` posed OpenPose keypoints, m.
        model_R_rest: ``(16, 3, 3)`` each joint's anatomical frame at rest (``model_joint_frames``).

    Returns:
        ``(model_q_joint (16, 4) w,x,y,z, model_p_joint (16, 3) m)``.
    """
    model_R_joint = link_rotations(np.asarray(pose, dtype=float)) @ model_R_rest
    return matrix_to_quat(model_R_joint), np.asarray(keypoints, dtype=float)[JOINT_KEYPOINT]


def bone_segments(keypoints: np.ndarray) -> np.ndarray:
    """``(20, 2, 3)`` line segments parent → child keypoint, m."""
    kp = np.asarray(keypoints, dtype=float)
    children = np.arange(1, NUM_KEYPOINTS)
    return np.stack([kp[KEYPOINT_PARENTS[children]], kp[children]], axis=1)


def imu_axes(quats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raw IMU orientations made drawable: ``(wxyz (16, 4), valid (16,))``; identity where missing."""
    q = np.asarray(quats, dtype=float)
    valid = np.isfinite(q).all(axis=-1) & (np.linalg.norm(np.nan_to_num(q), axis=-1) > 0.5)
    out = np.where(valid[:, None], np.nan_to_num(q), np.array([1.0, 0.0, 0.0, 0.0]))
    return out / np.linalg.norm(out, axis=-1, keepdims=True), valid
