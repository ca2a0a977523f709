"""Ground-truth thumb-to-finger pinches for a simulated subject's shape.

The thumb and the chosen finger start from a natural pinch posture (jittered
by the rng, so no two pinches are alike) and are then closed onto each other:
their anatomical angles are optimised, within ``JOINT_LIMITS``, until the
smooth closest approach of the two pulp patches
(``fsglove_sdk.hand.pad_contact``) is zero. Starting open and held near the start
by a posture prior, the pads stop where they first meet instead of sinking in. The other fingers rest in a
jittered relaxed curl. Torch, float64, L-BFGS; deterministic for an rng state.
"""

from __future__ import annotations

import numpy as np
import torch

from fsglove_sdk.calibration.contacts import PINCH_FINGERS, pinch_contact
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.anatomy import JOINT_LIMITS, anatomical_to_pose, joint_frames_from_skeleton
from fsglove_sdk.hand.anatomy_torch import anatomical_to_rotations
from fsglove_sdk.hand.layer import HandLayer
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, NUM_JOINTS, HandModelData
from fsglove_sdk.hand.pad_contact import soft_min_distance
from fsglove_sdk.hand.submodel import sub_model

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


def subject_frames(model: HandModelData) -> np.ndarray:
    """``(16, 3, 3)`` right-hand anatomical frames of ``model``'s mean shape (left models are mirrored back)."""
    joints = model.J_regressor @ model.v_template
    tips = model.v_template[model.tip_vertices()]
    if model.hand is HandSide.LEFT:
        joints = joints * np.array([-1.0, 1.0, 1.0])
        tips = tips * np.array([-1.0, 1.0, 1.0])
    return joint_frames_from_skeleton(joints, tips)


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

    Returns:
        ``(16, 3)`` MANO axis-angle pose (wrist at identity) whose thumb pulp touches the finger pulp.
    """
    contact = pinch_contact(finger)
    if finger not in PINCH_FINGERS:
        raise ValueError(f"pinch_pose: finger must be one of {PINCH_FINGERS}, got {finger!r}")
    betas = np.asarray(betas, dtype=float)
    if betas.ndim != 1 or betas.shape[0] > model.num_betas:
        raise ValueError(f"pinch_pose: betas must be (S,) with S ≤ {model.num_betas}, got shape {betas.shape}")
    frames = subject_frames(model)
    start = _start_angles(finger, rng, imprecision)
    sub = sub_model(model, np.concatenate([model.vertex_groups[contact.group_a], model.vertex_groups[contact.group_b]]))
    layer = HandLayer(sub.data, dtype=torch.float64)
    groups = {name: torch.as_tensor(idx) for name, idx in sub.groups.items()}
    joints = list(FINGER_JOINTS["thumb"]) + list(FINGER_JOINTS[finger])
    lo = torch.as_tensor(JOINT_LIMITS[joints, :, 0])
    span = torch.as_tensor(JOINT_LIMITS[joints, :, 1] - JOINT_LIMITS[joints, :, 0])
    start_t = torch.as_tensor(start)
    z0 = (start_t[joints] - lo) / span
    u = torch.logit(z0).clone().requires_grad_(True)
    beta_t = torch.as_tensor(betas)[None]

    def angles_of(u: torch.Tensor) -> torch.Tensor:
        angles = start_t.clone()
        angles[joints] = lo + span * torch.sigmoid(u)
        return angles

    def objective() -> torch.Tensor:
        angles = angles_of(u)
        R = anatomical_to_rotations(angles, frames, model.hand)[None]
        verts = layer(R, beta_t).vertices[0]
        gap = soft_min_distance(verts[groups[contact.group_a]], verts[groups[contact.group_b]])
        posture = ((angles[joints] - start_t[joints]) / POSTURE_SIGMA_RAD) ** 2
        return (gap / GAP_SCALE_M) ** 2 + posture.sum()

    opt = torch.optim.LBFGS([u], lr=1.0, max_iter=max_iterations, line_search_fn="strong_wolfe", tolerance_grad=1e-9, tolerance_change=1e-12)

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = objective()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        angles = angles_of(u).numpy()
    return anatomical_to_pose(angles, frames, model.hand)
