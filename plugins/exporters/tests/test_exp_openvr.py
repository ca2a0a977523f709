"""OpenVR-style JSON: schema validation, FK of the 31 bones, left/right mirroring, summary values."""

import json

import jsonschema
import numpy as np
import pytest

from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.anatomy import anatomical_to_pose, model_joint_frames
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.model_data import FINGER_JOINTS, KP_TIPS
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.rotations import axis_angle_to_quat, quat_to_matrix

from fsglove_exporters.openvr import BONE_NAMES, BONE_PARENTS, OpenVrExporter, schema

# Bone → keypoint it must land on (OpenPose order): wrist, thumb 1-3 + tip, each finger 1-3 + tip.
_BONE_KEYPOINT = {1: 0, 2: 1, 3: 2, 4: 3, 5: 4}
for _n in range(4):
    for _i in range(4):
        _BONE_KEYPOINT[7 + 5 * _n + _i] = 5 + 4 * _n + _i


def _root_poses(frame_obj):
    R, p = [None] * 31, [None] * 31
    for b, bone in enumerate(frame_obj["bones"]):
        Rl, pl = quat_to_matrix(np.array(bone["orientation"])), np.array(bone["position"][:3])
        parent = BONE_PARENTS[b]
        R[b], p[b] = (Rl, pl) if parent < 0 else (R[parent] @ Rl, p[parent] + R[parent] @ pl)
    return R, p


def test_document_validates_and_bones_reproduce_the_keypoints(tmp_path, frames_right, frames_left):
    path = tmp_path / "hands.json"
    frames = [f for pair in zip(frames_right, frames_left) for f in pair][::7]
    OpenVrExporter(str(path)).write_all(frames)
    doc = json.loads(path.read_text())
    jsonschema.validate(doc, schema())
    assert doc["bone_names"] == list(BONE_NAMES) and len(doc["frames"]) == len(frames)
    for obj, frame in zip(doc["frames"], frames):
        assert obj["hand"] == frame.hand.value and obj["time_ns"] == frame.frame_time_ns
        _, p = _root_poses(obj)
        err = max(np.linalg.norm(p[b] - frame.keypoints[k]) for b, k in _BONE_KEYPOINT.items())
        assert err < 1e-3  # 1 mm
        assert max(np.linalg.norm(p[26 + n] - frame.keypoints[k - 1]) for n, k in enumerate(KP_TIPS)) < 1e-3


def test_json_lines_stream_validates_line_by_line(tmp_path, frames_right):
    path = tmp_path / "hand.jsonl"
    ex = OpenVrExporter(str(path))
    for f in frames_right[:5]:
        ex.write(f)
    ex.flush()
    assert len(path.read_text().splitlines()) == 6  # header + frames, on disk before close
    ex.close()
    s = schema()
    header, *lines = path.read_text().splitlines()
    jsonschema.validate(json.loads(header), {"$defs": s["$defs"], "$ref": "#/$defs/header"})
    for line in lines:
        jsonschema.validate(json.loads(line), {"$defs": s["$defs"], "$ref": "#/$defs/frame"})


def _frame(hand, pose, betas):
    model = load_hand_model(hand)
    fast = FastHand(model, betas)
    _, _, kp = fast.forward(pose, with_vertices=False)
    return HandFrame(HandSide.parse(hand), "g", 0, 0, 0, 0, pose, betas, axis_angle_to_quat(pose[0]), fast.joints_rest[0],
                     kp, np.ones(16, dtype=bool))  # fmt: skip


def test_left_is_the_mirror_of_right(tmp_path):
    rng = np.random.default_rng(1)
    angles = rng.uniform(-0.3, 0.8, (16, 3))
    frames = model_joint_frames(load_hand_model("right"))
    betas = rng.normal(0, 1, 10)
    right = _frame("right", anatomical_to_pose(angles, frames, "right"), betas)
    left = _frame("left", anatomical_to_pose(angles, frames, "left"), betas)
    ex = OpenVrExporter(str(tmp_path / "x.json"))
    a, b = ex.frame_object(right), ex.frame_object(left)
    ex.close()
    for br, bl in zip(a["bones"], b["bones"]):
        np.testing.assert_allclose(bl["position"], np.array(br["position"]) * [-1, 1, 1, 1], atol=1e-9)
        qr, ql = np.array(br["orientation"]), np.array(bl["orientation"])
        np.testing.assert_allclose(ql * np.sign(ql[0] or 1), qr * [1, 1, -1, -1] * np.sign(qr[0] or 1), atol=1e-9)
    for block in ("skeletal_summary", "opengloves"):
        for key in a[block]:
            np.testing.assert_allclose(np.array(b[block][key]), np.array(a[block][key]), atol=1e-9)


def test_curl_and_flexion_follow_the_joint_angles(tmp_path):
    frames = model_joint_frames(load_hand_model("right"))
    angles = np.zeros((16, 3))
    bends = {"index": (45, 50, 40), "middle": (90, 100, 80), "ring": (0, 0, 0), "little": (30, 0, 0), "thumb": (20, 27.5, 40)}
    for finger, b in bends.items():
        angles[list(FINGER_JOINTS[finger]), 2] = np.deg2rad(b)
    ex = OpenVrExporter(str(tmp_path / "x.json"))
    obj = ex.frame_object(_frame("right", anatomical_to_pose(angles, frames), np.zeros(10)))
    ex.close()
    curl = obj["skeletal_summary"]["curl"]  # thumb, index, middle, ring, pinky
    np.testing.assert_allclose(curl, [(27.5 + 40) / 135, 135 / 270, 1.0, 0.0, 30 / 270], atol=1e-9)
    flex = np.array(obj["opengloves"]["flexion"])
    np.testing.assert_allclose(flex[1], [0.5, 0.5, 0.5, 0.5], atol=1e-9)
    np.testing.assert_allclose(flex[0], [20 / 45, 0.5, 0.5, 0.5], atol=1e-9)


def test_profile_type_is_refused(tmp_path):
    ex = OpenVrExporter(str(tmp_path / "x.json"))
    with pytest.raises(TypeError, match="expected HandFrame, got CalibrationProfile"):
        ex.write(CalibrationProfile(HandSide.RIGHT, np.tile(np.eye(3), (16, 1, 1)), np.tile(np.eye(3), (16, 1, 1)), np.zeros(10)))
    ex.close()
    jsonschema.validate(json.loads((tmp_path / "x.json").read_text()), schema())
