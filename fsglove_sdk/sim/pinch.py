"""Ground-truth thumb-to-finger pinches for a simulated subject's shape.

The thumb and the chosen finger start from a natural pinch posture (jittered
by the rng, so no two pinches are alike) and are then closed onto each other:
their anatomical angles are optimised, within ``JOINT_LIMITS``, until the
smooth closest approach of the two pulp patches
(``fsglove_sdk.hand.pad_contact``) is zero. Starting open and held near the start
by a posture prior, the pads stop where they first meet instead of sinking in.
The other fingers rest in a jittered relaxed curl. Torch, float64, Levenberg–Marquardt on [gap, posture]
residuals with only the two pulp patches posed (``PatchKinematics``);
deterministic for an rng state.
"""

from __future__ import annotations

import numpy as np
import torch

from fsglove_sdk.calibration.contacts import PINCH_FINGERS, pinch_contact
from fsglove_sdk.calibration.least_squares import levenberg_marquardt, single_thread
from fsglove_sdk.hand.anatomy import JOINT_LIMITS, anatomical_to_pose, model_joint_frames
from fsglove_sdk.hand.anatomy_torch import anatomical_to_rotations
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, NUM_JOINTS, HandModelData
from fsglove_sdk.hand.pad_contact import soft_closest_offset, soft_min_distance
from fsglove_sdk.hand.patch_kinematics import PatchKinematics

_D = np.deg2rad
PINCH_START = {
    "thumb": {"index": (20, 20, 25, 0, 0, 15, 0, 0, 15), "middle": (25, 25, 35, 0, 0, 20, 0, 0, 20),
              "ring": (30, 30, 40, 0, 0, 25, 0, 0, 25), "little": (35, 35, 45, 0, 0, 30, 0, 0, 30)},
    "finger": (0, 0, 45, 0, 0, 45, 0, 0, 20),
}  # fmt: skip
"""Natural pinch starts, degrees, (twist, spread, bend) × (proximal, middle, distal) joints."""

RELAXED_BEND_DEG = (10.0, 10.0, 5.0)
"""Bend of the idle fingers' MCP / PIP / DIP, degrees."""

GAP_SCALE_M = 1e-4
"""The pad gap is weighted as a residual of this size against the posture prior."""

POSTURE_SIGMA_RAD = _D(20.0)
"""How far the optimised angles may comfortably move from the jittered start, rad."""


def _start_angles(finger: str, rng: np.random.Generator, imprecision: float) -> np.ndarray:
    angles = np.zeros((NUM_JOINTS, 3))
    for other in FINGERS[1:]:
        angles[list(FINGER_JOINTS[other]), 2] = _D(RELAXED_BEND_DEG)
    angles[list(FINGER_JOINTS["thumb"])] = _D(np.reshape(PINCH_START["thumb"][finger], (3, 3)))
    angles[list(FINGER_JOINTS[finger])] = _D(np.reshape(PINCH_START["finger"], (3, 3)))
    angles[1:] += rng.normal(0.0, imprecision, (NUM_JOINTS - 1, 3))
    lo, hi = JOINT_LIMITS[..., 0], JOINT_LIMITS[..., 1]
    margin = 0.05 * np.where(np.isfinite(hi - lo), hi - lo, 0.0)
    return np.clip(angles, lo + margin, hi - margin)


def pinch_pose(
    model: HandModelData,
    betas: np.ndarray,
    finger: str,
    rng: np.random.Generator,
    imprecision: float = _D(6.0),
    max_iterations: int = 60,
) -> np.ndarray:
    """A thumb-to-``finger`` pinch of a subject with shape ``betas`` ``(S,)``.

    Args:
        model: Hand model (right, or the left mirror model).
        finger: ``"index"``, ``"middle"``, ``"ring"`` or ``"little"``.
        rng: Source of the posture jitter; the same state gives the same pinch.
        imprecision: σ of the jitter of every finger angle around the natural start, rad.
        max_iterations: Levenberg–Marquardt iterations (Jacobians) at most.

    Returns:
        ``(16, 3)`` MANO axis-angle pose (wrist at identity) whose thumb pulp touches the finger pulp.
    """
    contact = pinch_contact(finger)
    if finger not in PINCH_FINGERS:
        raise ValueError(f"pinch_pose: finger must be one of {PINCH_FINGERS}, got {finger!r}")
    betas = np.asarray(betas, dtype=float)
    if betas.ndim != 1 or betas.shape[0] > model.num_betas:
        raise ValueError(f"pinch_pose: betas must be (S,) with S ≤ {model.num_betas}, got shape {betas.shape}")
    frames = model_joint_frames(model)
    start = _start_angles(finger, rng, imprecision)
    ga, gb = model.vertex_groups[contact.group_a], model.vertex_groups[contact.group_b]
    kin = PatchKinematics(model, np.concatenate([ga, gb]))
    joints = list(FINGER_JOINTS["thumb"]) + list(FINGER_JOINTS[finger])
    lo = torch.as_tensor(JOINT_LIMITS[joints, :, 0]).reshape(-1)
    span = torch.as_tensor(JOINT_LIMITS[joints, :, 1] - JOINT_LIMITS[joints, :, 0]).reshape(-1)
    start_t = torch.as_tensor(start)
    start_sel = start_t[joints].reshape(-1)
    # Angles of the moving joints scattered into the full (16, 3) array without in-place writes.
    scatter = torch.zeros(NUM_JOINTS * 3, len(joints) * 3, dtype=torch.float64)
    cols = (np.array(joints)[:, None] * 3 + np.arange(3)).reshape(-1)
    scatter[cols, np.arange(len(cols))] = 1.0
    keep = start_t.reshape(-1) * (1.0 - scatter.sum(1))
    beta_t = torch.as_tensor(betas)
    na = len(ga)

    def angles_of(u: torch.Tensor) -> torch.Tensor:
        return lo + span * torch.sigmoid(u)

    def gap(u: torch.Tensor) -> torch.Tensor:
        """``(B, 4)`` [soft offset (3), soft distance] of the pads for parameters ``(B, 3J)``, in ``GAP_SCALE_M``."""
        angles = (keep + angles_of(u) @ scatter.T).reshape(-1, NUM_JOINTS, 3)
        verts = kin.vertices(anatomical_to_rotations(angles, frames, model.hand), beta_t)
        a, b = verts[:, :na], verts[:, na:]
        # The offset vector is smooth through contact (Gauss–Newton models it well); the
        # distance then closes the last vertex spacing the offset can average away.
        return torch.cat([soft_closest_offset(a, b), soft_min_distance(a, b)[:, None]], dim=1) / GAP_SCALE_M

    def residuals(u: torch.Tensor) -> torch.Tensor:
        return torch.cat([gap(u[None])[0], (angles_of(u) - start_sel) / POSTURE_SIGMA_RAD])

    def jacobian(u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # Four copies of the parameters, copy k keeping gap row k: one backward pass gives all four rows.
        copies = u.detach().expand(4, -1).clone().requires_grad_(True)
        g = gap(copies)
        rows = torch.arange(4)
        (dg,) = torch.autograd.grad(g[rows, rows].sum(), [copies])
        sig = torch.sigmoid(u)
        posture = torch.diag(span * sig * (1.0 - sig) / POSTURE_SIGMA_RAD)
        r = torch.cat([g[rows, rows].detach(), (angles_of(u) - start_sel) / POSTURE_SIGMA_RAD])
        return torch.cat([dg, posture]), r

    u0 = torch.logit((start_sel - lo) / span)
    with single_thread():
        solution = levenberg_marquardt(residuals, u0, max_iterations, relative_tolerance=1e-6, jacobian=jacobian)
    with torch.no_grad():
        angles = (keep + scatter @ angles_of(solution.x)).reshape(NUM_JOINTS, 3).numpy()
    return anatomical_to_pose(angles, frames, model.hand)
