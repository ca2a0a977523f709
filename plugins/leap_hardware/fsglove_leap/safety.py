"""The safety layer between the retargeter and the servos: limits, slew, ramp and watchdog.

Everything here works on motor angles (rad, ``(J,)`` arrays in servo order) and takes time
from an injected monotonic clock (seconds), so its behaviour is exact under test and does not
depend on how busy the machine is.

Guarantees, whatever the input (NaN, infinities, jumps, out-of-range values):
- every goal is inside ``[lower, upper]``;
- between two goals ``dt`` apart, no joint moves more than ``max_velocity · min(dt, max_dt)``
  (the startup ramp uses the lower ``ramp_velocity``);
- input silent for ``hold_after_s`` → the last goal is held; for ``torque_off_after_s`` →
  torque off, which stays off until the output is started again.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SafetyLimits:
    """Per-joint bounds, motor angles.

    Attributes:
        lower, upper: ``(J,)`` joint limits, rad.
        max_velocity: Slew limit of the goal, rad/s (scalar or ``(J,)``).
        ramp_velocity: Slew limit during the startup ramp, rad/s.
        max_dt: Longest interval a single step may use; a stalled loop does not earn a jump, s.
    """

    lower: np.ndarray
    upper: np.ndarray
    max_velocity: float | np.ndarray = 6.0
    ramp_velocity: float = 1.0
    max_dt: float = 0.02

    def __post_init__(self) -> None:
        lower, upper = np.asarray(self.lower, dtype=float), np.asarray(self.upper, dtype=float)
        if lower.shape != upper.shape or lower.ndim != 1 or not np.all(lower < upper) or not np.isfinite(lower).all() or not np.isfinite(upper).all():
            raise ValueError("SafetyLimits: lower and upper must be finite (J,) arrays with lower < upper")
        if np.any(np.asarray(self.max_velocity) <= 0) or self.ramp_velocity <= 0 or self.max_dt <= 0:
            raise ValueError("SafetyLimits: max_velocity, ramp_velocity and max_dt must be > 0")


def clamp_target(target: np.ndarray, previous: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, int]:
    """``target`` clipped into ``[lower, upper]``, non-finite entries replaced by ``previous``; and how many entries changed."""
    target = np.asarray(target, dtype=float)
    bad = ~np.isfinite(target)
    safe = np.where(bad, previous, target)
    clipped = np.clip(safe, lower, upper)
    return clipped, int(np.count_nonzero(bad | (clipped != safe)))


def slew_step(previous: np.ndarray, target: np.ndarray, max_step: float | np.ndarray) -> np.ndarray:
    """Move from ``previous`` toward ``target`` by at most ``max_step`` per joint (rad)."""
    return previous + np.clip(target - previous, -max_step, max_step)


def safe_goal(previous: np.ndarray, target: np.ndarray, dt: float, limits: SafetyLimits, velocity: float | np.ndarray) -> tuple[np.ndarray, int]:
    """The next goal: ``target`` clamped into the limits, then slewed from ``previous`` over ``dt`` s.

    ``previous`` must already be inside the limits (every goal this module makes is). Returns the
    goal and the number of joints the clamp changed.
    """
    clamped, n = clamp_target(target, previous, limits.lower, limits.upper)
    step = np.asarray(velocity, dtype=float) * min(max(dt, 0.0), limits.max_dt)
    return np.clip(slew_step(previous, clamped, step), limits.lower, limits.upper), n


class WatchState(enum.Enum):
    """What the watchdog allows."""

    ACTIVE = "active"
    HOLD = "hold"
    TORQUE_OFF = "torque_off"


class Watchdog:
    """Silence detector: ``HOLD`` after ``hold_after_s`` without ``feed``, ``TORQUE_OFF`` after ``torque_off_after_s``.

    ``TORQUE_OFF`` latches: feeding again does not re-arm it (``arm`` does).
    """

    def __init__(self, hold_after_s: float = 0.1, torque_off_after_s: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        if not 0 < hold_after_s < torque_off_after_s:
            raise ValueError(f"watchdog: need 0 < hold_after_s < torque_off_after_s, got {hold_after_s}, {torque_off_after_s}")
        self.hold_after_s = hold_after_s
        self.torque_off_after_s = torque_off_after_s
        self.clock = clock
        self.arm()

    def arm(self, now: float | None = None) -> None:
        """Start watching from ``now`` (as if fed then)."""
        self.last_feed = self.clock() if now is None else now
        self._off = False

    def feed(self, now: float | None = None) -> WatchState:
        """Input arrived; returns the state (``TORQUE_OFF`` stays latched)."""
        if not self._off:
            self.last_feed = self.clock() if now is None else now
        return self.state(now)

    def state(self, now: float | None = None) -> WatchState:
        """The state at ``now``."""
        if self._off:
            return WatchState.TORQUE_OFF
        silent = (self.clock() if now is None else now) - self.last_feed
        if silent >= self.torque_off_after_s:
            self._off = True
            return WatchState.TORQUE_OFF
        return WatchState.HOLD if silent >= self.hold_after_s else WatchState.ACTIVE


@dataclass
class SafetyCounters:
    """Interventions of the safety layer."""

    commands: int = 0
    clamped_joints: int = 0
    slewed_commands: int = 0
    held_ticks: int = 0
    ignored_after_torque_off: int = 0


class SafetyController:
    """Stateful wrapper: turns a stream of target vectors into safe goals.

    Call ``start(measured, now)`` once (the first goal is the measured pose clipped into the
    limits), then ``command(target, now)`` per frame (returns the goal to write, or ``None``
    once torque is off) and ``tick(now)`` from a timer (returns the watchdog state).
    """

    def __init__(self, limits: SafetyLimits, watchdog: Watchdog) -> None:
        self.limits = limits
        self.watchdog = watchdog
        self.counters = SafetyCounters()
        self.goal: np.ndarray | None = None
        self._last_t = 0.0
        self.ramping = True

    def start(self, measured: np.ndarray, now: float) -> np.ndarray:
        """Begin from the measured pose: returns the first goal (measured, clipped into the limits)."""
        measured = np.asarray(measured, dtype=float)
        start = np.where(np.isfinite(measured), measured, 0.5 * (self.limits.lower + self.limits.upper))
        self.goal = np.clip(start, self.limits.lower, self.limits.upper)
        self._last_t = now
        self.ramping = True
        self.watchdog.arm(now)
        return self.goal.copy()

    def command(self, target: np.ndarray, now: float) -> np.ndarray | None:
        """The goal for ``target`` at ``now``; ``None`` when the watchdog has turned torque off."""
        if self.goal is None:
            raise RuntimeError("SafetyController.command before start")
        if self.watchdog.feed(now) is WatchState.TORQUE_OFF:
            self.counters.ignored_after_torque_off += 1
            return None
        velocity = self.limits.ramp_velocity if self.ramping else self.limits.max_velocity
        goal, clamped = safe_goal(self.goal, target, now - self._last_t, self.limits, velocity)
        clipped_target, _ = clamp_target(target, self.goal, self.limits.lower, self.limits.upper)
        reached = bool(np.all(np.abs(goal - clipped_target) < 1e-9))
        if self.ramping and reached:
            self.ramping = False
        self.counters.commands += 1
        self.counters.clamped_joints += clamped
        self.counters.slewed_commands += int(not reached)
        self.goal = goal
        self._last_t = now
        return goal.copy()

    def tick(self, now: float) -> WatchState:
        """The watchdog's state at ``now`` (``HOLD``: keep the last goal; ``TORQUE_OFF``: switch torque off)."""
        state = self.watchdog.state(now)
        if state is WatchState.HOLD:
            self.counters.held_ticks += 1
        return state
