"""The guided calibration session: steps, stillness, progress and capture.

Feed glove frames (live or from a recording); the session walks through its
steps, reports progress and quality after every frame so a UI can guide the
user, and collects what the solvers need:

1. three reference holds — rest, x-rotation, y-rotation (DESIGN §6), each held
   ``hold_s`` seconds; a hold that moved is rejected, naming the IMU that moved;
2. a functional motion (open/close the fist, wiggle each finger): recorded from the first
   movement, at least ``motion_s``, until every finger IMU has turned enough;
3. four thumb-to-finger pinches, each held ``pinch_s``.

A hold only starts once the hand has clearly left the previous hold, so the
user staying in the rest pose is not taken as the x-rotation.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from fsglove_sdk.calibration.so3_mean import robust_mean_quat
from fsglove_sdk.calibration.stillness import Stillness, StillnessDetector, StillnessThresholds
from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, RigidBodyPose
from fsglove_sdk.hand.model_data import JOINT_NAMES
from fsglove_sdk.rotations import quat_angle, quat_slerp


MOTION_CHECK_NS = 100_000_000
"""Once ``motion_s`` has passed, the recorded motion is checked this often (frame time), ns."""


class StepKind(str, enum.Enum):
    HOLD = "hold"
    MOTION = "motion"
    PINCH = "pinch"


@dataclass(frozen=True)
class Step:
    """One thing the user does.

    Attributes:
        name: Identifier (``rest``, ``x_rotation``, ``pinch_index``...).
        kind: Hold, motion or pinch.
        instruction: What to tell the user.
        finger: The finger a pinch step touches the thumb with.
    """

    name: str
    kind: StepKind
    instruction: str
    finger: str = ""


DEFAULT_STEPS = (
    Step("rest", StepKind.HOLD, "Lay the hand flat, palm down, fingers straight and slightly spread. Hold still."),
    Step("x_rotation", StepKind.HOLD, "Keep the fingers as they are and roll the hand thumb-up until the palm is vertical. Hold still."),
    Step("y_rotation", StepKind.HOLD, "From there, turn the hand about the vertical axis by about 90°. Hold still."),
    Step("functional", StepKind.MOTION, "Open and close the fist a few times, then wiggle each finger."),
    *(
        Step(f"pinch_{f}", StepKind.PINCH, f"Touch the thumb tip to the {f} fingertip, pads together. Hold still.", f)
        for f in ("index", "middle", "ring", "little")
    ),
)


class StepState(str, enum.Enum):
    WAITING = "waiting"  # waiting for the user to get into position
    HOLDING = "holding"  # still; counting the hold
    COLLECTING = "collecting"  # functional motion being recorded
    DONE = "done"


@dataclass(frozen=True)
class SessionOptions:
    hold_s: float = 1.0
    pinch_s: float = 0.6
    motion_s: float = 4.0
    min_hold_change_deg: float = 40.0
    min_pinch_change_deg: float = 15.0
    """A pinch hold needs the hand to have left the previous pinch: a movement seen, or some IMU
    this far from its orientation in that pinch."""
    hold_drift_deg: float = 6.0
    """Largest turn of any IMU from its first fresh sample in a hold: catches a hand that moved
    while its samples were stalled, which no stillness window sees."""
    """A new reference hold must be at least this far (dorsum) from the previous one."""
    min_motion_deg: float = 60.0
    """Each finger IMU must turn at least this much over the functional motion."""
    min_complete_frames: int = 64
    """Complete frames the functional motion must hold (the solver samples 32 of them); on a busy
    link the step records on until it has them."""
    bridge_s: float = 0.04
    """A stale slot between two fresh samples of its IMU at most this far apart is interpolated
    (slerp by frame time) in the functional capture; longer runs stay NaN."""
    stillness: StillnessThresholds = field(default_factory=StillnessThresholds)


@dataclass(frozen=True)
class StepProgress:
    """What a UI shows after each frame.

    Attributes:
        step: The current step (the last one once the session is complete).
        index: Its position in the sequence.
        state: Where the step is.
        progress: 0..1 through the step.
        stillness: Stillness meter, 0..1.
        message: Guidance, or why a hold was rejected.
        complete: Every step is done.
    """

    step: Step
    index: int
    state: StepState
    progress: float
    stillness: float
    message: str
    complete: bool = False


@dataclass
class CalibrationCapture:
    """Everything the session collected, in IMU readings (w,x,y,z in each IMU's world).

    Attributes:
        holds: Step name → ``(16, 4)`` robust mean of the hold.
        hold_spread_deg: Step name → ``(16,)`` orientation spread in the hold, degrees.
        functional: ``(T, 16, 4)`` readings during the functional motion. A stale slot repeats an
            older reading, out of step with its neighbours': short runs are interpolated from the
            IMU's fresh samples either side (``SessionOptions.bridge_s``), longer ones are NaN.
        pinches: Finger → ``(16, 4)`` robust mean of the pinch hold.
        tracker: Step name → mean tracker pose during the hold (when a tracker was fed).
        hand / glove_id: From the frames.
    """

    holds: dict[str, np.ndarray] = field(default_factory=dict)
    hold_spread_deg: dict[str, np.ndarray] = field(default_factory=dict)
    functional: np.ndarray = field(default_factory=lambda: np.empty((0, NUM_IMUS, 4)))
    pinches: dict[str, np.ndarray] = field(default_factory=dict)
    tracker: dict[str, RigidBodyPose] = field(default_factory=dict)
    hand: str = ""
    glove_id: str = ""

    def reference_holds(self) -> np.ndarray:
        """``(3, 16, 4)`` rest, x-rotation and y-rotation holds."""
        missing = [n for n in ("rest", "x_rotation", "y_rotation") if n not in self.holds]
        if missing:
            raise ValueError(f"calibration capture lacks the reference hold(s): {', '.join(missing)}")
        return np.stack([self.holds[n] for n in ("rest", "x_rotation", "y_rotation")])


def bridge_stale(times_ns: np.ndarray, quats: np.ndarray, max_gap_ns: int) -> np.ndarray:
    """``quats`` with NaN runs interpolated where the fresh samples either side are at most ``max_gap_ns`` apart.

    Args:
        times_ns: ``(T,)`` increasing frame times, ns.
        quats: ``(T, N, 4)`` w,x,y,z per frame and IMU, NaN where stale.
        max_gap_ns: Longest span between the two fresh samples a run may be bridged across, ns.
    """
    out = quats.copy()
    missing = np.isnan(quats[..., 0])
    for k in np.flatnonzero(missing.any(axis=0)):
        fresh = np.flatnonzero(~missing[:, k])
        stale = np.flatnonzero(missing[:, k])
        after = np.searchsorted(fresh, stale)
        inside = (after > 0) & (after < len(fresh))
        stale, prev, nxt = stale[inside], fresh[after[inside] - 1], fresh[after[inside]]
        span = times_ns[nxt] - times_ns[prev]
        near = span <= max_gap_ns
        stale, prev, nxt, span = stale[near], prev[near], nxt[near], span[near]
        out[stale, k] = quat_slerp(quats[prev, k], quats[nxt, k], (times_ns[stale] - times_ns[prev]) / span)
    return out


def _mean_tracker_pose(poses: list[RigidBodyPose]) -> RigidBodyPose | None:
    valid = [p for p in poses if p.valid]
    if not valid:
        return None
    q = robust_mean_quat(np.stack([p.world_q_body for p in valid])).quat
    p = np.median(np.stack([p.world_p_body for p in valid]), axis=0)
    last = valid[-1]
    return RigidBodyPose(last.body, last.tracker_time_ns, last.host_time_ns, p, q, True)


class CalibrationSession:
    """Drives the steps from glove frames; see the module docstring."""

    def __init__(self, steps: tuple[Step, ...] = DEFAULT_STEPS, options: SessionOptions | None = None) -> None:
        self.steps = steps
        self.options = options or SessionOptions()
        self.capture = CalibrationCapture()
        self._detector = StillnessDetector(self.options.stillness)
        self._index = 0
        self.last_rejection = ""
        """Why the current step's latest attempt was refused ("" if none was): the guidance
        message moves on to the instruction, this keeps the reason (for a UI or an error)."""
        self._start_step()

    @property
    def complete(self) -> bool:
        return self._index >= len(self.steps)

    @property
    def current(self) -> Step:
        return self.steps[min(self._index, len(self.steps) - 1)]

    def _start_step(self) -> None:
        self._state = StepState.WAITING
        self._window: list[GloveFrame] = []
        self._tracker_window: list[RigidBodyPose] = []
        self._hold_start_ns = 0
        self._left_previous = False
        self.last_rejection = ""
        self._message = self.current.instruction if not self.complete else "calibration capture complete"

    def redo(self, name: str) -> None:
        """Go back to step ``name``; it and every later step are captured again."""
        names = [s.name for s in self.steps]
        if name not in names:
            raise ValueError(f"no step {name!r}; steps are {', '.join(names)}")
        self._index = names.index(name)
        for later in self.steps[self._index :]:
            self.capture.holds.pop(later.name, None)
            self.capture.hold_spread_deg.pop(later.name, None)
            self.capture.pinches.pop(later.finger, None)
            self.capture.tracker.pop(later.name, None)
            if later.kind is StepKind.MOTION:
                self.capture.functional = np.empty((0, NUM_IMUS, 4))
        self._detector.reset()
        self._start_step()

    def _previous_hold(self) -> np.ndarray | None:
        for step in reversed(self.steps[: self._index]):
            if step.kind is StepKind.HOLD and step.name in self.capture.holds:
                return self.capture.holds[step.name]
            if step.kind is StepKind.PINCH and step.finger in self.capture.pinches:
                return self.capture.pinches[step.finger]
        return None

    def _has_left_previous(self, frame: GloveFrame, still: Stillness) -> bool:
        """True once the hand moved away from the previous hold since this step began."""
        if self._left_previous:
            return True
        previous = self._previous_hold()
        step = self.current
        if previous is None or (self._index > 0 and self.steps[self._index - 1].kind is StepKind.MOTION):
            # Nothing to leave, or the functional motion just moved the whole hand.
            self._left_previous = True
        elif step.kind is StepKind.HOLD:
            dorsum = frame.quaternions()[0]
            self._left_previous = bool(np.rad2deg(quat_angle(dorsum, previous[0])) >= self.options.min_hold_change_deg)
        else:
            # A pinch follows another pinch: a clear movement, or a pose clearly changed (the move
            # may have fallen in a stall the session never saw).
            with np.errstate(invalid="ignore"):
                turned = np.nan_to_num(np.rad2deg(quat_angle(np.where(frame.fresh[:, None], frame.quaternions(), np.nan), previous)), nan=0.0)
            self._left_previous = bool(still.gyro_dps.max() > 4 * self.options.stillness.gyro_dps
                                       or turned.max() >= self.options.min_pinch_change_deg)  # fmt: skip
        return self._left_previous

    def feed(self, frame: GloveFrame, tracker_pose: RigidBodyPose | None = None) -> StepProgress:
        """Advance with one glove frame (and the tracker pose at its time, if any)."""
        if not self.capture.hand:
            self.capture.hand = frame.hand.value
            self.capture.glove_id = frame.glove_id
        if self.complete:
            return StepProgress(self.current, self._index - 1, StepState.DONE, 1.0, 1.0, self._message, True)
        still = self._detector.update(frame)
        step = self.current
        if step.kind is StepKind.MOTION:
            return self._feed_motion(frame, still)
        return self._feed_hold(frame, tracker_pose, still)

    def _progress(self, state: StepState, progress: float, still: Stillness) -> StepProgress:
        return StepProgress(self.current, self._index, state, float(np.clip(progress, 0, 1)), still.score, self._message, False)

    def _feed_hold(self, frame: GloveFrame, tracker_pose: RigidBodyPose | None, still: Stillness) -> StepProgress:
        step = self.current
        duration = self.options.pinch_s if step.kind is StepKind.PINCH else self.options.hold_s
        if not self._has_left_previous(frame, still):
            self._message = step.instruction
            return self._progress(StepState.WAITING, 0.0, still)
        if self._state is StepState.WAITING:
            # A hold starts on evidence: a full window, still, and every IMU that sends data heard from in it.
            if still.judged and still.still and not still.silent.any():
                self._state = StepState.HOLDING
                self._hold_start_ns = frame.frame_time_ns
                self._window = []
                self._tracker_window = []
                self._hold_ref = np.full((NUM_IMUS, 4), np.nan)
                self._message = "Holding — keep still."
            elif still.judged and still.still:
                k = int(np.argmax(still.silent))
                self._message = f"Waiting for IMU {k} ({JOINT_NAMES[k]}): no fresh sample for {self.options.stillness.window_s:g} s."
            return self._progress(self._state, 0.0, still)
        quats = np.where(frame.fresh[:, None], frame.quaternions(), np.nan)
        self._hold_ref = np.where(np.isnan(self._hold_ref), quats, self._hold_ref)
        with np.errstate(invalid="ignore"):
            drift = np.nan_to_num(np.rad2deg(quat_angle(quats, self._hold_ref)), nan=0.0)
        if not still.still or drift.max() > self.options.hold_drift_deg:  # a silent IMU is no evidence: the hold goes on
            k = still.worst_imu if not still.still else int(np.argmax(drift))
            how = (f"{still.gyro_dps[k]:.0f} deg/s, {still.spread_deg[k]:.1f}° spread" if not still.still
                   else f"{drift[k]:.1f}° since the hold began")  # fmt: skip
            self._message = self.last_rejection = f"Hold rejected: IMU {k} ({JOINT_NAMES[k]}) moved ({how}). Hold still for {duration:.1f} s."
            self._state = StepState.WAITING
            return self._progress(StepState.WAITING, 0.0, still)
        self._window.append(frame)
        if tracker_pose is not None:
            self._tracker_window.append(tracker_pose)
        elapsed = (frame.frame_time_ns - self._hold_start_ns) / 1e9
        unheard = self._detector.has_data & np.isnan(self._hold_ref[:, 0])  # no fresh sample yet in this hold
        if elapsed < duration or unheard.any():
            return self._progress(StepState.HOLDING, min(elapsed / duration, 0.99 if unheard.any() else 1.0), still)
        means, spreads = self._robust_hold(self._window)
        if step.kind is StepKind.PINCH:
            self.capture.pinches[step.finger] = means
        else:
            self.capture.holds[step.name] = means
            self.capture.hold_spread_deg[step.name] = spreads
        tracker = _mean_tracker_pose(self._tracker_window)
        if tracker is not None:
            self.capture.tracker[step.name] = tracker
        return self._finish_step(still)

    def _robust_hold(self, frames: list[GloveFrame]) -> tuple[np.ndarray, np.ndarray]:
        means = np.empty((NUM_IMUS, 4))
        spreads = np.empty(NUM_IMUS)
        for k in range(NUM_IMUS):
            q = np.stack([f.samples[k].quat for f in frames if f.fresh[k] and f.samples[k] is not None] or [np.full(4, np.nan)])
            if np.isnan(q).any():
                means[k] = np.nan
                spreads[k] = np.nan
                continue
            m = robust_mean_quat(q)
            means[k] = m.quat
            spreads[k] = np.rad2deg(m.spread_rad)
        return means, spreads

    def _feed_motion(self, frame: GloveFrame, still: Stillness) -> StepProgress:
        """Record from the first movement; done once the last ``3 × motion_s`` (at least ``motion_s``)
        show every finger IMU turning enough, in enough complete frames."""
        if self._state is StepState.WAITING:
            if still.still:
                self._message = self.current.instruction
                return self._progress(StepState.WAITING, 0.0, still)
            self._state = StepState.COLLECTING
            self._hold_start_ns = frame.frame_time_ns
            self._next_check_ns = frame.frame_time_ns + int(self.options.motion_s * 1e9)
            self._message = "Recording the motion — keep moving every finger."
        self._window.append(frame)
        now = frame.frame_time_ns
        elapsed = (now - self._hold_start_ns) / 1e9
        if now < self._next_check_ns:
            return self._progress(StepState.COLLECTING, min(elapsed / self.options.motion_s, 0.99), still)
        self._next_check_ns = now + MOTION_CHECK_NS
        # A sliding window: a movement that began before the real one (a twitch, a stall) ages out.
        horizon = now - int(3 * self.options.motion_s * 1e9)
        self._window = [f for f in self._window if f.frame_time_ns >= horizon]
        times = np.array([f.frame_time_ns for f in self._window])
        quats = bridge_stale(times, np.stack([np.where(f.fresh[:, None], f.quaternions(), np.nan) for f in self._window]),
                             int(self.options.bridge_s * 1e9))  # fmt: skip
        complete = int((~np.isnan(quats).any(axis=(1, 2))).sum())
        first = quats[np.argmax(~np.isnan(quats[..., 0]), axis=0), np.arange(NUM_IMUS)]
        with np.errstate(invalid="ignore"):
            turned = np.rad2deg(np.nan_to_num(quat_angle(quats, first[None]), nan=0.0).max(axis=0))
        lazy = [k for k in range(1, NUM_IMUS) if not turned[k] >= self.options.min_motion_deg]
        if lazy:
            # How much of the window each lazy IMU was fresh in tells a still finger from a failing link.
            fresh = (~np.isnan(quats[..., 0])).mean(axis=0)
            self._message = self.last_rejection = (
                "Keep moving: not enough motion yet from "
                + ", ".join(f"IMU {k} ({JOINT_NAMES[k]}, {turned[k]:.0f}°, fresh in {fresh[k]:.0%} of frames)" for k in lazy)
                + "; move every finger through its range.")  # fmt: skip
        elif complete < self.options.min_complete_frames:
            self._message = self.last_rejection = (
                f"Keep moving: only {complete} frames had every IMU fresh (need {self.options.min_complete_frames}); "
                "the link is dropping samples, check the IMU health.")  # fmt: skip
        else:
            self.capture.functional = quats
            return self._finish_step(still)
        return self._progress(StepState.COLLECTING, 0.99, still)

    def _finish_step(self, still: Stillness) -> StepProgress:
        done = self.current
        index = self._index
        self._index += 1
        self._detector.reset()
        self._start_step()
        message = f"{done.name} captured." + ("" if self.complete else f" Next: {self.current.instruction}")
        self._message = message
        return StepProgress(done, index, StepState.DONE, 1.0, still.score, message, self.complete)
