"""Robust averaging of orientations, for the reference-pose holds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsglove_sdk.rotations import quat_angle, quat_normalize


@dataclass(frozen=True)
class OrientationMean:
    """A robust mean orientation and how much the samples spread around it.

    Attributes:
        quat: ``(4,)`` mean, w,x,y,z.
        spread_rad: RMS geodesic distance of the inlier samples to the mean, rad.
        max_rad: Largest distance of any sample to the mean, rad.
        inliers: Number of samples with full weight.
    """

    quat: np.ndarray
    spread_rad: float
    max_rad: float
    inliers: int


def _eigen_mean(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Markley's weighted quaternion mean: top eigenvector of Σ w q qᵀ (sign-invariant)."""
    M = (q * w[:, None]).T @ q
    _, vecs = np.linalg.eigh(M)
    return quat_normalize(vecs[:, -1])


def robust_mean_quat(q: np.ndarray, huber_rad: float = np.deg2rad(2.0), iterations: int = 5) -> OrientationMean:
    """Robust mean of unit quaternions ``(N, 4)``; q and −q count as the same orientation.

    Iteratively reweighted (Huber on the geodesic distance) eigen-mean, so a few
    samples taken while the hand twitched do not pull the result.
    """
    q = quat_normalize(np.asarray(q, dtype=float))
    if q.ndim != 2 or q.shape[0] == 0 or q.shape[1] != 4:
        raise ValueError(f"expected (N, 4) quaternions with N > 0, got shape {q.shape}")
    w = np.ones(len(q))
    mean = _eigen_mean(q, w)
    for _ in range(iterations):
        d = quat_angle(q, mean)
        w = np.where(d <= huber_rad, 1.0, huber_rad / np.maximum(d, 1e-12))
        mean = _eigen_mean(q, w)
    d = quat_angle(q, mean)
    inl = d <= huber_rad
    spread = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float(np.sqrt(np.mean(d**2)))
    return OrientationMean(mean, spread, float(d.max()), int(inl.sum()))
