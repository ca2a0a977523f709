"""A simulated user performing the calibration sequence, with realistic imprecision.

The user holds the three reference poses (the wrist's rotations drawn around
the nominal 90°, the fingers off the flat pose by σ per axis), performs the
functional motion (fist open/close, each finger wiggled) and the four pinches
(ground-truth pads touching for the subject's shape). The result is one
ground-truth ``Motion`` plus where each step happens in it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.anatomy import BEND, JOINT_LIMITS, model_joint_frames, pose_to_anatomical
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, NUM_JOINTS, HandModelData
from fsglove_sdk.sim.motion import Motion, concatenate, hold, move_to

PINCH_FINGERS = ("index", "middle", "ring", "little")


@dataclass(frozen=True)
class UserSpec:
    """How precisely the simulated user performs.

    Attributes:
        finger_sigma_deg: σ per axis of every finger joint around the flat pose in the reference holds.
        wrist_angle_deg: (mean, sd) of the x- and y-rotation angles.
        wrist_axis_sd_deg: How far the user's rotation axes wander from the model axes.
        rest_tilt_sd_deg: Tilt of the "flat" rest hand.
        hold_s: Length of each reference hold, s.
        pinch_hold_s: Length of each pinch hold, s.
        move_rate_deg_s: Peak joint rate of the transitions.
        posture_shared_fraction: Fraction of the finger imprecision's variance the three holds share
            (the user's own habitual posture); 0: independent per hold.
        air_flexion_deg: Mean extra bend of the finger joints in the two holds in the air (relaxed,
            unsupported fingers), per joint exponential around this mean, deg.
        posture_seed: Seed of the shared posture and the air flexion (their own stream, so the
            other draws do not change when they are switched on).
    """

    finger_sigma_deg: float = 2.0
    wrist_angle_deg: tuple[float, float] = (90.0, 15.0)
    wrist_axis_sd_deg: float = 3.0
    rest_tilt_sd_deg: float = 2.0
    hold_s: float = 1.6
    pinch_hold_s: float = 1.2
    move_rate_deg_s: float = 150.0
    posture_shared_fraction: float = 0.0
    air_flexion_deg: float = 0.0
    posture_seed: int = 0


@dataclass(frozen=True)
class CalibrationPerformance:
    """Ground truth of one simulated calibration.

    Attributes:
        motion: The whole sequence.
        spans: Step name → ``(start, stop)`` sample indices of the held/moving part.
        pinch_poses: Finger → ``(16, 3)`` ground-truth pinch pose (wrist at identity).
        frames: ``(16, 3, 3)`` anatomical frames the motion was built with.
    """

    motion: Motion
    spans: dict[str, tuple[int, int]]
    pinch_poses: dict[str, np.ndarray] = field(default_factory=dict)
    frames: np.ndarray | None = None


def _reference_angles(rng: np.random.Generator, spec: UserSpec) -> list[np.ndarray]:
    """Rest, x- and y-pose angles ``(16, 3)``: wrist Z-Y-X angles plus finger imprecision."""
    sd = np.deg2rad(spec.finger_sigma_deg)
    mean, spread = spec.wrist_angle_deg
    tilt = np.deg2rad(spec.rest_tilt_sd_deg)
    axis = np.deg2rad(spec.wrist_axis_sd_deg)
    x_angle = -np.deg2rad(rng.normal(mean, spread))
    y_angle = np.deg2rad(rng.normal(mean, spread))
    wrists = [
        np.array([rng.normal(0, tilt), 0.0, rng.normal(0, tilt)]),
        np.array([x_angle, rng.normal(0, axis), rng.normal(0, axis)]),
        np.array([x_angle, y_angle, rng.normal(0, axis)]),
    ]
    shared_fraction = float(np.clip(spec.posture_shared_fraction, 0.0, 1.0))
    shared = np.zeros((NUM_JOINTS, 3))
    air = np.zeros((NUM_JOINTS, 3))
    if shared_fraction > 0 or spec.air_flexion_deg > 0:
        own = np.random.default_rng([spec.posture_seed, 0xB0D])
        shared = own.normal(0.0, sd * np.sqrt(shared_fraction), (NUM_JOINTS, 3))
        air[:, 2] = own.exponential(np.deg2rad(spec.air_flexion_deg), NUM_JOINTS) if spec.air_flexion_deg > 0 else 0.0
    out = []
    for k, wrist in enumerate(wrists):
        angles = rng.normal(0.0, sd, (NUM_JOINTS, 3)) * np.sqrt(1.0 - shared_fraction) + shared + (air if k else 0.0)
        angles[0] = wrist
        out.append(np.clip(angles, JOINT_LIMITS[..., 0] - sd * 3, JOINT_LIMITS[..., 1] + sd * 3))
    return out


def _functional_targets(rng: np.random.Generator) -> list[np.ndarray]:
    """Fist closes and opens twice, then each finger (thumb included) flexes and extends."""
    targets = []
    for _ in range(2):
        fist = np.zeros((NUM_JOINTS, 3))
        for finger, chain in FINGER_JOINTS.items():
            hi = JOINT_LIMITS[list(chain), BEND, 1]
            fist[list(chain), BEND] = hi * rng.uniform(0.75, 0.9, 3)
        fist[13] = np.deg2rad([10.0, 25.0, 30.0])
        fist[[1, 4, 7, 10], 1] = rng.uniform(-0.1, 0.1, 4)
        targets += [fist, np.zeros((NUM_JOINTS, 3))]
    for finger in FINGERS:
        chain = list(FINGER_JOINTS[finger])
        bent = np.zeros((NUM_JOINTS, 3))
        bent[chain, BEND] = JOINT_LIMITS[chain, BEND, 1] * rng.uniform(0.6, 0.85, 3)
        if finger == "thumb":
            bent[chain[0]] = np.deg2rad([rng.uniform(-20, 20), rng.uniform(10, 35), rng.uniform(10, 35)])
        else:
            bent[chain[0], 1] = rng.uniform(-0.25, 0.25)
        targets += [bent, np.zeros((NUM_JOINTS, 3))]
    return targets


def perform_calibration(
    model: HandModelData,
    betas: np.ndarray,
    rng: np.random.Generator,
    spec: UserSpec | None = None,
    rate_hz: float = 100.0,
) -> CalibrationPerformance:
    """Simulate one user's calibration: reference holds, functional motion, pinches.

    Args:
        model: The subject's hand model (right, or the left mirror model).
        betas: ``(S,)`` the subject's shape (pinches touch for this shape).
        rng: Randomness of the performance.
        spec: How precisely the user performs.
        rate_hz: Sample rate, Hz.
    """
    from fsglove_sdk.sim.pinch import pinch_pose

    spec = spec or UserSpec()
    hand = HandSide.parse(model.hand)
    frames = model_joint_frames(model)
    rate = spec.move_rate_deg_s
    pieces = []
    spans: dict[str, tuple[int, int]] = {}
    count = 0

    def add(piece, name: str | None = None) -> None:
        nonlocal count
        if name:
            spans[name] = (count, count + len(piece.angles))
        pieces.append(piece)
        count += len(piece.angles)

    current = np.zeros((NUM_JOINTS, 3))
    add(hold(current, int(0.5 * rate_hz)))
    for name, target in zip(("rest", "x_rotation", "y_rotation"), _reference_angles(rng, spec)):
        add(move_to(current, target, rate_hz, rate, min_duration_s=0.8))
        add(hold(target, int(spec.hold_s * rate_hz)), name)
        current = target
    add(move_to(current, np.zeros((NUM_JOINTS, 3)), rate_hz, rate, min_duration_s=0.8))
    current = np.zeros((NUM_JOINTS, 3))
    add(hold(current, int(0.4 * rate_hz)))
    start = count
    for target in _functional_targets(rng):
        add(move_to(current, target, rate_hz, 300.0, min_duration_s=0.25))
        current = target
    spans["functional"] = (start, count)
    pinch_poses = {}
    for finger in PINCH_FINGERS:
        pose = pinch_pose(model, betas, finger, rng)
        target = pose_to_anatomical(pose, frames, hand)
        target[0] = 0.0
        add(move_to(current, target, rate_hz, rate, min_duration_s=0.6))
        add(hold(target, int(spec.pinch_hold_s * rate_hz)), f"pinch_{finger}")
        pinch_poses[finger] = pose
        current = target
    add(move_to(current, np.zeros((NUM_JOINTS, 3)), rate_hz, rate, min_duration_s=0.6))
    add(hold(np.zeros((NUM_JOINTS, 3)), int(0.5 * rate_hz)))
    motion = concatenate(pieces, rate_hz, hand, frames)
    return CalibrationPerformance(motion, spans, pinch_poses, frames)


def calibration_then_free_motion(
    model: HandModelData,
    betas: np.ndarray,
    seed: int,
    free_s: float,
    spec: UserSpec | None = None,
    rate_hz: float = 100.0,
) -> tuple[Motion, CalibrationPerformance]:
    """A calibration performance followed by ``free_s`` seconds of random use (one clock)."""
    motion, _, performance = session_motion(model, betas, seed, free_s, spec, rate_hz, held_out_pinches=False)
    return motion, performance


def subject_betas(seed: int, num_betas: int = 10) -> np.ndarray:
    """The shape ``(num_betas,)`` of simulated subject ``seed``: β ~ N(0, I)."""
    return np.random.default_rng([seed, 0x5EED]).normal(0.0, 1.0, num_betas)


def session_motion(
    model: HandModelData,
    betas: np.ndarray,
    seed: int,
    free_s: float,
    spec: UserSpec | None = None,
    rate_hz: float = 100.0,
    held_out_pinches: bool = True,
) -> tuple[Motion, dict[str, tuple[int, int]], CalibrationPerformance]:
    """Calibration, ``free_s`` seconds of use, then (optionally) four new, held-out pinches.

    Returns the motion, the spans of every step (calibration steps by their session
    names, held-out pinch holds as ``heldout_pinch_<finger>``), and the calibration part.
    """
    from fsglove_sdk.sim.motion import MotionSpec, generate_motion, join
    from fsglove_sdk.sim.pinch import pinch_pose

    spec = spec or UserSpec()
    rng = np.random.default_rng(seed)
    performance = perform_calibration(model, betas, rng, spec, rate_hz)
    free = generate_motion(
        MotionSpec(duration_s=free_s, rate_hz=rate_hz), rng, model.hand, performance.frames,
        start_angles=performance.motion.angles[-1], start_position=performance.motion.wrist_position[-1],
    )  # fmt: skip
    spans = dict(performance.spans)
    if not held_out_pinches:
        return join([performance.motion, free], rate_hz), spans, performance
    count = len(performance.motion) + len(free)
    pieces = []
    current = free.angles[-1]
    position = free.wrist_position[-1]
    for finger in PINCH_FINGERS:
        target = pose_to_anatomical(pinch_pose(model, betas, finger, rng), performance.frames, model.hand)
        target[0] = current[0]
        pieces.append(move_to(current, target, rate_hz, spec.move_rate_deg_s, position, position, min_duration_s=0.6))
        count += len(pieces[-1].angles)
        pieces.append(hold(target, int(spec.pinch_hold_s * rate_hz), position))
        spans[f"heldout_pinch_{finger}"] = (count, count + len(pieces[-1].angles))
        count += len(pieces[-1].angles)
        current = target
    pinches = concatenate(pieces, rate_hz, model.hand, performance.frames)
    return join([performance.motion, free, pinches], rate_hz), spans, performance
