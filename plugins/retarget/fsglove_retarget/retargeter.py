"""Shape-aware, aperture-preserving fingertip retargeting with mink differential IK.

Per frame: the calibrated hand's keypoints go into the wrist frame; each robot
finger gets a target at its base plus the driving human finger's base→tip
vector, turned into the robot palm frame and scaled by the robot/user finger
length (from the user's own rest skeleton, not one global constant); long
fingers are anchored so the user's flat hand lands on the robot's zero pose.

Pinch aperture: the human thumb–finger pulp gap (surface to surface, from the
user's pulp patches) sets the robot's thumb–finger *pad* gap (surface to
surface, from the pad capsules of the robot config): ``aperture_scale`` × the
human gap, so a touching human pinch brings the pads into contact and a 20 mm
human aperture holds 20 mm on the robot. Under ``aperture_full_m`` a
``PadApertureTask`` per finger holds that gap (fading out by ``aperture_release_m``)
while the thumb's own tip target is mostly released; a ``PadContactLimit``
keeps every pad pair from interpenetrating. A few differential-IK iterations
follow (fingertip ``TipPositionTask``, ``JointPostureTask``, joint and step limits;
``ik.DiffIK`` solves the QP ``mink.solve_ik`` would pose), warm started from the
previous frame.

Live use: ``step(frame, refine=False)`` commands the frame's first IK iteration and
leaves the rest of its solve and the pinch reseed (the slow part of a frame, a second
solve) for ``refine``, which a live loop calls once the frame's command has gone out;
what they find is the next frame's warm start.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import mink
import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.model_data import FINGERS, HandModelData
from fsglove_sdk.plugin_api import API_VERSION, Retargeter

from fsglove_retarget.aperture import PadApertureTask, PadContactLimit, PadPairs
from fsglove_retarget.collision import FingerCollisionLimit
from fsglove_retarget.config import RobotConfigError, RobotHandConfig, robot_config
from fsglove_retarget.ik import DiffIK, JointPostureTask, TipPositionTask
from fsglove_retarget.metrics import robot_metrics
from fsglove_retarget.robot import RobotHand, chain_points, finger_qpos_index, load_robot, palm_pose
from fsglove_retarget.targets import (
    FINGER_KEYPOINTS,
    MIRROR_X,
    HumanSkeleton,
    PulpPatches,
    canonical_palm_frame,
    distal_rotations,
    human_skeleton,
    scaled_targets,
    smoothstep,
    wrist_frame_points,
)

PINCHED_M = 0.003
"""A robot pad gap at or under this counts as a closed pinch (``RetargetDiagnostics.pinched``), m."""

_DT = 1.0
"""The IK step is a displacement: mink limits see dt = 1 (a velocity bound is then a step bound)."""

SEED_ITERATIONS = 200
"""Most IK iterations of the solve that finds a robot's contact posture for one pinch (once per finger)."""

SEED_MAX_DEPTH_M = 0.001
"""A posture reached from a pinch seed is taken only if no pad is deeper than this in another finger, m."""

COMMAND_MAX_DEPTH_M = 0.0005
"""A command cut to ``command_iterations`` with a pad deeper than this (in a pad or another finger)
runs its remaining iterations before it goes out, m: one linearised step can overshoot a surface."""


@dataclass(frozen=True)
class RetargetOptions:
    """Tuning of the retargeter.

    Attributes:
        iterations: Most IK iterations per frame (warm started).
        converged_rad: Stop iterating once no joint moved more than this in an iteration, rad.
        position_cost: Fingertip position task cost (per metre of error).
        aperture_cost: Cost of a thumb–finger pad gap task at full weight (per metre of gap error).
        pinch_release: Fraction of the thumb tip's own position cost dropped at full aperture weight.
        posture_cost: Pull toward the neutral posture, per rad.
        damping: Levenberg–Marquardt damping of the QP.
        limit_gain: ``ConfigurationLimit`` gain in (0, 1].
        max_step_rad: Largest change of any joint per IK iteration, rad.
        aperture_full_m: Human thumb–finger pulp gap at or under which the pad gap task has full weight, m.
        aperture_release_m: Human gap at or over which it is off (smoothstep between), m.
        aperture_scale: Robot pad gap per metre of human pulp gap (1: an object keeps its size).
        contact_gain: Fraction of a pad pair's remaining gap one IK iteration may close (``PadContactLimit``,
            and ``FingerCollisionLimit`` for the pads against the other fingers).
        collision_detection_m: Pads closer than this to another finger's geometry get a non-penetration row, m
            (0: no pad–finger collision rows).
        finger_share: How much the long fingers move to close a pinch (0: the thumb alone, 1: both alike,
            2: the finger twice as much as the thumb).
        finger_release: Fraction of a long finger's own position cost dropped at full aperture weight
            (1: while pinching, the finger goes where the pinch needs it, not to the human's fingertip).
        aperture_open_m: Pad gap from which the thumb alone sets the aperture, along its own direction, m.
        smoothing: Exponential filter on the output, 0 (off) to < 1 (weight of the previous output).
        max_reach: Targets farther from a finger's base than this × its length are pulled in.
        reseed_pinch: When a full-weight pinch ends more than ``PINCHED_M`` off its gap (the IK
            stopped against another link of the hand), solve the frame again from the robot's own
            contact posture for that pinch and keep whichever lands nearer the gap.
        reseed_step_rad: Largest move of any joint toward that contact posture in one frame, rad.
        command_iterations: IK iterations of the frame's own solve in ``step(frame, refine=False)``;
            the rest of ``iterations`` run in ``refine``, before the reseed, so the next frame's warm
            start is the same (unless the command would leave a pad deeper than
            ``COMMAND_MAX_DEPTH_M``: then they run before it). None: all ``iterations`` before the command.
    """

    iterations: int = 2
    converged_rad: float = 1e-3
    position_cost: float = 1.0
    aperture_cost: float = 3.0
    pinch_release: float = 0.97
    posture_cost: float = 2e-3
    damping: float = 1e-5
    limit_gain: float = 0.95
    max_step_rad: float = 0.12
    aperture_full_m: float = 0.040
    aperture_release_m: float = 0.060
    aperture_scale: float = 1.0
    contact_gain: float = 0.85
    collision_detection_m: float = 0.02
    finger_share: float = 2.0
    finger_release: float = 1.0
    aperture_open_m: float = 0.03
    smoothing: float = 0.0
    max_reach: float = 1.2
    reseed_pinch: bool = True
    reseed_step_rad: float = 0.15
    command_iterations: int | None = 1

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ValueError(f"RetargetOptions.iterations must be ≥ 1, got {self.iterations}")
        if self.command_iterations is not None and not 1 <= self.command_iterations <= self.iterations:
            raise ValueError(f"RetargetOptions.command_iterations must be in [1, iterations], got {self.command_iterations}")
        if not 0.0 < self.aperture_full_m < self.aperture_release_m:
            raise ValueError(f"RetargetOptions: need 0 < aperture_full_m < aperture_release_m, got {self.aperture_full_m}, {self.aperture_release_m}")
        if not 0.0 < self.aperture_scale < 10.0 or not 0.0 < self.contact_gain <= 1.0:
            raise ValueError(f"RetargetOptions: need 0 < aperture_scale < 10 and 0 < contact_gain ≤ 1, got {self.aperture_scale}, {self.contact_gain}")
        if self.collision_detection_m < 0.0:
            raise ValueError(f"RetargetOptions.collision_detection_m must be ≥ 0, got {self.collision_detection_m}")
        if not 0.0 <= self.smoothing < 1.0:
            raise ValueError(f"RetargetOptions.smoothing must be in [0, 1), got {self.smoothing}")


@dataclass(frozen=True)
class RetargetDiagnostics:
    """What happened on one frame.

    Attributes:
        tip_error_m: Robot finger → distance of its tip from its target, m.
        pinch_weight: Robot finger (non-thumb) → weight 0..1 of its aperture (pad gap) task.
        pinch_distance_m: Robot finger → human thumb–finger pulp gap (surface to surface), m.
        pad_gap_m: Robot finger → commanded thumb–finger pad gap (negative: interpenetrating), m.
        limit_hits: Joints at (within 1 mrad of) a limit.
        valid_input: False when the frame held NaN/inf or had no usable keypoints (output held).
        solver_ok: False when the QP failed (output held).
        message: Human-readable note for invalid frames, else ``""``.
    """

    tip_error_m: dict[str, float]
    pinch_weight: dict[str, float]
    pinch_distance_m: dict[str, float]
    limit_hits: tuple[str, ...]
    valid_input: bool = True
    solver_ok: bool = True
    message: str = ""
    pad_gap_m: dict[str, float] = field(default_factory=dict)

    @property
    def pinched(self) -> tuple[str, ...]:
        """Robot fingers whose commanded pads are within ``PINCHED_M`` of the thumb's (a closed pinch)."""
        return tuple(f for f, g in self.pad_gap_m.items() if g <= PINCHED_M)


@dataclass(frozen=True)
class RetargetResult:
    """Robot joint positions for one hand frame.

    Attributes:
        frame_time_ns: Time of the hand frame, ns.
        joint_names: Joint order of ``positions``.
        positions: ``(J,)`` joint positions, rad (or m).
        hardware: Motor command vector in the config's hardware order, offset applied.
        targets: Robot finger → ``(3,)`` tip target in the palm frame, m.
        diagnostics: Per-frame diagnostics.
    """

    frame_time_ns: int
    joint_names: tuple[str, ...]
    positions: np.ndarray
    hardware: np.ndarray
    targets: dict[str, np.ndarray]
    diagnostics: RetargetDiagnostics

    def named(self) -> dict[str, float]:
        """Joint name → position."""
        return {n: float(v) for n, v in zip(self.joint_names, self.positions)}


@dataclass
class _Mapping:
    """Human ↔ robot alignment for one user shape: ``scale`` ``(F,)`` and ``base`` ``(F, 3)`` (palm frame, m)
    in the robot config's finger order."""

    skeleton: HumanSkeleton
    palm_R_human: np.ndarray
    scale: np.ndarray
    base: np.ndarray
    pulp: PulpPatches


@dataclass
class _Robot:
    """Robot-side constants: palm pose and per-finger base/length at the neutral posture."""

    world_R_palm: np.ndarray
    world_p_palm: np.ndarray
    base: dict[str, np.ndarray] = field(default_factory=dict)
    length: dict[str, float] = field(default_factory=dict)
    tip: dict[str, np.ndarray] = field(default_factory=dict)


def _robot_geometry(hand: RobotHand) -> _Robot:
    world_R_palm, world_p_palm = palm_pose(hand)
    geo = _Robot(world_R_palm, world_p_palm)
    for f in hand.config.fingers:
        palm_pts = (chain_points(hand, f.name, hand.neutral) - world_p_palm) @ world_R_palm
        geo.base[f.name] = palm_pts[0]
        geo.tip[f.name] = palm_pts[-1]
        geo.length[f.name] = float(np.linalg.norm(np.diff(palm_pts, axis=0), axis=1).sum())
    return geo


class MinkRetargeter(Retargeter):
    """Fingertip retargeting onto a URDF robot hand (LEAP right/left built in) with mink.

    Args:
        robot: ``"leap_right"``, ``"leap_left"``, a robot config ``.toml`` path, or a ``RobotHandConfig``.
        model: Human hand model for the user's rest skeleton (default: ``load_hand_model`` of the frame's hand).
        options: IK and pinch tuning.
    """

    name = "mink"
    description = "Shape-aware, pinch-preserving fingertip IK onto LEAP or any URDF hand (mink)"
    api_version = API_VERSION

    def __init__(self, robot: "str | RobotHandConfig" = "leap_right", model: HandModelData | None = None,
                 options: RetargetOptions | None = None) -> None:  # fmt: skip
        self.config = robot_config(robot)
        self.hand = load_robot(self.config)
        self.options = options or RetargetOptions()
        self._model = model
        self._geo = _robot_geometry(self.hand)
        self._thumb = next((f.name for f in self.config.fingers if f.human == "thumb"), None)
        self._long = sorted((f for f in self.config.fingers if f.human != "thumb"), key=lambda f: FINGERS.index(f.human))
        if len(self._long) < 2:
            raise RobotConfigError(f"{self.config.name}: need at least two non-thumb fingers to align the palm")
        self._robot_frame = canonical_palm_frame(np.array([self._geo.base[f.name] for f in self._long]), np.array([self._geo.tip[f.name] for f in self._long]))
        self._mappings: dict[tuple[str, bytes], _Mapping] = {}
        m = self.hand.model
        self._conf = mink.Configuration(m)
        self._tip_names = [f.name for f in self.config.fingers]
        self._base_kp = np.array([FINGER_KEYPOINTS[f.human][0] for f in self.config.fingers])
        self._tip_kp = np.array([FINGER_KEYPOINTS[f.human][3] for f in self.config.fingers])
        self._bases = np.array([self._geo.base[n] for n in self._tip_names])
        self._reach = self.options.max_reach * np.array([self._geo.length[n] for n in self._tip_names])
        self._tips = TipPositionTask(m, [self.hand.tip_sites[n] for n in self._tip_names])
        self._posture = JointPostureTask(m, self.options.posture_cost)
        # The step bound keeps conflicting tasks (a pinch letting go) from swinging a joint across its range in one frame.
        self._ik = DiffIK(m, self.options.limit_gain, np.full(m.nv, self.options.max_step_rad), self.options.damping)
        self._constraints = [mink.EqualityConstraintTask(m, cost=1.0)] if m.neq > 0 else []
        self._task_list = [self._tips, self._posture]
        # Aperture control needs pads on the thumb and the fingers it pinches; a hand without pads
        # retargets tips only.
        self._pinch_fingers = [f.name for f in self._long if f.name in self.hand.pad_geoms] if self._thumb in self.hand.pad_geoms else []
        self._gap_tasks: dict[str, PadApertureTask] = {}
        self._limits: list[mink.Limit] = []
        if self._pinch_fingers:
            self._pairs = PadPairs(self.hand, self._thumb, self._pinch_fingers)
            self._gap_tasks = {f: PadApertureTask(self._pairs, k, self.options.aperture_open_m, self.options.finger_share)
                               for k, f in enumerate(self._pinch_fingers)}  # fmt: skip
            self._limits.append(PadContactLimit(self._pairs, gain=self.options.contact_gain))
        self._collisions: FingerCollisionLimit | None = None
        if self.hand.pad_geoms and self.options.collision_detection_m > 0.0:
            # The thumb–finger pad pairs are the apertures' (PadContactLimit); the rest: no interpenetration.
            governed = [(self._thumb, f) for f in self._pinch_fingers]
            self._collisions = FingerCollisionLimit(self.hand, governed, self.options.contact_gain, 0.0, self.options.collision_detection_m)
            self._limits.append(self._collisions)
        # The thumb's and each pinching finger's joints: what a pinch seed sets.
        self._seed_qpos = {f: np.concatenate([finger_qpos_index(self.hand, self._thumb), finger_qpos_index(self.hand, f)])
                           for f in self._pinch_fingers}  # fmt: skip
        self._seeds: dict[str, np.ndarray | None] = {}
        self.reseed_tries = 0
        """Frames where a pinch ended off its gap and was solved again from its seed."""
        self.reseeded = 0
        """Of those, the frames that kept the second solve."""
        self.refines_cut = 0
        """Deferred work (``refine``: owed iterations, reseeds) that its deadline cut short or skipped."""
        self.commands_finished = 0
        """Frames of ``step(frame, refine=False)`` that ran all ``iterations`` before the command,
        because after ``command_iterations`` a pad was deeper than ``COMMAND_MAX_DEPTH_M``."""
        self._pending: tuple[np.ndarray, list[mink.Task], dict[str, float], dict[str, float], int] | None = None
        self.relaxed_steps = 0
        """IK steps whose collision rows could not all push interpenetrating pairs apart, solved
        again asking only that none goes deeper."""
        order = self.config.hardware_joints or self.hand.joint_names
        index = {n: i for i, n in enumerate(self.hand.joint_names)}
        self._hardware_index = np.array([index[n] for n in order], dtype=int)
        self.reset()

    def joint_names(self) -> list[str]:
        """Actuated robot joints, URDF order (the order of ``RetargetResult.positions``)."""
        return list(self.hand.joint_names)

    def reset(self) -> None:
        """Forget the previous frame: the next starts from the relaxed posture."""
        relaxed = self.hand.relaxed
        q0 = self.hand.qpos_from_named(relaxed)
        self._conf.update(q0)
        self._posture.set_target(q0)
        self._last = relaxed.copy()
        self._last_targets = {f: self._geo.tip[f].copy() for f in self._geo.tip}
        self.invalid_frames = 0
        self.solver_failures = 0

    def retarget(self, frame: Any) -> Mapping[str, float]:
        """Joint name → position for one ``HandFrame`` (the plugin protocol)."""
        return self.step(frame).named()

    def _mapping(self, hand: HandSide, betas: np.ndarray) -> _Mapping:
        key = (hand.value, np.asarray(betas, dtype=float).tobytes())
        cached = self._mappings.get(key)
        if cached is not None:
            return cached
        model = self._model if self._model is not None and self._model.hand is hand else load_hand_model(hand)
        skel = human_skeleton(model, betas, mirror=hand.value != self.config.hand)
        kp = skel.rest_keypoints
        humans = [f.human for f in self._long]
        human_frame = canonical_palm_frame(kp[[FINGER_KEYPOINTS[h][0] for h in humans]], kp[[FINGER_KEYPOINTS[h][3] for h in humans]])
        robot_frame = self._robot_frame
        palm_R_human = robot_frame @ human_frame.T
        scale, base = [], []
        for f in self.config.fingers:
            b, *_, t = FINGER_KEYPOINTS[f.human]
            human_rest = kp[t] - kp[b]
            robot_rest = self._geo.tip[f.name] - self._geo.base[f.name]
            if f.human == "thumb":
                # Human and robot thumbs rest in different directions: map the vector unanchored.
                scale.append(f.scale_factor * self._geo.length[f.name] / skel.finger_length[f.human])
                base.append(self._geo.base[f.name])
            else:
                # Long fingers are straight at rest on both hands: the flat hand maps onto the robot's zero pose.
                scale.append(f.scale_factor * float(np.linalg.norm(robot_rest) / np.linalg.norm(human_rest)))
                base.append(self._geo.tip[f.name] - scale[-1] * (palm_R_human @ human_rest))
        mapping = _Mapping(skel, palm_R_human, np.array(scale), np.array(base), PulpPatches(skel, humans))
        if len(self._mappings) > 8:
            self._mappings.clear()
        self._mappings[key] = mapping
        return mapping

    def _held(self, frame_time_ns: int, message: str, valid_input: bool, solver_ok: bool) -> RetargetResult:
        diag = RetargetDiagnostics({f: float("nan") for f in self._tip_names}, {}, {}, self._limit_hits(self._last), valid_input, solver_ok, message)
        return RetargetResult(frame_time_ns, self.hand.joint_names, self._last.copy(), self._hardware(self._last),
                              {f: t.copy() for f, t in self._last_targets.items()}, diag)  # fmt: skip

    def _limit_hits(self, q: np.ndarray) -> tuple[str, ...]:
        hit = (q <= self.hand.lower + 1e-3) | (q >= self.hand.upper - 1e-3)
        return tuple(n for n, h in zip(self.hand.joint_names, hit) if h)

    def targets(self, frame: Any) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, float]]:
        """Palm-frame tip targets, aperture weights and human pulp gaps (m) for a valid frame.

        The targets are the scaled human fingertips, pulled within reach; a finger's weight is 1
        while its human gap is at or under ``aperture_full_m`` and 0 from ``aperture_release_m``.
        """
        mapping = self._mapping(frame.hand, frame.betas)
        wrist_kp = wrist_frame_points(frame.keypoints, frame.world_q_wrist, frame.keypoints[0])
        human_gaps = mapping.pulp.gaps(wrist_kp, distal_rotations(frame.pose))
        if mapping.skeleton.mirrored:
            wrist_kp = wrist_kp * MIRROR_X
        tips = scaled_targets(wrist_kp, self._base_kp, self._tip_kp, mapping.palm_R_human, mapping.base, mapping.scale)
        offset = tips - self._bases
        length = np.linalg.norm(offset, axis=1)
        far = length > self._reach
        if far.any():
            tips[far] = self._bases[far] + offset[far] * (self._reach[far] / length[far])[:, None]
        distances = {f.name: float(g) for f, g in zip(self._long, human_gaps)}
        weights = {f: smoothstep(distances[f], self.options.aperture_full_m, self.options.aperture_release_m) for f in self._pinch_fingers}
        return dict(zip(self._tip_names, tips)), weights, distances

    def reference_targets(self, frame: Any) -> dict[str, np.ndarray]:
        """The documented tip-error reference for one valid frame: robot finger → ``(3,)`` target, robot root frame, m.

        Every long finger: its scaled human fingertip (``targets``). The thumb: its scaled
        fingertip on frames where no aperture task is active (every human thumb–finger gap at or
        over ``aperture_release_m``); NaN otherwise, where the thumb serves the apertures and is
        scored by the pad gaps instead.
        """
        targets, weights, _ = self.targets(frame)
        geo = self._geo
        out = {name: geo.world_R_palm @ t + geo.world_p_palm for name, t in targets.items()}
        if self._thumb is not None and max(weights.values(), default=0.0) > 0.0:
            out[self._thumb] = np.full(3, np.nan)
        return out

    def human_keypoints(self, frame: Any) -> np.ndarray:
        """``(21, 3)`` the frame's keypoints in the robot root frame, m: human and robot in one frame.

        The human hand keeps its own size; it is turned by the palm alignment the targets use
        (x-mirrored for a robot of the other side) and placed with its long fingers' base
        (MCP) centroid on the robot's long-finger base centroid.
        """
        mapping = self._mapping(frame.hand, frame.betas)
        kp = wrist_frame_points(frame.keypoints, frame.world_q_wrist, frame.keypoints[0])
        if mapping.skeleton.mirrored:
            kp = kp * MIRROR_X
        palm_kp = kp @ mapping.palm_R_human.T
        human_bases = palm_kp[[FINGER_KEYPOINTS[f.human][0] for f in self._long]].mean(axis=0)
        robot_bases = np.mean([self._geo.base[f.name] for f in self._long], axis=0)
        palm_kp += robot_bases - human_bases
        return palm_kp @ self._geo.world_R_palm.T + self._geo.world_p_palm

    def evaluate(self, results: Sequence[RetargetResult], human_gap_m: np.ndarray,
                 frames: Sequence[Any] | None = None) -> dict[str, Any]:  # fmt: skip
        """Robot-side metrics of ``results`` (``metrics.robot_metrics``), from the robot's own kinematics.

        Args:
            results: The commanded frames.
            human_gap_m: ``(N, 3)`` human thumb–finger pulp gaps for index, middle, ring (surface
                to surface; ground truth where there is one), m.
            frames: The hand frames retargeted, for the tip error against ``reference_targets``.
        """
        positions = np.array([r.positions for r in results], dtype=float).reshape(len(results), -1)
        targets = None
        if frames is not None:
            tips = self.hand.tip_sites
            targets = np.array([[self.reference_targets(f).get(n, np.full(3, np.nan)) for n in tips] for f in frames])
        return robot_metrics(self.hand, positions, human_gap_m, ("index", "middle", "ring"), targets,
                             self.options.aperture_scale)  # fmt: skip

    def step(self, frame: Any, refine: bool = True) -> RetargetResult:
        """Retarget one ``HandFrame``; never raises on bad frame content (the output is held and flagged).

        With ``refine=False`` the result comes from the frame's first ``command_iterations``; the
        rest of its iterations and a pinch reseed it needs are left for ``refine`` (until the next
        ``step``), so call ``refine`` between frames.
        """
        t_ns = int(getattr(frame, "frame_time_ns", 0) or 0)
        self._pending = None
        try:
            kp = np.asarray(frame.keypoints, dtype=float)
            finite = kp.shape == (21, 3) and np.isfinite(kp).all()
            finite = finite and np.isfinite(np.asarray(frame.world_q_wrist, dtype=float)).all() and np.isfinite(np.asarray(frame.pose, dtype=float)).all()
            finite = finite and np.isfinite(np.asarray(frame.betas, dtype=float)).all()
        except (AttributeError, TypeError, ValueError) as exc:
            self.invalid_frames += 1
            return self._held(t_ns, f"not a hand frame: {exc}", False, True)
        if not finite:
            self.invalid_frames += 1
            return self._held(t_ns, "keypoints, wrist rotation, pose or betas not finite (or keypoints not (21, 3))", False, True)
        targets, weights, distances = self.targets(frame)
        geo = self._geo
        data = self._conf.data
        thumb_w = max(weights.values(), default=0.0)
        world_targets = np.array([targets[n] for n in self._tip_names]) @ geo.world_R_palm.T + geo.world_p_palm
        self._tips.target[:] = world_targets
        # Within an aperture the thumb's place is set by the pad gaps: its own target only
        # keeps it near the human's side of the pinch. A long finger lets go of its own target only
        # near contact, as the aperture task's finger share does.
        near = {f: w * max(0.0, 1.0 - self.options.aperture_scale * distances[f] / self.options.aperture_open_m) for f, w in weights.items()}
        release = [self.options.pinch_release * thumb_w if n == self._thumb else self.options.finger_release * near.get(n, 0.0) for n in self._tip_names]
        self._tips.set_costs(self.options.position_cost * (1.0 - np.array(release)))
        tasks = list(self._task_list)
        for name, w in weights.items():
            if w > 0.0:
                task = self._gap_tasks[name]
                task.set_gap(self._conf, self.options.aperture_scale * distances[name], self.options.aperture_cost * w)
                tasks.append(task)
        ok = True
        start = data.qpos.copy()
        now = self.options.iterations if refine or self.options.command_iterations is None else self.options.command_iterations
        try:
            _, converged = self._solve(tasks, now)
            owed = 0 if converged else self.options.iterations - now
            if owed and self._deepest_m() < -COMMAND_MAX_DEPTH_M:
                self.commands_finished += 1
                self._solve(tasks, owed)
                owed = 0
            if self.options.reseed_pinch and refine:
                self._reseed(start, tasks, weights, distances)
            elif self.options.reseed_pinch or owed:
                self._pending = (start, tasks, weights, distances, owed)
        except mink.NoSolutionFound:
            ok = False
            self.solver_failures += 1
            self._conf.update(self.hand.qpos_from_named(self._last))
        q = np.clip(data.qpos[self.hand.qpos_index], self.hand.lower, self.hand.upper)
        if self.options.smoothing > 0.0:
            q = self.options.smoothing * self._last + (1.0 - self.options.smoothing) * q
            self._conf.update(self.hand.qpos_from_named(q))
        self._last = q
        self._last_targets = targets
        errors = dict(zip(self._tip_names, np.linalg.norm(data.site_xpos[self._tips.sites] - world_targets, axis=1).tolist()))
        pad_gaps = {}
        if self._pinch_fingers:
            self._pairs.update(self._conf, with_jacobians=False)
            pad_gaps = {f: float(g) for f, g in zip(self._pinch_fingers, self._pairs.gap)}
        diag = RetargetDiagnostics(errors, weights, distances, self._limit_hits(q), True, ok, "" if ok else "IK solver found no solution; output held",
                                   pad_gaps)  # fmt: skip
        return RetargetResult(t_ns, self.hand.joint_names, q.copy(), self._hardware(q), targets, diag)

    def prepare(self) -> None:
        """Solve now what the first pinch of each finger would otherwise solve on its frame.

        That is the finger's contact seed, up to ``SEED_ITERATIONS`` IK iterations (0.1–0.5 s).
        A live loop calls this before its first frame.
        """
        if self.options.reseed_pinch:
            for f in self._pinch_fingers:
                self._seed(f)

    def refine(self, deadline_ns: int | None = None) -> None:
        """Run what the last ``step(frame, refine=False)`` left: its owed IK iterations, then the pinch reseed.

        What it keeps becomes the next frame's warm start; the result already returned is not
        changed. Past ``deadline_ns`` (``time.monotonic_ns`` clock) no new IK iteration starts, so
        the next frame is not held up; a reseed cut short is kept only if it still landed nearer.
        """
        if self._pending is None:
            return
        start, tasks, weights, distances, owed = self._pending
        self._pending = None
        try:
            if owed and self._solve(tasks, owed, deadline_ns)[0] == 0:
                self.refines_cut += 1
                return
            if self.options.reseed_pinch:
                self._reseed(start, tasks, weights, distances, deadline_ns)
        except mink.NoSolutionFound:
            self.solver_failures += 1
            self._conf.update(self.hand.qpos_from_named(self._last))

    def _solve(self, tasks: list[mink.Task], iterations: int, deadline_ns: int | None = None) -> tuple[int, bool]:
        """Up to ``iterations`` IK steps from the current configuration, with every limit.

        No step starts after ``deadline_ns`` (``time.monotonic_ns``). Returns the steps taken and
        whether the last one converged (moved no joint more than ``converged_rad``).
        """
        data = self._conf.data
        for k in range(iterations):
            if deadline_ns is not None and time.monotonic_ns() > deadline_ns:
                return k, False
            rows = [c for c in (lim.compute_qp_inequalities(self._conf, _DT) for lim in self._limits) if not c.inactive]
            G = np.vstack([c.G for c in rows]) if rows else None
            h = np.concatenate([c.h for c in rows]) if rows else None
            try:
                dq = self._ik.step(self._conf, tasks, G, h, self._constraints)
            except mink.NoSolutionFound:
                if h is None:
                    raise
                # A pair already interpenetrating asks to be pushed apart by a share of its depth;
                # wedged between two others (or at a joint limit) that can be infeasible, and holding
                # the output would repeat the same QP every frame. Ask only that no pair goes deeper.
                self.relaxed_steps += 1
                dq = self._ik.step(self._conf, tasks, G, np.maximum(h, 0.0), self._constraints)
            self._conf.update(data.qpos + dq)
            if np.abs(dq).max() < self.options.converged_rad:
                return k + 1, True
        return iterations, False

    def _reseed(self, start: np.ndarray, tasks: list[mink.Task], weights: Mapping[str, float], distances: Mapping[str, float],
                deadline_ns: int | None = None) -> None:  # fmt: skip
        """Solve again toward a pinch's seed posture where the frame's solve (from qpos ``start``) left that pinch off its gap.

        A differential IK only slides along a surface: a thumb that met the finger's middle link
        on its way stays there, short of the pad. The seed puts the thumb and that finger where
        their pads touch; the frame's own tasks then move them from there.
        """
        data = self._conf.data
        for k, f in enumerate(self._pinch_fingers):
            if weights.get(f, 0.0) < 1.0:
                continue
            self._pairs.update(self._conf, with_jacobians=False)
            want = self.options.aperture_scale * distances[f]
            before = abs(float(self._pairs.gap[k]) - want)
            if before <= PINCHED_M:
                continue
            seed = self._seed(f)
            if seed is None:
                continue
            if deadline_ns is not None and time.monotonic_ns() > deadline_ns:
                self.refines_cut += 1
                return
            self.reseed_tries += 1
            first = data.qpos.copy()
            # From where the frame started, toward the seed by a bounded step: a stuck pinch comes
            # loose over a few frames, not in one jump.
            q = start.copy()
            joints = self._seed_qpos[f]
            q[joints] += np.clip(seed[joints] - start[joints], -self.options.reseed_step_rad, self.options.reseed_step_rad)
            self._conf.update(q)
            self._aim(tasks, distances)
            if self._solve(tasks, self.options.iterations, deadline_ns)[0] == 0:
                self.refines_cut += 1
                self._conf.update(first)
                self._aim(tasks, distances)
                return
            self._pairs.update(self._conf, with_jacobians=False)
            after = abs(float(self._pairs.gap[k]) - want)
            deep = self._collisions is not None and self._collisions.deepest_m(data) < -SEED_MAX_DEPTH_M
            if after < before and not deep:
                self.reseeded += 1
            else:
                self._conf.update(first)
            self._aim(tasks, distances)

    def _deepest_m(self) -> float:
        """Smallest signed surface distance of a pad to another finger at the current configuration, m."""
        deepest = self._collisions.deepest_m(self._conf.data) if self._collisions is not None else np.inf
        if self._pinch_fingers:
            self._pairs.update(self._conf, with_jacobians=False)
            deepest = min(deepest, float(self._pairs.gap.min()))
        return deepest

    def _aim(self, tasks: list[mink.Task], distances: Mapping[str, float]) -> None:
        """Point the frame's aperture tasks from the current configuration (their direction depends on it)."""
        for task in tasks:
            if isinstance(task, PadApertureTask):
                name = self._pinch_fingers[task.index]
                task.set_gap(self._conf, self.options.aperture_scale * distances[name], float(task.cost[0]))

    def _seed(self, finger: str) -> np.ndarray | None:
        """qpos where the thumb's and ``finger``'s pads touch, solved once from the relaxed posture (``None``: not found)."""
        if finger in self._seeds:
            return self._seeds[finger]
        saved = self._conf.data.qpos.copy()
        self._conf.update(self.hand.qpos_from_named(self.hand.relaxed))
        task = self._gap_tasks[finger]
        k = self._pinch_fingers.index(finger)
        seed = None
        try:
            for _ in range(SEED_ITERATIONS):
                task.set_gap(self._conf, 0.0, self.options.aperture_cost)
                before = self._conf.data.qpos.copy()
                self._solve([self._posture, task], 1)
                if np.abs(self._conf.data.qpos - before).max() < 0.1 * self.options.converged_rad:
                    break
            self._pairs.update(self._conf, with_jacobians=False)
            if abs(float(self._pairs.gap[k])) <= PINCHED_M:
                seed = self._conf.data.qpos.copy()
        except mink.NoSolutionFound:
            pass
        self._seeds[finger] = seed
        self._conf.update(saved)
        return seed

    def _hardware(self, q: np.ndarray) -> np.ndarray:
        return q[self._hardware_index] + self.config.hardware_offset

    def canonical_targets(self, result: RetargetResult) -> dict[str, np.ndarray]:
        """``result``'s tip targets in the robot's canonical palm frame (forward, across, normal), m.

        Long fingers relative to their zero-pose tip, the thumb relative to its base: the parts of a
        target that come from the human hand (the robot's own layout taken out).
        """
        geo = self._geo
        anchor = {f.name: geo.base[f.name] if f.human == "thumb" else geo.tip[f.name] for f in self.config.fingers}
        return {f: (t - anchor[f]) @ self._robot_frame for f, t in result.targets.items()}

    def stream(self, frames: Iterable[Any]) -> Iterator[RetargetResult]:
        """Iterator API: one result per hand frame."""
        for frame in frames:
            yield self.step(frame)

    def run(self, frames: Iterable[Any], on_result: Callable[[RetargetResult], object]) -> int:
        """Callback API: call ``on_result`` for each hand frame; returns the count."""
        n = 0
        for result in self.stream(frames):
            on_result(result)
            n += 1
        return n

    def with_options(self, **changes: Any) -> "MinkRetargeter":
        """A new retargeter on the same robot and model with some options changed."""
        return MinkRetargeter(self.config, self._model, replace(self.options, **changes))
