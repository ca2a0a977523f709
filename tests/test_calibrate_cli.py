"""``fsglove calibrate`` on the simulated glove (real ptys, real driver) and ``fsglove profile show``."""

from fsglove_sdk.calibration.profile import load_profile
from fsglove_sdk.cli.main import main
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.measurements import measure_hand
from fsglove_sdk.sim.calibration_user import subject_betas


def test_calibrate_writes_a_profile_that_profile_show_reads(tmp_path, capsys):
    seed = 3
    ruler = measure_hand(load_hand_model("right"), subject_betas(seed))
    out = tmp_path / "me_right.json"
    # The driver waits up to 500 ms for a late IMU: on a busy machine a real-time capture would see
    # stale IMUs (the calibration's own refusals are the session tests' business, not this CLI test's).
    rc = main([
        "calibrate", "--source", f"sim:right,seed={seed},script=guided,duration=1,latency_ms=500", "-o", str(out), "--user", "ada",
        "--hand-length-mm", f"{ruler.length_m * 1e3:.0f}", "--hand-breadth-mm", f"{ruler.breadth_m * 1e3:.0f}",
    ])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    profile = load_profile(out)
    assert profile.hand.value == "right" and profile.user == "ada" and profile.model_id == "open-v2"
    # Sixteen IMUs calibrated, each with its residual in every reference hold.
    assert all(len(v) == 16 and max(v) < 16.0 for v in profile.residuals["hold_residual_deg"].values())
    # Subject 3 is a small hand (β0 = -1.0): the ruler and pinches find that direction of overall size.
    assert subject_betas(seed)[0] < -0.9 and profile.betas[0] < 0
    assert "profile written" in capsys.readouterr().out

    assert main(["profile", "show", str(out)]) == 0
    shown = capsys.readouterr().out
    assert "right hand, user ada" in shown and "per-IMU calibration" in shown and "heading_spread_deg" in shown


def test_profile_show_names_a_bad_file(tmp_path, capsys):
    bad = tmp_path / "p.json"
    bad.write_text("{")
    assert main(["profile", "show", str(bad)]) == 2
    assert "not valid JSON" in capsys.readouterr().err
