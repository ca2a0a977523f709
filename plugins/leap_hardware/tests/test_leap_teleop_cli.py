"""``fsglove teleop`` and ``fsglove sim-leap``: the simulated glove, the mink retargeter and the real driver on a simulated bus."""

import json
import os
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


def test_teleop_drives_the_simulated_hand_and_records(profile_path, tmp_path, capsys):
    from mcap.reader import make_reader

    take = tmp_path / "take.mcap"
    with SimulatedLeapBus() as sim:
        rc = main(["teleop", "--source", "sim", "--profile", profile_path, "--robot", "leap_right", "--port", sim.port,
                   "--frames", "60", "--record", str(take)])  # fmt: skip
        assert rc == 0, capsys.readouterr().err
        assert len({g.time_s for g in sim.goals}) >= 60  # one sync write per frame (plus the start pose)
        assert not any(sim.torque().values())  # torque off on exit
        assert any(state == 1 for _, _, state in sim.torque_log)
    assert "60 frames" in capsys.readouterr().err
    with open(take, "rb") as f:
        topics = {channel.topic for _, channel, _ in make_reader(f).iter_messages()}
    assert any("imu" in t for t in topics) and any("pose" in t for t in topics)


def test_teleop_missing_servo_is_one_line(profile_path, capsys):
    with SimulatedLeapBus(SimOptions(missing_ids=(7,))) as sim:
        assert main(["teleop", "--source", "sim", "--profile", profile_path, "--port", sim.port, "--frames", "5"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "servo ID 7" in err[0] and err[0].startswith("fsglove teleop: error:")


def test_teleop_wrong_port_is_one_line(profile_path, capsys):
    assert main(["teleop", "--source", "sim", "--profile", profile_path, "--port", "/dev/fsglove-nope", "--frames", "5"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/dev/fsglove-nope: cannot open serial port" in err[0]


def test_teleop_dry_run_never_enables_torque(profile_path, capsys):
    with SimulatedLeapBus() as sim:
        assert main(["teleop", "--source", "sim", "--profile", profile_path, "--port", sim.port, "--frames", "20", "--dry-run"]) == 0
        assert sim.stats.sync_writes >= 20 and all(state == 0 for _, _, state in sim.torque_log)
    assert "dry run" in capsys.readouterr().err


def test_sigterm_switches_torque_off(profile_path):
    with SimulatedLeapBus() as sim:
        proc = subprocess.Popen([sys.executable, "-m", "fsglove_sdk.cli.main", "teleop", "--source", "sim", "--profile",
                                 profile_path, "--port", sim.port], stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
        try:
            # Goals flowing with torque switched on (a stall on a loaded machine may already have let the watchdog turn it off).
            assert wait_for(lambda: sim.stats.sync_writes > 20 and any(state == 1 for _, _, state in sim.torque_log), timeout_s=180)
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=30) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
        assert not any(sim.torque().values())
        assert "stopping: torque off" in proc.stderr.read()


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
