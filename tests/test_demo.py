"""``fsglove demo --quick``: both simulated gloves end to end, and the summary meets the tolerances."""

import json

import pytest

from fsglove_sdk.cli.main import main


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    return out, json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("hand", ["right", "left"])
def test_demo_summary_meets_accuracy_tolerances(demo, hand):
    _, summary = demo
    s = summary["hands"][hand]
    # Frames: everything the glove wrote reaches the client (plus trailing stale frames).
    assert s["frames_received"] >= 0.99 * s["ticks"]
    assert s["compared_frames"] > 200
    # hi229 noise, 2° finger imprecision, one subject, a few seconds: margins over the cohort targets.
    assert s["joint_error_mean_deg"] < 2.8 and s["joint_error_p95_deg"] < 7.0, s
    assert s["fingertip_error_mean_mm"] < 15.0, s
    assert s["mesh_error_mean_mm"] < 6.0, s
    assert max(s["heldout_pinch_mm"].values()) < 8.0, s
    assert min(s["leap_pinch_closed"].values()) >= 0.8, s
    assert s["wrist_error_median_mm"] < 5.0, s
    # The tracker offset is found with confidence, and the client's clock estimate is near the truth (0).
    assert s["tracker_offset_confidence"] > 0.8, s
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
        assert len(lines) > 100
        from mcap.reader import make_reader

        with open(out / f"demo_{hand}.mcap", "rb") as f:
            topics = {channel.topic for _, channel, _ in make_reader(f).iter_messages()}
        assert {f"/hand/{hand}/pose", f"/glove/{hand}/imu"} <= topics
