"""The real dynamixel-sdk driver against the simulated LEAP bus over a real pty."""

import math
import time

import numpy as np
import pytest

from fsglove_sdk.plugin_api import GROUP_ROBOT_OUTPUTS
from fsglove_sdk.registry import load

from fsglove_leap import control_table as ct
from fsglove_leap.bus import LeapBusError
from fsglove_leap.leap_facts import motor_limits
from fsglove_leap.output import LeapHardwareOutput
from fsglove_leap.sim_bus import SimOptions, SimulatedLeapBus

LOWER, UPPER = motor_limits("leap_right")
FLAT = {str(i): 0.0 for i in range(16)}


def wait_for(predicate, timeout_s=10.0):
    """Poll until ``predicate()`` holds; a generous bound, so a busy machine only makes it slower."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.fixture
def sim():
    with SimulatedLeapBus(SimOptions(initial_rad=math.pi + 0.4)) as bus:
        yield bus


def test_registry_finds_the_output_and_start_configures_servos(sim):
    cls = load(GROUP_ROBOT_OUTPUTS, "leap")
    with cls.open("leap_right", sim.port, {"current_limit_ma": 300}) as out:
        out.start()
        assert all(sim.torque().values())
        for i in range(16):
            assert sim.register(i, ct.OPERATING_MODE) == ct.OPERATING_MODE_CURRENT_POSITION
            assert sim.register(i, ct.CURRENT_LIMIT) == 300 and sim.register(i, ct.GOAL_CURRENT) == 300
            assert sim.register(i, ct.RETURN_DELAY_TIME) == 0
            assert (sim.register(i, ct.POSITION_P_GAIN), sim.register(i, ct.POSITION_D_GAIN)) == (600, 200)
            assert sim.register(i, ct.MAX_POSITION_LIMIT) == ct.rad_to_ticks(UPPER[i])
    assert not any(sim.torque().values())  # close switched torque off


def test_startup_ramp_starts_at_the_measured_pose_then_tracks(sim):
    clock = FakeClock()
    with LeapHardwareOutput("leap_right", sim.port, clock=clock, ramp_velocity=1.0, max_velocity=6.0) as out:
        out.start()
        first = sim.goals[-1].goal_rad
        assert first == pytest.approx(math.pi + 0.4, abs=1e-3)  # the servo's own pose, not a jump to the command
        def goals_of_5():
            return np.array([g.goal_rad for g in list(sim.goals) if g.dxl_id == 5])

        before = len(goals_of_5())
        for k in range(1, 61):
            clock.t = 0.01 * k
            out.command(FLAT)
        # The simulated bus parses on its own thread: on a busy machine it can still be a few packets behind.
        assert wait_for(lambda: len(goals_of_5()) >= before + 60)
        goals = goals_of_5()
        steps = np.abs(np.diff(goals))
        assert steps[1:41].max() <= 0.01 + 2e-3  # ramp: 1 rad/s at 100 Hz (plus one tick of rounding)
        assert goals[-1] == pytest.approx(math.pi, abs=2e-3)  # reached the flat hand
        assert out.safety.ramping is False
        # Tracking: the simulated servos follow the goals (first-order, 30 ms).
        assert wait_for(lambda: abs(sim.positions()[5] - math.pi) < 5e-3)
        moved = {str(i): 0.3 for i in range(16)}
        for k in range(61, 120):
            clock.t = 0.01 * k
            out.command(moved)
        assert wait_for(lambda: all(abs(q - (math.pi + min(0.3, UPPER[i] - math.pi))) < 2e-3 for i, q in sim.positions().items()))
        clock.t += 0.05  # the next frame is due a telemetry read, which the output's thread collects
        out.command(moved)
        assert wait_for(lambda: out.telemetry().time_ns >= out.last_command().time_ns)
        assert abs(out.telemetry().positions[5] - 0.3) < 5e-3 and abs(out.telemetry().currents[5]) < 0.05


def test_goals_outside_joint_limits_are_clamped_on_the_wire(sim):
    clock = FakeClock()
    with LeapHardwareOutput("leap_right", sim.port, clock=clock, ramp_velocity=100.0, max_velocity=100.0) as out:
        out.start()
        before = len(sim.goals)
        for k, value in enumerate([10.0, -10.0, math.nan, 1e9, -math.inf] * 4, start=1):
            clock.t = 0.02 * k
            out.command({str(i): value for i in range(16)})
        assert wait_for(lambda: len(sim.goals) >= before + 20 * 16)  # every goal parsed by the bus's thread
        wire = np.array([[g.dxl_id, g.goal_rad] for g in list(sim.goals)])
        tol = 1.0 / ct.TICKS_PER_RAD
        for i in range(16):
            g = wire[wire[:, 0] == i, 1]
            assert g.min() >= LOWER[i] - tol and g.max() <= UPPER[i] + tol
        assert np.isclose(wire[:, 1], UPPER[wire[:, 0].astype(int)], atol=tol).any()
        assert out.stats()["clamped_joints"] > 0


def test_watchdog_holds_then_torque_off_on_the_injected_clock(sim):
    clock = FakeClock()
    with LeapHardwareOutput("leap_right", sim.port, clock=clock) as out:
        out.start()
        clock.t = 0.01
        out.command(FLAT)
        writes = out.bus.counters.goal_writes
        clock.t = 0.15  # 140 ms silent: hold the last goal, torque stays on
        assert wait_for(lambda: out.stats()["watchdog"] == "hold")
        time.sleep(0.05)
        assert all(sim.torque().values()) and out.bus.counters.goal_writes == writes
        clock.t = 1.0  # 990 ms silent: still holding
        time.sleep(0.05)
        assert all(sim.torque().values())
        clock.t = 1.09  # 1.08 s after the last frame: torque off before 1.1 s
        assert wait_for(lambda: not any(sim.torque().values()))
        assert out.torque_off_time == pytest.approx(1.09)
        out.command(FLAT)  # a late frame does not bring torque back
        assert not any(sim.torque().values()) and out.stats()["ignored_after_torque_off"] == 1


def test_watchdog_torque_off_in_real_time(sim):
    with LeapHardwareOutput("leap_right", sim.port) as out:
        out.start()
        for _ in range(5):
            time.sleep(0.01)
            out.command(FLAT)
        silent_from = time.monotonic()
        assert wait_for(lambda: not any(sim.torque().values()), timeout_s=10.0)
        off_after = out.torque_off_time - silent_from
        # Exact timing is the injected-clock test; here the contract is 1 s plus a loaded machine's slack.
        assert 0.99 <= off_after <= 3.0


def test_missing_servo_is_a_one_line_error_naming_it():
    with SimulatedLeapBus(SimOptions(missing_ids=(5, 12))) as sim:
        out = LeapHardwareOutput("leap_right", sim.port)
        with pytest.raises(LeapBusError) as info:
            out.start()
        msg = str(info.value)
        assert "\n" not in msg and "servo ID 5, 12" in msg and sim.port in msg
        assert not any(sim.torque().values())


def test_wrong_port_is_a_one_line_error():
    with pytest.raises(LeapBusError, match=r"^/dev/fsglove-no-such-port: cannot open serial port"):
        LeapHardwareOutput("leap_right", "/dev/fsglove-no-such-port").start()


def test_corrupt_and_missing_status_packets_are_counted_not_fatal(sim):
    clock = FakeClock()
    with LeapHardwareOutput("leap_right", sim.port, clock=clock, telemetry_hz=1000.0, latency_timer_ms=1.0) as out:
        out.start()
        # Each fault phase lasts until the output has met its fault: how many telemetry reads fall
        # in a fixed number of frames depends on how busy the machine is.
        k = 0
        deadline = time.monotonic() + 20
        sim.set_faults(corrupt_every=37)
        while (k < 59 or out.stats()["status_corrupt"] == 0) and time.monotonic() < deadline:
            k += 1
            clock.t = 0.01 * k
            out.command(FLAT)
        sim.set_faults(drop_every=53)
        start = k
        while (k < start + 40 or out.stats()["status_missing"] == 0) and time.monotonic() < deadline:
            k += 1
            clock.t = 0.01 * k
            out.command(FLAT)
            # Frame-paced, so the output's thread gives up on a read with a lost packet (counted
            # missing) before the next goal would drop it.
            time.sleep(0.01)
        stats = out.stats()
        assert stats["status_corrupt"] > 0 and stats["status_missing"] > 0 and stats["reads_ok"] > 0
        assert stats["goal_writes"] == k + 1 and stats["error"] == ""  # every goal written, and the start's
        assert sim.stats.corrupted_sent > 0 and sim.stats.dropped_sent > 0


def test_unplugged_port_is_a_clear_error_after_a_torque_off_attempt(sim):
    out = LeapHardwareOutput("leap_right", sim.port)
    out.start()
    out.command(FLAT)
    sim.unplug()
    with pytest.raises(LeapBusError, match="serial port lost.*unplugged"):
        for _ in range(50):
            out.command(FLAT)
            time.sleep(0.005)
    assert out.torque_off_attempts >= 1 and out.error is not None
    out.close()  # idempotent and quiet on a dead port
    out.close()


def test_dry_run_never_enables_torque(sim):
    with LeapHardwareOutput("leap_right", sim.port, dry_run=True) as out:
        out.start()
        for _ in range(10):
            out.command(FLAT)
        assert out.stats()["torque"] == "dry-run" and out.bus.counters.goal_writes == 11
    assert all(state == 0 for _, _, state in sim.torque_log)


def test_telemetry_read_is_split_from_the_goal_write(sim):
    from fsglove_leap.bus import DynamixelBus

    bus = DynamixelBus(sim.port, range(16))
    bus.open()
    try:
        assert bus.request_present() and bus.read_pending  # the instruction went out; nothing was read
        assert wait_for(bus.replies_arrived)  # all 16 status packets wait in the host's buffer
        pos, _, cur = bus.collect_present()
        assert not bus.read_pending and bus.counters.reads_ok == 1
        assert np.allclose(ct.ticks_to_rad(pos), math.pi + 0.4, atol=2e-3) and np.all(cur == 0)
        # A packet sent while a read is pending drops it (counted): the port is not left busy.
        assert bus.request_present()
        bus.sync_write_goals(np.full(16, 2048))
        assert bus.counters.reads_dropped == 1 and not bus.read_pending
        assert wait_for(lambda: sim.stats.sync_writes >= 1)
        assert bus.sync_read_present() is not None and bus.counters.reads_ok == 2
    finally:
        bus.close()


def test_the_background_thread_collects_telemetry_and_torque_off_beats_a_pending_read(sim):
    with LeapHardwareOutput("leap_right", sim.port, telemetry_hz=1000.0) as out:
        out.start()
        before = out.bus.counters.reads_ok
        for _ in range(20):
            out.command(FLAT)  # every command requests a read (1 kHz), the next collects it if the thread has not
            time.sleep(0.01)
        assert wait_for(lambda: out.bus.counters.reads_ok >= before + 15)
        assert out.telemetry().time_ns > out.last_command().time_ns - 20_000_000
        assert out.bus.request_present()  # a read nobody will collect (the thread was not woken)
    # close right behind the request: the torque-off broadcast and the confirmed writes still go out.
    assert not any(sim.torque().values()) and out.bus.counters.reads_dropped >= 1
