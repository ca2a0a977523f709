"""``fsglove export``: recorded tracker poses place the wrist, whole-take BVH frame time, exact single-hand names, validity in JSON."""

import json
from dataclasses import replace

import numpy as np
import pytest
from bvh import Bvh

from fsglove_sdk.cli.main import main
from fsglove_sdk.datamodel import ImuStatus, RigidBodyPose
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand_stream import HandTracker
from fsglove_sdk.tracking import interpolate_pose

from fsglove_exporters.bvh import BvhExporter
from fsglove_exporters.mcap_reader import Recording
from fsglove_exporters.mcap_writer import McapExporter
from fsglove_exporters.openvr import OpenVrExporter, bone_validity

TRACKER_PERIOD_NS = 4_166_667  # a 240 Hz tracker


def _tracker_poses(t0_ns, t1_ns, body="hand"):
    """A dorsum moving on a helix and turning about z: poses every 1/240 s over [t0, t1]."""
    out = []
    for t in range(t0_ns, t1_ns + 1, TRACKER_PERIOD_NS):
        s = (t - t0_ns) / 1e9
        half = 0.5 * 0.8 * s
        out.append(RigidBodyPose(body, tracker_time_ns=t, host_time_ns=t,
                                 world_p_body=np.array([0.3 * np.cos(2 * s), 0.1 * s, 0.3 * np.sin(2 * s)]),
                                 world_q_body=np.array([np.cos(half), 0.0, 0.0, np.sin(half)])))  # fmt: skip
    return out


@pytest.fixture(scope="module")
def tracked_take(tmp_path_factory, sim_right):
    """Right-hand glove frames interleaved with tracker samples in host-time order, the last ones after the last frame."""
    frames = sim_right.frames
    period = frames[1].frame_time_ns - frames[0].frame_time_ns
    poses = _tracker_poses(frames[0].frame_time_ns - period, frames[-1].frame_time_ns + 5 * period)
    profile = replace(sim_right.profile, tracker_T_wrist=np.array([[1, 0, 0, 0.01], [0, 1, 0, -0.02], [0, 0, 1, 0.03], [0, 0, 0, 1.0]]))
    path = tmp_path_factory.mktemp("tracked") / "take.mcap"
    events = sorted([(f.frame_time_ns, 0, f) for f in frames] + [(p.host_time_ns, 1, p) for p in poses], key=lambda e: e[:2])
    with McapExporter(str(path), {"profiles": [profile]}) as ex:
        for _, _, value in events:
            ex.write(value)
    return path, frames, poses, profile


def _expected_wrists(frames, poses, profile):
    tracker = HandTracker(profile, load_hand_model(profile.hand))
    out = []
    for f in frames:
        i = np.searchsorted([p.host_time_ns for p in poses], f.frame_time_ns)
        pose = interpolate_pose(poses[i - 1], poses[i], f.frame_time_ns, clock="host")
        out.append(tracker.wrist_position(pose))
    return np.array(out)


def test_export_applies_the_recorded_tracker_poses(tracked_take, tmp_path, capsys):
    path, frames, poses, profile = tracked_take
    out = tmp_path / "hand.bvh"
    assert main(["export", str(path), "--to", "bvh", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"{len(frames)} of {len(frames)} frames tracked" in printed
    doc = Bvh(out.read_text())  # one hand in the take: the name given, no _right
    assert doc.nframes == len(frames)
    root = doc.get_joints_names()[0]
    wrists = np.array([[doc.frame_joint_channel(i, root, c) for c in ("Xposition", "Yposition", "Zposition")]
                       for i in range(doc.nframes)])  # fmt: skip
    expected = _expected_wrists(frames, poses, profile)
    # BVH keeps 8 decimals (10 nm); the helix moves the wrist by > 0.3 m over the take.
    np.testing.assert_allclose(wrists, expected, atol=1e-7)
    assert np.ptp(wrists, axis=0).max() > 0.2

    assert main(["export", str(path), "--to", "openvr", "-o", str(tmp_path / "h.jsonl")]) == 0
    lines = [json.loads(x) for x in (tmp_path / "h.jsonl").read_text().splitlines()[1:]]
    assert all(f["tracked"] for f in lines)
    np.testing.assert_allclose([f["bones"][1]["position"][:3] for f in lines], expected, atol=1e-12)

    assert main(["export", str(path), "--to", "bvh", "--no-tracker", "-o", str(tmp_path / "still.bvh")]) == 0
    still = Bvh((tmp_path / "still.bvh").read_text())
    assert np.ptp([still.frame_joint_channel(i, root, "Xposition") for i in range(still.nframes)]) == 0.0


def test_mcap_export_keeps_tracker_samples_after_the_last_frame(tracked_take, tmp_path):
    path, frames, poses, _ = tracked_take
    assert main(["export", str(path), "--to", "mcap", "-o", str(tmp_path / "out.mcap")]) == 0
    kept = list(Recording(tmp_path / "out.mcap", strict=True).tracker_poses())
    end = frames[-1].frame_time_ns
    want = [p for p in poses if p.host_time_ns <= end]
    assert any(p.host_time_ns > frames[-2].frame_time_ns for p in want)  # samples the recorder wrote after the last frame
    assert [p.host_time_ns for p in kept] == [p.host_time_ns for p in want]
    np.testing.assert_array_equal([p.world_p_body for p in kept], [p.world_p_body for p in want])


def test_tracker_body_choice_is_checked(tmp_path, sim_right, capsys):
    path = tmp_path / "two.mcap"
    frames = sim_right.frames[:20]
    t0, t1 = frames[0].frame_time_ns, frames[-1].frame_time_ns
    with McapExporter(str(path), {"profiles": [sim_right.profile]}) as ex:
        for p in _tracker_poses(t0, t1 + 10_000_000, "a") + _tracker_poses(t0, t1 + 10_000_000, "b"):
            ex.write(p)
        for f in frames:
            ex.write(f)
    assert main(["export", str(path), "--to", "bvh", "-o", str(tmp_path / "x.bvh")]) == 2
    assert "several bodies (a, b)" in capsys.readouterr().err
    assert main(["export", str(path), "--to", "bvh", "--tracker-body", "right=c", "-o", str(tmp_path / "x.bvh")]) == 2
    assert "no samples of body 'c'" in capsys.readouterr().err
    assert main(["export", str(path), "--to", "bvh", "--tracker-body", "right=b", "-o", str(tmp_path / "x.bvh")]) == 0
    assert "20 of 20 frames tracked" in capsys.readouterr().out


def test_bvh_frame_time_is_the_mean_interval_of_the_take(tmp_path, frames_right):
    # A jittered clock: the first interval is 12 ms, the mean 10 ms.
    t0 = frames_right[0].frame_time_ns
    times = [t0] + [t0 + 12_000_000 + 10_000_000 * (i - 1) + (1_500_000 if i % 3 == 0 else 0) for i in range(1, 50)]
    times[-1] = t0 + 10_000_000 * 49
    path = tmp_path / "j.bvh"
    BvhExporter(str(path)).write_all([replace(f, frame_time_ns=t) for f, t in zip(frames_right, times)])
    assert Bvh(path.read_text()).frame_time == pytest.approx(0.01, abs=1e-9)


def test_two_hands_of_one_take_get_one_frame_rate(tmp_path, sim_right, sim_left, capsys):
    path = tmp_path / "both.mcap"
    with McapExporter(str(path), {"profiles": [sim_right.profile, sim_left.profile]}) as ex:
        for i, (a, b) in enumerate(zip(sim_right.frames, sim_left.frames)):
            ex.write(replace(a, frame_time_ns=a.frame_time_ns + (3_000_000 if i == 1 else 0)))
            ex.write(b)
    assert main(["export", str(path), "--to", "bvh", "-o", str(tmp_path / "h.bvh")]) == 0
    rates = [Bvh((tmp_path / f"h_{side}.bvh").read_text()).frame_time for side in ("right", "left")]
    assert rates[0] == rates[1] == pytest.approx(0.01, abs=1e-12)
    # The right hand's second frame came 3 ms late: its file was resampled, the left one's was not.
    printed = capsys.readouterr().out
    assert f"{tmp_path / 'h_right.bvh'}: frame intervals jitter; resampled to 100 Hz" in printed
    assert "h_left.bvh: frame intervals jitter" not in printed
    assert main(["export", str(path), "--to", "bvh", "--hand", "left", "-o", str(tmp_path / "only.bvh")]) == 0
    assert Bvh((tmp_path / "only.bvh").read_text()).get_joints_names()[0] == "LeftHand"
    assert not (tmp_path / "only_left.bvh").exists()


def test_json_frames_say_which_joints_are_stale(tmp_path, sim_right):
    tracker = HandTracker(sim_right.profile, load_hand_model("right"))
    frames = []
    for i, f in enumerate(sim_right.frames[:10]):
        if i >= 5:  # IMU 5 (middle proximal) drops out: joints 5 and 6 hang on it
            samples = list(f.samples)
            samples[5] = replace(samples[5], status=ImuStatus.MISSING)
            f = replace(f, samples=samples)
        frames.append(tracker.process(f))
    path = tmp_path / "v.json"
    OpenVrExporter(str(path)).write_all(frames)
    doc = json.loads(path.read_text())
    for i, obj in enumerate(doc["frames"]):
        stale = {j for j, ok in enumerate(obj["joint_valid"]) if not ok}
        assert stale == (set() if i < 5 else {5, 6})
        bones = {b for b, ok in enumerate(obj["bone_valid"]) if not ok}
        # MiddleFinger2 (13) carries joint 5; MiddleFinger3, 4 and Aux_MiddleFinger (14, 15, 28) joint 6.
        assert bones == (set() if i < 5 else {13, 14, 15, 28})
        assert obj["bone_valid"] == [bool(v) for v in bone_validity(np.array(obj["joint_valid"]))]


def test_live_senders_are_not_file_formats(tracked_take, tmp_path, capsys):
    path = tracked_take[0]
    assert main(["export", str(path), "--to", "vmc", "-o", str(tmp_path / "x")]) == 2
    assert "a live sender, not a file format; use 'fsglove stream --vmc'" in capsys.readouterr().err


@pytest.mark.parametrize("meta, word", [({"tracker_clock": "gps"}, "tracker_clock 'gps'"),
                                        ({"tracker_clock": "tracker", "tracker_offset_ns": "5ms"}, "tracker_offset_ns '5ms'")])  # fmt: skip
def test_bad_tracker_alignment_metadata_is_named(tmp_path, sim_right, capsys, meta, word):
    path = tmp_path / "take.mcap"
    frames = sim_right.frames[:20]
    with McapExporter(str(path), {"profiles": [sim_right.profile], "metadata": meta}) as ex:
        for pose in _tracker_poses(frames[0].frame_time_ns, frames[-1].frame_time_ns):
            ex.write(pose)
        for f in frames:
            ex.write(f)
    assert main(["export", str(path), "--to", "openvr", "-o", str(tmp_path / "h.jsonl")]) == 2  # a usage error
    assert word in capsys.readouterr().err
