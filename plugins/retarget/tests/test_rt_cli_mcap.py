"""``fsglove retarget rec.mcap``: an ``fsglove record`` file through the replay source, against ground truth."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from fsglove_sdk.cli.main import main
from fsglove_sdk.hand import load_hand_model

from fsglove_exporters.mcap_writer import McapExporter
from fsglove_exporters.simdata import simulate_glove_frames
from fsglove_retarget.retargeter import MinkRetargeter
from fsglove_retarget.robot import tip_positions
from fsglove_retarget.simulated import hand_frames


@pytest.fixture(scope="module")
def takes():
    return {side: simulate_glove_frames(side, duration_s=1.0, seed=4 + k) for k, side in enumerate(("right", "left"))}


def _record(path: Path, takes, with_profiles: bool = True) -> Path:
    options = {"profiles": [takes["right"].profile, takes["left"].profile]} if with_profiles else {}
    with McapExporter(str(path), options) as ex:
        for fr, fl in zip(takes["right"].frames, takes["left"].frames):
            ex.write(fr)
            ex.write(fl)
    return path


def _truth_tips(side: str, take, rt: MinkRetargeter) -> list[dict[str, np.ndarray]]:
    """Robot tips from retargeting the take's true motion (a perfectly calibrated glove)."""
    frames = hand_frames(load_hand_model(side), take.profile.betas, take.motion.pose, None, take.motion.times_ns)
    rt.reset()
    return [tip_positions(rt.hand, rt.step(f).positions) for f in frames]


@pytest.mark.parametrize("side", ["right", "left"])
def test_mcap_recording_retargets_like_ground_truth(tmp_path: Path, takes, side: str, capsys) -> None:
    rec = _record(tmp_path / "take.mcap", takes)
    out = tmp_path / f"{side}.npz"
    assert main(["retarget", str(rec), "--robot", f"leap_{side}", "--hand", side, "-o", str(out)]) == 0
    assert f"wrote {len(takes[side].frames)} frames" in capsys.readouterr().out
    with np.load(out) as data:
        names, q = list(data["joint_names"]), data["positions"]
        assert str(data["robot"]) == f"leap_{side}"
    rt = MinkRetargeter(f"leap_{side}")
    assert names == list(rt.hand.joint_names) and q.shape == (len(takes[side].frames), 16)
    assert np.all(q >= rt.hand.lower - 1e-9) and np.all(q <= rt.hand.upper + 1e-9)
    truth = _truth_tips(side, takes[side], rt)
    err = np.array([[np.linalg.norm(tip_positions(rt.hand, qi)[f] - t[f]) for f in t] for qi, t in zip(q, truth)])
    # Ideal IMUs and the stored (true) profile: the calibrated stream is the true motion, so the
    # robot's tips match retargeting it directly to within 0.1 mm.
    assert err.max() < 1e-4, err.max()


def test_mcap_to_csv_with_profile_file_and_missing_profile_error(tmp_path: Path, takes, capsys) -> None:
    rec = _record(tmp_path / "bare.mcap", takes, with_profiles=False)
    assert main(["retarget", str(rec), "--robot", "leap_right", "-o", str(tmp_path / "out.csv")]) == 2
    err = capsys.readouterr().err
    assert "no calibration profile for the right hand" in err and "--profile" in err
    profile = tmp_path / "right.json"
    profile.write_text(__import__("json").dumps(takes["right"].profile.to_dict()))
    out = tmp_path / "out.csv"
    assert main(["retarget", str(rec), "--robot", "leap_right", "--profile", str(profile), "-o", str(out)]) == 0
    rows = list(csv.reader(out.open()))
    assert rows[0][:17] == ["t_ns"] + list(MinkRetargeter("leap_right").hand.joint_names)
    times = [int(r[0]) for r in rows[1:]]
    assert times == [f.frame_time_ns for f in takes["right"].frames]
    # A left profile for the right hand's playback is refused by name.
    profile.write_text(__import__("json").dumps(takes["left"].profile.to_dict()))
    assert main(["retarget", str(rec), "--profile", str(profile), "-o", str(out)]) == 2
    assert "profile is for the left hand" in capsys.readouterr().err


def test_mcap_errors_name_the_file(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "junk.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["retarget", str(bad), "-o", str(tmp_path / "o.npz")]) == 2
    assert "junk.mcap" in capsys.readouterr().err
    assert main(["retarget", str(tmp_path / "absent.mcap"), "-o", str(tmp_path / "o.npz")]) == 2
    assert "absent.mcap" in capsys.readouterr().err
    assert main(["retarget", str(bad), "-o", str(tmp_path / "o.txt")]) == 2
    assert "o.txt" in capsys.readouterr().err
