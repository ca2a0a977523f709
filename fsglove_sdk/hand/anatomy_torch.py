"""Torch twins of ``fsglove_sdk.hand.anatomy`` for optimisers (differentiable).

Same conventions: anatomical angles ``(twist, spread, bend)`` per joint, radians;
``parent_R_child = F Rz(bend) Ry(spread) Rx(twist) Fᵀ`` with ``F`` the right-hand
``model_R_joint`` frame; a left hand is the x-mirror ``M R M``, ``M = diag(-1, 1, 1)``.
"""

from __future__ import annotations

import numpy as np
import torch

from fsglove_sdk.datamodel import HandSide

_MIRROR = torch.tensor([-1.0, 1.0, 1.0])


def euler_zyx_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """``Rz(bend) Ry(spread) Rx(twist)`` ``(..., 3, 3)`` from ``(..., 3)`` (twist, spread, bend)."""
    t, s, b = angles.unbind(-1)
    ct, st, cs, ss, cb, sb = t.cos(), t.sin(), s.cos(), s.sin(), b.cos(), b.sin()
    rows = [
        torch.stack([cb * cs, cb * ss * st - sb * ct, cb * ss * ct + sb * st], -1),
        torch.stack([sb * cs, sb * ss * st + cb * ct, sb * ss * ct - cb * st], -1),
        torch.stack([-ss, cs * st, cs * ct], -1),
    ]
    return torch.stack(rows, dim=-2)


def matrix_to_euler_zyx(R: torch.Tensor) -> torch.Tensor:
    """Inverse of ``euler_zyx_to_matrix``: ``(..., 3, 3)`` → ``(..., 3)`` (twist, spread, bend)."""
    # Clamped slightly inside ±1 so asin's gradient stays finite.
    spread = -torch.asin(R[..., 2, 0].clamp(-1.0 + 1e-9, 1.0 - 1e-9))
    twist = torch.atan2(R[..., 2, 1], R[..., 2, 2])
    bend = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    return torch.stack([twist, spread, bend], dim=-1)


def _mirror(R: torch.Tensor) -> torch.Tensor:
    m = _MIRROR.to(R)
    return m[:, None] * R * m[None, :]


def anatomical_to_rotations(angles: torch.Tensor, frames: np.ndarray, hand: HandSide | str) -> torch.Tensor:
    """Joint rotations ``parent_R_child`` ``(..., 16, 3, 3)`` from angles ``(..., 16, 3)``.

    ``frames``: ``(16, 3, 3)`` right-hand anatomical frames (``joint_frames_from_skeleton``).
    """
    F = torch.as_tensor(frames, dtype=angles.dtype, device=angles.device)
    R = F @ euler_zyx_to_matrix(angles) @ F.transpose(-1, -2)
    return _mirror(R) if HandSide.parse(hand) is HandSide.LEFT else R


def rotations_to_anatomical(R: torch.Tensor, frames: np.ndarray, hand: HandSide | str) -> torch.Tensor:
    """Anatomical angles ``(..., 16, 3)`` from joint rotations ``(..., 16, 3, 3)``.

    ``frames``: ``(16, 3, 3)``, or any ``(..., 3, 3)`` that broadcasts against ``R``
    (e.g. ``(n, 3, 3)`` frames of ``n`` chosen joints with their ``(n, 3, 3)`` rotations).
    """
    if HandSide.parse(hand) is HandSide.LEFT:
        R = _mirror(R)
    F = torch.as_tensor(frames, dtype=R.dtype, device=R.device)
    return matrix_to_euler_zyx(F.transpose(-1, -2) @ R @ F)
