"""Ground-truth hand motion: anatomical joint angles, wrist orientation and position over time.

Every segment is a minimum-jerk move (``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵``) or a hold, so
angles, angle rates and the wrist's linear acceleration are analytic and continuous
in position and velocity across segments. Segment kinds:

- ``smooth``: all joints and the wrist move to a random target within the joint limits;
- ``grasp``: the fingers close together to a fist, then open again;
- ``flick``: one finger flexes and extends fast, peak joint rate ``flick_peak_deg_s``;
- ``hold``: everything still.

The wrist (joint 0) angles are its model-frame Z-Y-X angles (see
``fsglove_sdk.hand.anatomy``); zero is palm down in the model world (+y up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.anatomy import BEND, JOINT_LIMITS, anatomical_to_pose, link_rotations, nominal_joint_frames
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, NUM_JOINTS

SEGMENT_KINDS = ("hold", "smooth", "grasp", "flick")
"""Labels of ``Motion.segment``: index into this tuple."""

HOLD, SMOOTH, GRASP, FLICK = range(4)

MIN_JERK_PEAK = 1.875
"""Peak of ``ds/dτ`` for the minimum-jerk profile: peak rate = 1.875 · Δ / T."""

WRIST_RANGE = np.deg2rad(60.0)
"""Half-range of each wrist Z-Y-X angle around palm down, rad."""

_FINGER_LIMITS = JOINT_LIMITS.copy()
_FINGER_LIMITS[0] = [[-WRIST_RANGE, WRIST_RANGE]] * 3


@dataclass(frozen=True)
class MotionSpec:
    """What to generate.

    Attributes:
        duration_s: Length of the motion, s.
        rate_hz: Sample rate, Hz.
        mix: Relative weight of each segment kind (``SEGMENT_KINDS`` names).
        smooth_rate_deg_s: Peak joint-angle rate of smooth and grasp segments, deg/s.
        flick_peak_deg_s: Peak joint-angle rate of a flick, deg/s.
        hold_s: (min, max) duration of a hold, s.
        wrist_travel_m: Half-size of the box the wrist position wanders in, m.
    """

    duration_s: float = 10.0
    rate_hz: float = 100.0
    mix: dict[str, float] = field(default_factory=lambda: {"smooth": 0.45, "grasp": 0.2, "flick": 0.15, "hold": 0.2})
    smooth_rate_deg_s: float = 250.0
    flick_peak_deg_s: float = 600.0
    hold_s: tuple[float, float] = (0.3, 1.2)
    wrist_travel_m: float = 0.05

    def __post_init__(self) -> None:
        unknown = set(self.mix) - set(SEGMENT_KINDS)
        if unknown:
            raise ValueError(f"MotionSpec.mix: unknown segment kinds {sorted(unknown)}; use {list(SEGMENT_KINDS)}")
        if not self.mix or sum(self.mix.values()) <= 0 or min(self.mix.values()) < 0:
            raise ValueError(f"MotionSpec.mix: weights must be >= 0 with a positive sum, got {self.mix}")
        if self.duration_s <= 0 or self.rate_hz <= 0:
            raise ValueError(f"MotionSpec: duration_s and rate_hz must be > 0, got {self.duration_s}, {self.rate_hz}")


@dataclass(frozen=True)
class Motion:
    """A sampled ground-truth motion of one hand (T samples).

    Attributes:
        times_ns: ``(T,)`` int64 sample times from the motion's start, ns.
        angles: ``(T, 16, 3)`` anatomical (twist, spread, bend), rad; joint 0 = wrist Z-Y-X angles.
        angle_rates: ``(T, 16, 3)`` time derivative of ``angles``, rad/s.
        pose: ``(T, 16, 3)`` MANO axis-angle pose (joint 0 = global orientation in the model world).
        wrist_position: ``(T, 3)`` wrist position in the model world, m.
        wrist_acceleration: ``(T, 3)`` its second derivative, m/s².
        segment: ``(T,)`` int8 index into ``SEGMENT_KINDS``.
        hand: Which hand.
    """

    times_ns: np.ndarray
    angles: np.ndarray
    angle_rates: np.ndarray
    pose: np.ndarray
    wrist_position: np.ndarray
    wrist_acceleration: np.ndarray
    segment: np.ndarray
    hand: HandSide = HandSide.RIGHT

    def __len__(self) -> int:
        return len(self.times_ns)

    def link_rotations(self) -> np.ndarray:
        """``(T, 16, 3, 3)`` ground-truth ``model_R_link`` of every link."""
        return link_rotations(self.pose)

    def slice(self, start: int, stop: int) -> "Motion":
        """Samples ``start:stop`` (times unchanged)."""
        s = np.s_[start:stop]
        return Motion(
            self.times_ns[s], self.angles[s], self.angle_rates[s], self.pose[s],
            self.wrist_position[s], self.wrist_acceleration[s], self.segment[s], self.hand,
        )  # fmt: skip


@dataclass(frozen=True)
class _Piece:
    """Samples of one segment before the pose is computed."""

    angles: np.ndarray
    rates: np.ndarray
    position: np.ndarray
    acceleration: np.ndarray
    kind: int


def _min_jerk(start: np.ndarray, target: np.ndarray, n: int, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Value, rate and second derivative of a min-jerk move over ``n`` samples ending at ``target``."""
    duration = n / rate_hz
    tau = (np.arange(1, n + 1) / n).reshape((n,) + (1,) * np.ndim(start))
    delta = np.asarray(target, dtype=float) - np.asarray(start, dtype=float)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration**2
    return start + delta * s, delta * ds, delta * dds


def _samples_for(delta_max: float, peak_rate: float, rate_hz: float, min_s: float = 0.0) -> int:
    """Samples a min-jerk move of ``delta_max`` needs to keep its peak rate under ``peak_rate``."""
    need_s = max(MIN_JERK_PEAK * delta_max / peak_rate, min_s)
    return max(2, math.ceil(need_s * rate_hz))


def move_to(
    start_angles: np.ndarray,
    target_angles: np.ndarray,
    rate_hz: float,
    peak_rate_deg_s: float,
    start_position: np.ndarray | None = None,
    target_position: np.ndarray | None = None,
    min_duration_s: float = 0.0,
    kind: int = SMOOTH,
) -> _Piece:
    """Min-jerk move of all angles (``(16, 3)`` rad) and the wrist position (``(3,)`` m).

    The duration is the shortest that keeps every joint's peak rate at or under
    ``peak_rate_deg_s`` (and at least ``min_duration_s``).
    """
    start_position = np.zeros(3) if start_position is None else np.asarray(start_position, dtype=float)
    target_position = start_position if target_position is None else np.asarray(target_position, dtype=float)
    delta_max = float(np.max(np.abs(np.asarray(target_angles) - start_angles)))
    n = _samples_for(delta_max, np.deg2rad(peak_rate_deg_s), rate_hz, min_duration_s)
    angles, rates, _ = _min_jerk(start_angles, target_angles, n, rate_hz)
    position, _, acceleration = _min_jerk(start_position, target_position, n, rate_hz)
    return _Piece(angles, rates, position, acceleration, kind)


def hold(angles: np.ndarray, n: int, position: np.ndarray | None = None) -> _Piece:
    """``n`` still samples at ``angles`` ``(16, 3)`` and wrist ``position`` ``(3,)``."""
    position = np.zeros(3) if position is None else np.asarray(position, dtype=float)
    return _Piece(
        np.repeat(np.asarray(angles, dtype=float)[None], n, 0), np.zeros((n, NUM_JOINTS, 3)),
        np.repeat(position[None], n, 0), np.zeros((n, 3)), HOLD,
    )  # fmt: skip


def _random_target(rng: np.random.Generator, margin: float = 0.1) -> np.ndarray:
    lo, hi = _FINGER_LIMITS[..., 0], _FINGER_LIMITS[..., 1]
    span = hi - lo
    return rng.uniform(lo + margin * span, hi - margin * span)


def _finger_bend_target(current: np.ndarray, joints: tuple[int, ...], fraction: np.ndarray) -> np.ndarray:
    """``current`` with the bend of ``joints`` set to ``fraction`` of their bend range."""
    out = current.copy()
    lo, hi = JOINT_LIMITS[list(joints), BEND, 0], JOINT_LIMITS[list(joints), BEND, 1]
    out[list(joints), BEND] = np.maximum(lo, 0.0) + fraction * (hi - np.maximum(lo, 0.0))
    return out


def _segment(kind: str, rng: np.random.Generator, spec: MotionSpec, angles: np.ndarray, position: np.ndarray) -> list[_Piece]:
    rate = spec.rate_hz
    if kind == "hold":
        return [hold(angles, max(1, round(rng.uniform(*spec.hold_s) * rate)), position)]
    if kind == "smooth":
        target_pos = rng.uniform(-spec.wrist_travel_m, spec.wrist_travel_m, 3)
        return [move_to(angles, _random_target(rng), rate, spec.smooth_rate_deg_s, position, target_pos, 0.6)]
    if kind == "grasp":
        fingers = [j for chain in FINGER_JOINTS.values() for j in chain]
        closed = _finger_bend_target(angles, tuple(fingers), rng.uniform(0.7, 0.95, len(fingers)))
        opened = _finger_bend_target(closed, tuple(fingers), rng.uniform(0.0, 0.15, len(fingers)))
        first = move_to(angles, closed, rate, spec.smooth_rate_deg_s, position, None, 0.4, GRASP)
        return [first, move_to(closed, opened, rate, spec.smooth_rate_deg_s, position, None, 0.4, GRASP)]
    finger = FINGERS[rng.integers(len(FINGERS))]
    chain = FINGER_JOINTS[finger]
    flexed = _finger_bend_target(angles, chain, rng.uniform(0.7, 1.0, 3))
    extended = _finger_bend_target(flexed, chain, rng.uniform(0.0, 0.15, 3))
    first = move_to(angles, flexed, rate, spec.flick_peak_deg_s, position, None, 0.0, FLICK)
    return [first, move_to(flexed, extended, rate, spec.flick_peak_deg_s, position, None, 0.0, FLICK)]


def concatenate(pieces: list[_Piece], rate_hz: float, hand: HandSide | str = HandSide.RIGHT,
                frames: np.ndarray | None = None, t0_ns: int = 0) -> Motion:  # fmt: skip
    """One ``Motion`` from consecutive pieces (``move_to``/``hold``), sampled at ``rate_hz`` from ``t0_ns``."""
    hand = HandSide.parse(hand)
    frames = nominal_joint_frames() if frames is None else np.asarray(frames, dtype=float)
    angles = np.concatenate([p.angles for p in pieces])
    n = len(angles)
    times = t0_ns + np.round(np.arange(n) * (1e9 / rate_hz)).astype(np.int64)
    return Motion(
        times_ns=times,
        angles=angles,
        angle_rates=np.concatenate([p.rates for p in pieces]),
        pose=anatomical_to_pose(angles, frames, hand),
        wrist_position=np.concatenate([p.position for p in pieces]),
        wrist_acceleration=np.concatenate([p.acceleration for p in pieces]),
        segment=np.concatenate([np.full(len(p.angles), p.kind, dtype=np.int8) for p in pieces]),
        hand=hand,
    )


def generate_motion(
    spec: MotionSpec,
    rng: np.random.Generator,
    hand: HandSide | str = HandSide.RIGHT,
    frames: np.ndarray | None = None,
    start_angles: np.ndarray | None = None,
    start_position: np.ndarray | None = None,
    t0_ns: int = 0,
) -> Motion:
    """Random motion of ``spec.duration_s`` made of the segment kinds in ``spec.mix``.

    Args:
        spec: Duration, rate, segment mix and rate bounds.
        rng: Random source; the same seed gives the same motion.
        hand: Which hand (the pose is mirrored for the left).
        frames: ``(16, 3, 3)`` anatomical joint frames; ``nominal_joint_frames()`` if ``None``.
        start_angles: ``(16, 3)`` angles to continue from (a flat, palm-down hand if ``None``).
        start_position: ``(3,)`` wrist position to continue from, m.
        t0_ns: Time of the first sample, ns.

    Returns:
        Exactly ``round(duration_s * rate_hz)`` samples; the first sample is one
        step after ``start_angles``.
    """
    n_total = max(1, round(spec.duration_s * spec.rate_hz))
    kinds = list(spec.mix)
    weights = np.array([spec.mix[k] for k in kinds], dtype=float)
    weights /= weights.sum()
    angles = np.zeros((NUM_JOINTS, 3)) if start_angles is None else np.asarray(start_angles, dtype=float)
    position = np.zeros(3) if start_position is None else np.asarray(start_position, dtype=float)
    pieces: list[_Piece] = []
    count = 0
    while count < n_total:
        for piece in _segment(kinds[rng.choice(len(kinds), p=weights)], rng, spec, angles, position):
            pieces.append(piece)
            count += len(piece.angles)
            angles, position = piece.angles[-1], piece.position[-1]
    return concatenate(pieces, spec.rate_hz, hand, frames, t0_ns).slice(0, n_total)


def static_pose(angles: np.ndarray, duration_s: float, rate_hz: float, hand: HandSide | str = HandSide.RIGHT,
                frames: np.ndarray | None = None, position: np.ndarray | None = None, t0_ns: int = 0) -> Motion:  # fmt: skip
    """A pose ``angles`` ``(16, 3)`` held still for ``duration_s`` (e.g. a calibration reference pose)."""
    n = max(1, round(duration_s * rate_hz))
    return concatenate([hold(angles, n, position)], rate_hz, hand, frames, t0_ns)


def join(motions: list[Motion], rate_hz: float) -> Motion:
    """Motions back to back, retimed to one continuous clock at ``rate_hz`` from the first one's start.

    Nothing is blended: put a ``move_to`` piece between poses that differ.
    """
    if not motions:
        raise ValueError("join: no motions given")
    t0 = int(motions[0].times_ns[0])
    n = sum(len(m) for m in motions)
    cat = {name: np.concatenate([getattr(m, name) for m in motions]) for name in
           ("angles", "angle_rates", "pose", "wrist_position", "wrist_acceleration", "segment")}  # fmt: skip
    return Motion(times_ns=t0 + np.round(np.arange(n) * (1e9 / rate_hz)).astype(np.int64), hand=motions[0].hand, **cat)
