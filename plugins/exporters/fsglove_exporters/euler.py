"""Tait-Bryan Euler angles in any axis order (numpy, batched).

``order = "ZXY"`` means ``R = Rz(a) · Rx(b) · Ry(c)`` (intrinsic, the multiplication
order, as BVH ``CHANNELS Zrotation Xrotation Yrotation`` defines it).
"""

from __future__ import annotations

import numpy as np

_AXES = {"X": 0, "Y": 1, "Z": 2}


def parse_order(order: str) -> tuple[int, int, int]:
    """Axis indices of ``order`` (three distinct letters of XYZ); ``ValueError`` otherwise."""
    letters = order.strip().upper()
    if len(letters) != 3 or set(letters) != set("XYZ"):
        raise ValueError(f"rotation order {order!r}: expected three distinct axes such as 'ZXY' or 'XYZ'")
    i, j, k = (_AXES[c] for c in letters)
    return i, j, k


def matrix_to_euler(R: np.ndarray, order: str) -> np.ndarray:
    """``(..., 3)`` angles (a, b, c) in radians with ``R = R_i(a) R_j(b) R_k(c)`` for ``R`` ``(..., 3, 3)``."""
    i, j, k = parse_order(order)
    # +1 for a cyclic order (XYZ, YZX, ZXY), -1 otherwise.
    e = 1.0 if (j - i) % 3 == 1 else -1.0
    b = np.arcsin(np.clip(e * R[..., i, k], -1.0, 1.0))
    a = np.arctan2(-e * R[..., j, k], R[..., k, k])
    c = np.arctan2(-e * R[..., i, j], R[..., i, i])
    return np.stack([a, b, c], axis=-1)


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation by ``angle`` (rad) about model axis ``axis`` (0 x, 1 y, 2 z)."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    p, q = [a for a in range(3) if a != axis]
    R[..., axis, axis] = 1.0
    R[..., p, p], R[..., q, q] = c, c
    R[..., p, q], R[..., q, p] = -s, s
    if axis == 1:
        R[..., p, q], R[..., q, p] = s, -s
    return R


def euler_to_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """Inverse of ``matrix_to_euler``."""
    angles = np.asarray(angles, dtype=float)
    i, j, k = parse_order(order)
    return axis_rotation(i, angles[..., 0]) @ axis_rotation(j, angles[..., 1]) @ axis_rotation(k, angles[..., 2])
