"""ROS 2 MCAP export: read back with ``rosbags`` (an independent reader); CDR bytes equal ``mcap-ros2-support``'s encoder."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2._dynamic import serialize_dynamic
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from fsglove_sdk.cli.main import main
from fsglove_sdk.hand.model_data import FINGER_JOINTS, KP_TIPS, KP_WRIST
from fsglove_sdk.rotations import quat_to_matrix

from fsglove_exporters.mcap_writer import McapExporter
from fsglove_exporters.ros2 import (
    IMU_MESSAGE,
    JOINT_STATE_MESSAGE,
    ROS_R_MODEL,
    TF_MESSAGE,
    Ros2Exporter,
    encode_imu,
    encode_joint_state,
    encode_tf,
    hand_tf_poses,
)
from fsglove_exporters.skeleton import shaped_skeleton

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)


def _read(path):
    """topic → [(log time, message)] through rosbags with its own Humble type definitions."""
    out = {}
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        for connection, timestamp, raw in reader.messages():
            msg = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            out.setdefault(connection.topic, []).append((timestamp, msg, connection.msgtype))
    return out


def _world_positions(transforms):
    """World position of every child frame, by composing the TF tree (REP-103 axes)."""
    by_child = {t.child_frame_id: t for t in transforms}

    def pos(frame):
        if frame == "world":
            return np.zeros(3), np.eye(3)
        t = by_child[frame]
        pp, pR = pos(t.header.frame_id)
        tr, q = t.transform.translation, t.transform.rotation
        R = quat_to_matrix(np.array([q.w, q.x, q.y, q.z]))
        return pp + pR @ np.array([tr.x, tr.y, tr.z]), pR @ R

    return {child: pos(child)[0] for child in by_child}


def test_rosbags_reads_tf_imu_and_joint_states(tmp_path, sim_right, frames_right):
    path = tmp_path / "ros.mcap"
    n = 30
    ex = Ros2Exporter(str(path), {"robot": "leap_right"})
    for glove, hand in zip(sim_right.frames[:n], frames_right[:n]):
        ex.write(glove)
        ex.write(hand)
    ex.close()
    topics = _read(path)
    assert len(topics["/tf"]) == n and len(topics["/robot/right/joint_states"]) == n
    assert all(len(topics[f"/glove/right/imu{k}"]) == n for k in range(16))
    assert {m[2] for m in topics["/tf"]} == {"tf2_msgs/msg/TFMessage"}
    for (stamp, msg, _), frame in zip(topics["/tf"], frames_right):
        assert stamp == frame.frame_time_ns
        assert msg.transforms[0].header.stamp.sec * 10**9 + msg.transforms[0].header.stamp.nanosec == frame.frame_time_ns
        world = _world_positions(msg.transforms)
        # REP-103 world = ROS_R_MODEL · model world; the TF chain lands on the stream's keypoints.
        np.testing.assert_allclose(world["right_wrist"], ROS_R_MODEL @ frame.keypoints[KP_WRIST], atol=1e-9)
        for f, finger in enumerate(("thumb", "index", "middle", "ring", "little")):
            np.testing.assert_allclose(world[f"right_{finger}_tip"], ROS_R_MODEL @ frame.keypoints[KP_TIPS[f]], atol=1e-6)
    # REP-103: the right hand's fingers point +x (forward), its thumb +y (left), in the flat hand.
    flat = replace(frames_right[0], pose=np.zeros((16, 3)), world_q_wrist=np.array([1.0, 0.0, 0.0, 0.0]))
    skel = shaped_skeleton(ex._models.model(flat.hand), flat.betas)
    _, p, _ = hand_tf_poses(flat, skel.parent_p_joint, skel.distal_p_tip)
    assert p[FINGER_JOINTS["middle"][1], 0] > 0.02 and p[FINGER_JOINTS["thumb"][1], 1] > 0.0
    for k in (0, 7, 15):
        for (stamp, msg, _), glove in zip(topics[f"/glove/right/imu{k}"], sim_right.frames):
            s = glove.samples[k]
            assert stamp == s.host_time_ns and msg.header.frame_id == f"right_imu{k}"
            np.testing.assert_array_equal([msg.orientation.w, msg.orientation.x, msg.orientation.y, msg.orientation.z], s.quat)
            np.testing.assert_allclose([msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z], np.deg2rad(s.gyro), rtol=1e-15)
            np.testing.assert_allclose([msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z], s.acc * 9.80665, rtol=1e-15)
    joints = topics["/robot/right/joint_states"][0][1]
    assert len(joints.name) == len(joints.position) == 16 and len(joints.velocity) == 0


@pytest.mark.parametrize("kind", ["tf", "imu", "joints"])
def test_cdr_bytes_equal_the_reference_encoder(frames_right, sim_right, kind):
    frame = frames_right[5]
    t = frame.frame_time_ns + 123
    if kind == "tf":
        from fsglove_exporters.models import HandModels

        skel = HandModels({}).skeleton(frame)
        names, p, q = hand_tf_poses(frame, skel.parent_p_joint, skel.distal_p_tip)
        ours = encode_tf(t, names, p, q)
        stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
        msg = {"transforms": [{"header": {"stamp": stamp, "frame_id": a}, "child_frame_id": b,
                               "transform": {"translation": dict(zip("xyz", pi.tolist())), "rotation": dict(zip("xyzw", qi.tolist()))}}
                              for (a, b), pi, qi in zip(names, p, q)]}  # fmt: skip
        ref = serialize_dynamic("tf2_msgs/msg/TFMessage", TF_MESSAGE)["tf2_msgs/msg/TFMessage"](msg)
    elif kind == "imu":
        s = sim_right.frames[5].samples[3]
        w, x, y, z = s.quat.tolist()
        serialize = serialize_dynamic("sensor_msgs/msg/Imu", IMU_MESSAGE)["sensor_msgs/msg/Imu"]
        # Every padding the frame id's length can need before the float64 body.
        frame_ids = ("right_imu3", "", "a", "ab", "abc", "abcd", "abcde", "abcdef", "left_imu15")
        ours = [encode_imu(t, frame_id, s.quat, np.deg2rad(s.gyro), s.acc * 9.80665) for frame_id in frame_ids]
        ref = [bytes(serialize({"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": frame_id},
                                "orientation": {"x": x, "y": y, "z": z, "w": w}, "orientation_covariance": [0.0] * 9,
                                "angular_velocity": dict(zip("xyz", np.deg2rad(s.gyro).tolist())), "angular_velocity_covariance": [0.0] * 9,
                                "linear_acceleration": dict(zip("xyz", (s.acc * 9.80665).tolist())),
                                "linear_acceleration_covariance": [0.0] * 9}))
               for frame_id in frame_ids]  # fmt: skip
    else:
        names, positions = ["a", "joint_bc", "d"], np.array([0.1, -0.2, 0.3])
        ours = encode_joint_state(t, names, positions)
        msg = {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": ""}, "name": names,
               "position": positions.tolist(), "velocity": [], "effort": []}  # fmt: skip
        ref = serialize_dynamic("sensor_msgs/msg/JointState", JOINT_STATE_MESSAGE)["sensor_msgs/msg/JointState"](msg)
    assert ours == (ref if isinstance(ref, list) else bytes(ref))


def test_fsglove_export_to_ros2(tmp_path, sim_right, frames_right, capsys):
    take = tmp_path / "take.mcap"
    with McapExporter(str(take), {"profiles": [sim_right.profile]}) as ex:
        for f in sim_right.frames:
            ex.write(f)
    assert main(["export", str(take), "--to", "ros2", "-o", str(tmp_path / "ros.mcap")]) == 0
    topics = _read(tmp_path / "ros.mcap")
    assert len(topics["/tf"]) == len(frames_right) and len(topics["/glove/right/imu0"]) == len(frames_right)
    assert "/robot/right/joint_states" not in topics
