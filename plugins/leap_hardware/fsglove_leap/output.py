"""The ``leap`` robot output: retargeted LEAP joints → 16 Dynamixel servos, safely.

``start``: open the port, ping IDs 0–15 (a one-line error names the missing ones), torque off,
write Return Delay Time, current-based position mode, Current Limit, the joint limits as the
servos' own Min/Max Position Limit (a second, hardware-side clamp), Goal Current and the
position gains; read the pose, write it (clipped into the limits) as the first goal, torque on.
``command`` (per frame, in the caller's thread): model angles → motor angles (+π), the safety
layer (clamp, slew; the first commands ramp slowly from the measured pose), one Sync Write of
Goal Position; every ``1/telemetry_hz`` s the Sync Read instruction of current, velocity and
position goes out behind the goal, and the output's background thread collects the replies
once they have all arrived, so the goal path does not wait for status packets (a frame that
comes first parses them if they are all in, else its goal write drops that read, counted in
``reads_dropped``). The same thread is the watchdog: it holds the last goal when commands stop
for ``hold_after_s`` and switches torque off after ``torque_off_after_s``. ``close`` (also on
exceptions, Ctrl-C and SIGTERM through the caller's ``with`` block, and at interpreter exit)
switches torque off. ``dry_run`` does all of
it except switching torque on.
"""

from __future__ import annotations

import atexit
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np

from fsglove_sdk.plugin_api import API_VERSION, RobotCommand, RobotOutput, RobotTelemetry

from fsglove_leap import control_table as ct
from fsglove_leap import leap_facts
from fsglove_leap.bus import DynamixelBus, LeapBusError
from fsglove_leap.safety import SafetyController, SafetyLimits, Watchdog, WatchState

_OPTION_TYPES: dict[str, type] = {
    "baudrate": int, "current_limit_ma": int, "p_gain": int, "i_gain": int, "d_gain": int, "max_velocity": float,
    "ramp_velocity": float, "hold_after_s": float, "torque_off_after_s": float, "telemetry_hz": float,
    "watchdog_period_s": float, "latency_timer_ms": float, "dry_run": bool,
}  # fmt: skip

REPLY_POLL_S = 0.0005
"""How often the background thread looks whether a telemetry read's replies have all arrived, s."""

START_READ_ATTEMPTS = 5
"""Tries of the present-pose read that the startup ramp begins from."""


class LeapHardwareOutput(RobotOutput):
    """Drives a LEAP hand (16 XC330 servos on one U2D2) from retargeted joint positions.

    Args:
        robot: ``"leap_right"`` or ``"leap_left"`` (sets the joint limits).
        port: Serial device of the U2D2 (or a simulated bus's pty).
        baudrate: Bus rate (LEAP default 4 Mbaud).
        current_limit_ma, p_gain, i_gain, d_gain: Servo settings (``ServoSettings``).
        max_velocity: Slew limit of every goal, rad/s.
        ramp_velocity: Slew limit from the measured pose to the first commands, rad/s.
        hold_after_s: Silence before the last goal is held, s.
        torque_off_after_s: Silence before torque goes off, s.
        telemetry_hz: Rate of the present current/velocity/position sync read.
        watchdog_period_s: How often the watchdog thread looks, s.
        latency_timer_ms: The USB adapter's latency timer (sets status-packet timeouts), ms.
        dry_run: Do everything but switch torque on.
        clock: Monotonic seconds for the safety layer (injectable for tests).
    """

    name = "leap"
    description = "LEAP hand on Dynamixel Protocol 2.0 (dynamixel-sdk) with limits, slew, current limit and watchdog"
    api_version = API_VERSION
    robots: ClassVar[tuple[str, ...]] = tuple(leap_facts.ROBOTS)

    def __init__(self, robot: str = "leap_right", port: str = "/dev/ttyUSB0", *, baudrate: int = 4_000_000,
                 current_limit_ma: int = 350, p_gain: int = 600, i_gain: int = 0, d_gain: int = 200,
                 max_velocity: float = 6.0, ramp_velocity: float = 1.0, hold_after_s: float = 0.1,
                 torque_off_after_s: float = 1.0, telemetry_hz: float = 50.0, watchdog_period_s: float = 0.01,
                 latency_timer_ms: float = 16.0, dry_run: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        self.robot = robot
        self.settings = leap_facts.ServoSettings(current_limit_ma, p_gain, i_gain, d_gain)
        lower, upper = leap_facts.motor_limits(robot)
        self.limits = SafetyLimits(lower, upper, max_velocity, ramp_velocity)
        self.safety = SafetyController(self.limits, Watchdog(hold_after_s, torque_off_after_s, clock))
        self.joint_names = leap_facts.JOINT_NAMES
        self.bus = DynamixelBus(port, leap_facts.SERVO_IDS, baudrate, latency_timer_ms)
        self.dry_run = dry_run
        self.clock = clock
        if telemetry_hz <= 0 or watchdog_period_s <= 0:
            raise ValueError("telemetry_hz and watchdog_period_s must be > 0")
        self.telemetry_period_s = 1.0 / telemetry_hz
        self.watchdog_period_s = watchdog_period_s
        self.torque_on = False
        self.torque_off_time: float | None = None
        """Clock time the watchdog or ``close`` switched torque off."""
        self.torque_off_attempts = 0
        self.error: LeapBusError | None = None
        """The bus error that stopped the output, if any."""
        self._lock = threading.Lock()
        self._telemetry: RobotTelemetry | None = None
        self._last_command: RobotCommand | None = None
        self._next_read = 0.0
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._started = False

    @classmethod
    def open(cls, robot: str, port: str, options: Mapping[str, Any] | None = None) -> "LeapHardwareOutput":
        """The output for ``robot`` on ``port``; ``options`` are the constructor's keyword arguments."""
        kwargs = {}
        for key, value in dict(options or {}).items():
            if key not in _OPTION_TYPES:
                raise ValueError(f"leap output: unknown option {key!r}; expected one of {', '.join(sorted(_OPTION_TYPES))}")
            kwargs[key] = _OPTION_TYPES[key](value)
        return cls(robot, port, **kwargs)

    @classmethod
    def simulator(cls, robot: str, options: Mapping[str, Any] | None = None) -> Any:
        """A ``SimulatedLeapBus`` on a fresh pty (``options``: ``SimOptions`` fields)."""
        from fsglove_leap.sim_bus import SimOptions, SimulatedLeapBus

        leap_facts.robot_side(robot)
        return SimulatedLeapBus(SimOptions(**dict(options or {})))

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> None:
        """Connect, check and configure the servos, torque on at the measured pose, start the watchdog."""
        if self._started:
            raise RuntimeError("LeapHardwareOutput.start called twice")
        self._started = True
        atexit.register(self.close)
        try:
            self.bus.open()
            self.bus.ping_all()
            s = self.settings
            self.bus.write(ct.TORQUE_ENABLE, 0)
            self.bus.write(ct.RETURN_DELAY_TIME, s.return_delay)
            self.bus.write(ct.OPERATING_MODE, ct.OPERATING_MODE_CURRENT_POSITION)
            self.bus.write(ct.CURRENT_LIMIT, s.current_limit_ma)
            self.bus.write(ct.MIN_POSITION_LIMIT, ct.rad_to_ticks(self.limits.lower))
            self.bus.write(ct.MAX_POSITION_LIMIT, ct.rad_to_ticks(self.limits.upper))
            self.bus.write(ct.GOAL_CURRENT, s.current_limit_ma)
            self.bus.write(ct.POSITION_P_GAIN, s.p_gain)
            self.bus.write(ct.POSITION_I_GAIN, s.i_gain)
            self.bus.write(ct.POSITION_D_GAIN, s.d_gain)
            # A late status packet (a busy host) costs a try, like the register writes above.
            for _ in range(START_READ_ATTEMPTS):
                if (measured := self._read_present()) is not None:
                    break
            if measured is None:
                raise LeapBusError(f"{self.bus.port_name}: could not read the servos' present position "
                                   f"({self.bus.counters.rx_corrupt} corrupt, {self.bus.counters.rx_timeout} missing status packets)")  # fmt: skip
            goal = self.safety.start(measured, self.clock())
            self.bus.sync_write_goals(ct.rad_to_ticks(goal))
            if not self.dry_run:
                self.bus.write(ct.TORQUE_ENABLE, 1)
                self.torque_on = True
        except BaseException:
            self.close()
            raise
        self._thread = threading.Thread(target=self._watch, name="fsglove-leap-watchdog", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Torque off (broadcast, then confirmed per servo), stop the watchdog, close the port. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        with self._lock:
            self._torque_off()
            self.bus.close()
        atexit.unregister(self.close)

    # -- per frame -------------------------------------------------------------------------

    def command(self, joints: Mapping[str, float], time_ns: int = 0) -> None:
        """Model joint angles (rad, name → value, as a ``Retargeter`` returns) → one goal packet.

        Missing or non-finite joints hold their last goal. Raises the ``LeapBusError`` that
        stopped the output (after trying to switch torque off).
        """
        target = np.fromiter((joints.get(n, math.nan) for n in self.joint_names), dtype=float, count=len(self.joint_names))
        self.command_motor(target + leap_facts.HARDWARE_OFFSET_RAD)

    def command_motor(self, motor_rad: np.ndarray) -> None:
        """Like ``command`` with a ``(16,)`` vector of motor angles (rad, by servo ID; model + π)."""
        if self.error is not None:
            raise self.error
        if self._closed or not self._started:
            raise RuntimeError("LeapHardwareOutput.command needs start() first and no close()")
        with self._lock:
            try:
                # Replies the background thread has not taken yet (normally it has): parsed if they
                # are all in, else dropped by the goal's write (counted): the goal never waits for them.
                if self.bus.read_pending and self.bus.replies_arrived():
                    self._collect()
                goal = self.safety.command(motor_rad, self.clock())
                if goal is None:
                    return
                self.bus.sync_write_goals(ct.rad_to_ticks(goal))
                self._last_command = RobotCommand(time.monotonic_ns(), self.joint_names, goal - leap_facts.HARDWARE_OFFSET_RAD)
                # The telemetry read goes out behind the goal; the background thread collects it.
                now = self.clock()
                if now >= self._next_read and self.bus.request_present():
                    # On the rate's own grid: frames a little early or late still give telemetry_hz.
                    self._next_read = max(self._next_read + self.telemetry_period_s, now)
                    self._wake.set()
            except LeapBusError as exc:
                self._fail(exc)
                raise

    # -- telemetry and watchdog ------------------------------------------------------------

    def _collect(self) -> np.ndarray | None:
        present = self.bus.collect_present()
        if present is None:
            return None
        pos, vel, cur = present
        motor = ct.ticks_to_rad(pos)
        # Stamped when the instruction went out: the servos sample then, however late the host collects.
        self._telemetry = RobotTelemetry(self.bus.requested_ns, self.joint_names, motor - leap_facts.HARDWARE_OFFSET_RAD,
                                         cur * ct.CURRENT_UNIT_A, vel * ct.VELOCITY_UNIT_RAD_S)  # fmt: skip
        return motor

    def _read_present(self) -> np.ndarray | None:
        """A blocking telemetry read (start, and while the watchdog holds or has switched torque off)."""
        if self.bus.read_pending:
            self._collect()
        self._next_read = self.clock() + self.telemetry_period_s
        return self._collect() if self.bus.request_present() else None

    def _torque_off(self) -> None:
        if not self.bus.is_open:
            return
        self.torque_off_attempts += 1
        # The time is taken before the packet goes out: whoever sees the servos go limp sees it set.
        if self.torque_on:
            self.torque_off_time = self.clock()
        try:
            self.bus.broadcast_torque_off()
            self.torque_on = False
            self.bus.write(ct.TORQUE_ENABLE, 0)
        except LeapBusError as exc:
            if self.error is None:
                self.error = exc

    def _fail(self, exc: LeapBusError) -> None:
        self.error = exc
        self._torque_off()

    def _watch(self) -> None:
        # Wakes every watchdog period, and after each telemetry request to collect its replies:
        # it sleeps their wire time, then looks every REPLY_POLL_S whether all have arrived (the
        # USB adapter may hold the tail for its latency timer), up to the SDK's own timeout.
        give_up_s = self.bus.reply_time_s + 2.0 * self.bus.latency_timer_ms / 1e3 + 2e-3
        while True:
            requested = self._wake.wait(self.watchdog_period_s)
            if self._stop.is_set():
                return
            if requested:
                self._wake.clear()
                t0 = time.monotonic()
                time.sleep(self.bus.reply_time_s)
                try:
                    while self.bus.read_pending and not self.bus.replies_arrived() and time.monotonic() - t0 < give_up_s:
                        time.sleep(REPLY_POLL_S)
                except LeapBusError:
                    pass  # the collect below meets the lost port under the lock and fails the output
                with self._lock:
                    if self._closed or self.error is not None:
                        return
                    try:
                        if self.bus.read_pending:
                            self._collect()
                    except LeapBusError as exc:
                        self._fail(exc)
                        return
            state = self.safety.tick(self.clock())
            if state is WatchState.ACTIVE:
                continue
            with self._lock:
                if self._closed or self.error is not None:
                    return
                try:
                    if state is WatchState.TORQUE_OFF and self.torque_on:
                        self._torque_off()
                    if self.clock() >= self._next_read:
                        self._read_present()
                except LeapBusError as exc:
                    self._fail(exc)
                    return

    def telemetry(self) -> RobotTelemetry | None:
        """The latest present position (model frame, rad), velocity (rad/s) and current (A) of every servo."""
        return self._telemetry

    def last_command(self) -> RobotCommand | None:
        """The latest goal written by ``command`` (model frame, rad, after clamp and slew), with its write time."""
        return self._last_command

    def stats(self) -> dict[str, Any]:
        """Bus counters, safety interventions, watchdog state and torque."""
        c, s = self.bus.counters, self.safety.counters
        return {
            "watchdog": self.safety.watchdog.state(self.clock()).value if self._started else "idle",
            "torque": "on" if self.torque_on else ("dry-run" if self.dry_run else "off"),
            "goal_writes": c.goal_writes, "reads_ok": c.reads_ok, "status_corrupt": c.rx_corrupt,
            "status_missing": c.rx_timeout, "status_other": c.rx_other, "reads_dropped": c.reads_dropped, "servo_errors": c.servo_errors,
            "clamped_joints": s.clamped_joints, "slewed_commands": s.slewed_commands,
            "ignored_after_torque_off": s.ignored_after_torque_off,
            "error": str(self.error) if self.error else "",
        }  # fmt: skip

    def goal(self) -> np.ndarray | None:
        """The latest goal, model frame (rad, ``(16,)`` by servo ID), or ``None`` before ``start``."""
        g = self.safety.goal
        return None if g is None else g - leap_facts.HARDWARE_OFFSET_RAD
