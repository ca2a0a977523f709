"""``fsglove teleop`` and ``fsglove sim-leap``: the simulated glove, the mink retargeter and the real driver on a simulated bus."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from fsglove_sdk.cli.main import main

from fsglove_leap.sim_bus import SimOptions, SimulatedLeapBus


@pytest.fixture(scope="module")
def profile_path(tmp_path_factory):
    from fsglove_exporters.simdata import simulate_glove_frames

    path = tmp_path_factory.mktemp("teleop") / "right.json"
    path.write_text(json.dumps(simulate_glove_frames("right", duration_s=0.1).profile.to_dict()))
    return str(path)


def wait_for(predicate, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def _read_take(path):
    from mcap.reader import make_reader

    got = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f, validate_crcs=True).iter_messages():
            got.setdefault(channel.topic, []).append((schema.name, message.log_time, json.loads(message.data)))
    return got


TRACKING_TOL_RAD = 0.3
"""Most a measured joint may trail the goal in force when it was read: the 6 rad/s slew limit
against the simulated servo's 30 ms time constant and its 350 mA current cap (lag ≈ 0.18 rad),
plus one stalled-loop step (0.12 rad)."""


def test_teleop_drives_the_simulated_hand_and_records(profile_path, tmp_path, capsys):
    import jsonschema
    import numpy as np

    from fsglove_leap import leap_facts
    from fsglove_sdk.robot_record import ROBOT_JOINT_STATE_SCHEMA

    take = tmp_path / "take.mcap"
    frames = 150
    with SimulatedLeapBus() as sim:
        # Torque off only after 60 s of silence: a stall at start on a busy machine otherwise ends
        # every goal before the first (the watchdog has its own tests).
        rc = main(["teleop", "--source", "sim", "--profile", profile_path, "--robot", "leap_right", "--port", sim.port,
                   "--frames", str(frames), "--record", str(take), "--option", "torque_off_after_s=60"])  # fmt: skip
        assert rc == 0, capsys.readouterr().err
        writes = sim.stats.sync_writes  # one per frame, plus the start pose
        # While torque was on (a stall on a busy machine can let the watchdog switch it off early).
        on_s = min(t for t, _, state in sim.torque_log if state == 1)
        off_s = min(t for t, _, state in sim.torque_log if state == 0 and t > on_s)
        assert not any(sim.torque().values())  # torque off on exit
        assert any(state == 1 for _, _, state in sim.torque_log)
    err = capsys.readouterr().err
    assert f"{frames} frames" in err
    got = _read_take(take)
    assert len(got["/glove/right/imu"]) == frames and len(got["/hand/right/pose"]) == frames
    commanded, measured = got.get("/robot/leap_right/commanded", []), got.get("/robot/leap_right/measured", [])
    # Commanded: every goal the frames wrote (the start pose is not a frame's), in write order.
    assert len(commanded) == writes - 1 and frames - 5 <= len(commanded) <= frames
    lower, upper = leap_facts.model_limits("leap_right")
    for topic in (commanded, measured):
        times = [t for _, t, _ in topic]
        assert times == sorted(times) and len(set(times)) == len(times)
        for schema, t, msg in topic:
            assert schema == "fsglove.RobotJointState" and msg["name"] == list(leap_facts.JOINT_NAMES)
            assert msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"] == t
            jsonschema.validate(msg, ROBOT_JOINT_STATE_SCHEMA)
    q_cmd = np.array([m["position"] for _, _, m in commanded])
    t_cmd = np.array([t for _, t, _ in commanded])
    assert np.all(q_cmd >= lower - 1e-9) and np.all(q_cmd <= upper + 1e-9)
    # Measured: the 50 Hz telemetry read (one per two 100 Hz frames at most), with currents. Each read
    # requested is measured, dropped for the next goal (its replies were not all in: on a busy host the
    # simulated bus answers late) or missing; the final status line counts the last two.
    span_s = (t_cmd[-1] - t_cmd[0]) / 1e9
    dropped = int(re.findall(r"telemetry reads dropped (\d+)", err)[-1])
    missing = int(re.findall(r"missing (\d+)", err)[-1])  # also counts register writes retried at start
    assert len(measured) <= span_s * 50 + 3 and len(measured) >= 5
    assert len(measured) + dropped + missing >= 0.4 * span_s * 50  # a read only when a frame comes: stalls cost reads
    q_meas = np.array([m["position"] for _, _, m in measured])
    t_meas = np.array([t for _, t, _ in measured])
    cur = np.array([m["current"] for _, _, m in measured])
    assert np.all(q_meas >= lower - 0.01) and np.all(q_meas <= upper + 0.01)  # 0.01 rad: a few ticks
    assert np.all(np.abs(cur) <= 0.35 + 0.011)  # the current limit (plus the idle current)
    assert len(got["/glove/right/imu"][0][2]["samples"]) == 16
    # The servos track the goals: each measurement against the goal in force when it was read.
    k = np.searchsorted(t_cmd, t_meas, side="right") - 1
    valid = (k >= 0) & (t_meas > on_s * 1e9) & (t_meas < off_s * 1e9)
    assert valid.sum() >= 5
    err = np.abs(q_meas[valid] - q_cmd[k[valid]])
    assert err.max() < TRACKING_TOL_RAD, err.max()
    assert np.median(err) < 0.1  # mostly the startup ramp: 1 rad/s × 30 ms
    # Joints that move well past the lag (≥ 0.5 rad) follow their goals' shape; the small movers
    # (thumb 13, 15: 0.2-0.35 rad) are inside the error bounds above.
    moving = np.ptp(q_cmd, axis=0) >= 0.5
    assert moving.sum() >= 8
    for j in np.flatnonzero(moving):
        assert np.corrcoef(q_meas[valid, j], q_cmd[k[valid], j])[0, 1] > 0.95


def test_teleop_missing_servo_is_one_line(profile_path, capsys):
    with SimulatedLeapBus(SimOptions(missing_ids=(7,))) as sim:
        assert main(["teleop", "--source", "sim", "--profile", profile_path, "--port", sim.port, "--frames", "5"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "servo ID 7" in err[0] and err[0].startswith("fsglove teleop: error:")


def test_teleop_unwritable_record_is_one_line_before_torque(profile_path, tmp_path, capsys):
    with SimulatedLeapBus() as sim:
        bad = str(tmp_path / "no-such-dir" / "take.mcap")
        assert main(["teleop", "--source", "sim", "--profile", profile_path, "--port", sim.port, "--record", bad]) == 2
        assert not any(state == 1 for _, _, state in sim.torque_log)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{bad}: cannot write" in err[0]


def test_teleop_wrong_port_is_one_line(profile_path, capsys):
    assert main(["teleop", "--source", "sim", "--profile", profile_path, "--port", "/dev/fsglove-nope", "--frames", "5"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/dev/fsglove-nope: cannot open serial port" in err[0]


def test_teleop_dry_run_never_enables_torque(profile_path, capsys):
    with SimulatedLeapBus() as sim:
        # A watchdog that switches torque off only after 60 s of silence: a stall on a busy machine
        # must not end the goals of a test about the dry run (the watchdog has its own tests).
        assert main(["teleop", "--source", "sim", "--profile", profile_path, "--port", sim.port, "--frames", "20", "--dry-run",
                     "--option", "torque_off_after_s=60"]) == 0  # fmt: skip
        assert sim.stats.sync_writes >= 20 and all(state == 0 for _, _, state in sim.torque_log)
    assert "dry run" in capsys.readouterr().err


def test_sigterm_switches_torque_off_and_finishes_the_recording(profile_path, tmp_path):
    take = tmp_path / "take.mcap"
    with SimulatedLeapBus() as sim:
        # Torque off only after 60 s of silence, as in the test above: a stall at start on a busy
        # machine would otherwise latch the watchdog's torque off and end the goals for good.
        proc = subprocess.Popen([sys.executable, "-m", "fsglove_sdk.cli.main", "teleop", "--source", "sim", "--profile",
                                 profile_path, "--port", sim.port, "--record", str(take), "--option", "torque_off_after_s=60"],
                                stderr=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
        try:
            def flowing():
                return sim.stats.sync_writes > 20 and all(sim.torque().values())

            assert wait_for(lambda: flowing() or proc.poll() is not None, timeout_s=180)
            assert proc.poll() is None, proc.stderr.read()
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=30) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
        assert not any(sim.torque().values())
        assert "stopping: torque off" in proc.stderr.read()
    got = _read_take(take)  # a seeking reader: the file has its summary
    assert len(got["/robot/leap_right/commanded"]) > 10 and len(got["/glove/right/imu"]) > 10


def test_unknown_robot_and_sim_leap_port(capsys):
    assert main(["sim-leap", "--robot", "allegro", "--duration", "0.1"]) == 2
    assert "no robot output drives 'allegro'" in capsys.readouterr().err
    proc = subprocess.Popen([sys.executable, "-m", "fsglove_sdk.cli.main", "sim-leap", "--duration", "30"], stdout=subprocess.PIPE, text=True)
    try:
        port = proc.stdout.readline().strip()
        assert os.path.exists(port)
        from fsglove_leap.bus import DynamixelBus

        bus = DynamixelBus(port, range(16))
        bus.open()
        assert set(bus.ping_all().values()) == {1240}
        bus.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
