import json

import numpy as np
import pytest

from fsglove_sdk.calibration.profile import CalibrationProfile, ProfileError, load_profile, save_profile
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.rotations import axis_angle_to_matrix


def _profile():
    rng = np.random.default_rng(0)
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_matrix([0.1, 0.2, -0.3])
    T[:3, 3] = [0.01, 0.02, -0.03]
    return CalibrationProfile(
        hand=HandSide.LEFT,
        model_R_imuworld=axis_angle_to_matrix(rng.normal(0, 0.3, (16, 3))),
        link_R_imu=axis_angle_to_matrix(rng.normal(0, 0.3, (16, 3))),
        betas=rng.normal(0, 1, 10),
        user="ada",
        glove_id="g1",
        model_id="open-v1",
        created="2026-12-14T12:00:00Z",
        model_R_trackerworld=axis_angle_to_matrix([0.0, 1.0, 0.0]),
        tracker_T_wrist=T,
        residuals={"hold_deg": np.arange(16.0), "nan": float("nan")},
    )


def test_profile_round_trip(tmp_path):
    p = _profile()
    back = load_profile(save_profile(p, tmp_path / "me_left.json"))
    assert back.hand is HandSide.LEFT and back.user == "ada" and back.model_id == "open-v1"
    np.testing.assert_allclose(back.model_R_imuworld, p.model_R_imuworld, atol=1e-12)
    np.testing.assert_allclose(back.link_R_imu, p.link_R_imu, atol=1e-12)
    np.testing.assert_allclose(back.betas, p.betas)
    np.testing.assert_allclose(back.tracker_T_wrist, p.tracker_T_wrist, atol=1e-12)
    assert back.residuals["hold_deg"] == list(range(16)) and back.residuals["nan"] is None


def _write(tmp_path, mutate):
    d = _profile().to_dict()
    mutate(d)
    path = tmp_path / "p.json"
    path.write_text(json.dumps(d))
    return path


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.update(version=99), "version 99 is not supported"),
        (lambda d: d.update(format="other"), "not an fsglove profile"),
        (lambda d: d.update(hand="middle"), "field 'hand'"),
        (lambda d: d["imus"].pop(), "field 'imus' must list 16"),
        (lambda d: d["imus"][3].update(link_q_imu=[1, 0, 0]), r"imus\[3\].link_q_imu' must be a list of 4"),
        (lambda d: d["imus"][5].update(model_q_imuworld=[2, 0, 0, 0]), r"imus\[5\].model_q_imuworld' is not a unit"),
        (lambda d: d["betas"].__setitem__(0, "x"), "field 'betas'"),
        (lambda d: d["betas"].__setitem__(0, 50.0), "not plausible"),
        (lambda d: d["tracker"].pop("tracker_p_wrist"), "tracker.tracker_p_wrist' is missing"),
        (lambda d: d.pop("user"), "field 'user' is missing"),
    ],
)
def test_bad_profiles_are_refused_with_the_field(tmp_path, mutate, message):
    path = _write(tmp_path, mutate)
    with pytest.raises(ProfileError, match=message) as info:
        load_profile(path)
    assert str(path) in str(info.value)


def test_corrupted_and_missing_files(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(_profile().to_dict())[:-40])
    with pytest.raises(ProfileError, match="not valid JSON"):
        load_profile(path)
    with pytest.raises(ProfileError, match="cannot read profile"):
        load_profile(tmp_path / "none.json")
    path.write_text("[1, 2]")
    with pytest.raises(ProfileError, match="top level is list"):
        load_profile(path)
