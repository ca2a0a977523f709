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

PAD_OFFSET_M = 1.0
"""Added to the distance of padding pairs: their softmax weight is exp(−2000), i.e. zero."""


def soft_min_distance(a: torch.Tensor, b: torch.Tensor, tau: float = TAU_M, pair_offset: torch.Tensor | None = None) -> torch.Tensor:
    """Smooth closest approach ``(...)`` between point sets ``(..., N, 3)`` and ``(..., M, 3)``, m (≥ the true minimum).

    ``pair_offset``: optional ``(..., N, M)`` added to the pair distances before the
    softmax only (``PAD_OFFSET_M`` on padding rows / columns excludes them).
    """
    d = ((a[..., :, None, :] - b[..., None, :, :]) ** 2).sum(-1).add(1e-12).sqrt()
    logits = -d if pair_offset is None else -(d + pair_offset)
    w = torch.softmax(logits.flatten(-2) / tau, dim=-1)
    return (w * d.flatten(-2)).sum(-1)


def soft_closest_offset(a: torch.Tensor, b: torch.Tensor, tau: float = TAU_M, pair_offset: torch.Tensor | None = None) -> torch.Tensor:
    """Softmax-weighted mean of the pair offsets ``a_i − b_j`` ``(..., 3)``, m, with the weights of ``soft_min_distance``.

    Its norm is at most ``soft_min_distance`` and is zero where the patches touch;
    unlike the distance it is smooth through zero, so Gauss–Newton models it well.
    """
    diff = a[..., :, None, :] - b[..., None, :, :]
    d = (diff**2).sum(-1).add(1e-12).sqrt()
    logits = -d if pair_offset is None else -(d + pair_offset)
    w = torch.softmax(logits.flatten(-2) / tau, dim=-1)
    return (w[..., None] * diff.flatten(-3, -2)).sum(-2)
