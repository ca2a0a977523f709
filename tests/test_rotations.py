"""The rotation algebra against SciPy's independent implementation (SciPy quaternions are scalar-last)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fsglove_sdk.calibration.imu_to_pose import pose_from_link_quats
from fsglove_sdk.hand.anatomy import pose_from_link_rotations
from fsglove_sdk.rotations import (
    axis_angle_to_matrix,
    axis_angle_to_quat,
    matrix_to_axis_angle,
    matrix_to_quat,
    quat_multiply,
    quat_to_axis_angle,
    quat_to_matrix,
)


def _rotvecs(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random axes with angles over [0, π), plus tiny, zero and near-π angles."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(0.0, np.pi, size=(n, 1))
    angles[:5] = 1e-9
    angles[5:10] = 0.0
    angles[10:15] = np.pi - 1e-7
    return axes * angles


def test_quat_to_matrix_matches_scipy_for_non_unit_quaternions():
    q = np.random.default_rng(0).normal(size=(500, 4)) * 3.0
    expected = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(quat_to_matrix(q), expected, atol=1e-14)
    np.testing.assert_allclose(quat_to_matrix(q.reshape(25, 20, 4)), expected.reshape(25, 20, 3, 3), atol=1e-14)


def test_axis_angle_to_matrix_matches_scipy_at_small_and_large_angles():
    v = _rotvecs(np.random.default_rng(1), 400)
    np.testing.assert_allclose(axis_angle_to_matrix(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-14)
    np.testing.assert_array_equal(axis_angle_to_matrix(np.zeros(3)), np.eye(3))


def test_conversions_round_trip():
    v = _rotvecs(np.random.default_rng(2), 400)[15:]  # away from π, where ±axis is ambiguous
    np.testing.assert_allclose(matrix_to_axis_angle(axis_angle_to_matrix(v)), v, atol=1e-9)
    np.testing.assert_allclose(quat_to_axis_angle(axis_angle_to_quat(v)), v, atol=1e-12)
    q = axis_angle_to_quat(v)
    np.testing.assert_allclose(np.abs(np.sum(matrix_to_quat(quat_to_matrix(q)) * q, axis=-1)), 1.0, atol=1e-12)


def test_pose_from_link_quats_equals_the_matrix_form():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(50, 16, 4))
    q[:, 3] = -q[:, 3]  # either hemisphere gives the same rotation
    expected = pose_from_link_rotations(quat_to_matrix(q))
    np.testing.assert_allclose(pose_from_link_quats(q / np.linalg.norm(q, axis=-1, keepdims=True)), expected, atol=1e-10)


@pytest.mark.parametrize("shape", [(4,), (7, 4)])
def test_quat_multiply_composes_like_matrices(shape):
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=shape), rng.normal(size=shape)
    np.testing.assert_allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-13)
