import numpy as np
import pytest

from fsglove_sdk.hand.anatomy import JOINT_LIMITS, link_rotations, nominal_joint_frames, pose_to_anatomical
from fsglove_sdk.sim.motion import (
    FLICK,
    HOLD,
    SEGMENT_KINDS,
    WRIST_RANGE,
    MotionSpec,
    generate_motion,
    hold,
    join,
    move_to,
    concatenate,
    static_pose,
)

RATE = 100.0


@pytest.fixture(scope="module")
def motion():
    return generate_motion(MotionSpec(duration_s=40.0, rate_hz=RATE), np.random.default_rng(7))


def test_length_and_times(motion):
    assert len(motion) == 4000
    np.testing.assert_array_equal(np.diff(motion.times_ns), 10_000_000)
    assert motion.angles.shape == (4000, 16, 3) and motion.pose.shape == (4000, 16, 3)
    assert motion.wrist_position.shape == (4000, 3)


def test_every_segment_kind_appears(motion):
    counts = np.bincount(motion.segment, minlength=len(SEGMENT_KINDS))
    assert np.all(counts > 0), dict(zip(SEGMENT_KINDS, counts))


def test_angles_within_limits(motion):
    lo, hi = JOINT_LIMITS[1:, :, 0], JOINT_LIMITS[1:, :, 1]
    fingers = motion.angles[:, 1:]
    assert np.all(fingers >= lo - 1e-12) and np.all(fingers <= hi + 1e-12)
    assert np.all(np.abs(motion.angles[:, 0]) <= WRIST_RANGE + 1e-12)
    assert np.all(np.abs(motion.wrist_position) <= 0.05 + 1e-12)


def test_pose_matches_angles(motion):
    back = pose_to_anatomical(motion.pose, nominal_joint_frames(), "right")
    np.testing.assert_allclose(back[:, 1:], motion.angles[:, 1:], atol=1e-9)


def test_rates_bounded_and_consistent(motion):
    fd = np.diff(motion.angles, axis=0) * RATE
    assert np.rad2deg(np.abs(fd)).max() <= 610.0
    assert np.rad2deg(np.abs(motion.angle_rates)).max() <= 600.0 + 1e-6
    # Analytic rates agree with finite differences (midpoint rule, 1 deg/s at these speeds).
    mid = 0.5 * (motion.angle_rates[1:] + motion.angle_rates[:-1])
    assert np.rad2deg(np.abs(mid - fd)).max() < 25.0
    assert np.rad2deg(np.abs(mid - fd)).mean() < 0.5


def test_flicks_reach_600_deg_s(motion):
    rates = np.rad2deg(np.abs(motion.angle_rates[motion.segment == FLICK]))
    assert 550.0 <= rates.max() <= 600.0 + 1e-6
    other = np.rad2deg(np.abs(motion.angle_rates[motion.segment != FLICK]))
    assert other.max() <= 250.0 + 1e-6


def test_holds_are_still(motion):
    held = motion.segment == HOLD
    assert np.all(motion.angle_rates[held] == 0.0)
    starts = np.flatnonzero(np.diff(held.astype(int)) == 1) + 1
    for s in starts:
        e = s
        while e + 1 < len(held) and held[e + 1]:
            e += 1
        np.testing.assert_array_equal(motion.angles[s : e + 1], np.broadcast_to(motion.angles[s], motion.angles[s : e + 1].shape))


def test_continuous_across_segments(motion):
    # No jumps: one 10 ms step never moves a joint more than 600 deg/s allows.
    assert np.rad2deg(np.abs(np.diff(motion.angles, axis=0))).max() <= 6.1


def test_deterministic_for_seed():
    spec = MotionSpec(duration_s=5.0)
    a = generate_motion(spec, np.random.default_rng(3))
    b = generate_motion(spec, np.random.default_rng(3))
    c = generate_motion(spec, np.random.default_rng(4))
    np.testing.assert_array_equal(a.angles, b.angles)
    assert not np.allclose(a.angles, c.angles)


def test_left_hand_is_mirror():
    spec = MotionSpec(duration_s=2.0)
    r = generate_motion(spec, np.random.default_rng(5), "right")
    l = generate_motion(spec, np.random.default_rng(5), "left")
    np.testing.assert_array_equal(r.angles, l.angles)
    M = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(link_rotations(l.pose), M @ link_rotations(r.pose) @ M, atol=1e-12)


def test_static_pose_and_join():
    target = np.zeros((16, 3))
    target[2, 2] = np.deg2rad(40.0)
    rest = static_pose(np.zeros((16, 3)), 1.0, RATE)
    moving = concatenate([move_to(np.zeros((16, 3)), target, RATE, 200.0, min_duration_s=0.5), hold(target, 50)], RATE)
    both = join([rest, moving], RATE)
    assert len(both) == 100 + len(moving)
    np.testing.assert_array_equal(np.diff(both.times_ns), 10_000_000)
    np.testing.assert_array_equal(both.angles[:100], 0.0)
    np.testing.assert_allclose(both.angles[-1], target)
    assert np.rad2deg(np.abs(both.angle_rates)).max() <= 200.0


def test_continues_from_start_state():
    start = np.zeros((16, 3))
    start[5, 2] = 1.0
    m = generate_motion(MotionSpec(duration_s=1.0), np.random.default_rng(0), start_angles=start)
    assert np.abs(m.angles[0] - start).max() <= np.deg2rad(6.1)


def test_bad_spec_is_named():
    with pytest.raises(ValueError, match="unknown segment kinds"):
        MotionSpec(mix={"dance": 1.0})
