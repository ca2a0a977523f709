"""Shape calibration: MANO β and small pose corrections from contacts and ruler measurements.

Energy (all terms dimensionless, torch float64):

- contacts: Σ_c (d_c / σ_c)², ``d_c`` the smooth closest approach of the two
  vertex groups of contact ``c`` (``fsglove_sdk.hand.pad_contact``) in the
  glove-measured pose corrected by ``δθ``, with shape β;
- ruler: ((L(β) − L_meas)/σ_L)² + ((B(β) − B_meas)/σ_B)² (``fsglove_sdk.hand.measurements``);
- shape prior ||β||² (β ~ N(0, I));
- pose-correction prior Σ ||δθ||² / σ_θ², σ_θ the glove's expected per-axis joint error;
- joint limits: squared excess of the corrected anatomical angles over ``JOINT_LIMITS`` / σ_lim².

``δθ`` right-multiplies each finger joint's measured rotation (``parent_R_child ·
exp(δθ)``; the wrist is left alone: no contact depends on it). Bounds hold by
construction: β = b·tanh(u/b), δθ = m·tanh(u/m). The "evidence" is the contact
and ruler terms. The solver first fits δθ alone at β = 0 (the reference), then
β and δθ jointly from there (β starts at 0, so the run is deterministic); if the
joint fit explains the evidence worse than the reference, β = 0 is returned.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from fsglove_sdk.calibration.contacts import Contact, check_groups, pinch_contact
from fsglove_sdk.hand.measurements import HandMeasurements, measurement_map
from fsglove_sdk.hand.model_data import HandModelData, NUM_JOINTS


@dataclass(frozen=True)
class ShapeOptions:
    """Weights, bounds and solver budget of ``solve_shape``.

    Attributes:
        contact_sigma_m: Contact residual scale, m.
        pose_sigma_rad: Expected glove error per joint axis, rad.
        limit_sigma_rad: Scale of the joint-limit excess, rad.
        beta_bound: |β| ≤ this.
        correction_bound_rad: |δθ| per axis ≤ this, rad.
        max_iterations: L-BFGS iterations of each of the two fits.
    """

    contact_sigma_m: float = 1e-3
    pose_sigma_rad: float = float(np.deg2rad(2.5))
    limit_sigma_rad: float = float(np.deg2rad(1.0))
    beta_bound: float = 3.0
    correction_bound_rad: float = float(np.deg2rad(10.0))
    max_iterations: int = 40


@dataclass(frozen=True)
class ShapeResult:
    """What ``solve_shape`` found.

    Attributes:
        betas: ``(S,)`` shape.
        pose_corrections: ``(P, 16, 3)`` axis-angle δθ per contact pose (wrist row zero), rad.
        evidence_cost: Contact + ruler terms at the returned solution.
        evidence_cost_at_zero: The same at β = 0 with its own best δθ.
        gap_before_mm: ``(P,)`` closest-vertex gap of each contact, measured pose, β = 0, mm.
        gap_after_mm: ``(P,)`` the same with the returned β and δθ, mm.
        iterations: L-BFGS function evaluations, both fits together.
        used_fallback: True when the joint fit was worse than β = 0 and β = 0 was returned.
        seconds: Wall time of the solve, s.
    """

    betas: np.ndarray
    pose_corrections: np.ndarray
    evidence_cost: float
    evidence_cost_at_zero: float
    gap_before_mm: np.ndarray
    gap_after_mm: np.ndarray
    iterations: int
    used_fallback: bool
    seconds: float


def _check_poses(poses: np.ndarray, what: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"solve_shape: {what} must be (P, 16, 3) axis-angle, got shape {poses.shape}")
    if not np.all(np.isfinite(poses)):
        bad = np.argwhere(~np.isfinite(poses))[0]
        raise ValueError(f"solve_shape: {what} holds a non-finite value at pose {bad[0]}, joint {bad[1]}")
    return poses


def solve_shape(
    model: HandModelData,
    pinch_poses: np.ndarray,
    pinch_fingers: Sequence[str],
    measurements: HandMeasurements | None = None,
    extra_contacts: Sequence[tuple[np.ndarray, Contact]] | None = None,
    options: ShapeOptions = ShapeOptions(),
) -> ShapeResult:
    """Estimate β (and δθ) from pinch poses measured by the calibrated glove.

    Args:
        model: Hand model (right or left).
        pinch_poses: ``(P, 16, 3)`` measured axis-angle poses, one per pinch.
        pinch_fingers: ``(P,)`` the finger of each thumb-to-finger pinch.
        measurements: Ruler length / breadth entered by the user, or ``None``.
        extra_contacts: More ``(pose (16, 3), Contact)`` evidence, e.g. other grasps.
        options: Weights, bounds and budget.
    """
    import torch

    from fsglove_sdk.hand.anatomy import JOINT_LIMITS, soft_limit_penalty
    from fsglove_sdk.hand.anatomy_torch import rotations_to_anatomical
    from fsglove_sdk.hand.layer import HandLayer, axis_angle_to_matrix
    from fsglove_sdk.hand.pad_contact import soft_min_distance
    from fsglove_sdk.hand.submodel import sub_model
    from fsglove_sdk.metrics import pinch_distance
    from fsglove_sdk.sim.pinch import subject_frames

    started = time.perf_counter()
    poses = _check_poses(pinch_poses, "pinch_poses")
    fingers = list(pinch_fingers)
    if len(fingers) != poses.shape[0]:
        raise ValueError(f"solve_shape: {poses.shape[0]} pinch poses but {len(fingers)} pinch fingers")
    contacts = [pinch_contact(f) for f in fingers]
    for pose, contact in extra_contacts or ():
        poses = np.concatenate([poses, _check_poses(np.asarray(pose)[None], "extra_contacts pose")])
        contacts.append(contact)
    if not contacts and measurements is None:
        raise ValueError("solve_shape: no evidence (no contact poses and no measurements)")
    names = sorted({g for c in contacts for g in (c.group_a, c.group_b)})
    check_groups(model, names)
    S = model.num_betas
    ids = np.concatenate([model.vertex_groups[g] for g in names]) if names else np.zeros(0, dtype=np.int64)
    sub = sub_model(model, ids)
    layer = HandLayer(sub.data, dtype=torch.float64)
    pairs = [(torch.as_tensor(sub.groups[c.group_a]), torch.as_tensor(sub.groups[c.group_b])) for c in contacts]
    frames = subject_frames(model)
    mmap = measurement_map(model)
    P = poses.shape[0]
    R_meas = axis_angle_to_matrix(torch.as_tensor(poses))
    finger_mask = torch.ones(1, NUM_JOINTS, 1, dtype=torch.float64)
    finger_mask[:, 0] = 0.0
    limits = JOINT_LIMITS[1:]
    bb, mb = options.beta_bound, options.correction_bound_rad

    def unpack(u_beta: torch.Tensor, u_theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return bb * torch.tanh(u_beta / bb), mb * torch.tanh(u_theta / mb) * finger_mask

    def terms(beta: torch.Tensor, dtheta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(evidence, priors) for bounded β ``(S,)`` and δθ ``(P, 16, 3)``."""
        evidence = beta.new_zeros(())
        priors = (beta**2).sum()
        if P:
            R = R_meas @ axis_angle_to_matrix(dtheta)
            verts = layer(R, beta).vertices
            for p, (ga, gb) in enumerate(pairs):
                gap = soft_min_distance(verts[p, ga], verts[p, gb])
                evidence = evidence + (gap / options.contact_sigma_m) ** 2
            priors = priors + ((dtheta / options.pose_sigma_rad) ** 2).sum()
            angles = rotations_to_anatomical(R, frames, model.hand)[:, 1:]
            priors = priors + soft_limit_penalty(angles, limits).sum() / options.limit_sigma_rad**2
        if measurements is not None:
            if measurements.length_m is not None:
                evidence = evidence + ((mmap.length(beta) - measurements.length_m) / measurements.length_sigma_m) ** 2
            if measurements.breadth_m is not None:
                evidence = evidence + ((mmap.breadth(beta) - measurements.breadth_m) / measurements.breadth_sigma_m) ** 2
        return evidence, priors

    evaluations = 0

    def fit(params: list[torch.Tensor], u_beta: torch.Tensor, u_theta: torch.Tensor) -> None:
        nonlocal evaluations
        opt = torch.optim.LBFGS(params, lr=1.0, max_iter=options.max_iterations, line_search_fn="strong_wolfe",
                                tolerance_grad=1e-7, tolerance_change=1e-10)  # fmt: skip

        def closure() -> torch.Tensor:
            nonlocal evaluations
            evaluations += 1
            opt.zero_grad()
            evidence, priors = terms(*unpack(u_beta, u_theta))
            loss = evidence + priors
            loss.backward()
            return loss

        opt.step(closure)

    u_beta = torch.zeros(S, dtype=torch.float64, requires_grad=True)
    u_theta = torch.zeros(P, NUM_JOINTS, 3, dtype=torch.float64, requires_grad=True)
    if P:
        fit([u_theta], u_beta, u_theta)
    with torch.no_grad():
        zero_theta = unpack(u_beta, u_theta)[1].clone()
        evidence_zero = float(terms(torch.zeros(S, dtype=torch.float64), zero_theta)[0])
    fit([u_beta, u_theta] if P else [u_beta], u_beta, u_theta)
    with torch.no_grad():
        beta, dtheta = unpack(u_beta, u_theta)
        evidence = float(terms(beta, dtheta)[0])
        fallback = not np.isfinite(evidence) or evidence > evidence_zero
        if fallback:
            beta, dtheta, evidence = torch.zeros(S, dtype=torch.float64), zero_theta, evidence_zero

        def gaps_mm(b: torch.Tensor, d: torch.Tensor) -> np.ndarray:
            if not P:
                return np.zeros(0)
            verts = layer(R_meas @ axis_angle_to_matrix(d), b).vertices.numpy()
            return np.array([pinch_distance(verts[p], ga.numpy(), gb.numpy()) * 1e3 for p, (ga, gb) in enumerate(pairs)])

        before = gaps_mm(torch.zeros(S, dtype=torch.float64), torch.zeros_like(dtheta))
        after = gaps_mm(beta, dtheta)
    return ShapeResult(
        betas=beta.numpy().copy(),
        pose_corrections=dtheta.numpy().copy(),
        evidence_cost=evidence,
        evidence_cost_at_zero=evidence_zero,
        gap_before_mm=before,
        gap_after_mm=after,
        iterations=evaluations,
        used_fallback=bool(fallback),
        seconds=time.perf_counter() - started,
    )
