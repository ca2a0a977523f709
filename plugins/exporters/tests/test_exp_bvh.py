"""BVH exporter: parsed back by the independent ``bvh`` parser (PyPI), FK against the hand model."""

import numpy as np
import pytest
from bvh import Bvh

from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, KP_TIPS

from fsglove_exporters.bvh import BvhExporter, mixamo_joint_names


def _axis(axis, deg):
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]  # fmt: skip


def bvh_fk(doc, frame):
    """World positions of every joint and end site of one frame, by the textbook BVH rule."""
    out = {}

    def walk(name, parent_R, parent_p):
        offset = np.array(doc.joint_offset(name), dtype=float)
        channels = doc.joint_channels(name)
        values = doc.frame_joint_channels(frame, name, channels)
        R = np.eye(3)
        p = parent_p + parent_R @ offset
        for ch, v in zip(channels, values):
            if ch.endswith("position"):
                p = p + parent_R @ (np.eye(3)["XYZ".index(ch[0])] * float(v))
            else:
                R = R @ _axis(ch[0], float(v))
        R = parent_R @ R
        out[name] = p
        joint = doc.get_joint(name)
        for child in joint.filter("JOINT"):
            walk(child.value[1], R, p)
        for site in joint.filter("End"):
            out[name + "/end"] = p + R @ np.array([float(x) for x in site["OFFSET"]])

    walk(doc.get_joints_names()[0], np.eye(3), np.zeros(3))
    return out


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YZX"])
def test_bvh_forward_kinematics_reproduces_the_hand(tmp_path, request, side, order):
    sim = request.getfixturevalue(f"sim_{side}")
    frames = request.getfixturevalue(f"frames_{side}")[::5]
    path = tmp_path / "hand.bvh"
    BvhExporter(str(path), {"rotation_order": order}).write_all(frames)
    doc = Bvh(path.read_text())
    assert doc.nframes == len(frames) and doc.frame_time == pytest.approx(0.05)
    names = mixamo_joint_names(frames[0].hand)
    assert doc.get_joints_names()[0] == ("RightHand" if side == "right" else "LeftHand")
    assert set(doc.get_joints_names()) == set(names)
    assert all(len(doc.joint_channels(n)) == (6 if n == names[0] else 3) for n in names)
    hand = FastHand(load_hand_model(side), sim.profile.betas)
    for i in range(0, len(frames), 3):
        f = frames[i]
        _, joints, kp = hand.forward(f.pose, transl=f.world_p_wrist - hand.joints_rest[0], with_vertices=False)
        fk = bvh_fk(doc, i)
        err = max(np.linalg.norm(fk[names[j]] - joints[j]) for j in range(16))
        tip_err = max(np.linalg.norm(fk[names[FINGER_JOINTS[fg][-1]] + "/end"] - kp[t]) for fg, t in zip(FINGERS, KP_TIPS))
        assert err < 1e-4 and tip_err < 1e-4  # 0.1 mm


def test_end_sites_are_long_enough_for_blender(tmp_path, frames_right):
    path = tmp_path / "hand.bvh"
    BvhExporter(str(path)).write_all(frames_right[:2])
    doc = Bvh(path.read_text())
    for name in doc.get_joints_names():
        for site in doc.get_joint(name).filter("End"):
            assert np.linalg.norm([float(x) for x in site["OFFSET"]]) > 1e-3


def test_scale_and_custom_names(tmp_path, frames_right):
    names = [f"j{k}" for k in range(16)]
    path_m, path_cm = tmp_path / "m.bvh", tmp_path / "cm.bvh"
    BvhExporter(str(path_m)).write_all(frames_right[:3])
    BvhExporter(str(path_cm), {"scale": 100, "joint_names": names}).write_all(frames_right[:3])
    m, cm = Bvh(path_m.read_text()), Bvh(path_cm.read_text())
    assert cm.get_joints_names()[0] == "j0" and "j15" in cm.get_joints_names()
    a, b = bvh_fk(m, 2), bvh_fk(cm, 2)
    for k, name in enumerate(mixamo_joint_names(frames_right[0].hand)):
        np.testing.assert_allclose(b[names[k]], 100 * a[name], atol=1e-5)


def test_bad_options_and_mixed_hands_are_refused(tmp_path, frames_right, frames_left):
    with pytest.raises(ValueError, match="rotation order 'ZZY'"):
        BvhExporter(str(tmp_path / "a.bvh"), {"rotation_order": "ZZY"})
    with pytest.raises(ValueError, match="joint_names must be 16 distinct names"):
        BvhExporter(str(tmp_path / "a.bvh"), {"joint_names": ["a"] * 16})
    ex = BvhExporter(str(tmp_path / "b.bvh"))
    ex.write(frames_right[0])
    with pytest.raises(ValueError, match=r"BVH holds one hand \(right\); got a left frame"):
        ex.write(frames_left[0])
    ex.close()
    assert Bvh((tmp_path / "b.bvh").read_text()).nframes == 1


def _channel_rotation(doc, frame, name):
    """A joint's rotation of one frame from its channels, by the textbook BVH rule (independent of the exporter)."""
    R = np.eye(3)
    for ch, v in zip(doc.joint_channels(name), doc.frame_joint_channels(frame, name, doc.joint_channels(name))):
        if ch.endswith("rotation"):
            R = R @ _axis(ch[0], float(v))
    return R


@pytest.mark.parametrize("order", ["ZXY", "XYZ"])
def test_a_jittery_take_is_resampled_to_a_fixed_rate(tmp_path, frames_right, order):
    from dataclasses import replace

    from fsglove_sdk.rotations import axis_angle_to_quat, quat_slerp, quat_to_matrix

    # 100 frames stamped 10 ms apart ± up to 3 ms (a host clock on a busy machine); first and last on the grid.
    rng = np.random.default_rng(11)
    t0 = frames_right[0].frame_time_ns
    n = len(frames_right)
    times = t0 + 10_000_000 * np.arange(n) + np.concatenate([[0], rng.integers(-3_000_000, 3_000_001, n - 2), [0]])
    take = [replace(f, frame_time_ns=int(t)) for f, t in zip(frames_right, times)]
    path = tmp_path / "j.bvh"
    ex = BvhExporter(str(path), {"rotation_order": order})
    ex.write_all(take)
    assert ex.resampled
    doc = Bvh(path.read_text())  # the independent parser
    # As many frames as came in, at the mean interval: instants t0 + 10 ms · k, the last at the last frame.
    assert doc.nframes == n and doc.frame_time == pytest.approx(0.01, abs=1e-12)
    names = mixamo_joint_names(take[0].hand)
    q_src = axis_angle_to_quat(np.array([f.pose for f in take]))
    p_src = np.array([f.world_p_wrist for f in take])
    worst_rot, worst_pos = 0.0, 0.0
    for k in range(n):
        t = t0 + 10_000_000 * k
        i = min(np.searchsorted(times, t, side="right") - 1, n - 2)
        a = (t - times[i]) / (times[i + 1] - times[i])
        # The source frames around the instant: slerp of each local rotation, lerp of the wrist.
        expected_R = quat_to_matrix(quat_slerp(q_src[i], q_src[i + 1], np.full(16, a)))
        for j, name in enumerate(names):
            worst_rot = max(worst_rot, np.abs(_channel_rotation(doc, k, name) - expected_R[j]).max())
        position = doc.frame_joint_channels(k, names[0], ["Xposition", "Yposition", "Zposition"])
        worst_pos = max(worst_pos, np.abs(np.array(position, dtype=float) - (p_src[i] + a * (p_src[i + 1] - p_src[i]))).max())
    # The file keeps 6 decimals of a degree (≤ 1e-8 rad a channel) and 8 of a metre, read twice (source and result).
    assert worst_rot < 1e-7 and worst_pos < 2e-8, (worst_rot, worst_pos)
    # The joints moved between the instants and their neighbours: resampling changed what a plain relabel would show.
    plain = tmp_path / "plain.bvh"
    BvhExporter(str(plain), {"rotation_order": order, "resample": "never"}).write_all(take)
    relabelled = Bvh(plain.read_text())
    differs = max(np.abs(_channel_rotation(relabelled, k, names[4]) - _channel_rotation(doc, k, names[4])).max() for k in range(n))
    assert differs > 1e-4


def test_an_even_take_is_written_as_it_came(tmp_path, frames_right):
    path = tmp_path / "even.bvh"
    ex = BvhExporter(str(path))
    ex.write_all(frames_right[:40])
    assert not ex.resampled and not ex.jittery()
    with pytest.raises(ValueError, match="resample must be one of auto, always, never"):
        BvhExporter(str(tmp_path / "x.bvh"), {"resample": "sometimes"})


def test_a_long_frame_time_never_runs_into_the_first_frame(tmp_path, frames_right):
    """A mean interval such as 9.99999991 ms needs 13 characters at 9 digits: the header keeps room for it."""
    from dataclasses import replace

    t0 = frames_right[0].frame_time_ns
    times = [t0 + 10_000_000 * i for i in range(100)] + [t0 + 999_999_991]
    take = [replace(frames_right[i % len(frames_right)], frame_time_ns=t) for i, t in enumerate(times)]
    path = tmp_path / "long.bvh"
    BvhExporter(str(path), {"resample": "never"}).write_all(take)
    doc = Bvh(path.read_text())
    assert doc.nframes == 101 and doc.frame_time == pytest.approx(0.00999999991, abs=1e-15)
    root = doc.get_joints_names()[0]
    first = [float(doc.frame_joint_channel(0, root, c)) for c in ("Xposition", "Yposition", "Zposition")]
    np.testing.assert_allclose(first, take[0].world_p_wrist, atol=1e-8)
