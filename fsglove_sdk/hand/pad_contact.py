"""Smooth closest approach between two vertex patches of a posed hand (torch).

The pinch contact measure used by the simulated pinches and the shape
calibration: a softmax-weighted mean of all pairwise vertex distances with
length scale ``tau``. It lies between the true closest-vertex distance and the
mean distance, tends to the closest distance as ``tau`` → 0, is never negative,
and is smooth, so optimisers can drive it to zero. Being unsigned it cannot see
interpenetration: poses that close the pads from outside stop at first touch.
"""

from __future__ import annotations

import torch

TAU_M = 5e-4
"""Soft-min length scale, m."""


def soft_min_distance(a: torch.Tensor, b: torch.Tensor, tau: float = TAU_M) -> torch.Tensor:
    """Smooth closest approach ``(...)`` between point sets ``(..., N, 3)`` and ``(..., M, 3)``, m (≥ the true minimum)."""
    d = ((a[..., :, None, :] - b[..., None, :, :]) ** 2).sum(-1).add(1e-12).sqrt().flatten(-2)
    w = torch.softmax(-d / tau, dim=-1)
    return (w * d).sum(-1)
