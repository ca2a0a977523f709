"""Applying a calibration per frame: 16 IMU quaternions → the 48-DoF MANO pose.

``model_q_link_i = model_q_imuworld_i ⊗ imuworld_q_imu_i ⊗ link_q_imu_i*`` is linear in
the reading, so each IMU's two fixed factors fold into one 4×4 matrix and the
whole step is one product; the joint rotations follow as ``q_parent* ⊗ q_child``.
Quaternion algebra keeps the per-frame cost low (DESIGN §10).
"""

from __future__ import annotations

import numpy as np

from fsglove_sdk.hand.model_data import JOINT_PARENTS
from fsglove_sdk.rotations import matrix_to_quat, quat_to_axis_angle


def _left_matrix(q: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` with ``L(a) @ b = a ⊗ b``."""
    w, x, y, z = (q[..., i] for i in range(4))
    return np.stack(
        [np.stack([w, -x, -y, -z], -1), np.stack([x, w, -z, y], -1), np.stack([y, z, w, -x], -1), np.stack([z, -y, x, w], -1)],
        -2,
    )


def _right_matrix(q: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` with ``R(b) @ a = a ⊗ b``."""
    w, x, y, z = (q[..., i] for i in range(4))
    return np.stack(
        [np.stack([w, -x, -y, -z], -1), np.stack([x, w, z, -y], -1), np.stack([y, -z, w, x], -1), np.stack([z, y, -x, w], -1)],
        -2,
    )


class ImuToPose:
    """Precomputed per-IMU factors of a calibration.

    Args:
        model_R_imuworld: ``(16, 3, 3)`` world alignment ``A_i``.
        link_R_imu: ``(16, 3, 3)`` installation ``C_i``.
    """

    def __init__(self, model_R_imuworld: np.ndarray, link_R_imu: np.ndarray) -> None:
        a = matrix_to_quat(model_R_imuworld)
        c_conj = matrix_to_quat(link_R_imu) * np.array([1.0, -1.0, -1.0, -1.0])
        self._M = _left_matrix(a) @ _right_matrix(c_conj)

    def link_quats(self, imuworld_q_imu: np.ndarray) -> np.ndarray:
        """``(..., 16, 4)`` model-frame link orientations from ``(..., 16, 4)`` readings."""
        return np.einsum("kij,...kj->...ki", self._M, imuworld_q_imu)

    def pose(self, imuworld_q_imu: np.ndarray) -> np.ndarray:
        """``(..., 16, 3)`` axis-angle pose: joint 0 = wrist in the model world, others parent-relative."""
        return pose_from_link_quats(self.link_quats(np.asarray(imuworld_q_imu, dtype=float)))


_PARENTS = np.where(JOINT_PARENTS < 0, 0, JOINT_PARENTS)


def pose_from_link_quats(model_q_link: np.ndarray) -> np.ndarray:
    """``(..., 16, 3)`` axis-angle pose from ``(..., 16, 4)`` link orientations in the model frame.

    Joint 0 is the wrist's orientation in the model world, the others ``q_parent* ⊗ q_child``.
    """
    link = model_q_link
    p = link[..., _PARENTS, :]
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = link[..., 0], link[..., 1], link[..., 2], link[..., 3]
    local = np.empty_like(link)
    # p* ⊗ q, written out: the conjugate folds into the signs.
    local[..., 0] = pw * qw + px * qx + py * qy + pz * qz
    local[..., 1] = pw * qx - px * qw - py * qz + pz * qy
    local[..., 2] = pw * qy + px * qz - py * qw - pz * qx
    local[..., 3] = pw * qz - px * qy + py * qx - pz * qw
    local[..., 0, :] = link[..., 0, :]
    return quat_to_axis_angle(local)
