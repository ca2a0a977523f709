"""Calibrate a simulated user offline and stream their calibrated hand: keypoints in metres.

Shows the library path a UI or a robot controller takes: a CalibrationSession fed
with glove frames, calibrate() to a profile, and a HandTracker turning frames into
MANO hand frames.
"""

import numpy as np

from fsglove_sdk.calibration.calibrate import calibrate
from fsglove_sdk.calibration.session import CalibrationSession
from fsglove_sdk.hand import KP_INDEX_TIP, KP_THUMB_TIP, load_hand_model
from fsglove_sdk.hand_stream import HandTracker
from fsglove_sdk.sim.calibration_user import calibration_then_free_motion, subject_betas
from fsglove_sdk.sim.imu_model import draw_wearing, get_profile
from fsglove_sdk.sim.offline import glove_frames_from_motion


def main(seed: int = 3) -> float:
    model = load_hand_model("right")
    motion, _ = calibration_then_free_motion(model, subject_betas(seed), seed, free_s=3.0)
    rng = np.random.default_rng(seed)
    frames, _ = glove_frames_from_motion(motion, draw_wearing(get_profile("hi229"), rng, "right"), "hi229", rng)

    session = CalibrationSession()
    stream_from = None
    for i, frame in enumerate(frames):
        progress = session.feed(frame)
        if progress.state.value == "done":
            print(f"{progress.step.name:>13}: {progress.message.split('.')[0]}")
        if session.complete:
            stream_from = i + 1
            break
    result = calibrate(session.capture, model, solve_shape=False)
    print(f"calibrated in {result.compute_ms:.0f} ms; IMU headings disagree by {result.pose.heading_spread_deg():.1f}°")

    tracker = HandTracker(result.profile, model)
    gaps = []
    for hand_frame in tracker.stream(frames[stream_from:]):
        gaps.append(np.linalg.norm(hand_frame.keypoints[KP_THUMB_TIP] - hand_frame.keypoints[KP_INDEX_TIP]))
    print(f"{len(gaps)} calibrated frames; thumb-index tip distance {min(gaps) * 1e3:.0f}..{max(gaps) * 1e3:.0f} mm")
    return float(np.median(gaps))


if __name__ == "__main__":
    main()
