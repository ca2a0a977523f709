"""Quaternion and rotation algebra on numpy arrays, batched over leading axes.

Quaternions are scalar-first ``(..., 4)`` = ``(w, x, y, z)``, unit norm, Hamilton
product. ``quat_multiply(a_q_b, b_q_c) = a_q_c``. Rotation matrices are
``(..., 3, 3)``; axis-angle vectors ``(..., 3)`` in radians.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(..., 4)``, hemisphere with ``w >= 0``."""
    q = np.asarray(q, dtype=float)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _EPS)
    return np.where(q[..., :1] < 0, -q, q)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion ``(..., 4)``."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of ``(..., 4)`` arrays (broadcasting)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    # Writing into one preallocated array avoids the stack copy (this runs per frame).
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from unit quaternions ``(..., 4)``."""
    q = np.asarray(q, dtype=float)
    # Dividing by |q|² instead of normalising first gives the same matrix; the entries go
    # into one preallocated array (this runs per frame).
    s = 2.0 / np.maximum(np.sum(q * q, axis=-1), _EPS)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xs, ys, zs = x * s, y * s, z * s
    wx, wy, wz = w * xs, w * ys, w * zs
    xx, xy, xz = x * xs, x * ys, x * zs
    yy, yz, zz = y * ys, y * zs, z * zs
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = 1.0 - (yy + zz), xy - wz, xz + wy
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = xy + wz, 1.0 - (xx + zz), yz - wx
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = xz - wy, yz + wx, 1.0 - (xx + yy)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` (``w >= 0``) from rotation matrices ``(..., 3, 3)``.

    Uses the largest-diagonal branch per element, so it is stable near 180°.
    """
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    cands = np.stack(
        [
            np.stack([1 + trace, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1),
            np.stack([R[..., 2, 1] - R[..., 1, 2], 1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0]], -1),
            np.stack([R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1]], -1),
            np.stack([R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )
    branch = np.argmax(np.stack([trace, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cands, branch[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def axis_angle_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` from axis-angle vectors ``(..., 3)``, radians."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x -> 1/2 as x -> 0; the series keeps small angles exact.
    scale = np.where(angle > 1e-8, np.sin(half) / np.maximum(angle, _EPS), 0.5 - angle**2 / 48.0)
    return np.concatenate([np.cos(half), rotvec * scale], axis=-1)


def quat_to_axis_angle(q: np.ndarray) -> np.ndarray:
    """Axis-angle vectors ``(..., 3)``, radians, angle in ``[0, π]``, from quaternions ``(..., 4)``."""
    q = np.asarray(q, dtype=float)
    # The hemisphere flip (w < 0 → −q) keeps the angle in [0, π]; norms cancel in the ratio.
    sign = np.where(q[..., :1] < 0, -1.0, 1.0)
    vec = q[..., 1:] * sign
    w = np.abs(q[..., :1])
    sin_half = np.sqrt(np.sum(vec * vec, axis=-1, keepdims=True))
    angle = 2.0 * np.arctan2(sin_half, w)
    norm = np.sqrt(sin_half**2 + w**2)
    # angle / sin(angle/2) → 2 / |q| as the angle → 0.
    scale = np.where(sin_half > 1e-8 * norm, angle / np.maximum(sin_half, 1e-300), 2.0 / np.maximum(norm, 1e-300))
    return vec * scale


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from axis-angle ``(..., 3)``, radians (Rodrigues)."""
    aa = np.asarray(rotvec, dtype=float)
    x, y, z = aa[..., 0], aa[..., 1], aa[..., 2]
    theta2 = x * x + y * y + z * z
    small = theta2 < 1e-8
    t2 = np.where(small, 1.0, theta2)
    theta = np.sqrt(t2)
    # R = I + a K + b K², K² = v vᵀ − |v|² I; series terms keep small angles exact.
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / t2)
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    bxx, byy, bzz = b * x * x, b * y * y, b * z * z
    # Entries written into one preallocated array (this runs per frame).
    R = np.empty(aa.shape[:-1] + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = 1.0 - (byy + bzz), bxy - az, bxz + ay
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = bxy + az, 1.0 - (bxx + bzz), byz - ax
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = bxz - ay, byz + ax, 1.0 - (bxx + byy)
    return R


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """Axis-angle ``(..., 3)`` from rotation matrices ``(..., 3, 3)``."""
    return quat_to_axis_angle(matrix_to_quat(R))


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle between orientations ``a`` and ``b`` ``(..., 4)``, radians in ``[0, π]``."""
    d = np.abs(np.sum(quat_normalize(a) * quat_normalize(b), axis=-1))
    return 2.0 * np.arccos(np.clip(d, -1.0, 1.0))


def quat_slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical interpolation from ``a`` (t=0) to ``b`` (t=1), shortest path, ``(..., 4)``."""
    a = quat_normalize(a)
    b = quat_normalize(b)
    t = np.asarray(t, dtype=float)[..., None] if np.ndim(t) else float(t)
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(near, 1.0, sin_theta))
    wb = np.where(near, t, np.sin(t * theta) / np.where(near, 1.0, sin_theta))
    return quat_normalize(wa * a + wb * b)


def quat_from_euler_xyz(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Quaternion of intrinsic z-y'-x'' Euler angles (yaw, pitch, roll), radians.

    This is the HI229's (and aerospace) convention: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
    """
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quat_to_euler_xyz(q: np.ndarray) -> np.ndarray:
    """``(..., 3)`` roll, pitch, yaw (radians) with ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)
