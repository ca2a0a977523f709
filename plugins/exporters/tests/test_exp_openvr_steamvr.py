"""OpenVR JSON in SteamVR's own bone axes (``axes="steamvr"``), checked against SteamVR's documented skeleton facts.

Reference facts used here (numbers, not code):

- Valve's ``handskeletonsimulation`` driver sample (github.com/ValveSoftware/openvr,
  ``samples/drivers/drivers/handskeletonsimulation/src/hand_simulation.cpp``): finger bones
  are placed at ``(joint_length, 0, 0)`` in their parent, x negated for the right hand; the
  intermediate and distal curls are ``HmdQuaternion_FromEulerAngles(curl, 0, 0)``, a rotation
  about z (``vrmath.h``); the wrist relative to Root.
- SteamVR's reference open-hand pose (the ``rightOpenPose`` / ``leftOpenPose`` tables of the
  OpenGloves driver, github.com/LucidVR/opengloves-driver ``src/Bones.cpp``): the rows of the
  bones this test needs, position (m) and orientation (w, x, y, z) relative to the parent.
"""

import json
from dataclasses import replace

import numpy as np
import pytest

from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.anatomy import BEND, anatomical_to_pose, model_joint_frames
from fsglove_sdk.rotations import matrix_to_axis_angle, quat_to_matrix

from fsglove_exporters.openvr import BONE_PARENTS, OpenVrExporter

# Bone index → (position, orientation w x y z) of SteamVR's open hand; Root is the identity.
OPEN_POSE = {
    "right": {
        1: ((0.034038, 0.036503, 0.164722), (-0.055147, -0.078608, 0.920279, -0.379296)),
        2: ((0.012083, 0.028070, 0.025050), (0.567418, -0.464112, 0.623374, -0.272106)),
        3: ((-0.040406, 0.0, 0.0), (0.994838, 0.082939, 0.019454, 0.055130)),
        4: ((-0.032517, 0.0, 0.0), (0.974793, -0.003213, 0.021867, -0.222015)),
        5: ((-0.030464, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        6: ((-0.000632, 0.026866, 0.015002), (0.421979, -0.644251, 0.422133, 0.478202)),
        7: ((-0.074204, 0.005002, -0.000234), (0.995332, 0.007007, -0.039124, 0.087949)),
        8: ((-0.043930, 0.0, 0.0), (0.997891, 0.045808, 0.002142, -0.045943)),
        9: ((-0.028695, 0.0, 0.0), (0.999649, 0.001850, -0.022782, -0.013409)),
        10: ((-0.022821, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        21: ((0.002478, -0.018981, 0.015214), (0.523940, -0.526918, 0.326740, 0.584025)),
        22: ((-0.062878, -0.002844, -0.000332), (0.986609, -0.059615, -0.135163, 0.069132)),
    },
    "left": {
        1: ((-0.034038, 0.036503, 0.164722), (-0.055147, -0.078608, -0.920279, 0.379296)),
        2: ((-0.012083, 0.028070, 0.025050), (0.464112, 0.567418, 0.272106, 0.623374)),
        3: ((0.040406, 0.0, 0.0), (0.994838, 0.082939, 0.019454, 0.055130)),
        4: ((0.032517, 0.0, 0.0), (0.974793, -0.003213, 0.021867, -0.222015)),
        5: ((0.030464, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        6: ((0.000632, 0.026866, 0.015002), (0.644251, 0.421979, -0.478202, 0.422133)),
        7: ((0.074204, -0.005002, 0.000234), (0.995332, 0.007007, -0.039124, 0.087949)),
        8: ((0.043930, 0.0, 0.0), (0.997891, 0.045808, 0.002142, -0.045943)),
        9: ((0.028695, 0.0, 0.0), (0.999649, 0.001850, -0.022782, -0.013409)),
        10: ((0.022821, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        21: ((-0.002478, -0.018981, 0.015214), (0.526918, 0.523940, -0.584025, 0.326740)),
        22: ((0.062878, 0.002844, 0.000332), (0.986609, -0.059615, -0.135163, 0.069132)),
    },
}
INDEX, THUMB = (6, 7, 8, 9, 10), (2, 3, 4, 5)


def _root_space(rows):
    """Bone → (rotation, position) in root space by chaining ``rows`` (bone → (position, wxyz)) from Root."""
    R, p = {0: np.eye(3)}, {0: np.zeros(3)}
    for b in sorted(rows):
        parent = int(BONE_PARENTS[b])
        Rl, pl = quat_to_matrix(np.array(rows[b][1], dtype=float)), np.array(rows[b][0][:3], dtype=float)
        R[b], p[b] = R[parent] @ Rl, p[parent] + R[parent] @ pl
    return R, p


def _hand_frame(p, hand):
    """Columns: toward the fingers (index MCP → DIP), out of the palm, toward the thumb; from bone positions."""
    distal = p[9] - p[7]
    distal /= np.linalg.norm(distal)
    across = p[22] - p[7]  # index MCP → little finger MCP
    across -= (across @ distal) * distal
    across /= np.linalg.norm(across)
    palmar = np.cross(distal, across) if hand == "right" else np.cross(across, distal)
    return np.stack([distal, palmar, -across], axis=1)


def _angle_deg(A, B):
    return float(np.degrees(np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1.0, 1.0))))


def _exported(hand_frame, axes, tmp_path):
    """The header and bone rows (bone → (position, orientation)) of one exported frame."""
    path = tmp_path / f"{axes}.jsonl"
    OpenVrExporter(str(path), {"axes": axes}).write_all([hand_frame])
    header, obj = (json.loads(line) for line in path.read_text().splitlines())
    return header, {b: (bone["position"], bone["orientation"]) for b, bone in enumerate(obj["bones"]) if b}


@pytest.fixture(params=["right", "left"])
def rest(request, tmp_path):
    """A calibrated hand frame in MANO's flat rest pose, wrist unturned."""
    frames = request.getfixturevalue(f"frames_{request.param}")
    return request.param, replace(frames[0], pose=np.zeros((16, 3)))


def test_bones_have_steamvr_axes_at_rest(rest, tmp_path):
    hand, frame = rest
    header, rows = _exported(frame, "steamvr", tmp_path)
    assert header["axes"].startswith("SteamVR bone axes")
    # Valve: each finger and thumb bone's child sits on its x axis, at −x on the right hand, +x on the left.
    sign = -1.0 if hand == "right" else 1.0
    for chain in (THUMB, INDEX, (11, 12, 13, 14, 15), (16, 17, 18, 19, 20), (21, 22, 23, 24, 25)):
        for child in chain[1:]:
            x, y, z = rows[child][0][:3]
            assert sign * x > 0.005 and abs(y) < 1e-9 and abs(z) < 1e-9, (child, rows[child][0])
    # SteamVR's open hand, both skeletons seen in their own hand frames (fingers, palm normal, thumb side):
    # the wrist and the index chain have the same axes up to the open pose's curl and splay (measured ≤ 16°).
    ours_R, ours_p = _root_space(rows)
    ref_R, ref_p = _root_space(OPEN_POSE[hand])
    H_ours, H_ref = _hand_frame(ours_p, hand), _hand_frame(ref_p, hand)
    for b in (1,) + INDEX:
        assert _angle_deg(H_ours.T @ ours_R[b], H_ref.T @ ref_R[b]) < 20.0, b
    # The thumb: its posture differs (MANO's flat thumb lies in the palm plane), its axes do not:
    # x along the bone in both, and about that axis the frames agree (measured ≤ 16°).
    for b in THUMB[:-1]:
        A, B = H_ours.T @ ours_R[b], H_ref.T @ ref_R[b]
        axis = np.cross(A[:, 0], B[:, 0])
        turn = quat_to_matrix(np.concatenate([[1.0 + A[:, 0] @ B[:, 0]], axis]) / np.sqrt(2 * (1 + A[:, 0] @ B[:, 0])))
        assert _angle_deg(turn @ A, B) < 20.0, b
    # The model frame's axes (the default) do not pass the same check.
    _, mano_rows = _exported(frame, "mano", tmp_path)
    mano_R, mano_p = _root_space(mano_rows)
    assert _angle_deg(_hand_frame(mano_p, hand).T @ mano_R[1], H_ref.T @ ref_R[1]) > 90.0


def test_a_curl_is_a_positive_rotation_about_z(rest, tmp_path):
    """Valve curls the intermediate and distal bones about +z; flexing the index PIP by 40° does the same here."""
    hand, frame = rest
    model = load_hand_model(hand)
    anat = np.zeros((16, 3))
    anat[2, BEND] = np.deg2rad(40.0)  # MANO joint 2: the index PIP (bone IndexFinger2)
    flexed = replace(frame, pose=anatomical_to_pose(anat, model_joint_frames(model), hand))
    _, rows = _exported(flexed, "steamvr", tmp_path)
    _, rest_rows = _exported(frame, "steamvr", tmp_path)
    # IndexFinger2 relative to IndexFinger1, from its rest rotation (MANO's flat hand keeps a slight bend), in its own axes.
    curl = quat_to_matrix(np.array(rest_rows[8][1])).T @ quat_to_matrix(np.array(rows[8][1]))
    # Within 0.3°: the anatomy's bend axis comes from the mean-shape skeleton, the bone axes from the calibrated one.
    np.testing.assert_allclose(matrix_to_axis_angle(curl), [0.0, 0.0, np.deg2rad(40.0)], atol=np.deg2rad(0.3))
    # The bone positions (and so the keypoints) are the same in either axes.
    _, mano_rows = _exported(flexed, "mano", tmp_path)
    ours_p, mano_p = _root_space(rows)[1], _root_space(mano_rows)[1]
    for b in range(1, 31):
        np.testing.assert_allclose(ours_p[b], mano_p[b], atol=1e-12)


def test_unknown_axes_are_refused(tmp_path):
    with pytest.raises(ValueError, match="axes must be one of mano, steamvr"):
        OpenVrExporter(str(tmp_path / "x.json"), {"axes": "unity"})
