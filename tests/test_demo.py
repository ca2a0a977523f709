"""The demo: both simulated gloves end to end (each hand in its own process), against ground truth.

Accuracy and the time contract are asserted; real-time figures (latency, the share of frames
a busy machine could stream) are the demo's own pass/fail and the live benchmark's business.
"""

import json
import re

import numpy as np
import pytest

from fsglove_sdk.cli.main import main
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.demo import HandReport, run_demo


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    # Every frame, however slow a busy machine makes the consumer: this test is about accuracy and
    # the time contract, not about real time (the live skipping is the pipeline tests' and bench_live's).
    report = run_demo(out, stream_s=3.0, live=False)
    (out / "summary.json").write_text(json.dumps({"hands": report.summary()}))
    return out, json.loads((out / "summary.json").read_text())


# The fixture's demo on a busy machine: its own phase deadlines (run_demo's backstop, 510 s here) decide.
pytestmark = pytest.mark.timeout(600)


@pytest.mark.parametrize("hand", ["right", "left"])
def test_demo_summary_meets_accuracy_tolerances(demo, hand):
    _, summary = demo
    s = summary["hands"][hand]
    # Time: frames never step back, and every streamed frame carries fresh data to compare.
    assert s["time_reversals"] == 0
    assert s["frames_streamed"] > 50 and s["compared_frames"] >= 0.95 * s["frames_streamed"], s
    assert s["frames_received"] <= s["ticks"]
    # hi229 noise, 2° finger imprecision, one subject, a few seconds: margins over the cohort targets,
    # on joints whose IMUs were fresh (``joint_valid``); a busy machine makes more of them stale,
    # and a joint on a stale IMU lags the hand, so all joints get a looser bound.
    assert s["joint_error_mean_deg"] < 2.8 and s["joint_error_p95_deg"] < 7.0, s
    assert s["joint_error_p95_all_deg"] < 12.0 and s["stale_joint_share"] < 0.5, s
    assert s["fingertip_error_mean_mm"] < 15.0, s
    # The mesh on frames whose joints were all fresh; all frames include lagging stale joints
    # (the suite's heaviest moments made 11 % of the right hand's joints stale: mesh 6.0 mm, 4.1 idle).
    assert s["mesh_error_mean_mm"] < 6.0 and s["mesh_error_all_mean_mm"] < 9.0, s
    assert max(s["heldout_pinch_mm"].values()) < 8.0, s
    # The LEAP, from its own kinematics, against the gaps the retargeter was given (the stream's
    # pulps). Against the true gaps its pinches also carry the calibration's pinch error (held-out
    # pinch distance, above): 0.375-0.98 of touching pair-frames closed, measured, the low end on a
    # busy machine; reported, not asserted. Aperture 4.4-5.3 mm measured idle, 7.0 busy.
    robot = s["leap_robot"]
    assert robot["aperture_err_mm_vs_stream"] < 10.0 and robot["false_close"] <= 0.1, robot
    # The robot's pads follow the stream's gap, per stream-gap bin (median pad gap): under 10 mm at
    # most 3 mm past the bin (a robot that holds pinches open fails), and up to 20 mm at most 5 mm
    # short of it (one that snaps them shut fails: the old retargeter gave 0.0-2.0 mm for 0-30 mm).
    # A busy machine's skipped frames leave the robot behind an opening pinch: 1.1 mm in the
    # 5-10 mm bin was measured beside two busy processes.
    curve = robot["gap_curve_vs_stream"]
    near = [(lo, hi, gap, n) for lo, hi, gap, n in curve if hi <= 10.0 and n >= 10]
    assert sum(n for *_, n in near) >= 50, curve
    assert all(gap <= hi + 3.0 for lo, hi, gap, _ in near), curve
    assert all(gap >= lo - 5.0 for lo, hi, gap, n in curve if hi <= 20.0 and n >= 10), curve
    assert s["wrist_error_median_mm"] < 5.0, s
    # The tracker offset is found with confidence and near the truth (0: the tracker stamps the true
    # instant on the host's clock, as the glove's frame times are), and so is the client's clock estimate.
    assert s["tracker_offset_confidence"] > 0.8 and abs(s["tracker_offset_ms"]) < 10.0, s
    assert s["clock_offset_error_ms"] < 5.0, s


def test_demo_writes_profiles_and_exports_that_read_back(demo):
    out, summary = demo
    from fsglove_sdk.calibration.profile import load_profile

    for hand in ("right", "left"):
        assert load_profile(out / f"profile_{hand}.json").hand.value == hand
        bvh = (out / f"demo_{hand}.bvh").read_text()
        assert bvh.startswith("HIERARCHY") and "MOTION" in bvh
        lines = (out / f"demo_{hand}.openvr.jsonl").read_text().splitlines()
        header, first = json.loads(lines[0]), json.loads(lines[1])
        assert header["format"] == "fsglove-openvr-skeleton" and first["hand"] == hand and len(first["bones"]) == 31
        # Every streamed frame the exporters' queue did not drop (it drops the oldest when they fall behind).
        s = summary["hands"][hand]
        assert len(lines) - 1 == s["frames_streamed"] - s["sink_dropped"]["exporters"] > 50, s
        times = [json.loads(line)["time_ns"] for line in lines[1:]]
        assert all(b > a for a, b in zip(times, times[1:])), "exported frame times must increase strictly"
        from mcap.reader import make_reader

        with open(out / f"demo_{hand}.mcap", "rb") as f:
            topics = {channel.topic for _, channel, _ in make_reader(f).iter_messages()}
        assert {f"/hand/{hand}/pose", f"/glove/{hand}/imu"} <= topics


def test_a_run_that_could_not_compare_or_was_slow_names_why():
    good = HandReport(HandSide.RIGHT, frames_streamed=1000, frames_compared=990, e2e_latency_ms=(5.0, 20.0, 40.0))
    assert good.failures() == []
    few = HandReport(HandSide.LEFT, frames_streamed=5226, frames_compared=4, e2e_latency_ms=(13.6, 6700.0, 9000.0))
    failures = few.failures()
    assert any("only 4 of 5226 streamed frames" in f for f in failures)
    assert any("p99 6700.0 ms exceeds 50 ms" in f for f in failures)
    assert HandReport(HandSide.LEFT).failures(), "a run that streamed nothing is not a pass"


@pytest.mark.parametrize("argv, word", [(["--hands", "middle"], "--hands"), (["--stream", "-1"], "--stream"),
                                        (["--hands", "right,right"], "--hands")])  # fmt: skip
def test_bad_demo_arguments_are_usage_errors(argv, word, capsys, tmp_path):
    assert main(["demo", "--out", str(tmp_path), *argv]) == 2
    assert word in capsys.readouterr().err


def test_demo_records_its_tracker_stream_and_export_places_the_wrist_from_it(demo, tmp_path, capsys):
    """The demo's MCAP carries the raw tracker samples as ``fsglove record`` does, and how the session aligned
    them; ``fsglove export`` of it places every wrist where the live session did."""
    from fsglove_exporters.mcap_reader import Recording

    out, summary = demo
    take = out / "demo_right.mcap"
    recording = Recording(take)
    poses = list(recording.tracker_poses())
    frame_times = np.array([f.frame_time_ns for f in recording.glove_frames("right")])
    pose_times = np.array([p.tracker_time_ns for p in poses])
    assert {p.body for p in poses} == {"hand"} and np.all(np.diff(pose_times) > 0)  # each sample once, in order
    meta = recording.metadata()["fsglove.recording"]
    assert meta["tracker_clock"] == "tracker"
    assert int(meta["tracker_offset_ns"]) / 1e6 == pytest.approx(summary["hands"]["right"]["tracker_offset_ms"], abs=1e-6)
    # From before the first frame to its end, also when the exporters' queue dropped frames.
    offset = int(meta["tracker_offset_ns"])
    assert pose_times[0] + offset < frame_times[0] and pose_times[-1] + offset > frame_times[-1] - 20_000_000
    exported = tmp_path / "again.openvr.jsonl"
    assert main(["export", str(take), "--to", "openvr", "-o", str(exported), "--profile", str(out / "profile_right.json")]) == 0
    tracked, written = map(int, re.search(r"(\d+) of (\d+) frames tracked", capsys.readouterr().out).groups())
    assert written == len(frame_times)
    again, live = _frames(exported), _frames(out / "demo_right.openvr.jsonl")
    assert sorted(again) == sorted(live)
    live_tracked = [t for t in live if live[t]["tracked"]]
    # Every frame the live session placed is placed again; on a busy machine the export places more
    # (samples that reached the live path after their frame had left are in the file).
    assert tracked >= len(live_tracked) > 50 and all(again[t]["tracked"] for t in live_tracked)
    gap_m = np.array([np.linalg.norm(_wrist(again[t]) - _wrist(live[t])) for t in live_tracked])
    # Same samples, same clock and offset: the same interpolated wrist, except for a frame the live
    # path held on the newest sample (≤ 20 ms ahead of it), which the export interpolates.
    assert np.mean(gap_m < 1e-9) > 0.95 and gap_m.max() < 0.01, (np.mean(gap_m < 1e-9), gap_m.max())


def _frames(path):
    """Frame time → frame of an OpenVR-style JSON lines file."""
    return {f["time_ns"]: f for f in map(json.loads, path.read_text().splitlines()[1:])}


def _wrist(frame):
    """Wrist position (m) of an OpenVR-style frame (bone 1 is the wrist)."""
    return np.array(frame["bones"][1]["position"][:3])
