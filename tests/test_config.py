"""Glove TOML config: shipped files, round trip, and every error naming file, key and problem."""

from __future__ import annotations

import tomllib

import pytest

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.driver.config import (
    ConfigError,
    GloveConfig,
    bundled_config,
    dump_config,
    load_config,
    parse_config,
    required_baud,
)

RIGHT_MAP = [12, 7, 0, 9, 10, 6, 8, 11, 4, 13, 5, 15, 2, 1, 14, 3]

GOOD = """
[glove]
id = "fsglove-r01"
hand = "right"
rate_hz = 100
baud = 115200
mode = "6axis"

[sync]
slop_ms = 3.5
stale_limit_ms = 150

[[ports]]
url = "/dev/ttyCH9344USB0"
imu = 12

[[ports]]
url = "socket://127.0.0.1:7000"
imu = 0
baud = 921600
"""


def write(tmp_path, text: str):
    path = tmp_path / "glove.toml"
    path.write_text(text)
    return path


def test_good_file_parses(tmp_path):
    cfg = load_config(write(tmp_path, GOOD))
    assert cfg.glove_id == "fsglove-r01" and cfg.hand is HandSide.RIGHT and cfg.mode == "6axis"
    assert (cfg.rate_hz, cfg.baud, cfg.period_ns) == (100, 115200, 10_000_000)
    assert cfg.sync.slop_ns == 3_500_000 and cfg.sync.stale_limit_ns == 150_000_000
    assert [(p.url, p.imu, p.baud) for p in cfg.ports] == [
        ("/dev/ttyCH9344USB0", 12, None),
        ("socket://127.0.0.1:7000", 0, 921600),
    ]
    assert cfg.port_baud(cfg.ports[0]) == 115200 and cfg.port_baud(cfg.ports[1]) == 921600
    assert cfg.port_for_imu(0) is cfg.ports[1] and cfg.port_for_imu(5) is None
    assert str(tmp_path) in cfg.source


@pytest.mark.parametrize("hand", ["right", "left"])
def test_shipped_configs(hand):
    cfg = load_config(bundled_config(hand))
    assert cfg.hand is HandSide.parse(hand)
    assert [p.url for p in cfg.ports] == [f"/dev/ttyCH9344USB{i}" for i in range(16)]
    assert [p.imu for p in cfg.ports] == RIGHT_MAP
    assert (cfg.rate_hz, cfg.baud) == (100, 115200)


def test_left_config_says_to_check_the_map():
    assert "CHECK THIS MAP" in bundled_config("left").read_text()


def test_dump_round_trips():
    cfg = load_config(bundled_config("right"))
    again = parse_config(tomllib.loads(dump_config(cfg)), cfg.source)
    assert again == cfg
    odd = GloveConfig(glove_id='a "quoted" \\ id', hand=HandSide.LEFT, rate_hz=50, baud=57600, mode="9axis")
    odd = parse_config(tomllib.loads(dump_config(odd).replace("\n[sync]", "[[ports]]\nurl = \"loop://\"\nimu = 3\n\n[sync]")), "x")
    assert odd.glove_id == 'a "quoted" \\ id'


def test_required_baud():
    assert required_baud(100) == 115200
    assert required_baud(200) == 230400
    assert required_baud(400) == 460800


def replace(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


BAD_CASES = [
    ("unknown glove key", lambda t: replace(t, "mode =", "colour = 1\nmode ="), "glove.colour", "unknown key"),
    ("unknown top table", lambda t: t + "\n[extra]\na = 1\n", "extra", "unknown key"),
    ("unknown port key", lambda t: replace(t, "imu = 12", "imu = 12\nspeed = 3"), "ports[0].speed", "unknown key"),
    ("wrong type", lambda t: replace(t, "rate_hz = 100", 'rate_hz = "100"'), "glove.rate_hz", "expected int"),
    ("bool as int", lambda t: replace(t, "imu = 12", "imu = true"), "ports[0].imu", "boolean"),
    ("missing key", lambda t: replace(t, 'id = "fsglove-r01"\n', ""), "glove.id", "missing"),
    ("missing glove", lambda t: t[t.index("[sync]") :], "glove", "missing [glove] table"),
    ("bad hand", lambda t: replace(t, 'hand = "right"', 'hand = "middle"'), "glove.hand", "'right' or 'left'"),
    ("bad mode", lambda t: replace(t, 'mode = "6axis"', 'mode = "3axis"'), "glove.mode", "9axis"),
    ("imu range", lambda t: replace(t, "imu = 12", "imu = 16"), "ports[0].imu", "outside 0..15"),
    ("negative imu", lambda t: replace(t, "imu = 0", "imu = -1"), "ports[1].imu", "outside 0..15"),
    ("duplicate imu", lambda t: replace(t, "imu = 0", "imu = 12"), "ports[1].imu", "duplicate IMU 12"),
    ("duplicate port", lambda t: replace(t, "socket://127.0.0.1:7000", "/dev/ttyCH9344USB0"), "ports[1].url", "duplicate port"),
    ("bad rate", lambda t: replace(t, "rate_hz = 100", "rate_hz = 120"), "glove.rate_hz", "not an HI229 rate"),
    ("bad baud", lambda t: replace(t, "baud = 115200", "baud = 100000"), "glove.baud", "not an HI229 baud"),
    ("rate too fast for baud", lambda t: replace(t, "rate_hz = 100", "rate_hz = 200"), "glove.baud", "use baud 230400"),
    ("port baud too slow", lambda t: replace(t, "baud = 921600", "baud = 57600"), "ports[1].baud", "use baud 115200"),
    ("slop too wide", lambda t: replace(t, "slop_ms = 3.5", "slop_ms = 6"), "sync.slop_ms", "half the 10 ms period"),
    ("stale too short", lambda t: replace(t, "stale_limit_ms = 150", "stale_limit_ms = 5"), "sync.stale_limit_ms", "exceed"),
    ("no ports", lambda t: t[: t.index("[[ports]]")], "ports", "at least one port"),
    ("ports not array", lambda t: "ports = 3\n" + t[: t.index("[[ports]]")], "ports", "array of tables"),
]


@pytest.mark.parametrize("name, edit, key, problem", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_config_names_file_key_and_problem(tmp_path, name, edit, key, problem):
    path = write(tmp_path, edit(GOOD))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert str(path) in message
    assert info.value.key == key and f": {key}: " in message
    assert problem in message


def test_toml_syntax_error_has_the_line(tmp_path):
    path = write(tmp_path, replace(GOOD, "rate_hz = 100", "rate_hz = = 100"))
    with pytest.raises(ConfigError, match=r"TOML syntax error.*line 5") as info:
        load_config(path)
    assert str(path) in str(info.value)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="cannot read file") as info:
        load_config(tmp_path / "absent.toml")
    assert "absent.toml" in str(info.value)


def test_parse_config_names_the_source():
    with pytest.raises(ConfigError, match=r"^from-cli: glove: missing"):
        parse_config({}, "from-cli")
