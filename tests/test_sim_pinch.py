"""Simulated pinches: the subject's pulps touch, within joint limits, deterministic, both hands."""

import numpy as np
import pytest
import torch

from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.anatomy import JOINT_LIMITS, model_joint_frames, pose_to_anatomical
from fsglove_sdk.hand.layer import HandLayer
from fsglove_sdk.metrics import pinch_distance
from fsglove_sdk.sim.pinch import pinch_pose

FINGERS = ("index", "middle", "ring", "little")


@pytest.fixture(scope="module", params=["right", "left"])
def model(request):
    return load_hand_model(request.param)


def _verts(model, pose, betas):
    out = HandLayer(model, torch.float64)(torch.as_tensor(pose)[None], torch.as_tensor(betas))
    return out.vertices[0].numpy()


@pytest.mark.parametrize("finger", FINGERS)
def test_pulps_touch_without_passing_through(model, finger):
    rng = np.random.default_rng(7)
    betas = rng.standard_normal(model.num_betas)
    pose = pinch_pose(model, betas, finger, rng)
    v = _verts(model, pose, betas)
    a, b = model.vertex_groups["pulp_thumb"], model.vertex_groups[f"pulp_{finger}"]
    assert pinch_distance(v, a, b) <= 1e-3
    # Pads that met from outside keep their centres apart; pads pushed through each other do not.
    assert np.linalg.norm(v[a].mean(0) - v[b].mean(0)) >= 4e-3
    angles = pose_to_anatomical(pose, model_joint_frames(model), model.hand)
    tol = 1e-6
    assert np.all(angles[1:] >= JOINT_LIMITS[1:, :, 0] - tol) and np.all(angles[1:] <= JOINT_LIMITS[1:, :, 1] + tol)


def test_deterministic_and_varied(model):
    betas = np.zeros(model.num_betas)
    p1 = pinch_pose(model, betas, "index", np.random.default_rng(3))
    p2 = pinch_pose(model, betas, "index", np.random.default_rng(3))
    p3 = pinch_pose(model, betas, "index", np.random.default_rng(4))
    np.testing.assert_array_equal(p1, p2)
    assert np.abs(p1 - p3).max() > np.deg2rad(1.0)


def test_left_is_mirror_of_right():
    right, left = load_hand_model("right"), load_hand_model("left")
    betas = np.random.default_rng(0).standard_normal(right.num_betas)
    pr = pinch_pose(right, betas, "ring", np.random.default_rng(5))
    pl = pinch_pose(left, betas, "ring", np.random.default_rng(5))
    np.testing.assert_allclose(pl, pr * np.array([1.0, -1.0, -1.0]), atol=1e-6)


def test_bad_input_is_named():
    model = load_hand_model("right")
    with pytest.raises(ValueError, match="thumb"):
        pinch_pose(model, np.zeros(10), "thumb", np.random.default_rng(0))
    with pytest.raises(ValueError, match="betas"):
        pinch_pose(model, np.zeros(40), "index", np.random.default_rng(0))
