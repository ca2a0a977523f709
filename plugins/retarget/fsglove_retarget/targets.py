"""Human → robot fingertip targets: pure numpy on keypoints, no robot library.

Frames: the human *wrist frame* is the hand model's rest frame carried by the
wrist (origin at the wrist joint; a point ``x`` of the model world is
``world_R_wrist.T @ (x - world_p_wrist)``). The robot *palm frame* is the
config's palm link. A *canonical palm frame* (columns: forward along the
fingers, across from the first to the last long finger's base, and their cross
product) is built on both hands from their rest geometry, which aligns the two
without per-robot hand tuning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, KP_TIPS, KP_WRIST, HandModelData
from fsglove_sdk.rotations import axis_angle_to_matrix


FINGER_KEYPOINTS = {finger: (KP_TIPS[i] - 3, KP_TIPS[i] - 2, KP_TIPS[i] - 1, KP_TIPS[i]) for i, finger in enumerate(FINGERS)}
"""OpenPose keypoints of each finger, base (MCP; CMC for the thumb) to tip."""

_PROXIMAL, _MIDDLE, _DISTAL = (np.array([FINGER_JOINTS[f][k] for f in FINGERS]) for k in range(3))
_DISTAL_KP = np.array([FINGER_KEYPOINTS[f][2] for f in FINGERS])

MIRROR_X = np.array([-1.0, 1.0, 1.0])
"""Multiply wrist-frame points by this to swap a left hand for a right one (DESIGN §3: the x-mirror)."""


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation of one quaternion ``(4,)`` w,x,y,z (normalised here).

    The per-frame path rotates a single quaternion; this scalar form costs a few µs where the
    batched ``fsglove_sdk.rotations`` functions spend tens on array bookkeeping.
    """
    w, x, y, z = (float(v) for v in q)
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n if n > 0.0 else 0.0
    return np.array([
        [1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
        [s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x)],
        [s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)],
    ])  # fmt: skip


def wrist_frame_points(world_p: np.ndarray, world_q_wrist: np.ndarray, world_p_wrist: np.ndarray) -> np.ndarray:
    """``(..., 3)`` model-world points, m, expressed in the wrist frame."""
    world_R_wrist = quat_matrix(np.asarray(world_q_wrist, dtype=float))
    return (np.asarray(world_p, dtype=float) - world_p_wrist) @ world_R_wrist


def canonical_palm_frame(bases: np.ndarray, tips: np.ndarray) -> np.ndarray:
    """``(3, 3)`` frame (columns forward, across, normal) from ``(F, 3)`` long-finger bases and tips at rest, F ≥ 2."""
    forward = tips.mean(0) - bases.mean(0)
    forward /= np.linalg.norm(forward)
    across = bases[-1] - bases[0]
    across = across - forward * (across @ forward)
    across /= np.linalg.norm(across)
    return np.column_stack([forward, across, np.cross(forward, across)])


def smoothstep(distance: float, full: float, released: float) -> float:
    """1 at ``distance ≤ full``, 0 at ``≥ released``, C¹-smooth between (the pinch blend); floats, per frame."""
    x = min(1.0, max(0.0, (released - distance) / (released - full)))
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class HumanSkeleton:
    """One user's rest hand in the wrist frame, from the hand model and their shape.

    Attributes:
        rest_keypoints: ``(21, 3)`` rest keypoints, wrist frame (x-mirrored when ``mirrored``), m.
        finger_length: Finger → summed bone length base→tip, m.
        pulp_vertices: Per finger (``FINGERS`` order) ``(V, 3)`` pulp patch vertices relative to the distal joint,
            in the distal link's rest frame of the hand's own model (never mirrored), m.
        mirrored: True when the skeleton was x-mirrored to match a robot of the other side.
    """

    rest_keypoints: np.ndarray
    finger_length: dict[str, float]
    pulp_vertices: tuple[np.ndarray, ...]
    mirrored: bool


def human_skeleton(model: HandModelData, betas: np.ndarray, mirror: bool = False) -> HumanSkeleton:
    """The rest skeleton of shape ``betas`` ``(S,)``; ``mirror`` flips x (left ↔ right)."""
    hand = FastHand(model, betas)
    _, joints, kp = hand.forward(np.zeros((16, 3)), with_vertices=False)
    rest = kp - joints[KP_WRIST]
    lengths = {f: float(np.linalg.norm(np.diff(rest[list(FINGER_KEYPOINTS[f])], axis=0), axis=1).sum()) for f in FINGERS}
    patches = tuple(hand.v_shaped[model.vertex_groups[f"pulp_{f}"]] - hand.joints_rest[FINGER_JOINTS[f][2]] for f in FINGERS)
    if mirror:
        rest = rest * MIRROR_X
    return HumanSkeleton(rest, lengths, patches, mirror)


def distal_rotations(pose: np.ndarray) -> np.ndarray:
    """``(5, 3, 3)`` distal link rotations in the wrist frame (``FINGERS`` order) from the ``(16, 3)`` pose."""
    R = axis_angle_to_matrix(pose)
    return R[_PROXIMAL] @ R[_MIDDLE] @ R[_DISTAL]


class PulpPatches:
    """The thumb's pulp patch against some fingers' patches, of one skeleton: ``gaps`` per frame.

    The patches move rigidly with their distal links (the pulp is far from any joint, where
    skinning barely blends). The vertices are stacked once here so a frame is a few array calls.

    Args:
        skeleton: The user's rest skeleton (its ``pulp_vertices``).
        fingers: The fingers paired with the thumb, order of ``gaps``' output.
    """

    def __init__(self, skeleton: HumanSkeleton, fingers: list[str]) -> None:
        index = [FINGERS.index(f) for f in fingers]
        sizes = [len(skeleton.pulp_vertices[i]) for i in index]
        self._owner = np.repeat(index, sizes)
        self._owner_kp = _DISTAL_KP[self._owner]
        self._vertices = np.concatenate([skeleton.pulp_vertices[i] for i in index])[:, :, None]
        self._starts = np.cumsum([0] + sizes[:-1])
        self._thumb = skeleton.pulp_vertices[FINGERS.index("thumb")]
        self._thumb_kp = _DISTAL_KP[FINGERS.index("thumb")]

    def gaps(self, wrist_kp: np.ndarray, wrist_R_distal: np.ndarray) -> np.ndarray:
        """``(F,)`` closest approach of the thumb patch to each finger's patch, m (0 when they touch).

        ``wrist_kp (21, 3)`` wrist-frame keypoints, ``wrist_R_distal (5, 3, 3)`` from ``distal_rotations``.
        """
        # Both patches relative to the thumb's distal joint, so |a|² + |b|² − 2a·b stays well conditioned.
        thumb = self._thumb @ wrist_R_distal[0].T
        others = (wrist_kp[self._owner_kp] - wrist_kp[self._thumb_kp]) + np.matmul(wrist_R_distal[self._owner], self._vertices)[:, :, 0]
        d2 = np.einsum("ij,ij->i", thumb, thumb)[:, None] + np.einsum("ij,ij->i", others, others)[None, :] - 2.0 * (thumb @ others.T)
        return np.sqrt(np.maximum(np.minimum.reduceat(d2.min(axis=0), self._starts), 0.0))


def scaled_targets(wrist_kp: np.ndarray, base_kp: np.ndarray, tip_kp: np.ndarray, palm_R_human: np.ndarray,
                   robot_base: np.ndarray, scale: np.ndarray) -> np.ndarray:  # fmt: skip
    """``(F, 3)`` robot fingertip targets in the palm frame, m.

    Each robot finger's target is its base plus the driving human finger's base→tip vector
    (wrist frame), turned into the palm frame and scaled by robot/human finger length:
    ``palm_p_tip = palm_p_base + s · palm_R_human · (h_tip − h_base)``.

    Args:
        wrist_kp: ``(21, 3)`` keypoints in the wrist frame, m.
        base_kp, tip_kp: ``(F,)`` keypoint indices of each driving human finger's base and tip.
        palm_R_human: ``(3, 3)`` rotation from the human wrist frame to the robot palm frame.
        robot_base: ``(F, 3)`` each robot finger's base in the palm frame, m.
        scale: ``(F,)`` length ratio robot/human of each finger.
    """
    return robot_base + scale[:, None] * ((wrist_kp[tip_kp] - wrist_kp[base_kp]) @ palm_R_human.T)
