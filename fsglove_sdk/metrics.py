"""Accuracy metrics for hand poses, meshes and shapes (numpy; trimesh only for point-to-mesh).

All distances are metres, angles radians. Leading batch axes ``...`` broadcast.
"""

from __future__ import annotations

import numpy as np

from fsglove_sdk.hand.model_data import KP_TIPS, KP_WRIST
from fsglove_sdk.rotations import axis_angle_to_quat, quat_conjugate, quat_multiply, quat_normalize

_CHUNK_ELEMENTS = 1 << 20


def _pair(a: np.ndarray, b: np.ndarray, last: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim < 1 or a.shape[-1] != last or b.ndim < 1 or b.shape[-1] != last:
        raise ValueError(f"{what}: expected arrays ending in {last}, got shapes {a.shape} and {b.shape}")
    try:
        np.broadcast_shapes(a.shape, b.shape)
    except ValueError:
        raise ValueError(f"{what}: shapes {a.shape} and {b.shape} do not broadcast") from None
    return a, b


def joint_angle_error(est: np.ndarray, true: np.ndarray, quaternions: bool = False) -> np.ndarray:
    """Geodesic angle between estimated and true per-joint rotations, radians in ``[0, π]``.

    Args:
        est, true: ``(..., J, 3)`` axis-angle, or ``(..., J, 4)`` unit quaternions
            (w, x, y, z) when ``quaternions`` is true; for MANO ``J = 16``.

    Returns:
        ``(..., J)`` angles of ``true⁻¹ · est``.
    """
    est, true = _pair(est, true, 4 if quaternions else 3, "joint_angle_error")
    if not quaternions:
        est, true = axis_angle_to_quat(est), axis_angle_to_quat(true)
    delta = quat_multiply(quat_conjugate(quat_normalize(true)), quat_normalize(est))
    # atan2 of the vector and scalar parts keeps small angles accurate, unlike arccos.
    return 2.0 * np.arctan2(np.linalg.norm(delta[..., 1:], axis=-1), np.abs(delta[..., 0]))


def mesh_error(v_est: np.ndarray, v_true: np.ndarray) -> np.ndarray:
    """Per-vertex Euclidean error ``(..., V)``, m, between ``(..., V, 3)`` vertex arrays."""
    v_est, v_true = _pair(v_est, v_true, 3, "mesh_error")
    return np.linalg.norm(v_est - v_true, axis=-1)


def keypoint_error(kp_est: np.ndarray, kp_true: np.ndarray, wrist_relative: bool = False) -> np.ndarray:
    """Per-keypoint error ``(..., K)``, m, between ``(..., K, 3)`` keypoint arrays.

    With ``wrist_relative`` each set is first translated so its wrist
    (``KP_WRIST``) is at the origin, removing global translation error.
    """
    kp_est, kp_true = _pair(kp_est, kp_true, 3, "keypoint_error")
    if wrist_relative:
        kp_est = kp_est - kp_est[..., KP_WRIST : KP_WRIST + 1, :]
        kp_true = kp_true - kp_true[..., KP_WRIST : KP_WRIST + 1, :]
    return np.linalg.norm(kp_est - kp_true, axis=-1)


def fingertip_error(kp_est: np.ndarray, kp_true: np.ndarray, wrist_relative: bool = False) -> np.ndarray:
    """Error of the five fingertips ``(..., 5)``, m, ``FINGERS`` order, from 21-keypoint arrays ``(..., 21, 3)``."""
    return keypoint_error(kp_est, kp_true, wrist_relative)[..., list(KP_TIPS)]


def nearest_distances(points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Distance from each of ``points`` ``(N, 3)`` to its nearest of ``targets`` ``(M, 3)``: ``(N,)``, m.

    Brute force in chunks of points, so memory stays bounded for large clouds.
    """
    points = np.asarray(points, dtype=float)
    targets = np.asarray(targets, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or targets.ndim != 2 or targets.shape[1] != 3:
        raise ValueError(f"expected (N, 3) and (M, 3) point arrays, got {points.shape} and {targets.shape}")
    if targets.shape[0] == 0:
        raise ValueError("no target points to measure against")
    out = np.empty(points.shape[0])
    # Differences rather than the |p|²+|t|²-2p·t expansion: exact near zero distance.
    step = max(1, _CHUNK_ELEMENTS // max(targets.shape[0], 1))
    for start in range(0, points.shape[0], step):
        diff = points[start : start + step, None, :] - targets[None, :, :]
        out[start : start + step] = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff).min(axis=1))
    return out


def pinch_distance(vertices: np.ndarray, group_a: np.ndarray, group_b: np.ndarray) -> np.ndarray:
    """Closest approach between two vertex groups of posed meshes, m.

    Args:
        vertices: ``(..., V, 3)`` posed vertices.
        group_a, group_b: Vertex indices, e.g. ``vertex_groups["pulp_thumb"]`` and
            ``vertex_groups["pulp_index"]`` (pulp patches), or single tip vertices.

    Returns:
        ``(...)`` minimum distance over all vertex pairs (0 when the pads touch).
    """
    vertices = np.asarray(vertices, dtype=float)
    a = vertices[..., np.asarray(group_a, dtype=int), :]
    b = vertices[..., np.asarray(group_b, dtype=int), :]
    if a.shape[-2] == 0 or b.shape[-2] == 0:
        raise ValueError("pinch_distance: empty vertex group")
    gaps = np.linalg.norm(a[..., :, None, :] - b[..., None, :, :], axis=-1)
    return gaps.min(axis=(-2, -1))


def chamfer_point_to_vertices(points: np.ndarray, vertices: np.ndarray, squared: bool = False) -> float:
    """Unidirectional chamfer distance from a (partial) point cloud to mesh vertices, m.

    The mean over ``points`` ``(N, 3)`` of the distance to the nearest of
    ``vertices`` ``(V, 3)`` (or of its square, m², with ``squared``). One-sided
    on purpose: a partial scan must not be penalised for the mesh it does not see.
    """
    distances = nearest_distances(points, vertices)
    if distances.size == 0:
        raise ValueError("chamfer_point_to_vertices: empty point cloud")
    return float(np.mean(distances**2 if squared else distances))


def point_to_mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unsigned distance from ``points`` ``(N, 3)`` to the triangle mesh surface ``(V, 3)``/``(F, 3)``: ``(N,)``, m."""
    import trimesh

    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"point_to_mesh_distance: expected (N, 3) points, got {points.shape}")
    faces = np.asarray(faces)
    vertices = np.asarray(vertices, dtype=float)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.size == 0:
        raise ValueError(f"point_to_mesh_distance: expected (F, 3) faces, got {faces.shape}")
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise ValueError(f"point_to_mesh_distance: faces index vertices outside 0..{vertices.shape[0] - 1}")
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    _, distance, _ = trimesh.proximity.closest_point(mesh, points)
    return np.asarray(distance, dtype=float)
