"""OpenXR 26-joint layout: positions on the hand stream's keypoints, the extension's joint axes, validity."""

import json
from dataclasses import replace

import numpy as np
import pytest

from fsglove_sdk.datamodel import ImuStatus
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.model_data import KP_TIPS, KP_WRIST
from fsglove_sdk.hand_stream import HandTracker
from fsglove_sdk.rotations import quat_to_matrix

from fsglove_exporters.openxr import JOINT_NAMES, XR_R_MODEL, OpenXrExporter

# OpenXR joint → OpenPose keypoint (finger metacarpals start at the wrist).
_KP = {1: KP_WRIST, 2: 1, 3: 2, 4: 3, 5: KP_TIPS[0]}
for _n, _base in enumerate((5, 9, 13, 17)):
    _KP.update({6 + 5 * _n: KP_WRIST, 7 + 5 * _n: _base, 8 + 5 * _n: _base + 1, 9 + 5 * _n: _base + 2, 10 + 5 * _n: KP_TIPS[_n + 1]})


def _read(path):
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    return lines[0], lines[1:]


@pytest.mark.parametrize("side", ["right", "left"])
def test_joints_sit_on_the_keypoints_with_openxr_axes(tmp_path, request, side):
    frames = request.getfixturevalue(f"frames_{side}")[::10]
    path = tmp_path / "xr.jsonl"
    OpenXrExporter(str(path)).write_all(frames)
    header, objs = _read(path)
    assert header["joint_names"] == list(JOINT_NAMES) and len(JOINT_NAMES) == 26
    assert "thumb_intermediate" not in JOINT_NAMES and JOINT_NAMES[25] == "little_tip"
    for obj, frame in zip(objs, frames):
        xr_kp = frame.keypoints @ XR_R_MODEL.T
        p = np.array([j["position"] for j in obj["joints"]])
        for i, kp in _KP.items():
            np.testing.assert_allclose(p[i], xr_kp[kp], atol=1e-6)
        for i in range(26):
            x, y, z, w = obj["joints"][i]["orientation"]
            R = quat_to_matrix(np.array([w, x, y, z]))
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        # −Z of each joint points along its posed bone toward the next joint.
        for i in [i for i in range(2, 25) if i not in (5, 10, 15, 20)]:
            x, y, z, w = obj["joints"][i]["orientation"]
            minus_z = -quat_to_matrix(np.array([w, x, y, z]))[:, 2]
            bone = p[i + 1] - p[i]
            np.testing.assert_allclose(minus_z, bone / np.linalg.norm(bone), atol=1e-6, err_msg=f"{side} {JOINT_NAMES[i]}")


def test_flat_hand_points_forward_palm_down(tmp_path, frames_right):
    flat = replace(frames_right[0], pose=np.zeros((16, 3)), world_q_wrist=np.array([1.0, 0.0, 0.0, 0.0]))
    path = tmp_path / "flat.jsonl"
    OpenXrExporter(str(path)).write_all([flat])
    _, (obj,) = _read(path)
    for name, j in zip(JOINT_NAMES, obj["joints"]):
        x, y, z, w = j["orientation"]
        R = quat_to_matrix(np.array([w, x, y, z]))
        if not name.startswith("thumb"):
            assert R[2, 2] > np.cos(np.deg2rad(30)), name  # −Z forward, give or take the fingers' rest splay and arch
        assert R[1, 1] > np.cos(np.deg2rad(60)), name  # +Y: back of the hand, up
    p = {n: np.array(j["position"]) for n, j in zip(JOINT_NAMES, obj["joints"])}
    assert p["middle_tip"][2] < p["middle_proximal"][2] - 0.05  # fingertips ahead (−Z)
    assert p["thumb_tip"][0] < p["little_tip"][0]  # right thumb on the left (−X)


def test_stale_joints_are_marked(tmp_path, sim_right):
    tracker = HandTracker(sim_right.profile, load_hand_model("right"))
    f = sim_right.frames[0]
    samples = list(f.samples)
    samples[5] = replace(samples[5], status=ImuStatus.MISSING)
    frame = tracker.process(replace(f, samples=samples))
    path = tmp_path / "v.jsonl"
    OpenXrExporter(str(path)).write_all([frame])
    _, (obj,) = _read(path)
    stale = [JOINT_NAMES[i] for i, j in enumerate(obj["joints"]) if not j["valid"]]
    # MANO joints 5 (middle PIP) and 6 (DIP) hang on IMU 5.
    assert stale == ["middle_intermediate", "middle_distal", "middle_tip"]
