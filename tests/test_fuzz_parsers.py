"""Property-based fuzzing of every external-input parser: a valid result or a named error, never anything else.

Parsers: UDP JSON tracker datagrams, NatNet packets, gRPC glove frames, calibration profile JSON,
glove TOML, robot TOML, MCAP recordings, and the command line of every
subcommand. Hypothesis draws an input (a valid seed, a structured variant or
random bytes) and a mutation seed; each drawn input is checked as drawn and
after ``MUTATIONS`` random mutations (bit flips, cuts, inserted bytes, deleted
or repeated slices). Each parser gets at least ``FUZZ_CASES`` cases in the
default run and ``SLOW_FUZZ_CASES`` under ``-m slow``; every test asserts that
count, so a strategy that runs dry fails instead of passing with fewer cases.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import random
import shutil
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fsglove_sdk.calibration.profile import CalibrationProfile, ProfileError, profile_from_json
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.driver.config import ConfigError, bundled_config, config_from_toml

FUZZ_CASES = 10_000
SLOW_FUZZ_CASES = 200_000
MUTATIONS = 24
SLOW_TIMEOUT_S = 1200
"""200k MCAP cases take several minutes on this machine class: past the suite's default 300-s timeout."""


def mutations(data: bytes, seed: int, n: int = MUTATIONS) -> list[bytes]:
    """``n`` random mutations of ``data``: bit flips, cuts, inserted bytes, deleted or repeated slices."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        b = bytearray(data)
        op = rng.randrange(5)
        if op == 0 and b:
            for _ in range(rng.randint(1, 4)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        elif op == 1:
            del b[rng.randrange(len(b) + 1):]
        elif op == 2:
            at = rng.randrange(len(b) + 1)
            b[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        elif op == 3 and b:
            at = rng.randrange(len(b))
            del b[at : at + rng.randint(1, 16)]
        elif b:
            at = rng.randrange(len(b))
            b[at:at] = b[at : at + rng.randint(1, 16)] * rng.randint(1, 4)
        out.append(bytes(b))
    return out


def run_fuzz(inputs: st.SearchStrategy[bytes], check, cases: int) -> int:
    """Check ``cases`` inputs (each drawn input plus its mutations); returns how many were checked."""
    checked = [0]

    @settings(max_examples=cases // (MUTATIONS + 1) + 1, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))  # fmt: skip
    @given(inputs, st.integers(0, 2**32 - 1))
    def fuzz(data: bytes, seed: int) -> None:
        for case in [data, *mutations(data, seed)]:
            check(case)
            checked[0] += 1

    fuzz()
    assert checked[0] >= cases
    return checked[0]


NUMBERS = st.one_of(st.integers(-(10**400), 10**400), st.integers(-(2**70), 2**70), st.floats(), st.booleans())
"""Numbers as JSON can carry them: beyond a double's range, beyond int64, non-finite, and booleans (ints in Python)."""

JSON_VALUES = st.recursive(
    st.none() | NUMBERS | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=10,
)


def _json_variant(seed: dict, keys: tuple[str, ...]) -> st.SearchStrategy[bytes]:
    """``seed`` with some top-level keys replaced by random JSON values or dropped."""

    def build(replace: dict, drop: list) -> bytes:
        obj = {**seed, **replace}
        for key in drop:
            obj.pop(key, None)
        return json.dumps(obj).encode()

    return st.builds(build, st.dictionaries(st.sampled_from(keys), JSON_VALUES, max_size=3), st.lists(st.sampled_from(keys), max_size=2))


_DEPTHS = st.one_of(st.sampled_from([0, 1, 2, 50, 998, 999, 1000, 1001, 1002, 1200]), st.integers(0, 1200))
"""Nesting depths, with the ones around Python's default recursion limit drawn on purpose."""


def _deep(prefix: bytes, suffix: bytes) -> st.SearchStrategy[bytes]:
    """``prefix [[[...999...]]], 0, 0] suffix``: a deep array, then a long integer, in a 3-element list."""
    return st.builds(lambda depth, digits: prefix + b"[" + b"[" * depth + b"9" * digits + b"]" * depth + b", 0, 0]" + suffix,
                     _DEPTHS, st.sampled_from([1, 20, 308, 309, 400, 600]))  # fmt: skip


def _both(name: str, make_inputs, check):
    """The default test and its ``slow`` big brother for one parser."""

    def default() -> None:
        run_fuzz(make_inputs(), check, FUZZ_CASES)

    @pytest.mark.slow
    @pytest.mark.timeout(SLOW_TIMEOUT_S)
    def slow() -> None:
        run_fuzz(make_inputs(), check, SLOW_FUZZ_CASES)

    default.__name__, slow.__name__ = f"test_fuzz_{name}", f"test_fuzz_{name}_slow"
    return default, slow


# UDP JSON tracker -----------------------------------------------------------------------------------


def _udp_inputs():
    valid = {"v": 1, "body": "hand", "t_ns": 12345, "p": [0.1, 0.2, 0.3], "q": [1.0, 0.0, 0.0, 0.0], "valid": True, "frame": 3}
    seeds = [json.dumps(valid).encode(), json.dumps({**valid, "q": [0.0, 0.6, 0.0, 0.8]}).encode()]
    vectors = st.builds(lambda p, q: json.dumps({**valid, "p": p, "q": q}).encode(),
                        st.lists(NUMBERS, min_size=3, max_size=3), st.lists(NUMBERS, min_size=4, max_size=4))  # fmt: skip
    return st.one_of(st.sampled_from(seeds), _json_variant(valid, (*valid, "x")), vectors, st.binary(max_size=200),
                     _deep(b'{"v": 1, "body": "h", "t_ns": 1, "q": [1, 0, 0, 0], "p": ', b"}"))  # fmt: skip


def _check_udp(data: bytes) -> None:
    from fsglove_trackers.udp_json import PacketError, parse_packet

    try:
        pose, frame = parse_packet(data, 0)
    except PacketError as exc:
        assert str(exc)
        return
    assert pose.body and np.all(np.isfinite(pose.world_p_body)) and pose.world_p_body.shape == (3,)
    assert math.isclose(float(np.linalg.norm(pose.world_q_body)), 1.0, rel_tol=1e-9)
    assert frame is None or -(2**63) <= frame < 2**63


test_fuzz_udp_json, test_fuzz_udp_json_slow = _both("udp_json", _udp_inputs, _check_udp)


# NatNet -------------------------------------------------------------------------------------------

NATNET_VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]


def _natnet_inputs():
    from fsglove_trackers.natnet_protocol import (
        MocapFrame,
        RigidBodySample,
        encode_frame,
        encode_model_definitions,
        encode_server_info,
    )

    frame = MocapFrame(7, [RigidBodySample(3, (0.1, 0.2, 0.3), (0.0, 0.0, 0.6, 0.8), 0.001, True),
                           RigidBodySample(4, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), 0.0, False)], 1.5, 10, 11, 12, 2)  # fmt: skip
    seeds = [encode_server_info("Motive", (3, 1, 0, 0), (v[0], v[1], 0, 0), 10_000_000, 1511, "239.255.42.99") for v in NATNET_VERSIONS]
    for v in NATNET_VERSIONS:
        seeds += [encode_frame(frame, v), encode_model_definitions({3: "hand", 4: "tool"}, v)]
    typed = st.builds(lambda mid, body: bytes([mid, 0]) + len(body).to_bytes(2, "little") + body,
                      st.sampled_from([1, 5, 7]), st.binary(max_size=300))  # fmt: skip
    return st.one_of(st.sampled_from(seeds), typed, st.binary(max_size=300))


def _check_natnet(data: bytes) -> None:
    """What the NatNet tracker does with a datagram: split it, then parse it by message id."""
    from fsglove_trackers.natnet_protocol import NatNetError, parse_frame, parse_model_definitions, parse_server_info, split_packet

    version = NATNET_VERSIONS[len(data) % len(NATNET_VERSIONS)]
    try:
        packet = split_packet(data)
        if packet.message_id == 1:
            assert len(parse_server_info(packet.payload).natnet_version) == 4
        elif packet.message_id == 5:
            names = parse_model_definitions(packet.payload, version).rigid_bodies
            assert all(isinstance(k, int) and isinstance(n, str) for k, n in names.items())
        elif packet.message_id == 7:
            assert all(len(b.quat_xyzw) == 4 for b in parse_frame(packet.payload, version).rigid_bodies)
    except NatNetError as exc:
        assert str(exc)


test_fuzz_natnet, test_fuzz_natnet_slow = _both("natnet", _natnet_inputs, _check_natnet)


# Calibration profile JSON ---------------------------------------------------------------------------


def _profile_dict() -> dict:
    profile = CalibrationProfile(
        hand=HandSide.RIGHT, model_R_imuworld=np.tile(np.eye(3), (16, 1, 1)), link_R_imu=np.tile(np.eye(3), (16, 1, 1)),
        betas=np.zeros(10), user="u", glove_id="g", model_id="open-v1", created="2025-01-01T00:00:00Z",
        residuals={"hold_residual_deg": {"rest": [0.5] * 16, "x_rotation": [0.4] * 16}, "hinge_residual_deg": [0.1] * 16,
                   "heading_spread_deg": 2.0, "warnings": []},
    )  # fmt: skip
    return profile.to_dict()


def _profile_inputs():
    base = _profile_dict()
    nested_residuals = dict(base)
    nested_residuals["residuals"] = {"hold_residual_deg": {"rest": [[1] * 16] * 16}}
    seeds = [json.dumps(base).encode(), json.dumps(base, indent=1).encode(), json.dumps(nested_residuals).encode()]
    residual_variants = st.builds(
        lambda key, value: json.dumps({**base, "residuals": {**base["residuals"], key: value}}).encode(),
        st.sampled_from(["hold_residual_deg", "hinge_residual_deg", "heading_spread_deg"]), JSON_VALUES,
    )  # fmt: skip
    return st.one_of(st.sampled_from(seeds), _json_variant(base, tuple(base)), residual_variants,
                     _deep(b'{"format": "fsglove-profile", "version": 1, "residuals": ', b"}"))  # fmt: skip


def _check_profile(data: bytes) -> None:
    try:
        profile = profile_from_json(data, "fuzz.json")
    except ProfileError as exc:
        assert str(exc).startswith("fuzz.json: ")
        return
    assert profile.model_R_imuworld.shape == (16, 3, 3) and np.all(np.isfinite(profile.betas))


test_fuzz_profile, test_fuzz_profile_slow = _both("profile", _profile_inputs, _check_profile)


# Glove TOML -----------------------------------------------------------------------------------------

_TOML_VALUES = st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e400", "99999999999999999999", '"x"', "true",
                                "[1, 2]", "{a = 1}", "2025-01-01", "1_000", "0x10", "''", '"\\u0000"'])  # fmt: skip


def _toml_variant(text: str) -> st.SearchStrategy[bytes]:
    """``text`` with one ``key = value`` line's value replaced by an odd TOML literal."""
    lines = text.splitlines()
    assignments = [i for i, line in enumerate(lines) if "=" in line and not line.lstrip().startswith("#")]

    def build(i: int, value: str) -> bytes:
        out = list(lines)
        out[i] = out[i].split("=", 1)[0] + "= " + value
        return "\n".join(out).encode()

    return st.builds(build, st.sampled_from(assignments), _TOML_VALUES)


SMALL_GLOVE_TOML = """[glove]
id = "g1"
hand = "left"
rate_hz = 100
baud = 115200

[sync]
slop_ms = 4.0
stale_limit_ms = 200
latency_ms = 10.0

[[ports]]
url = "/dev/ttyUSB0"
imu = 0

[[ports]]
url = "loop://"
imu = 5
baud = 921600
"""


def _glove_inputs():
    full = bundled_config("right").read_text()
    # Deep nesting costs tomllib milliseconds per case; test_hardening_parsers checks it once instead.
    return st.one_of(st.sampled_from([full.encode(), SMALL_GLOVE_TOML.encode()]), _toml_variant(SMALL_GLOVE_TOML),
                     st.binary(max_size=200))  # fmt: skip


def _check_glove(data: bytes) -> None:
    try:
        config = config_from_toml(data, "fuzz.toml")
    except ConfigError as exc:
        assert "fuzz.toml" in str(exc)
        return
    assert config.ports and math.isfinite(config.sync.latency_ms) and math.isfinite(config.sync.stale_limit_ms)


test_fuzz_glove_toml, test_fuzz_glove_toml_slow = _both("glove_toml", _glove_inputs, _check_glove)


# Robot TOML -----------------------------------------------------------------------------------------

ROBOT_TOML = '''name = "tiny"
urdf = "tiny.urdf"
palm_link = "palm"
package_dirs = ["pkgs"]
hardware_joints = ["th_rot", "th_flex", "f2_mcp", "f1_mcp", "f2_pip"]
hardware_offset = 0.5

[fingers.thumb]
human = "thumb"
tip_link = "th_tip"

[fingers.a]
human = "index"
tip_link = "f1_tip"
tip_offset = [0.0, 0.0, 0.0]

[posture]
th_rot = 0.1
'''


def _robot_inputs():
    return st.one_of(st.just(ROBOT_TOML.encode()), _toml_variant(ROBOT_TOML), st.binary(max_size=200))


def _check_robot(data: bytes) -> None:
    from fsglove_retarget.config import RobotConfigError, config_from_dict

    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        return  # the loader's own error handling, not the config parser
    try:
        config = config_from_dict(raw, ".", "fuzz.toml")
    except RobotConfigError as exc:
        assert "fuzz.toml" in str(exc)
        return
    assert config.fingers and math.isfinite(config.hardware_offset)


test_fuzz_robot_toml, test_fuzz_robot_toml_slow = _both("robot_toml", _robot_inputs, _check_robot)


# MCAP recordings -------------------------------------------------------------------------------------


def _mcap_seeds(tmp: str) -> list[bytes]:
    from fsglove_exporters.mcap_writer import McapExporter
    from fsglove_exporters.simdata import simulate_glove_frames

    sim = simulate_glove_frames("right", duration_s=0.05, seed=1)
    seeds = []
    for i, options in enumerate(({"chunk_size": 1024}, {"chunk_size": 1024, "profiles": [sim.profile]})):
        path = f"{tmp}/seed{i}.mcap"
        with McapExporter(path, options) as ex:
            for frame in sim.frames[:2]:
                ex.write(frame)
        with open(path, "rb") as f:
            seeds.append(f.read())
    return seeds


def _check_mcap(path: str, data: bytes) -> None:
    from fsglove_exporters.mcap_reader import Recording, RecordingError

    with open(path, "wb") as f:
        f.write(data)
    try:
        recording = Recording(path)
        frames = [m.value for m in recording.messages()]
        recording.profiles()
        count = recording.glove_frame_count()
    except RecordingError as exc:
        assert path in str(exc)
        return
    assert count is None or count >= 0
    assert all(getattr(f, "frame_time_ns", 0) is not None for f in frames)


@pytest.fixture
def scratch(tmp_path):
    """A folder in memory when the system has one: rewriting a file on disk costs milliseconds per case."""
    if not os.path.isdir("/dev/shm"):
        yield tmp_path
        return
    folder = tempfile.mkdtemp(dir="/dev/shm", prefix="fsglove-fuzz-")
    try:
        yield Path(folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _mcap_test(cases: int, folder: Path) -> None:
    seeds = _mcap_seeds(str(folder))
    path = str(folder / "case.mcap")
    run_fuzz(st.sampled_from(seeds), lambda data: _check_mcap(path, data), cases)


def test_fuzz_mcap(scratch):
    _mcap_test(FUZZ_CASES, scratch)


@pytest.mark.slow
@pytest.mark.timeout(SLOW_TIMEOUT_S)
def test_fuzz_mcap_slow(scratch):
    _mcap_test(SLOW_FUZZ_CASES, scratch)


# Command line of every subcommand -------------------------------------------------------------------

_CLI_VALUES = ["nan", "inf", "-inf", "-1", "0", "1", "99999", "65536", "1e309", "", "-", "--", "x", "a=b", "right",
               "left", "middle", "both", "sim:right", "grpc://127.0.0.1:1", "/nonexistent/file.mcap", "1,2,3", "\udcff"]  # fmt: skip


def _cli():
    from fsglove_sdk.cli.main import build_parser
    from fsglove_sdk.cli.reference import walk_commands

    parser = build_parser()
    commands = []
    for path, sub, _ in walk_commands(parser):
        options = [s for a in sub._actions for s in a.option_strings if s not in ("-h", "--help", "--version")]
        commands.append((path[1:], options))
    return parser, commands


def _cli_inputs(commands):
    def build(index: int, tokens: list) -> bytes:
        path, options = commands[index % len(commands)]
        argv = list(path)
        for kind, value in tokens:
            argv.append(options[value % len(options)] if kind and options else _CLI_VALUES[value % len(_CLI_VALUES)])
        return "\0".join(argv).encode("utf-8", "surrogateescape")

    return st.builds(build, st.integers(0, 10**6), st.lists(st.tuples(st.booleans(), st.integers(0, 10**6)), max_size=8))


def _check_cli(parser, data: bytes) -> None:
    argv = data.decode("utf-8", "surrogateescape").split("\0") if data else []
    sink = io.StringIO()
    try:
        with contextlib.redirect_stderr(sink), contextlib.redirect_stdout(sink):
            args = parser.parse_args(argv)
    except SystemExit as exc:
        assert exc.code in (0, 2) and (exc.code == 0 or "error:" in sink.getvalue())
        return
    assert args.command is None or callable(args.func)


def _cli_test(cases: int) -> None:
    parser, commands = _cli()
    run_fuzz(_cli_inputs(commands), lambda data: _check_cli(parser, data), cases)


def test_fuzz_cli_arguments():
    _cli_test(FUZZ_CASES)


@pytest.mark.slow
@pytest.mark.timeout(SLOW_TIMEOUT_S)
def test_fuzz_cli_arguments_slow():
    _cli_test(SLOW_FUZZ_CASES)


# gRPC glove frames (what the grpc:// client decodes) ------------------------------------------------


def _grpc_inputs():
    from transport_fixtures import make_frame

    from fsglove_sdk.transport.convert import frame_bytes, frame_to_message

    frames = [make_frame(seq, 1_000_000 * seq) for seq in (0, 7)]
    seeds = [frame_to_message(f).SerializeToString() for f in frames] + [frame_bytes(f) for f in frames]
    return st.sampled_from(seeds)


def _check_grpc(data: bytes) -> None:
    from google.protobuf.message import DecodeError

    from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2 as pb
    from fsglove_sdk.transport.convert import MessageError, frame_from_message

    try:
        msg = pb.GloveFrame.FromString(data)
    except DecodeError:
        return  # protobuf's own framing check: the client counts it as a failed call
    try:
        frame = frame_from_message(msg, "g", HandSide.RIGHT, 0)
    except MessageError as exc:
        assert str(exc)
        return
    quats = [s.quat for s in frame.samples if s is not None]
    assert all(np.all(np.isfinite(q)) and abs(float(np.linalg.norm(q)) - 1.0) < 1e-3 for q in quats)


test_fuzz_grpc_frames, test_fuzz_grpc_frames_slow = _both("grpc_frames", _grpc_inputs, _check_grpc)
