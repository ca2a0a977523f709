"""A simulated glove on ptys plus the simulated tracker over loopback NatNet give a time-aligned hand stream."""

import numpy as np

from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand_stream import HandTracker
from fsglove_sdk.rotations import axis_angle_to_matrix
from fsglove_sdk.sim.source import SimulatedGloveSource
from fsglove_sdk.tracking import PoseAligner, dorsal_angular_speed, estimate_time_offset, tracker_angular_speed
from fsglove_trackers.simulated import SimulatedTracker, TrackerNoise

CLOCK_OFFSET_NS = 3_000_000_000
LATENCY_S = 0.012


def test_simulated_glove_and_natnet_tracker_give_aligned_wrist_translation():
    model = load_hand_model("right")
    betas = np.zeros(model.num_betas)
    A_tracker = axis_angle_to_matrix(np.array([0.0, 0.8, 0.0]))
    mount = np.eye(4)
    mount[:3, :3] = axis_angle_to_matrix(np.array([0.1, -0.2, 0.3]))
    mount[:3, 3] = [0.01, -0.03, 0.0]
    rest_wrist = FastHand(model, betas).joints_rest[0]

    source = SimulatedGloveSource(hand="right", seed=11, rate_hz=100, duration_s=5.0)
    wearing = source.glove.wearing
    profile = CalibrationProfile(hand=model.hand, model_R_imuworld=wearing.model_R_imuworld, link_R_imu=wearing.link_R_imu,
                                 betas=betas, model_R_trackerworld=A_tracker, tracker_T_wrist=mount)  # fmt: skip
    noise = TrackerNoise(position_m=0.0003, rotation_deg=0.1, latency_s=LATENCY_S, clock_offset_ns=CLOCK_OFFSET_NS)
    tracker = SimulatedTracker(source.ground_truth, noise, seed=2, model_R_trackerworld=A_tracker, body_T_wrist=mount,
                               wrist_rest_m=rest_wrist)  # fmt: skip
    aligner = PoseAligner(tracker, body="hand", clock="tracker")
    try:
        frames = list(source.frames())
    finally:
        source.close()
        aligner.close()
    assert len(frames) > 400 and len(aligner.received) > 400
    assert tracker.health().bad_packets == 0

    gt, gs = dorsal_angular_speed(frames)
    tt, ts = tracker_angular_speed(aligner.received, clock="tracker")
    prior = frames[0].frame_time_ns - aligner.received[0].tracker_time_ns
    estimate = estimate_time_offset(gt, gs, tt, ts, center_ns=prior, max_offset_ns=200_000_000)
    assert estimate.confidence > 0.5, estimate
    # The tracker clock runs 3 s ahead of the glove's host clock.
    assert abs(estimate.offset_ns + CLOCK_OFFSET_NS) < 20_000_000, estimate
    aligner.set_offset(estimate.offset_ns)

    stream = HandTracker(profile, model)
    truth = source.ground_truth
    errors = []
    for frame in frames:
        out = stream.process(frame, aligner.pose_at(frame.frame_time_ns))
        record = truth.lookup(frame.frame_time_ns, 5_000_000)
        if out.tracked and record is not None:
            errors.append(np.linalg.norm(out.world_p_wrist - (rest_wrist + record.wrist_position)))
    errors = np.array(errors)
    assert len(errors) > 0.9 * len(frames)
    assert np.median(errors) < 0.002 and np.percentile(errors, 95) < 0.005, (np.median(errors), errors.max())
