"""Shape calibration on simulated subjects: accuracy against ground truth, fallback, bounds, determinism."""

import numpy as np
import pytest
import torch

from fsglove_sdk.calibration.shape import ShapeOptions, solve_shape
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.layer import HandLayer
from fsglove_sdk.hand.measurements import HandMeasurements, measure_hand
from fsglove_sdk.metrics import pinch_distance
from fsglove_sdk.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from fsglove_sdk.sim.pinch import pinch_pose

FINGERS = ("index", "middle", "ring", "little")
POSE_SIGMA = np.deg2rad(2.0)


@pytest.fixture(scope="module")
def model():
    return load_hand_model("right")


@pytest.fixture(scope="module")
def layer(model):
    return HandLayer(model, torch.float64)


def glove_measured(pose, rng, sigma=POSE_SIGMA):
    """Truth with a random per-joint rotation error (σ per axis); the wrist is untouched."""
    err = axis_angle_to_matrix(rng.normal(0.0, sigma, pose.shape))
    err[0] = np.eye(3)
    return matrix_to_axis_angle(axis_angle_to_matrix(pose) @ err)


def subject(model, seed, sigma=POSE_SIGMA, betas=None):
    rng = np.random.default_rng(seed)
    betas = rng.standard_normal(model.num_betas) if betas is None else betas
    truth = np.stack([pinch_pose(model, betas, f, rng) for f in FINGERS])
    measured = np.stack([glove_measured(p, rng, sigma) for p in truth])
    held_out = np.stack([glove_measured(pinch_pose(model, betas, f, rng), rng) for f in FINGERS])
    true_m = measure_hand(model, betas)
    ruler = HandMeasurements(true_m.length_m + rng.uniform(-2e-3, 2e-3), true_m.breadth_m + rng.uniform(-2e-3, 2e-3))
    return betas, measured, held_out, ruler


def rest_vertices(layer, betas):
    return layer(torch.zeros(1, 16, 3, dtype=torch.float64), torch.as_tensor(betas)).vertices[0].numpy()


def held_out_gap_mm(model, layer, betas, poses):
    v = layer(torch.as_tensor(poses), torch.as_tensor(betas)).vertices.numpy()
    groups = model.vertex_groups
    return np.array([pinch_distance(v[i], groups["pulp_thumb"], groups[f"pulp_{f}"]) for i, f in enumerate(FINGERS)]) * 1e3


def test_cohort_accuracy(model, layer):
    gaps, mesh_fit, mesh_zero = [], [], []
    for seed in (11, 12, 13):
        betas, measured, held_out, ruler = subject(model, seed)
        pinches_only = solve_shape(model, measured, FINGERS)
        with_ruler = solve_shape(model, measured, FINGERS, ruler)
        gaps.append(held_out_gap_mm(model, layer, pinches_only.betas, held_out))
        gaps.append(held_out_gap_mm(model, layer, with_ruler.betas, held_out))
        truth = rest_vertices(layer, betas)
        mesh_fit.append(np.linalg.norm(rest_vertices(layer, with_ruler.betas) - truth, axis=1).mean())
        mesh_zero.append(np.linalg.norm(rest_vertices(layer, np.zeros(model.num_betas)) - truth, axis=1).mean())
        assert np.all(with_ruler.gap_after_mm <= with_ruler.gap_before_mm + 0.5)
    assert np.mean(gaps) <= 8.0
    # Length and breadth pin down the dominant size modes; the open model's other modes stay at the prior.
    assert np.mean(mesh_fit) <= 0.8 * np.mean(mesh_zero)


def test_never_worse_than_zero(model):
    # A β = 0 subject measured perfectly: β = 0 already explains everything.
    _, measured, _, ruler = subject(model, 21, sigma=0.0, betas=np.zeros(model.num_betas))
    perfect = solve_shape(model, measured, FINGERS, ruler)
    # Contradictory evidence: a ruler reading 4 cm longer and 1 cm narrower than the pinching hand.
    _, measured2, _, ruler2 = subject(model, 22)
    wrong = HandMeasurements(ruler2.length_m + 0.04, ruler2.breadth_m - 0.01)
    contradicted = solve_shape(model, measured2, FINGERS, wrong)
    for result in (perfect, contradicted):
        assert result.evidence_cost <= result.evidence_cost_at_zero
        if result.used_fallback:
            assert np.all(result.betas == 0.0)


def test_fallback_returns_zero_shape(model):
    _, measured, _, ruler = subject(model, 23)
    # One iteration cannot reach a better fit than the converged β = 0 reference.
    result = solve_shape(model, measured, FINGERS, HandMeasurements(ruler.length_m + 0.05), options=ShapeOptions(max_iterations=1))
    if result.used_fallback:
        assert np.all(result.betas == 0.0) and result.evidence_cost == result.evidence_cost_at_zero
    else:
        assert result.evidence_cost <= result.evidence_cost_at_zero


def test_deterministic_and_bounded(model):
    _, measured, _, _ = subject(model, 31)
    absurd = HandMeasurements(0.40, 0.20)
    opts = ShapeOptions()
    r1 = solve_shape(model, measured, FINGERS, absurd, options=opts)
    r2 = solve_shape(model, measured, FINGERS, absurd, options=opts)
    np.testing.assert_array_equal(r1.betas, r2.betas)
    assert np.all(np.abs(r1.betas) <= opts.beta_bound)
    assert np.all(np.abs(r1.pose_corrections) <= opts.correction_bound_rad + 1e-12)
    assert np.all(r1.pose_corrections[:, 0] == 0.0)
    assert np.isfinite(r1.evidence_cost) and np.isfinite(r1.evidence_cost_at_zero)


def test_bad_input_is_named(model):
    with pytest.raises(ValueError, match="pinch_poses"):
        solve_shape(model, np.zeros((4, 15, 3)), FINGERS)
    with pytest.raises(ValueError, match="non-finite value at pose 1"):
        bad = np.zeros((2, 16, 3))
        bad[1, 3, 0] = np.nan
        solve_shape(model, bad, ["index", "ring"])
    with pytest.raises(ValueError, match="'pinky'"):
        solve_shape(model, np.zeros((1, 16, 3)), ["pinky"])
    with pytest.raises(ValueError, match="length_m"):
        HandMeasurements(length_m=180.0)
