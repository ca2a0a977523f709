"""Tracker core: pose interpolation, the pose buffer, and the tracker-to-glove offset estimator on simulator data."""

import threading
import time

import numpy as np
import pytest

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, ImuSample, RigidBodyPose
from fsglove_sdk.rotations import axis_angle_to_matrix, axis_angle_to_quat, matrix_to_quat, quat_angle, quat_multiply
from fsglove_sdk.sim import ImuSimulator, MotionSpec, draw_wearing, generate_motion, get_profile
from fsglove_sdk.tracking import (
    PoseBuffer,
    angular_speed_from_quats,
    dorsal_angular_speed,
    estimate_time_offset,
    interpolate_pose,
    interpolate_poses,
    parse_tracker_spec,
    tracker_angular_speed,
)

OMEGA = np.array([0.3, -1.2, 0.7])  # rad/s, constant
VELOCITY = np.array([0.2, -0.1, 0.05])  # m/s


def _truth(t_s):
    """Constant angular and linear velocity: slerp and linear interpolation are exact for it."""
    t = np.atleast_1d(t_s)
    q0 = axis_angle_to_quat(np.array([0.1, 0.2, 0.3]))
    q = quat_multiply(np.broadcast_to(q0, (len(t), 4)), axis_angle_to_quat(OMEGA[None] * t[:, None]))
    return np.array([0.5, 1.0, -0.2]) + VELOCITY[None] * t[:, None], q


def test_interpolation_is_exact_on_constant_velocity_motion():
    times = np.round(np.sort(np.random.default_rng(1).uniform(0, 2, 40)) * 1e9).astype(np.int64) + 10**15
    p, q = _truth((times - times[0]) / 1e9)
    query = np.linspace(times[0], times[-1], 333).astype(np.int64)
    p_hat, q_hat, inside = interpolate_poses(times, p, q, query)
    p_true, q_true = _truth((query - times[0]) / 1e9)
    assert inside.all()
    np.testing.assert_allclose(p_hat, p_true, atol=1e-9)
    assert np.max(quat_angle(q_hat, q_true)) < 1e-7
    _, _, outside = interpolate_poses(times, p, q, np.array([times[0] - 1, times[-1] + 1]))
    assert not outside.any()


def test_interpolate_pose_keeps_times_and_validity():
    a = RigidBodyPose("h", 1000, 5000, np.zeros(3), np.array([1.0, 0, 0, 0]))
    b = RigidBodyPose("h", 2000, 6000, np.ones(3), axis_angle_to_quat(np.array([0, 0, 1.0])), valid=False)
    mid = interpolate_pose(a, b, 1250, clock="tracker")
    np.testing.assert_allclose(mid.world_p_body, 0.25)
    assert mid.tracker_time_ns == 1250 and mid.host_time_ns == 5250 and not mid.valid
    assert abs(quat_angle(mid.world_q_body, axis_angle_to_quat(np.array([0, 0, 0.25]))) ) < 1e-9
    with pytest.raises(ValueError, match="clock must be one of"):
        interpolate_pose(a, b, 0, clock="wall")


def test_pose_buffer_offset_gaps_and_wait():
    buf = PoseBuffer("h", clock="tracker", offset_ns=15_000_000, max_gap_ns=50_000_000)
    for t_ms in (0, 10, 20, 100):
        p, q = _truth(t_ms / 1000)
        buf.add(RigidBodyPose("h", t_ms * 1_000_000, 0, p[0], q[0]))
    buf.add(RigidBodyPose("other", 5_000_000, 0, np.zeros(3), np.array([1.0, 0, 0, 0])))
    buf.add(RigidBodyPose("h", 10_000_000, 0, np.zeros(3), np.array([1.0, 0, 0, 0])))  # out of order: dropped
    assert len(buf) == 4
    pose = buf.at(15_000_000 + 15_000_000)  # glove 30 ms = tracker 15 ms
    p_true, _ = _truth(0.015)
    np.testing.assert_allclose(pose.world_p_body, p_true[0], atol=1e-12)
    assert buf.at(15_000_000 + 60_000_000) is None  # inside the 20→100 ms gap
    assert buf.at(0) is None and buf.at(200_000_000) is None

    def late():
        time.sleep(0.05)
        p, q = _truth(0.11)
        buf.add(RigidBodyPose("h", 110_000_000, 0, p[0], q[0]))

    threading.Thread(target=late).start()
    assert buf.at(105_000_000 + 15_000_000, timeout_s=2.0) is not None


def test_angular_speed_from_quats():
    times = np.arange(0, 200) * 4_000_000
    _, q = _truth(times / 1e9)
    mid, speed = angular_speed_from_quats(times, q)
    np.testing.assert_allclose(speed, np.linalg.norm(OMEGA), rtol=1e-6)
    assert np.array_equal(mid, times[:-1] + 2_000_000)


def test_tracker_spec_parsing():
    assert parse_tracker_spec("natnet://10.0.0.2:1510") == ("natnet", "//10.0.0.2:1510")
    assert parse_tracker_spec("replay:poses.jsonl") == ("replay", "poses.jsonl")
    with pytest.raises(ValueError, match="empty --tracker"):
        parse_tracker_spec("  ")


def _simulated_signals(offset_ns, seed=3, duration_s=12.0):
    """Glove frames (dorsal gyro at 100 Hz, hi229 noise) and tracker poses (250 Hz, 0.1° noise) of one motion."""
    rng = np.random.default_rng(seed)
    motion = generate_motion(MotionSpec(duration_s=duration_s, rate_hz=1000.0), rng)
    R_link = motion.link_rotations()
    profile = get_profile("hi229")
    imu = ImuSimulator(draw_wearing(profile, rng), profile, rng, 100.0)
    readings = imu.measure(R_link[::10], motion.wrist_acceleration[::10])
    host0 = 5_000_000_000_000
    frames = []
    for k, t in enumerate(motion.times_ns[::10]):
        sample = ImuSample(0, int(t), host0 + int(t), k, readings.quat[k, 0], gyro=readings.gyro[k, 0])
        frames.append(GloveFrame(host0 + int(t), [sample] + [None] * (NUM_IMUS - 1), np.eye(1, NUM_IMUS, 0, dtype=bool)[0],
                                 np.zeros(NUM_IMUS, dtype=np.int64), seq=k))  # fmt: skip
    mount = axis_angle_to_matrix(np.array([0.2, -0.4, 1.0]))
    A = axis_angle_to_matrix(np.array([np.pi / 2, 0.0, 0.3]))
    idx = np.arange(0, len(motion), 4)
    noise = axis_angle_to_matrix(rng.normal(0, np.deg2rad(0.1) / np.sqrt(3), (len(idx), 3)))
    q_body = matrix_to_quat(noise @ A.T @ R_link[idx, 0] @ mount)
    poses = [RigidBodyPose("hand", host0 + int(motion.times_ns[i]) - offset_ns, 0, np.zeros(3), q)
             for i, q in zip(idx, q_body)]  # fmt: skip
    return frames, poses


@pytest.mark.parametrize("injected_ms", [15.0, -7.0])
def test_offset_estimator_recovers_injected_offset(injected_ms):
    frames, poses = _simulated_signals(round(injected_ms * 1e6))
    gt, gs = dorsal_angular_speed(frames)
    tt, ts = tracker_angular_speed(poses, clock="tracker")
    est = estimate_time_offset(gt, gs, tt, ts, max_offset_ns=200_000_000)
    assert abs(est.offset_ns / 1e6 - injected_ms) < 2.0, est
    assert est.correlation > 0.9 and est.confidence > 0.3 and est.overlap_s > 10.0


def test_offset_estimator_leaves_out_stalls_instead_of_bridging_them():
    """A busy host stalls the stream four times for 1-3 s (those glove samples were dropped as late):
    the offset is found as without the stalls, not pulled by straight lines drawn across them."""
    frames, poses = _simulated_signals(round(15.0 * 1e6), duration_s=20.0)
    stalls = [(2.0, 4.5), (6.0, 7.0), (9.3, 12.0), (14.0, 15.5)]
    t0 = frames[0].frame_time_ns
    kept = [f for f in frames if not any(a <= (f.frame_time_ns - t0) / 1e9 < b for a, b in stalls)]
    gt, gs = dorsal_angular_speed(kept)
    tt, ts = tracker_angular_speed(poses, clock="tracker")
    est = estimate_time_offset(gt, gs, tt, ts, max_offset_ns=200_000_000)
    assert abs(est.offset_ns / 1e6 - 15.0) < 2.0 and est.correlation > 0.9, est
    assert est.overlap_s < (gt[-1] - gt[0]) / 1e9 - 7.0  # the 7.7 s of stalls are not part of it


def test_offset_estimator_reports_no_confidence_without_motion():
    t = np.arange(0, 3000) * 1_000_000
    still = np.random.default_rng(0).normal(0.0, 0.01, len(t))
    est = estimate_time_offset(t, still, t, np.random.default_rng(1).normal(0.0, 0.01, len(t)))
    assert est.confidence < 0.3
    with pytest.raises(ValueError, match="overlap for less than 1 s"):
        estimate_time_offset(t[:500], still[:500], t[:500] + 10**10, still[:500])


def test_a_frame_just_past_the_newest_pose_gets_it_held_when_asked():
    from fsglove_sdk.tracking import PoseBuffer

    buf = PoseBuffer("hand", clock="host")
    for i in range(3):
        buf.add(RigidBodyPose("hand", i * 10_000_000, i * 10_000_000, np.array([i, 0.0, 0.0]), np.array([1.0, 0, 0, 0])))
    assert buf.at(25_000_000) is None  # past the newest, no hold: cannot be known
    held = buf.at(25_000_000, hold_s=0.01)
    assert held is not None and held.world_p_body[0] == 2.0
    assert buf.at(35_000_000, hold_s=0.01) is None  # further than the hold
