import numpy as np
import pytest

from fsglove_sdk.calibration.dorsal import align_dorsal_tracker, kabsch
from fsglove_sdk.rotations import axis_angle_to_matrix, matrix_to_quat, quat_angle


def _poses(rng, noise_deg=0.0, wobble_m=0.0):
    A = axis_angle_to_matrix(rng.normal(0, 1.0, 3))
    body_R_wrist = axis_angle_to_matrix(rng.normal(0, 0.3, 3))
    offset = np.array([0.02, -0.03, 0.05])
    center = np.array([0.5, 1.2, -0.3])
    M = np.stack([
        axis_angle_to_matrix([0.02, 0.0, 0.01]),
        axis_angle_to_matrix([-np.deg2rad(85), 0.0, 0.0]),
        axis_angle_to_matrix([0.0, np.deg2rad(95), 0.0]) @ axis_angle_to_matrix([-np.deg2rad(85), 0.0, 0.0]),
    ])
    noise = axis_angle_to_matrix(rng.normal(0, np.deg2rad(noise_deg) + 1e-12, (3, 3)))
    T = A.T @ M @ body_R_wrist.T @ noise
    p = center - T @ offset + rng.normal(0, wobble_m + 1e-12, (3, 3))
    return A, body_R_wrist, offset, M, T, p


def test_exact_alignment_from_three_poses():
    A, body_R_wrist, offset, M, T, p = _poses(np.random.default_rng(0))
    res = align_dorsal_tracker(M, T, p, mount_body_p_wrist=offset + 0.01, mount_sigma_m=1.0, pivot_sigma_m=1e-4)
    np.testing.assert_allclose(res.model_R_trackerworld, A, atol=1e-9)
    np.testing.assert_allclose(res.body_T_wrist[:3, :3], body_R_wrist, atol=1e-9)
    np.testing.assert_allclose(res.body_T_wrist[:3, 3], offset, atol=1e-5)
    assert res.rotation_residual_rad.max() < 1e-9 and res.pivot_residual_m < 1e-5


def test_noisy_alignment_within_tolerance():
    rng = np.random.default_rng(1)
    A, _, offset, M, T, p = _poses(rng, noise_deg=0.5, wobble_m=0.003)
    res = align_dorsal_tracker(M, T, p, mount_body_p_wrist=offset + np.array([0.005, 0, 0]))
    assert np.rad2deg(quat_angle(matrix_to_quat(res.model_R_trackerworld), matrix_to_quat(A))) < 1.5
    assert np.linalg.norm(res.body_T_wrist[:3, 3] - offset) < 0.008


def test_kabsch_never_returns_a_reflection():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(10, 3))
    mirrored = src * np.array([-1.0, 1.0, 1.0])
    R = kabsch(src, mirrored)
    assert np.linalg.det(R) == pytest.approx(1.0)
    R_true = axis_angle_to_matrix([0.3, -0.4, 0.5])
    np.testing.assert_allclose(kabsch(src, src @ R_true.T), R_true, atol=1e-12)


def test_too_few_poses_is_refused():
    with pytest.raises(ValueError, match="K >= 3"):
        align_dorsal_tracker(np.tile(np.eye(3), (2, 1, 1)), np.tile(np.eye(3), (2, 1, 1)), np.zeros((2, 3)), np.zeros(3))
