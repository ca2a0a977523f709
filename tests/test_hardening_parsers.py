"""Config and profile files that used to crash or pass silently: each now a named one-line error."""

import json

import numpy as np
import pytest

from fsglove_sdk.calibration.profile import CalibrationProfile, ProfileError, load_profile, save_profile
from fsglove_sdk.cli.main import main
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.driver.config import ConfigError, bundled_config, config_from_toml, load_config


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "+nan"])
@pytest.mark.parametrize("key", ["latency_ms", "stale_limit_ms", "slop_ms"])
def test_non_finite_sync_numbers_are_refused(tmp_path, key, value):
    text = bundled_config("right").read_text()
    lines = [f"{key} = {value}" if line.startswith(f"{key} ") else line for line in text.splitlines()]
    path = tmp_path / "glove.toml"
    path.write_text("\n".join(lines))
    with pytest.raises(ConfigError, match=rf"glove.toml.*sync\.{key}.*finite number"):
        load_config(path)


def test_deeply_nested_toml_is_a_config_error():
    with pytest.raises(ConfigError, match="nested too deeply"):
        config_from_toml(b"[glove]\nid = " + b"[" * 5000 + b"]" * 5000 + b"\n", "deep.toml")


def _profile(residuals):
    return CalibrationProfile(hand=HandSide.RIGHT, model_R_imuworld=np.tile(np.eye(3), (16, 1, 1)),
                              link_R_imu=np.tile(np.eye(3), (16, 1, 1)), betas=np.zeros(10), residuals=residuals)  # fmt: skip


def _write(tmp_path, data):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(data))
    return path


GOOD_RESIDUALS = {"hold_residual_deg": {"rest": [0.5] * 16}, "hinge_residual_deg": [0.1] * 16}


@pytest.mark.parametrize(
    "residuals, field",
    [
        ({"hold_residual_deg": {"rest": [0.5] * 3}}, "residuals.hold_residual_deg.rest"),
        ({"hold_residual_deg": {"rest": ["a"] * 16}}, "residuals.hold_residual_deg.rest"),
        ({"hold_residual_deg": [1, 2]}, "residuals.hold_residual_deg"),
        ({"hinge_residual_deg": "x"}, "residuals.hinge_residual_deg"),
        ({"hinge_residual_deg": [{"a": 1}] * 16}, "residuals.hinge_residual_deg"),
    ],
)
def test_profile_show_with_malformed_residuals_is_a_named_error(tmp_path, capsys, residuals, field):
    path = _write(tmp_path, _profile(residuals).to_dict())
    with pytest.raises(ProfileError, match=rf"field '{field}'"):
        load_profile(path)
    assert main(["profile", "show", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"field '{field}'" in err and "Traceback" not in err


def test_profile_show_prints_missing_residuals_as_dashes(tmp_path, capsys):
    residuals = {"hold_residual_deg": {"rest": [None] + [0.5] * 15}, "hinge_residual_deg": [None] * 16}
    path = save_profile(_profile(residuals), tmp_path / "p.json")
    assert main(["profile", "show", str(path)]) == 0
    assert " - " in capsys.readouterr().out


def test_profile_nested_100k_deep_is_a_profile_error(tmp_path, capsys):
    path = tmp_path / "deep.json"
    path.write_text('{"format": "fsglove-profile", "residuals": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(ProfileError, match="deep.json: .*nested too deeply"):
        load_profile(path)
    assert main(["profile", "show", str(path)]) == 2
    assert "nested too deeply" in capsys.readouterr().err
    data = _profile(GOOD_RESIDUALS).to_dict()
    data["residuals"]["extra"] = [[[[[1]]]]]
    with pytest.raises(ProfileError, match="'residuals' is nested deeper than 4"):
        load_profile(_write(tmp_path, data))


def test_profile_that_is_not_utf8_is_a_profile_error(tmp_path):
    path = tmp_path / "bin.json"
    path.write_bytes(b'{"format": "\xff"}')
    with pytest.raises(ProfileError, match="bin.json: not a profile \\(not UTF-8 text at byte 12\\)"):
        load_profile(path)


def test_profile_with_a_huge_integer_is_a_profile_error(tmp_path):
    data = _profile(GOOD_RESIDUALS).to_dict()
    text = json.dumps(data).replace('"betas": [0.0', '"betas": [' + "9" * 400, 1)
    path = tmp_path / "big.json"
    path.write_text(text)
    with pytest.raises(ProfileError, match="field 'betas' contains a number too large"):
        load_profile(path)


def test_profile_residual_with_a_huge_integer_is_a_profile_error(tmp_path):
    data = _profile(GOOD_RESIDUALS).to_dict()
    data["residuals"]["hinge_residual_deg"] = [10**400]
    with pytest.raises(ProfileError, match="residuals.hinge_residual_deg"):
        load_profile(_write(tmp_path, data))
