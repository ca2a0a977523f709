"""Online refinement of the installation errors on simulated users wearing a stretching glove."""

import numpy as np
import pytest

from fsglove_sdk.calibration.online import OnlineRefiner, OnlineRefinerOptions
from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.anatomy import model_joint_frames, pose_from_link_rotations
from fsglove_sdk.hand_stream import HandTracker
from fsglove_sdk.metrics import joint_angle_error
from fsglove_sdk.rotations import matrix_to_axis_angle, quat_to_matrix
from fsglove_sdk.sim.imu_model import draw_wearing, get_profile
from fsglove_sdk.sim.motion import MotionSpec, generate_motion, static_pose
from fsglove_sdk.sim.offline import WearingDynamics, glove_frames_from_motion, mounting_drift


@pytest.fixture(scope="module")
def model():
    return load_hand_model("right")


def _worn(model, seed, motion_s=60.0, stretch=0.0, still=False):
    """Oracle profile at t = 0 (true A_i, C_i) and the frames of a glove that then stretches."""
    rng = np.random.default_rng(seed)
    frames = model_joint_frames(model)
    wearing = draw_wearing(get_profile("hi229"), rng, "right")
    if still:
        angles = np.zeros((16, 3))
        angles[[2, 5, 8, 11], 2] = 0.3
        motion = static_pose(angles, motion_s, 100.0, "right", frames)
    else:
        motion = generate_motion(MotionSpec(duration_s=motion_s), rng, "right", frames=frames)
    glove, _ = glove_frames_from_motion(motion, wearing, "hi229", rng, WearingDynamics(stretch_deg_per_min=stretch, seed=seed))
    profile = CalibrationProfile(hand=model.hand, model_R_imuworld=wearing.model_R_imuworld, link_R_imu=wearing.link_R_imu, betas=np.zeros(10))
    return profile, glove, motion


def _model_R_imu(profile, glove):
    return profile.model_R_imuworld @ quat_to_matrix(np.stack([[s.quat for s in f.samples] for f in glove]))


def _errors_deg(profile, model, glove, motion, refiner=None):
    """Joint-angle error ``(T, 15)`` of the stream, deg, with the installations the refiner gives each frame."""
    model_R_imu = _model_R_imu(profile, glove)
    if refiner is None:
        C = np.broadcast_to(profile.link_R_imu, model_R_imu.shape)
    else:
        C = np.stack([refiner.observe(f.frame_time_ns, R) for f, R in zip(glove, model_R_imu)])
    est = pose_from_link_rotations(model_R_imu @ np.swapaxes(C, -1, -2))
    return np.rad2deg(joint_angle_error(est[:, 1:], motion.pose[:, 1:]))


@pytest.mark.parametrize("seed", [3, 4])
def test_refinement_recovers_most_of_a_stretch(model, seed):
    # 5°/min for a minute: the stretch, not sensor noise, dominates the unrefined error at the end.
    profile, glove, motion = _worn(model, seed, stretch=5.0)
    frames = model_joint_frames(model)
    refiner = OnlineRefiner(profile.link_R_imu, frames, "right")
    plain = _errors_deg(profile, model, glove, motion)
    refined = _errors_deg(profile, model, glove, motion, refiner)
    _, unstretched_glove, _ = _worn(model, seed)
    floor = _errors_deg(profile, model, unstretched_glove, motion)
    last = slice(-1500, None)
    excess_plain = plain[last].mean() - floor[last].mean()
    excess_refined = refined[last].mean() - floor[last].mean()
    assert excess_plain > 2.0, "the stretch must matter for this test to mean anything"
    assert excess_refined <= 0.85 * excess_plain, (excess_refined, excess_plain)
    # In each link's anatomical frame: twist and spread of a mounting error show in the hinge
    # and no-twist priors; a rotation about the bend axis only shifts bend between joints.
    stretch = matrix_to_axis_angle(mounting_drift(motion, WearingDynamics(0.0, 5.0, seed))[-1])
    true = np.einsum("kij,ki->kj", frames, stretch)[:, :2]
    left = true - np.einsum("kij,ki->kj", frames, refiner.correction_rad)[:, :2]
    assert np.linalg.norm(left, axis=1).mean() <= 0.7 * np.linalg.norm(true, axis=1).mean()


def test_refinement_costs_little_on_a_glove_that_does_not_stretch(model):
    profile, glove, motion = _worn(model, 5)
    plain = _errors_deg(profile, model, glove, motion)
    refiner = OnlineRefiner(profile.link_R_imu, model_joint_frames(model), "right")
    refined = _errors_deg(profile, model, glove, motion, refiner)
    assert refined.mean() <= plain.mean() + 0.3
    assert refiner.correction_deg.max() < 4.0


def test_a_hand_that_does_not_move_leaves_the_correction_frozen(model):
    # Even with the glove stretching: without flexion the hinge axes are not observable.
    profile, glove, motion = _worn(model, 6, motion_s=30.0, stretch=8.0, still=True)
    refiner = OnlineRefiner(profile.link_R_imu, model_joint_frames(model), "right")
    before = refiner.uncertainty_deg
    _errors_deg(profile, model, glove, motion, refiner)
    assert np.all(refiner.correction_rad == 0.0)
    np.testing.assert_array_equal(refiner.link_R_imu, profile.link_R_imu)
    assert np.all(refiner.evidence == 0.0) and refiner.updates == 0
    # Not knowing more, it knows less as time passes.
    assert np.all(refiner.uncertainty_deg > before)


def test_hand_tracker_streams_with_the_refined_installations(model):
    profile, glove, motion = _worn(model, 9, motion_s=20.0, stretch=20.0)
    frames = model_joint_frames(model)
    tracker = HandTracker(profile, model, refiner=OnlineRefiner(profile.link_R_imu, frames, "right"))
    streamed = np.stack([tracker.process(f).pose for f in glove])
    reference = OnlineRefiner(profile.link_R_imu, frames, "right")
    C = np.stack([reference.observe(f.frame_time_ns, R) for f, R in zip(glove, _model_R_imu(profile, glove))])
    expected = pose_from_link_rotations(_model_R_imu(profile, glove) @ np.swapaxes(C, -1, -2))
    np.testing.assert_allclose(np.rad2deg(joint_angle_error(streamed, expected)), 0.0, atol=1e-4)
    assert tracker.refiner.updates > 0
    np.testing.assert_allclose(tracker.refiner.link_R_imu, reference.link_R_imu, atol=1e-12)


def test_corrections_are_bounded_in_size_and_rate(model):
    profile, glove, motion = _worn(model, 7, motion_s=40.0, stretch=60.0)
    options = OnlineRefinerOptions(max_correction=np.deg2rad(5.0), max_rate=np.deg2rad(0.5), walk_sigma=np.deg2rad(20.0))
    refiner = OnlineRefiner(profile.link_R_imu, model_joint_frames(model), "right", options)
    applied = []
    for f, R in zip(glove, _model_R_imu(profile, glove)):
        refiner.observe(f.frame_time_ns, R)
        applied.append(refiner.correction_rad)
    applied = np.stack(applied)
    size = np.rad2deg(np.linalg.norm(applied, axis=-1))
    assert size.max() <= 5.0 + 1e-9
    assert size.max() > 4.0, "a 40° stretch must drive some IMU to the bound"
    rate = np.rad2deg(np.linalg.norm(np.diff(applied, axis=0), axis=-1)) / 0.01
    assert rate.max() <= 0.5 + 1e-6


def test_imus_without_readings_give_no_evidence(model):
    profile, glove, motion = _worn(model, 8, motion_s=40.0, stretch=8.0)
    refiner = OnlineRefiner(profile.link_R_imu, model_joint_frames(model), "right")
    usable = np.ones(16, dtype=bool)
    usable[[8, 9]] = False  # little PIP and DIP IMUs gone: the little DIP joint has no evidence at all
    for f, R in zip(glove, _model_R_imu(profile, glove)):
        refiner.observe(f.frame_time_ns, R, usable)
    assert np.all(refiner.correction_rad[[8, 9]] == 0.0)
    assert refiner.evidence[9] == 0.0
    assert refiner.correction_deg[[2, 3, 5, 6]].max() > 0.5


def test_bad_shapes_are_refused_with_a_clear_error(model):
    frames = model_joint_frames(model)
    with pytest.raises(ValueError, match="link_R_imu must have shape"):
        OnlineRefiner(np.eye(3), frames)
    with pytest.raises(ValueError, match="frames must have shape"):
        OnlineRefiner(np.tile(np.eye(3), (16, 1, 1)), frames[:3])
    with pytest.raises(ValueError, match="window"):
        OnlineRefiner(np.tile(np.eye(3), (16, 1, 1)), frames, options=OnlineRefinerOptions(window=1))
