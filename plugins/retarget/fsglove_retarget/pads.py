"""Fingertip pads as capsules, and the gap between two of them: pure numpy.

A robot finger's contact surface (its pad) is a capsule fixed to the finger's
tip link: a segment ``start → end`` in the tip link frame, m, swept by a sphere
of ``radius``. The gap between two pads is the distance between their segments
minus both radii: positive apart, zero at touching surfaces, negative when they
interpenetrate (its magnitude is then the penetration depth).

LEAP facts (the official URDF, MIT licence): each long fingertip link
(``fingertip``, ``fingertip_2``, ``fingertip_3``) carries a plate box centred at
(0, −0.017, 0.015) of size 0.020 × 0.006 × 0.030 m and its soft tip, which ends at
the tip link ``*_tip_head`` (0, −0.048, 0.015); the thumb's ``thumb_fingertip``
has a box at (0, −0.0085, −0.015) of size 0.020 × 0.036 × 0.024 m and ends at
``thumb_tip_head`` (0, −0.060, −0.015). Each pad is a capsule as thick as those
boxes (radius 10 mm), on their centre line, from the box centre to one radius
short of the tip head, so its far cap passes through the tip head. The palmar side
is −x of the tip frames: the last joint's axis (0, 0, −1) crossed with the tip offset
(the way the tip moves as the finger flexes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pad:
    """One fingertip pad: a capsule in the finger's tip link frame.

    Attributes:
        start, end: ``(3,)`` segment end points, tip link frame, m (distinct); ``end`` is the distal one.
        radius: Capsule radius, m (> 0).
        normal: ``(3,)`` unit palmar direction (the side that meets another pad in a pinch), tip link frame.
    """

    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius: float
    normal: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not self.radius > 0.0:
            raise ValueError(f"Pad.radius must be > 0 m, got {self.radius}")
        if np.linalg.norm(np.subtract(self.end, self.start)) < 1e-6:
            raise ValueError(f"Pad: start {self.start} and end {self.end} must be distinct points")
        if abs(np.linalg.norm(self.normal) - 1.0) > 1e-6:
            raise ValueError(f"Pad.normal must be a unit vector, got {self.normal}")


_LEAP_RADIUS = 0.010
_LEAP_PALMAR = (-1.0, 0.0, 0.0)
_LEAP_FINGER_PAD = Pad((0.0, -0.017 + 0.048, 0.0), (0.0, _LEAP_RADIUS, 0.0), _LEAP_RADIUS, _LEAP_PALMAR)
_LEAP_THUMB_PAD = Pad((0.0, -0.0085 + 0.060, 0.0), (0.0, _LEAP_RADIUS, 0.0), _LEAP_RADIUS, _LEAP_PALMAR)

LEAP_PADS = {"thumb": _LEAP_THUMB_PAD, "index": _LEAP_FINGER_PAD, "middle": _LEAP_FINGER_PAD, "ring": _LEAP_FINGER_PAD}
"""LEAP pads in each ``*_tip_head`` frame (the tip links are translated, not rotated, from the fingertip links)."""


def closest_points(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of segments ``a0→a1`` and ``b0→b1``, each ``(..., 3)``, m (non-degenerate segments).

    Returns ``(pa, pb)``, ``(..., 3)`` each: the point on segment a and on segment b.
    """
    a0, a1, b0, b1 = (np.asarray(v, dtype=float) for v in (a0, a1, b0, b1))
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    denom = a * e - b * b
    # Parallel segments (denom ≈ 0): any s works; s = 0 then the clamp below picks the closest t.
    s = np.where(denom > 1e-12 * a * e, np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / e
    s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    return a0 + s[..., None] * d1, b0 + t[..., None] * d2


def capsule_gap(a0: np.ndarray, a1: np.ndarray, ra: float, b0: np.ndarray, b1: np.ndarray, rb: float) -> np.ndarray:
    """``(...)`` signed surface gap of two capsules (segments ``(..., 3)``, radii m): < 0 is penetration depth."""
    pa, pb = closest_points(a0, a1, b0, b1)
    return np.linalg.norm(pa - pb, axis=-1) - ra - rb


def pad_segment(pad: Pad, world_R_tip: np.ndarray, world_p_tip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World end points ``(..., 3)`` of ``pad`` on tip frames ``world_R_tip (..., 3, 3)``, ``world_p_tip (..., 3)``."""
    R = np.asarray(world_R_tip, dtype=float)
    p = np.asarray(world_p_tip, dtype=float)
    return p + R @ np.asarray(pad.start), p + R @ np.asarray(pad.end)
