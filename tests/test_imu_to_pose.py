import numpy as np

from fsglove_sdk.calibration.imu_to_pose import ImuToPose
from fsglove_sdk.calibration.pose_solver import PoseCalibration, link_rotations_from_imus
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.anatomy import pose_from_link_rotations
from fsglove_sdk.rotations import axis_angle_to_matrix, axis_angle_to_quat, quat_angle, quat_to_matrix


def test_quaternion_path_equals_the_matrix_path():
    rng = np.random.default_rng(0)
    A = axis_angle_to_matrix(rng.normal(0, 1, (16, 3)))
    C = axis_angle_to_matrix(rng.normal(0, 1, (16, 3)))
    readings = axis_angle_to_quat(rng.normal(0, 1.5, (50, 16, 3)))
    readings[::3] *= -1  # q and -q are the same reading
    calibration = PoseCalibration(HandSide.RIGHT, A, C, np.zeros(16), np.tile(np.eye(3), (3, 1, 1)), np.zeros((3, 16)))
    expected = pose_from_link_rotations(link_rotations_from_imus(readings, calibration))
    convert = ImuToPose(A, C)
    got = convert.pose(readings)
    err = quat_angle(axis_angle_to_quat(got), axis_angle_to_quat(expected))
    assert err.max() < 1e-6
    np.testing.assert_allclose(quat_to_matrix(convert.link_quats(readings)), link_rotations_from_imus(readings, calibration), atol=1e-12)
    np.testing.assert_allclose(convert.pose(readings[7]), got[7], atol=1e-12)
