import numpy as np
import pytest

from fsglove_sdk.hand.anatomy import (
    BEND,
    JOINT_LIMITS,
    anatomical_to_pose,
    clamp_to_limits,
    link_rotations,
    nominal_joint_frames,
    pose_from_link_rotations,
    pose_to_anatomical,
    soft_limit_penalty,
)
from fsglove_sdk.hand.model_data import FINGER_JOINTS


def _random_angles(rng, n):
    limits = JOINT_LIMITS.copy()
    limits[0] = [[-1.0, 1.0]] * 3
    return rng.uniform(limits[..., 0], limits[..., 1], size=(n, 16, 3))


@pytest.mark.parametrize("hand", ["right", "left"])
def test_anatomical_round_trip(hand):
    frames = nominal_joint_frames()
    angles = _random_angles(np.random.default_rng(0), 200)
    back = pose_to_anatomical(anatomical_to_pose(angles, frames, hand), frames, hand)
    np.testing.assert_allclose(back, angles, atol=1e-9)


def test_bend_flexes_toward_the_palm():
    frames = nominal_joint_frames()
    for finger in ("index", "middle", "ring", "little"):
        angles = np.zeros((16, 3))
        angles[FINGER_JOINTS[finger][1], BEND] = np.pi / 2
        model_R_link = link_rotations(anatomical_to_pose(angles, frames))
        distal = model_R_link[FINGER_JOINTS[finger][1]] @ np.array([-1.0, 0.0, 0.0])
        np.testing.assert_allclose(distal, [0.0, -1.0, 0.0], atol=1e-12)


def test_left_pose_is_the_mirror_of_right():
    frames = nominal_joint_frames()
    angles = _random_angles(np.random.default_rng(1), 10)
    mirror = np.diag([-1.0, 1.0, 1.0])
    right = link_rotations(anatomical_to_pose(angles, frames, "right"))
    left = link_rotations(anatomical_to_pose(angles, frames, "left"))
    np.testing.assert_allclose(left, mirror @ right @ mirror, atol=1e-12)


def test_link_rotations_invert():
    pose = anatomical_to_pose(_random_angles(np.random.default_rng(2), 50), nominal_joint_frames())
    np.testing.assert_allclose(pose_from_link_rotations(link_rotations(pose)), pose, atol=1e-9)


def test_soft_limit_penalty_is_zero_inside_and_grows_outside():
    inside = _random_angles(np.random.default_rng(3), 20)
    inside[:, 0] = 0.0
    assert np.all(soft_limit_penalty(inside) == 0.0)
    outside = inside.copy()
    outside[:, 2, BEND] = JOINT_LIMITS[2, BEND, 1] + 0.1
    np.testing.assert_allclose(soft_limit_penalty(outside), 0.01, rtol=1e-9)
    np.testing.assert_array_equal(clamp_to_limits(outside)[:, 2, BEND], JOINT_LIMITS[2, BEND, 1])


def test_soft_limit_penalty_differentiates_in_torch():
    torch = pytest.importorskip("torch")
    angles = torch.zeros(1, 16, 3, dtype=torch.float64, requires_grad=True)
    with torch.no_grad():
        angles[0, 2, BEND] = JOINT_LIMITS[2, BEND, 1] + 0.2
    soft_limit_penalty(angles).sum().backward()
    assert angles.grad[0, 2, BEND].item() == pytest.approx(0.4)
