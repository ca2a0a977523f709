"""UDP JSON, replay files, NOKOV and SteamVR conversion, process middleware, CLI."""

import json
import socket
import time

import numpy as np
import pytest

from fsglove_sdk.cli.main import main
from fsglove_sdk.datamodel import RigidBodyPose
from fsglove_sdk.rotations import axis_angle_to_matrix, axis_angle_to_quat, quat_angle
from fsglove_sdk.tracking import HealthCounter
from fsglove_trackers.middleware import ProcessTracker
from fsglove_trackers.nokov import MISSING_SDK, FrameFilter, NokovTracker, nokov_pose
from fsglove_trackers.openvr_tracker import OpenVRTracker, steamvr_pose
from fsglove_trackers.replay import PoseFileError, ReplayTracker, read_poses, write_poses
from fsglove_trackers.udp_json import PacketError, UdpJsonTracker, encode_packet, parse_packet


def _pose(i, body="hand"):
    return RigidBodyPose(body, 1_000_000 * i, 2_000_000 * i + 7, np.array([0.01 * i, -0.5, 2.0]),
                         axis_angle_to_quat(np.array([0.0, 0.01 * i, 0.0])), valid=i % 7 != 3)  # fmt: skip


def test_udp_json_parse_good_and_every_rule():
    pose, frame = parse_packet(encode_packet(_pose(4), frame=12), 99)
    assert frame == 12 and pose.host_time_ns == 99 and pose.tracker_time_ns == 4_000_000
    np.testing.assert_allclose(pose.world_q_body, _pose(4).world_q_body)
    good = '"v": 1, "body": "h", "t_ns": 5, "p": [0, 0, 0], "q": [1, 0, 0, 0]'
    bad = {
        b"\xff\xfe": "not UTF-8 JSON", b"[1, 2]": "must be a JSON object", b'{"v": 1}': "missing key",
        ("{" + good + ', "x": 1}').encode(): "unknown key", ("{" + good.replace('"v": 1', '"v": 2') + "}").encode(): "'v' must be 1",
        ("{" + good.replace('"h"', '""') + "}").encode(): "'body' must be a non-empty string",
        ("{" + good.replace('"t_ns": 5', '"t_ns": 5.5') + "}").encode(): "'t_ns' must be an integer",
        ("{" + good.replace("[0, 0, 0]", "[0, 0]") + "}").encode(): "'p' must be a list of 3",
        ("{" + good.replace("[0, 0, 0]", "[0, NaN, 0]") + "}").encode(): "'p' must hold 3 finite",
        ("{" + good.replace("[1, 0, 0, 0]", "[2, 0, 0, 0]") + "}").encode(): "'q' must be a unit quaternion",
        ("{" + good + ', "valid": 1}').encode(): "'valid' must be true or false",
        ("{" + good + ', "frame": "7"}').encode(): "'frame' must be an integer",
    }  # fmt: skip
    for data, message in bad.items():
        with pytest.raises(PacketError, match=message):
            parse_packet(data, 0)


def test_udp_json_tracker_live():
    tracker = UdpJsonTracker("127.0.0.1", 0)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for frame in (1, 2, 2, 6):
            sender.sendto(encode_packet(_pose(frame), frame=frame), tracker.address)
        sender.sendto(b'{"v": 1}', tracker.address)
        sender.sendto(encode_packet(_pose(7)), tracker.address)
        it = tracker.poses()
        got = [next(it) for _ in range(4)]
        assert [p.tracker_time_ns for p in got] == [1_000_000, 2_000_000, 6_000_000, 7_000_000]
        time.sleep(0.05)
        h = tracker.health()
        assert (h.poses, h.bad_packets, h.duplicates, h.dropouts) == (4, 1, 1, 3)
        assert "missing key" in h.last_error and tracker.rigid_bodies() == ["hand"]
    finally:
        sender.close()
        tracker.close()


@pytest.mark.parametrize("suffix", [".jsonl", ".npz"])
def test_replay_round_trip(tmp_path, suffix):
    poses = [_pose(i, "hand" if i % 2 else "tool") for i in range(50)]
    path = write_poses(tmp_path / f"poses{suffix}", poses)
    tracker = ReplayTracker.from_spec(str(path))
    back = list(tracker.poses())
    assert tracker.rigid_bodies() == ["tool", "hand"] and len(back) == 50
    for a, b in zip(poses, back):
        assert (a.body, a.tracker_time_ns, a.host_time_ns, a.valid) == (b.body, b.tracker_time_ns, b.host_time_ns, b.valid)
        np.testing.assert_allclose(a.world_p_body, b.world_p_body)
        np.testing.assert_allclose(a.world_q_body, b.world_q_body)


def test_replay_file_errors_name_file_and_line(tmp_path):
    path = write_poses(tmp_path / "p.jsonl", [_pose(i) for i in range(3)])
    lines = path.read_text().splitlines()
    torn = tmp_path / "torn.jsonl"
    torn.write_text("\n".join(lines) + "\n" + lines[1][:20])
    rec = read_poses(torn)
    assert len(rec.poses) == 3 and rec.truncated_lines == 1
    broken = tmp_path / "broken.jsonl"
    broken.write_text("\n".join([lines[0], lines[1][:20], lines[2]]))
    with pytest.raises(PoseFileError, match=r"broken.jsonl:2: not JSON"):
        read_poses(broken)
    wrong_q = tmp_path / "q.jsonl"
    record = json.loads(lines[1])
    record["q"] = [3.0, 0.0, 0.0, 0.0]
    wrong_q.write_text("\n".join([lines[0], json.dumps(record), lines[2]]))
    with pytest.raises(PoseFileError, match=r"q.jsonl:2: 'q'"):
        read_poses(wrong_q)
    header = tmp_path / "h.jsonl"
    header.write_text('{"format": "fsglove-poses", "version": 9}\n')
    with pytest.raises(PoseFileError, match="version 9 is not supported"):
        read_poses(header)
    with pytest.raises(ValueError, match="unknown option 'fast'"):
        ReplayTracker.from_spec(f"{path},fast")


def test_nokov_conversion_and_deduplication():
    q = axis_angle_to_quat(np.array([0.3, -0.2, 0.1]))
    pose = nokov_pose("hand", 1000.0, -250.0, 12.5, q[1], q[2], q[3], q[0], 5, 6)
    np.testing.assert_allclose(pose.world_p_body, [1.0, -0.25, 0.0125])
    np.testing.assert_allclose(pose.world_q_body, q)
    assert pose.valid
    lost = nokov_pose("hand", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0)
    assert not lost.valid and np.array_equal(lost.world_q_body, [1.0, 0.0, 0.0, 0.0])
    health = HealthCounter("nokov")
    f = FrameFilter(health)
    assert [f.accept(n, n) for n in (10, 10, 11, 11, 11, 14)] == [True, False, True, False, False, True]
    h = health.snapshot()
    assert (h.frames, h.duplicates, h.dropouts) == (3, 3, 2)


def test_nokov_missing_sdk_is_a_clear_error():
    try:
        import nokov.nokovsdk  # noqa: F401
    except ImportError:
        with pytest.raises(ModuleNotFoundError) as info:
            NokovTracker("127.0.0.1")
        assert str(info.value) == MISSING_SDK
    else:
        pytest.skip("nokovsdk is installed here")


def test_steamvr_conversion():
    R = axis_angle_to_matrix(np.array([0.4, 1.1, -0.3]))
    m = [list(R[0]) + [0.1], list(R[1]) + [1.6], list(R[2]) + [-0.4]]
    pose = steamvr_pose(m, "LHR-1", 3, 4)
    np.testing.assert_allclose(pose.world_p_body, [0.1, 1.6, -0.4])
    assert quat_angle(pose.world_q_body, axis_angle_to_quat(np.array([0.4, 1.1, -0.3]))) < 1e-9 and pose.valid

    class HmdMatrix34:  # the ctypes struct exposes its rows as .m
        def __init__(self, rows):
            self.m = rows

    assert steamvr_pose(HmdMatrix34(m), "LHR-1", 3, 4).valid
    assert not steamvr_pose(m, "LHR-1", 3, 4, valid=False).valid
    sheared = [row[:] for row in m]
    sheared[0][1] += 0.2
    assert not steamvr_pose(sheared, "LHR-1", 0, 0).valid
    mirrored = [[-v for v in row[:3]] + [row[3]] for row in m]
    assert not steamvr_pose(mirrored, "LHR-1", 0, 0).valid


def test_openvr_live_or_clear_error():
    try:
        import openvr  # noqa: F401
    except ImportError:
        with pytest.raises(ModuleNotFoundError, match="pip install 'fsglove-trackers\\[openvr\\]'"):
            OpenVRTracker()
        return
    pytest.skip("a live SteamVR runtime is not part of the test machine")


def test_process_middleware_delivers_240hz_without_loss(tmp_path):
    n = 480
    period = round(1e9 / 240)
    poses = [RigidBodyPose("hand", i * period, i * period, np.array([i * 1e-3, 0.0, 0.0]), np.array([1.0, 0, 0, 0]))
             for i in range(n)]  # fmt: skip
    path = write_poses(tmp_path / "p240.jsonl", poses)
    tracker = ProcessTracker(f"replay:{path},realtime")
    try:
        got = list(tracker.poses())
    finally:
        tracker.close()
    assert len(got) == n and tracker.gaps == 0
    assert [p.tracker_time_ns for p in got] == [p.tracker_time_ns for p in poses]
    np.testing.assert_allclose([p.world_p_body[0] for p in got], np.arange(n) * 1e-3)
    span = (got[-1].host_time_ns - got[0].host_time_ns) / 1e9
    assert abs(span - (n - 1) / 240) < 0.1
    assert np.percentile(tracker.ipc_latency_ns, 50) < 5_000_000


def test_process_middleware_reports_a_failing_tracker():
    with pytest.raises(RuntimeError, match="no plugin 'nosuch'"):
        ProcessTracker("nosuch:x")


def test_cli_list_and_monitor(capsys):
    assert main(["trackers", "list"]) == 0
    out = capsys.readouterr().out
    for name in ("natnet", "openvr", "nokov", "udp-json", "replay", "sim", "process"):
        assert f"\n{name} " in "\n" + out
    assert main(["trackers", "monitor", "--tracker", "sim:duration=0.6,rate=100", "--every", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "rigid bodies: hand" in out and "poses" in out and "hand: p=[" in out
    assert main(["trackers", "monitor", "--tracker", "natnet://127.0.0.1:9?timeout=0.2"]) == 2
    assert "no NAT_SERVERINFO" in capsys.readouterr().err
