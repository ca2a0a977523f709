"""The end-to-end demo pipeline, without presentation: simulated glove → driver → calibration → hand stream.

A simulated user calibrates a simulated glove streaming HI229 frames on 16
virtual serial ports; the real serial driver and synchronizer read them; the
guided session captures the calibration, DiffHCal solves it, and the
calibrated hand stream runs on the rest of the session. Everything is
compared with the simulator's ground truth.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fsglove_sdk.calibration.calibrate import CalibrationResult, calibrate
from fsglove_sdk.calibration.profile import save_profile
from fsglove_sdk.calibration.session import CalibrationSession, StepProgress
from fsglove_sdk.datamodel import HandSide, ImuHealth
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.measurements import HandMeasurements, measure_hand
from fsglove_sdk.hand.model_data import KP_TIPS, KP_WRIST
from fsglove_sdk.hand.resolve import load_hand_model
from fsglove_sdk.hand_stream import HandTracker
from fsglove_sdk.metrics import joint_angle_error
from fsglove_sdk.sim.calibration_user import subject_betas
from fsglove_sdk.sim.source import SimulatedGloveSource, calibration_motion
from fsglove_sdk.stream_stats import StreamStats


@dataclass
class DemoReport:
    """What the demo measured.

    Attributes:
        hand: Hand side.
        stats: Stream statistics of every glove frame.
        health: Final per-IMU health from the driver.
        ticks: Glove ticks the simulator wrote (16 IMU samples each).
        injected: Simulator per-sample counts (``sent``, ``dropped``, ``corrupted``, ``overflow``).
        calibration: The calibration result.
        profile_path: Where the profile was written.
        joint_error_deg: ``(N, 15)`` joint-angle error of the streamed frames against ground truth.
        fingertip_error_mm: ``(N, 5)`` wrist-relative fingertip error against ground truth.
        true_betas: The simulated subject's shape.
    """

    hand: HandSide
    stats: StreamStats
    health: list[ImuHealth]
    ticks: int
    injected: dict[str, int]
    calibration: CalibrationResult
    profile_path: Path
    joint_error_deg: np.ndarray = field(default_factory=lambda: np.empty((0, 15)))
    fingertip_error_mm: np.ndarray = field(default_factory=lambda: np.empty((0, 5)))
    true_betas: np.ndarray = field(default_factory=lambda: np.zeros(10))

    @property
    def crc_errors(self) -> int:
        return sum(h.crc_errors for h in self.health)


def run_demo(
    out_dir: Path,
    hand: HandSide | str = HandSide.RIGHT,
    seed: int = 7,
    stream_s: float = 10.0,
    on_progress: Callable[[StepProgress], None] | None = None,
    on_stage: Callable[[str], None] | None = None,
) -> DemoReport:
    """Run the simulated glove end to end and measure it against ground truth."""
    hand = HandSide.parse(hand)
    stage = on_stage or (lambda _msg: None)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = load_hand_model(hand)
    betas = subject_betas(seed, model.num_betas)
    stage(f"simulating subject {seed}: a {hand.value} hand, {measure_hand(model, betas).length_m * 1e3:.0f} mm long")
    motion = calibration_motion(hand, seed, stream_s)
    source = SimulatedGloveSource(hand=hand, seed=seed, motion=motion)
    stage(f"glove streaming on {len(source.glove.port_paths)} virtual serial ports ({source.glove.port_paths[0]}, ...)")
    session = CalibrationSession()
    stats = StreamStats()
    tracker: HandTracker | None = None
    truth_hand = FastHand(model, betas)
    joint_err, tip_err = [], []
    result = None
    profile_path = out_dir / f"profile_{hand.value}.json"
    with source:
        for frame in source.frames():
            stats.add(frame)
            if tracker is None:
                progress = session.feed(frame)
                if on_progress:
                    on_progress(progress)
                if session.complete:
                    stage("calibration captured; solving pose, shape")
                    ruler = measure_hand(model, betas)
                    result = calibrate(session.capture, model, measurements=HandMeasurements(ruler.length_m, ruler.breadth_m), user=f"sim-{seed}")
                    save_profile(result.profile, profile_path)
                    tracker = HandTracker(result.profile, model)
                    stage(f"profile written to {profile_path}; streaming the calibrated hand")
                continue
            hand_frame = tracker.process(frame)
            truth = source.ground_truth.lookup(frame.frame_time_ns, tolerance_ns=6_000_000)
            if truth is None or not hand_frame.joint_valid.all():
                continue
            joint_err.append(np.rad2deg(joint_angle_error(hand_frame.pose[1:], truth.pose[1:])))
            _, _, true_kp = truth_hand.forward(truth.pose)
            est_tips = hand_frame.keypoints[list(KP_TIPS)] - hand_frame.keypoints[KP_WRIST]
            true_tips = true_kp[list(KP_TIPS)] - true_kp[KP_WRIST]
            tip_err.append(np.linalg.norm(est_tips - true_tips, axis=-1) * 1e3)
        health = source.health()
        injected = source.ground_truth.event_counts()
        ticks = len(source.ground_truth)
    if result is None:
        raise RuntimeError(f"the simulated calibration did not complete (stopped at {session.current.name})")
    return DemoReport(
        hand=hand,
        stats=stats,
        health=health,
        ticks=ticks,
        injected=injected,
        calibration=result,
        profile_path=profile_path,
        joint_error_deg=np.array(joint_err).reshape(-1, 15),
        fingertip_error_mm=np.array(tip_err).reshape(-1, 5),
        true_betas=betas,
    )
