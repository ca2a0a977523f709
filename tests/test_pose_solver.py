"""Pose calibration on synthetic, noise-free glove readings built from the measurement model."""

import numpy as np
import pytest

from fsglove_sdk.calibration.pose_solver import (
    PoseSolverOptions,
    _initial_guess,
    _Problem,
    _select_functional,
    link_rotations_from_imus,
    solve_pose_calibration,
)
from fsglove_sdk.calibration.robust_lm import damped_solve, robust_least_squares, soft_l1_cost
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.calibration.so3_mean import robust_mean_quat
from fsglove_sdk.hand.anatomy import JOINT_LIMITS, anatomical_to_pose, link_rotations, nominal_joint_frames, pose_from_link_rotations
from fsglove_sdk.mounting import MODEL_R_IMUWORLD_NOMINAL, model_R_imuworld, nominal_link_R_imu
from fsglove_sdk.rotations import axis_angle_to_matrix, axis_angle_to_quat, matrix_to_quat, quat_angle, quat_multiply, quat_to_matrix


def _scene(hand, seed=0, samples=200):
    """True A_i, C_i, pose rotations, and readings for the holds and a hinge-respecting motion."""
    rng = np.random.default_rng(seed)
    frames = nominal_joint_frames()
    A = model_R_imuworld(rng.uniform(-np.deg2rad(10), np.deg2rad(10), 16))
    C = axis_angle_to_matrix(rng.uniform(-1, 1, (16, 3)) * np.deg2rad(20)) @ nominal_link_R_imu(hand)
    x_pose = axis_angle_to_matrix([-np.deg2rad(rng.uniform(75, 105)), 0.05, 0.0])
    P = np.stack([axis_angle_to_matrix([0.03, 0.0, -0.02]), x_pose, axis_angle_to_matrix([0.0, np.deg2rad(rng.uniform(75, 105)), 0.0]) @ x_pose])
    holds = matrix_to_quat(np.swapaxes(A, -1, -2)[None] @ P[:, None] @ C[None])
    angles = np.zeros((samples, 16, 3))
    angles[:, :, 2] = rng.uniform(np.maximum(JOINT_LIMITS[:, 2, 0], -0.5), np.minimum(JOINT_LIMITS[:, 2, 1], 1.5), (samples, 16))
    angles[:, [1, 4, 7, 10], 1] = rng.uniform(-0.3, 0.3, (samples, 4))
    angles[:, 13, :] = rng.uniform(-0.2, 0.6, (samples, 3))
    angles[:, 0] = rng.uniform(-0.5, 0.5, (samples, 3))
    pose = anatomical_to_pose(angles, frames, hand)
    readings = matrix_to_quat(np.swapaxes(A, -1, -2) @ link_rotations(pose) @ C)
    return frames, A, C, holds, readings, pose


@pytest.mark.parametrize("hand", ["right", "left"])
@pytest.mark.parametrize("joint_holds", [False, True])
def test_recovers_alignment_and_installation_exactly_from_noise_free_data(hand, joint_holds):
    frames, A, C, holds, readings, pose = _scene(hand)
    cal = solve_pose_calibration(holds, frames, hand, readings, PoseSolverOptions(use_priors=False, joint_holds=joint_holds))
    c_err = quat_angle(matrix_to_quat(cal.link_R_imu), matrix_to_quat(C))
    a_err = quat_angle(matrix_to_quat(cal.model_R_imuworld), matrix_to_quat(A))
    assert np.rad2deg(c_err).max() < 1e-3
    assert np.rad2deg(a_err).max() < 1e-3
    est_pose = pose_from_link_rotations(link_rotations_from_imus(readings, cal))
    joint_err = quat_angle(axis_angle_to_quat(est_pose[:, 1:]), axis_angle_to_quat(pose[:, 1:]))
    assert np.rad2deg(joint_err).max() < 1e-3
    assert np.rad2deg(cal.hold_residual_rad).max() < 1e-3


def test_priors_bias_is_small_on_noise_free_data():
    frames, _, _, holds, readings, pose = _scene("right", seed=1)
    cal = solve_pose_calibration(holds, frames, "right", readings)
    est_pose = pose_from_link_rotations(link_rotations_from_imus(readings, cal))
    joint_err = np.rad2deg(quat_angle(axis_angle_to_quat(est_pose[:, 1:]), axis_angle_to_quat(pose[:, 1:])))
    assert joint_err.mean() < 0.2 and joint_err.max() < 1.0


def test_heading_spread_reports_the_magnetometer_disagreement():
    frames, A, _, holds, readings, _ = _scene("right", seed=2)
    cal = solve_pose_calibration(holds, frames, "right", readings, PoseSolverOptions(use_priors=False))
    heading_R = MODEL_R_IMUWORLD_NOMINAL.T @ A
    true_h = np.arctan2(heading_R[:, 1, 0], heading_R[:, 0, 0])
    spread = np.rad2deg(true_h.max() - true_h.min())
    assert cal.heading_spread_deg() == pytest.approx(spread, abs=0.01)


def test_robust_mean_ignores_outliers_and_sign():
    rng = np.random.default_rng(3)
    center = axis_angle_to_quat(np.array([0.3, -0.2, 0.1]))
    noise = axis_angle_to_quat(rng.normal(0, np.deg2rad(0.5), (200, 3)))
    q = quat_multiply(center, noise)
    q[::2] *= -1
    q[:10] = axis_angle_to_quat(rng.normal(0, 1.0, (10, 3)))
    mean = robust_mean_quat(q)
    assert np.rad2deg(quat_angle(mean.quat, center)) < 0.2
    assert np.rad2deg(mean.spread_rad) == pytest.approx(0.5 * np.sqrt(3), rel=0.25)


@pytest.mark.parametrize("hand", ["right", "left"])
@pytest.mark.parametrize(
    "options",
    [
        PoseSolverOptions(), PoseSolverOptions(joint_holds=False), PoseSolverOptions(shared_heading=True), PoseSolverOptions(use_priors=False),
        PoseSolverOptions(hinge_axis_sigma=np.deg2rad(4.0), posture_shared_fraction=0.5),
        PoseSolverOptions(air_flexion_sigma=np.deg2rad(3.0)),
        PoseSolverOptions(dorsum_hold_sigma=np.deg2rad(0.5), rest_tilt_sigma=np.deg2rad(1.0)),
        PoseSolverOptions(air_flexion_sigma=np.deg2rad(3.0), hinge_axis_sigma=np.deg2rad(4.0), posture_shared_fraction=0.5),
    ],
    ids=["joint-holds", "link-holds", "shared-heading", "no-priors", "hinge-axes-shared-posture", "air-flexion", "dorsum-pinned", "all-options"],
)
def test_analytic_jacobian_matches_finite_differences(hand, options):
    frames, _, _, holds, readings, _ = _scene(hand, samples=12)
    side = HandSide.parse(hand)
    holds_R = quat_to_matrix(holds)
    h0, C0, P0 = _initial_guess(holds_R, side)
    problem = _Problem(holds_R, quat_to_matrix(readings), frames, side, options, C0, P0)
    rng = np.random.default_rng(4)
    # Away from the solution (residuals of tens of degrees, joints past their limits).
    x = rng.normal(0.0, 0.2, problem.n_params)
    x[:16] += h0
    x[problem.N_A0 :] *= 0.3
    J = problem.jacobian(x)
    numeric = np.empty_like(J)
    for k in range(problem.n_params):
        e = np.zeros_like(x)
        e[k] = 1e-6
        numeric[:, k] = (problem.residuals(x + e) - problem.residuals(x - e)) / 2e-6
    assert J.shape == (len(problem.residuals(x)), problem.n_params)
    assert np.abs(numeric).max() > 10.0
    np.testing.assert_allclose(J, numeric, atol=1e-6)


def test_robust_least_squares_matches_scipy_soft_l1_with_outliers():
    from scipy.optimize import least_squares

    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 3.0, 60)
    y = 2.0 * np.exp(-0.7 * t) + 0.3 + rng.normal(0.0, 0.02, t.size)
    y[::9] += 1.5  # outliers that plain least squares would follow

    def fun(p):
        return (p[0] * np.exp(-p[1] * t) + p[2] - y) / 0.05

    def jac(p):
        e = np.exp(-p[1] * t)
        return np.stack([e, -p[0] * t * e, np.ones_like(t)], axis=1) / 0.05

    ours = robust_least_squares(fun, jac, np.array([1.0, 1.0, 0.0]), ftol=1e-12, xtol=1e-12)
    ref = least_squares(fun, [1.0, 1.0, 0.0], jac=jac, loss="soft_l1", ftol=1e-12, xtol=1e-12, gtol=1e-12)
    np.testing.assert_allclose(ours.x, ref.x, atol=1e-6)
    assert ours.cost == pytest.approx(ref.cost, rel=1e-9)
    assert soft_l1_cost(fun(ours.x)) == pytest.approx(ours.cost)
    assert np.abs(ours.x - [2.0, 0.7, 0.3]).max() < 0.05  # the outliers did not pull it


def test_functional_samples_are_the_distinct_poses():
    rng = np.random.default_rng(6)
    distinct = axis_angle_to_matrix(rng.normal(0.0, 0.8, (8, 16, 3)))
    # Each pose held for a long, uneven time: even spacing in time would miss the short ones.
    counts = np.array([120, 2, 60, 3, 90, 2, 40, 1])
    motion = np.repeat(distinct, counts, axis=0)
    picked = _select_functional(motion, 8)
    assert len(picked) == 8
    for R in distinct:
        assert np.min(np.abs(picked - R).max(axis=(1, 2, 3))) < 1e-12
    assert len(_select_functional(motion[:5], 8)) == 5


def test_damped_solve_never_raises_on_singular_or_non_finite_systems():
    H = np.array([[1.0, 1.0], [1.0, 1.0]])  # rank 1: the direction (1, −1) is unseen
    g = np.array([2.0, 2.0])
    step = damped_solve(H, g, 0.0, np.zeros(2))
    np.testing.assert_allclose(step, [-1.0, -1.0], atol=1e-12)  # minimum norm: nothing along (1, −1)
    assert np.all(damped_solve(np.zeros((3, 3)), np.ones(3), 0.0, np.zeros(3)) == 0.0)
    bad = np.array([[np.nan, 0.0], [0.0, 1.0]])
    assert np.all(np.isfinite(damped_solve(bad, np.array([1.0, np.inf]), 1e-3, np.ones(2))))


def test_robust_least_squares_with_an_exact_null_direction_converges_without_raising():
    # Residuals see only x0 + x1: after the damping decays, plain solves of JᵀJ + λD hit a singular matrix.
    def fun(x):
        return np.array([x[0] + x[1] - 1.0, 2.0 * (x[0] + x[1] - 1.0), x[2] - 3.0])

    def jac(x):
        return np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 0.0], [0.0, 0.0, 1.0]])

    result = robust_least_squares(fun, jac, np.array([5.0, 5.0, 0.0]), max_iterations=200, ftol=0.0, xtol=0.0)
    assert result.cost < 1e-12
    assert result.x[0] + result.x[1] == pytest.approx(1.0, abs=1e-6)
    assert result.x[0] - result.x[1] == pytest.approx(0.0, abs=1e-6)  # the unseen direction is left alone


@pytest.mark.parametrize("shared_heading", [False, True])
def test_three_pose_problems_have_their_gauge_fixed(shared_heading):
    frames, A, C, holds, _, _ = _scene("right", seed=7)
    side = HandSide.RIGHT
    holds_R = quat_to_matrix(holds)
    h0, C0, P0 = _initial_guess(holds_R, side)
    options = PoseSolverOptions(use_functional=False, use_priors=False, shared_heading=shared_heading)
    problem = _Problem(holds_R, None, frames, side, options, C0, P0)
    x = np.zeros(problem.n_params)
    x[:16] = h0
    J = problem.jacobian(x)
    used = np.flatnonzero(np.abs(J).sum(axis=0) > 0)  # a shared heading leaves 15 heading columns unused
    s = np.linalg.svd(J[:, used], compute_uv=False)
    assert s[-1] > 1e-3 * s[0]
    without_gauge = np.linalg.svd(J[:-3][:, used], compute_uv=False)
    assert without_gauge[-3] < 1e-9 * without_gauge[0]  # the three poses alone leave three null directions
    cal = solve_pose_calibration(holds, frames, "right", None, options)
    assert np.rad2deg(cal.hold_residual_rad).max() < 1e-3 if not shared_heading else np.isfinite(cal.cost)


def test_simulated_three_pose_baseline_that_used_to_hit_a_singular_matrix():
    from fsglove_sdk.hand import load_hand_model
    from fsglove_sdk.sim.calibration_study import calibrate_method, evaluate, simulate_subject

    model = load_hand_model("right")
    subject = simulate_subject(model, 12, 4.0, 5.0, held_out_pinches=False)
    for method in ("three-pose only", "shared A (paper)"):
        result = calibrate_method(subject, model, method, solve_shape=False)
        error = evaluate(subject, model, result.profile, shape_metrics=False)["joint_deg"]
        assert np.all(np.isfinite(error)) and error.mean() < 15.0


def test_torch_levenberg_marquardt_with_an_exact_null_direction_does_not_raise():
    import torch

    from fsglove_sdk.calibration.least_squares import levenberg_marquardt

    def residuals(x):
        return torch.stack([x[0] + x[1] - 1.0, x[2] - 3.0])

    def jacobian(x):
        return torch.tensor([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64), residuals(x)

    result = levenberg_marquardt(residuals, torch.tensor([4.0, 0.0, 0.0], dtype=torch.float64), 100, 0.0, jacobian=jacobian)
    assert result.cost < 1e-12
    assert float(result.x[0] + result.x[1]) == pytest.approx(1.0, abs=1e-6)
