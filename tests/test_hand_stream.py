"""The calibrated hand stream on glove frames built from a known calibration."""

import asyncio

import numpy as np
import pytest

from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.datamodel import GloveFrame, HandSide, ImuSample, ImuStatus, RigidBodyPose
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.anatomy import JOINT_LIMITS, anatomical_to_pose, link_rotations, nominal_joint_frames
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand_stream import HandTracker, joint_validity
from fsglove_sdk.mounting import model_R_imuworld, nominal_link_R_imu
from fsglove_sdk.rotations import axis_angle_to_matrix, axis_angle_to_quat, matrix_to_quat, quat_angle


def _setup(hand, seed=0):
    rng = np.random.default_rng(seed)
    A = model_R_imuworld(rng.uniform(-0.2, 0.2, 16))
    C = axis_angle_to_matrix(rng.uniform(-0.3, 0.3, (16, 3))) @ nominal_link_R_imu(hand)
    betas = rng.normal(0, 1, 10)
    profile = CalibrationProfile(hand=HandSide.parse(hand), model_R_imuworld=A, link_R_imu=C, betas=betas)
    limits = JOINT_LIMITS.copy()
    limits[0] = [[-1.0, 1.0]] * 3
    poses = anatomical_to_pose(rng.uniform(limits[..., 0], limits[..., 1], (20, 16, 3)), nominal_joint_frames(), hand)
    readings = matrix_to_quat(np.swapaxes(A, -1, -2) @ link_rotations(poses) @ C)
    return profile, poses, readings


def _frame(quats, t_ns, fresh=None, missing=(), hand=HandSide.RIGHT):
    fresh = np.ones(16, dtype=bool) if fresh is None else fresh
    samples = []
    for k in range(16):
        status = ImuStatus.MISSING if k in missing else (ImuStatus.OK if fresh[k] else ImuStatus.STALE)
        samples.append(ImuSample(k, t_ns, t_ns, 0, quats[k], status=status))
    return GloveFrame(t_ns, samples, fresh.copy(), np.zeros(16, dtype=np.int64), HandSide.parse(hand))


@pytest.mark.parametrize("hand", ["right", "left"])
def test_stream_reproduces_the_true_pose_and_keypoints(hand):
    profile, poses, readings = _setup(hand)
    model = load_hand_model(hand)
    tracker = HandTracker(profile, model, with_vertices=True)
    truth = FastHand(model, profile.betas)
    for i, out in enumerate(tracker.stream(_frame(q, n * 10_000_000, hand=hand) for n, q in enumerate(readings))):
        err = quat_angle(axis_angle_to_quat(out.pose), axis_angle_to_quat(poses[i]))
        assert np.rad2deg(err).max() < 1e-5  # arccos resolution near 0
        verts, _, kp = truth.forward(poses[i])
        np.testing.assert_allclose(out.keypoints, kp, atol=1e-9)
        np.testing.assert_allclose(out.vertices, verts, atol=1e-9)
        assert out.joint_valid.all() and not out.tracked and out.frame_time_ns == i * 10_000_000


def test_stale_and_missing_imus_flag_their_joints():
    profile, poses, readings = _setup("right")
    tracker = HandTracker(profile, load_hand_model("right"))
    first = tracker.process(_frame(readings[0], 0))
    fresh = np.ones(16, dtype=bool)
    fresh[5] = False
    stale = tracker.process(_frame(readings[1], 1, fresh=fresh))
    assert np.flatnonzero(~stale.joint_valid).tolist() == [5, 6]
    missing = tracker.process(_frame(readings[2], 2, missing=(5,)))
    assert np.flatnonzero(~missing.joint_valid).tolist() == [5, 6]
    # The missing IMU's joints hold their last computed rotation instead of being invented.
    np.testing.assert_allclose(missing.pose[[5, 6]], stale.pose[[5, 6]], atol=1e-12)
    assert not np.allclose(first.pose[[5, 6]], missing.pose[[5, 6]])


def test_joint_validity_needs_parent_and_own_imu():
    ok = np.ones(16, dtype=bool)
    ok[0] = False
    assert np.flatnonzero(~joint_validity(ok)).tolist() == [0, 1, 4, 7, 10, 13]


def test_tracker_places_the_wrist():
    profile, _, readings = _setup("right")
    T = np.eye(4)
    T[:3, 3] = [0.01, -0.02, 0.03]
    profile = CalibrationProfile(
        hand=profile.hand, model_R_imuworld=profile.model_R_imuworld, link_R_imu=profile.link_R_imu,
        betas=profile.betas, model_R_trackerworld=axis_angle_to_matrix([np.pi / 2, 0, 0]), tracker_T_wrist=T,
    )
    tracker = HandTracker(profile, load_hand_model("right"))
    body = RigidBodyPose("hand", 0, 0, np.array([1.0, 2.0, 3.0]), axis_angle_to_quat(np.array([0, 0, np.pi / 2])))
    out = tracker.process(_frame(readings[0], 0), body)
    expected = axis_angle_to_matrix([np.pi / 2, 0, 0]) @ (np.array([1.0, 2.0, 3.0]) + axis_angle_to_matrix([0, 0, np.pi / 2]) @ T[:3, 3])
    np.testing.assert_allclose(out.world_p_wrist, expected, atol=1e-12)
    np.testing.assert_allclose(out.keypoints[0], expected, atol=1e-9)
    assert out.tracked


def test_async_stream_matches_sync():
    profile, _, readings = _setup("right")
    model = load_hand_model("right")
    frames = [_frame(q, i) for i, q in enumerate(readings[:5])]
    sync = [f.pose for f in HandTracker(profile, model).stream(frames)]

    async def collect():
        return [f.pose async for f in HandTracker(profile, model).astream(frames)]

    np.testing.assert_allclose(np.stack(asyncio.run(collect())), np.stack(sync))


def test_profile_model_hand_mismatch_is_refused():
    profile, _, _ = _setup("right")
    with pytest.raises(ValueError, match="profile is for the right hand"):
        HandTracker(profile, load_hand_model("left"))
