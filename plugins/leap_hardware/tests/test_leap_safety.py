"""Safety layer: limits and slew over random and adversarial retargeter output; watchdog and ramp on an injected clock."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fsglove_leap.leap_facts import motor_limits
from fsglove_leap.safety import SafetyController, SafetyLimits, Watchdog, WatchState, clamp_target, safe_goal

LOWER, UPPER = motor_limits("leap_right")
LIMITS = SafetyLimits(LOWER, UPPER, max_velocity=6.0, ramp_velocity=1.0, max_dt=0.02)
EPS = 1e-9

_value = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(-10.0, 10.0),
    st.sampled_from([0.0, math.pi, -1e300, 1e300, math.nan, math.inf, -math.inf]),
)
_target = st.one_of(
    st.lists(_value, min_size=16, max_size=16).map(np.array),
    # Bang-bang: every joint at one extreme or the other, far outside the limits.
    st.lists(st.booleans(), min_size=16, max_size=16).map(lambda b: np.where(b, 50.0, -50.0)),
    st.floats(-20, 20).map(lambda v: np.full(16, v)),
)
_dt = st.one_of(st.floats(0.0, 0.05), st.sampled_from([0.0, 1e-6, 0.01, 0.5, 5.0]))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-10, 10), min_size=16, max_size=16), st.lists(st.tuples(_target, _dt), min_size=1, max_size=60))
def test_goals_stay_inside_limits_and_under_slew(measured, steps):
    """No goal outside the joint limits, none faster than the slew limit, whatever the retargeter emits."""
    safety = SafetyController(LIMITS, Watchdog(10.0, 20.0, clock=lambda: 0.0))
    t = 0.0
    goal = safety.start(np.array(measured), t)
    assert np.all(goal >= LOWER) and np.all(goal <= UPPER)
    for target, dt in steps:
        t += dt
        velocity = LIMITS.ramp_velocity if safety.ramping else LIMITS.max_velocity
        new = safety.command(target, t)
        assert new is not None and np.isfinite(new).all()
        assert np.all(new >= LOWER - EPS) and np.all(new <= UPPER + EPS)
        assert np.all(np.abs(new - goal) <= velocity * min(dt, LIMITS.max_dt) + EPS)
        goal = new


def test_clamp_counts_and_replaces_non_finite_with_previous():
    previous = np.full(16, math.pi)
    target = np.full(16, math.pi)
    target[0], target[1], target[2] = math.nan, 100.0, -math.inf
    out, n = clamp_target(target, previous, LOWER, UPPER)
    assert n == 3 and out[0] == math.pi and out[1] == UPPER[1] and out[2] == math.pi


def test_slew_reaches_target_at_the_limit_rate():
    start = np.full(16, math.pi)
    goal, _ = safe_goal(start, start + 1.0, 0.01, LIMITS, 6.0)
    np.testing.assert_allclose(goal - start, np.minimum(0.06, UPPER - start))


def test_startup_ramp_then_full_speed():
    safety = SafetyController(LIMITS, Watchdog(10.0, 20.0, clock=lambda: 0.0))
    safety.start(np.full(16, math.pi), 0.0)
    target = np.full(16, math.pi + 0.1)
    goals = [safety.command(target, 0.01 * k) for k in range(1, 12)]
    steps = np.diff([math.pi] + [g[0] for g in goals])
    np.testing.assert_allclose(steps[:10], 0.01, atol=1e-12)  # 1 rad/s for 0.1 rad
    assert not safety.ramping
    far = safety.command(np.full(16, math.pi + 0.5), 0.12)
    assert far[0] - goals[-1][0] == pytest.approx(0.06)  # 6 rad/s once the ramp is done


def test_watchdog_hold_then_torque_off_exactly_on_the_clock():
    now = [0.0]
    dog = Watchdog(0.1, 1.0, clock=lambda: now[0])
    assert dog.state() is WatchState.ACTIVE
    now[0] = 0.0999
    assert dog.state() is WatchState.ACTIVE
    now[0] = 0.1
    assert dog.state() is WatchState.HOLD
    assert dog.feed() is WatchState.ACTIVE
    now[0] = 1.0999
    assert dog.state() is WatchState.HOLD
    now[0] = 1.1
    assert dog.state() is WatchState.TORQUE_OFF
    assert dog.feed() is WatchState.TORQUE_OFF  # latched: a late frame does not re-enable torque
    dog.arm()
    assert dog.state() is WatchState.ACTIVE


def test_controller_ignores_commands_after_torque_off():
    now = [0.0]
    safety = SafetyController(LIMITS, Watchdog(0.1, 1.0, clock=lambda: now[0]))
    safety.start(np.full(16, math.pi), 0.0)
    assert safety.tick(0.5) is WatchState.HOLD
    assert safety.tick(1.0) is WatchState.TORQUE_OFF
    assert safety.command(np.full(16, math.pi), 1.01) is None
    assert safety.counters.ignored_after_torque_off == 1


def test_bad_limits_refused():
    with pytest.raises(ValueError, match="lower < upper"):
        SafetyLimits(UPPER, LOWER)
    with pytest.raises(ValueError, match="hold_after_s"):
        Watchdog(1.0, 0.5)
