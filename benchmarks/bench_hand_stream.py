"""Per-frame cost of the calibrated hand stream (DESIGN §10: 16 quaternions → 48-DoF pose).

Prints a table: the 16-IMU → pose conversion alone (single frame and batched), and a
whole ``HandTracker.process`` (pose + keypoints, with and without the mesh).
"""

import time

import numpy as np

from fsglove_sdk.calibration.imu_to_pose import ImuToPose
from fsglove_sdk.calibration.pose_solver import PoseCalibration, link_rotations_from_imus
from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.datamodel import GloveFrame, HandSide, ImuSample
from fsglove_sdk.hand.anatomy import pose_from_link_rotations
from fsglove_sdk.hand.resolve import load_hand_model
from fsglove_sdk.hand_stream import HandTracker
from fsglove_sdk.mounting import model_R_imuworld, nominal_link_R_imu
from fsglove_sdk.rotations import axis_angle_to_matrix, axis_angle_to_quat


def _per_call(fn, n: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n


def main() -> None:
    rng = np.random.default_rng(0)
    A = model_R_imuworld(rng.uniform(-0.2, 0.2, 16))
    C = axis_angle_to_matrix(rng.normal(0, 0.2, (16, 3))) @ nominal_link_R_imu("right")
    calibration = PoseCalibration(HandSide.RIGHT, A, C, np.zeros(16), np.tile(np.eye(3), (3, 1, 1)), np.zeros((3, 16)))
    quats = axis_angle_to_quat(rng.normal(0, 0.5, (1024, 16, 3)))

    convert = ImuToPose(A, C)
    single = _per_call(lambda: convert.pose(quats[0]), 2000)
    batched = _per_call(lambda: convert.pose(quats), 20) / len(quats)
    single_matrix = _per_call(lambda: pose_from_link_rotations(link_rotations_from_imus(quats[0], calibration)), 2000)

    profile = CalibrationProfile(HandSide.RIGHT, A, C, rng.normal(0, 1, 10))
    model = load_hand_model("right")
    samples = [ImuSample(k, 0, 0, 0, quats[0, k]) for k in range(16)]
    frame = GloveFrame(0, samples, np.ones(16, dtype=bool), np.zeros(16, dtype=np.int64))
    tracker = HandTracker(profile, model)
    mesh_tracker = HandTracker(profile, model, with_vertices=True)
    process = _per_call(lambda: tracker.process(frame), 2000)
    process_mesh = _per_call(lambda: mesh_tracker.process(frame), 500)

    print("hand stream, one core")
    print(f"{'case':<48}{'µs/frame':>10}{'target':>10}")
    print(f"{'16 quaternions -> 48-DoF pose, single frame':<48}{single * 1e6:>10.1f}{50:>10}")
    print(f"{'16 quaternions -> 48-DoF pose, batch 1024':<48}{batched * 1e6:>10.2f}{5:>10}")
    print(f"{'  same, single frame through rotation matrices':<48}{single_matrix * 1e6:>10.1f}{'':>10}")
    print(f"{'HandTracker.process (pose + 21 keypoints)':<48}{process * 1e6:>10.1f}{'':>10}")
    print(f"{'HandTracker.process with the mesh':<48}{process_mesh * 1e6:>10.1f}{'':>10}")


if __name__ == "__main__":
    main()
