"""Dorsal-tracker alignment: tracker world ↔ model world, and the tracker-to-wrist mount.

In each reference pose k the glove gives the wrist's orientation in the model
world, ``model_R_wrist_k``, and the tracker gives its rigid body's pose in the
tracker world, ``trackerworld_T_body_k``. With ``A' = model_R_trackerworld`` and
the mount ``body_T_wrist``::

    model_R_wrist_k = A' · trackerworld_R_body_k · body_R_wrist

The rotation axes of the pose-to-pose motions, seen in both worlds, give ``A'``
by Kabsch (with the reflection check); the mount rotation follows. The mount
offset comes from config and is refined by pivot calibration: the user turns
the hand about the wrist, so the wrist joint stays put in the tracker world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsglove_sdk.calibration.so3_mean import robust_mean_quat
from fsglove_sdk.rotations import matrix_to_axis_angle, matrix_to_quat, quat_angle, quat_to_matrix


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rotation ``R`` minimising ``Σ w ||R·source − target||²`` over ``(N, 3)`` vectors.

    The determinant check keeps ``R`` a proper rotation when the best orthogonal
    fit would be a reflection (degenerate or mirrored input).
    """
    source = np.asarray(source, dtype=float)
    target = np.asarray(target, dtype=float)
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=float)
    H = (source * w[:, None]).T @ target
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


@dataclass(frozen=True)
class DorsalAlignment:
    """Tracker alignment result.

    Attributes:
        model_R_trackerworld: ``(3, 3)`` ``A'``.
        body_T_wrist: ``(4, 4)`` wrist joint pose in the tracker rigid body's frame, m.
        rotation_residual_rad: ``(K,)`` per-pose disagreement between glove and tracker orientation, rad.
        pivot_residual_m: RMS distance of the wrist estimates from their common point, m.
    """

    model_R_trackerworld: np.ndarray
    body_T_wrist: np.ndarray
    rotation_residual_rad: np.ndarray
    pivot_residual_m: float


def align_dorsal_tracker(
    model_R_wrist: np.ndarray,
    trackerworld_R_body: np.ndarray,
    trackerworld_p_body: np.ndarray,
    mount_body_p_wrist: np.ndarray,
    mount_sigma_m: float = 0.01,
    pivot_sigma_m: float = 0.005,
) -> DorsalAlignment:
    """Solve ``A'`` and the mount from K ≥ 3 poses (rest, x-rotation, y-rotation...).

    Args:
        model_R_wrist: ``(K, 3, 3)`` wrist orientation in the model world per pose (glove).
        trackerworld_R_body: ``(K, 3, 3)`` rigid-body orientation in the tracker world per pose.
        trackerworld_p_body: ``(K, 3)`` rigid-body position in the tracker world, m.
        mount_body_p_wrist: ``(3,)`` configured wrist position in the body frame, m (the prior).
        mount_sigma_m: How far the configured mount may be off, m.
        pivot_sigma_m: How well the user keeps the wrist still while turning, m.
    """
    M = np.asarray(model_R_wrist, dtype=float)
    T = np.asarray(trackerworld_R_body, dtype=float)
    p = np.asarray(trackerworld_p_body, dtype=float)
    if M.shape[0] < 3 or T.shape != M.shape or p.shape != (M.shape[0], 3):
        raise ValueError(f"need K >= 3 matching poses; got glove {M.shape}, tracker {T.shape}, positions {p.shape}")
    # Motions relative to the first pose, as rotation vectors in each world; their cross
    # products add a third direction so two motions fix the rotation.
    model_axes = matrix_to_axis_angle(M[1:] @ M[0].T)
    tracker_axes = matrix_to_axis_angle(T[1:] @ T[0].T)
    source = np.concatenate([tracker_axes, np.cross(tracker_axes[:-1], tracker_axes[1:])])
    target = np.concatenate([model_axes, np.cross(model_axes[:-1], model_axes[1:])])
    A = kabsch(source, target)
    body_R_wrist = quat_to_matrix(robust_mean_quat(matrix_to_quat(np.swapaxes(T, -1, -2) @ A.T @ M)).quat)
    residual = quat_angle(matrix_to_quat(A @ T @ body_R_wrist), matrix_to_quat(M))

    # Pivot: p_k + R_k o = c for all k, with o pulled toward the configured mount.
    K = len(p)
    lhs = np.zeros((3 * K + 3, 6))
    rhs = np.zeros(3 * K + 3)
    for k in range(K):
        lhs[3 * k : 3 * k + 3, :3] = T[k] / pivot_sigma_m
        lhs[3 * k : 3 * k + 3, 3:] = -np.eye(3) / pivot_sigma_m
        rhs[3 * k : 3 * k + 3] = -p[k] / pivot_sigma_m
    lhs[3 * K :, :3] = np.eye(3) / mount_sigma_m
    rhs[3 * K :] = np.asarray(mount_body_p_wrist, dtype=float) / mount_sigma_m
    sol = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    offset, center = sol[:3], sol[3:]
    pivot = p + (T @ offset) - center
    body_T_wrist = np.eye(4)
    body_T_wrist[:3, :3] = body_R_wrist
    body_T_wrist[:3, 3] = offset
    return DorsalAlignment(A, body_T_wrist, residual, float(np.sqrt(np.mean(np.sum(pivot**2, axis=1)))))
