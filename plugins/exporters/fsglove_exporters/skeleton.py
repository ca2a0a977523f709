"""The calibrated (shape-aware) skeleton and its forward kinematics, as plain arrays.

Bone frames are the MANO link frames: at rest every one is aligned with the model
frame (flat-hand-mean convention), so a joint's offset from its parent is the rest
offset in model axes and its rotation is the pose's local rotation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, JOINT_PARENTS, HandModelData
from fsglove_sdk.rotations import axis_angle_to_matrix

TIP_PARENTS = np.array([FINGER_JOINTS[f][-1] for f in FINGERS])
"""Distal MANO joint carrying each fingertip, ``FINGERS`` order."""


@dataclass(frozen=True)
class Skeleton:
    """Rest skeleton of one hand and shape.

    Attributes:
        hand: Hand side.
        rest_joints: ``(16, 3)`` joint positions at rest, model frame, m.
        parent_p_joint: ``(16, 3)`` each joint's offset from its parent in the parent's frame, m
            (row 0: the rest wrist position in the model frame).
        distal_p_tip: ``(5, 3)`` each fingertip's offset from its distal joint, m, ``FINGERS`` order.
        betas: ``(S,)`` the shape it was built for.
    """

    hand: HandSide
    rest_joints: np.ndarray
    parent_p_joint: np.ndarray
    distal_p_tip: np.ndarray
    betas: np.ndarray


def shaped_skeleton(model: HandModelData, betas: np.ndarray) -> Skeleton:
    """The rest skeleton of ``model`` with shape ``betas`` ``(S,)``."""
    fast = FastHand(model, betas)
    rest = fast.joints_rest.copy()
    rel = rest.copy()
    rel[1:] -= rest[JOINT_PARENTS[1:]]
    tips = fast.v_shaped[model.tip_vertices()] - rest[TIP_PARENTS]
    return Skeleton(model.hand, rest, rel, tips, np.asarray(betas, dtype=float).copy())


def local_rotations(pose: np.ndarray) -> np.ndarray:
    """``(..., 16, 3, 3)`` parent-relative rotations from a ``(..., 16, 3)`` axis-angle pose."""
    return axis_angle_to_matrix(pose)


def forward_kinematics(skeleton: Skeleton, local_R: np.ndarray, world_p_wrist: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World bone poses of one frame.

    Args:
        skeleton: Rest skeleton.
        local_R: ``(16, 3, 3)`` parent-relative rotations (joint 0: the wrist in the world).
        world_p_wrist: ``(3,)`` wrist joint position, m.

    Returns:
        ``(world_R_joint (16, 3, 3), world_p_joint (16, 3), world_p_tip (5, 3))``, m.
    """
    world_R = np.empty((16, 3, 3))
    world_p = np.empty((16, 3))
    world_R[0] = local_R[0]
    world_p[0] = world_p_wrist
    for j in range(1, 16):
        p = JOINT_PARENTS[j]
        world_R[j] = world_R[p] @ local_R[j]
        world_p[j] = world_p[p] + world_R[p] @ skeleton.parent_p_joint[j]
    tips = world_p[TIP_PARENTS] + np.einsum("fij,fj->fi", world_R[TIP_PARENTS], skeleton.distal_p_tip)
    return world_R, world_p, tips
