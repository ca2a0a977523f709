"""The end-to-end demo pipeline, without presentation.

For each hand: a simulated user wears a simulated glove streaming HI229 frames
on 16 virtual serial ports; ``fsglove serve`` (its own process) reads them with
the serial driver and serves them over gRPC on loopback; the PC client receives
them, a simulated NatNet tracker on the back of the hand supplies wrist poses;
the guided session captures the calibration (reference poses, functional
motion, pinches, tracker alignment), DiffHCal solves it, and the calibrated
hand stream runs live — retargeted onto a LEAP hand and exported to MCAP (with the
raw glove frames and tracker samples, as ``fsglove record`` keeps them), BVH
and OpenVR-style JSON. Everything is measured against the simulator's ground
truth. Plugins are used through the registry, as any application would.

Processes (DESIGN §12): each simulated glove writes its ports from its own process,
each ``fsglove serve`` is a process, and each hand's consumer (client, calibration,
live pipeline, scoring, pictures) runs in a process of its own, so one hand's IK or
exports cannot slow the device or the other hand. Every phase has a deadline and
fails with a ``DemoError`` naming the hand and the phase.
"""

from __future__ import annotations

import multiprocessing
import queue
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fsglove_sdk.calibration.calibrate import CalibrationResult, calibrate
from fsglove_sdk.calibration.online import OnlineRefiner
from fsglove_sdk.calibration.profile import load_profile, save_profile
from fsglove_sdk.calibration.session import CalibrationSession, StepState
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.driver.config import SyncConfig
from fsglove_sdk.frame_queue import SourceIdleError
from fsglove_sdk.hand.anatomy import model_joint_frames
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.measurements import HandMeasurements, measure_hand
from fsglove_sdk.hand.model_data import KP_TIPS, KP_WRIST, PULP_GROUPS
from fsglove_sdk.hand.resolve import load_hand_model
from fsglove_sdk.hand_stream import HandFrame, HandTracker
from fsglove_sdk.metrics import joint_angle_error, pinch_distance
from fsglove_sdk.pipeline import SINK_CLOSE_S, TRACKER_HOLD_S, ExporterSink, HandStage, LiveFrame, Pipeline, ProcessSink, RetargetStage, TrackerStage
from fsglove_sdk.plugin_api import GROUP_EXPORTERS, GROUP_RETARGETERS, GROUP_TRACKERS
from fsglove_sdk.registry import load
from fsglove_sdk.report import HandTake, write_pictures
from fsglove_sdk.rotations import axis_angle_to_matrix
from fsglove_sdk.sim.calibration_user import PINCH_FINGERS, session_motion, subject_betas
from fsglove_sdk.sim.glove import SimulatedGlove
from fsglove_sdk.tracking import PoseAligner, dorsal_angular_speed, estimate_time_offset, tracker_angular_speed
from fsglove_sdk.transport.client_source import GrpcGloveSource

CAPTURE_TRACKER_WAIT_S = 0.05
"""How long the calibration capture waits for the tracker pose at a glove frame's time."""

START_S = 60.0
"""Deadline for a hand's process to start its server and client and see every port open."""

PHASE_MARGIN_S = 30.0
"""Slack past the simulated session's own length before a calibration or stream phase fails."""

CALIBRATION_BOUND_S = 60.0
"""Longest simulated calibration performance (a subject's is about 40 s)."""

CAPTURE_SLOWDOWN = 2.0
"""The calibration capture may take this many times the performance's length (the user waits at
each step until it is captured, so a lagging consumer stretches the session)."""

LOSSLESS_CAPTURE_SLOWDOWN = 4.0
"""The same for a run that is not live: every frame is processed, so a busy machine stretches the
capture further (a fresh-clone test run beside two busy processes missed 2×: 80 s for a 25-s
performance, with seven of eight steps captured)."""

def capture_limit_s(performance_s: float, live: bool) -> float:
    """How long the calibration capture of a ``performance_s``-long simulated performance may take, s."""
    return (CAPTURE_SLOWDOWN if live else LOSSLESS_CAPTURE_SLOWDOWN) * performance_s + PHASE_MARGIN_S


AFTER_S = 120.0
"""Allowance for the steps without a deadline of their own: solve, tracker alignment, scoring, pictures."""

IDLE_S = 10.0
"""The client's idle limit: a stream silent this long has ended (or failed)."""

MAX_INPUT_AGE_S = 0.015
"""The live pipeline skips (and counts) frames already this old when taken (serial arrival → taken):
a live hand shows the newest pose; acting on an older one only adds latency. 25 ms gave a p99 of
52–55 ms on the 2-core machine with two hands (the stages add up to ~27 ms under contention);
15 ms gave 31–36 ms, with more frames skipped (both counted in the summary)."""

LOSSLESS_FRAMES = 1_000_000
"""Credit and client queue of a run that is not live (``run_demo(live=False)``): the whole session."""

LOSSLESS_SLOWDOWN = 10.0
"""A run that is not live may take this many times the stream's length to process it."""

LOSSLESS_SYNC_WAIT_MS = 500.0
"""A run that is not live: the server's synchronizer waits this long for an IMU before a frame goes
out without it (``[sync] latency_ms``), so a glove writer or server descheduled for less on a busy
machine leaves no IMU stale. A complete frame still goes out at once, and a lost sample waits only
until a later frame completes."""

MIN_COMPARED = 0.9
"""``fsglove demo`` fails when fewer streamed frames than this share could be compared."""

MAX_P99_MS = 50.0
"""``fsglove demo`` fails when the serial arrival → calibrated frame p99 exceeds this, ms."""


class DemoError(RuntimeError):
    """A demo phase failed or missed its deadline; the message names the hand and the phase."""

LEAP_FINGERS = ("index", "middle", "ring")
"""The human fingers the LEAP's three long fingers follow (it has no little finger)."""

ROBOT_METRICS = ("pinch_success", "false_close", "aperture_err_mm", "penetration_mm", "tip_err_mm")

MESH_EVERY = 5
"""Mesh error is measured on every n-th streamed frame (the rest use keypoints only)."""


@dataclass
class HandReport:
    """What the demo measured for one hand.

    Attributes:
        hand: Hand side.
        ticks: Glove ticks the simulator wrote.
        injected: Simulator per-sample counts (sent, dropped, corrupted, overflow).
        frames_received: Glove frames the gRPC client delivered.
        gaps: Sequence gaps the client reported.
        latency_ms: Serial arrival on the server → frame in the client: p50, p99, max.
        stream_ticks: Glove ticks of the session after the calibration (what could be streamed).
        frames_streamed: Frames the live pipeline calibrated after the calibration.
        frames_compared: Of those, frames scored against ground truth.
        e2e_latency_ms: Serial arrival → calibrated hand frame: p50, p99, max.
        output_latency_ms: Serial arrival → end of the stages (retargeted): p50, p99, max.
        input_latency_ms: Serial arrival → taken by the live pipeline (transport, queueing): p50, p99, max.
        time_reversals: Streamed frames whose time was not after the previous one's.
        stream_gap_frames: Frames missing from the streamed sequence (stalls, flow-control drops).
        too_old: Frames the live pipeline skipped as older than ``MAX_INPUT_AGE_S`` when taken.
        sink_dropped: Sink → frames it missed by falling behind.
        stage_cpu_ms: Stage → CPU time per frame, ms.
        stage_wall_ms: Stage → wall time per frame, ms (CPU plus waiting for the interpreter or a core).
        calibration: The calibration result (profile, residuals).
        profile_path: Where the profile went.
        tracker_offset_ms: Estimated tracker→glove time offset, ms (and its confidence).
        times_s: ``(N,)`` stream time of each compared frame, s.
        joint_error_deg: ``(N, 15)`` joint-angle error against ground truth.
        joint_fresh: ``(N, 15)`` bool, the frame's ``joint_valid``: the joint's IMUs were fresh.
        fingertip_error_mm: ``(N, 5)`` wrist-relative fingertip error.
        mesh_error_mm: ``(M,)`` mean per-vertex error of the hand-frame mesh.
        mesh_fresh: ``(M,)`` bool, every joint of that mesh's frame valid (all its IMUs fresh).
        wrist_error_mm: ``(N,)`` wrist position error (tracker through the calibration).
        pinch_mm: Finger → estimated thumb–finger pad distance in the held-out pinches.
        robot: The LEAP's robot-side metrics from its own kinematics (``Retargeter.evaluate``): pinch
            success, false closures, aperture error, commanded penetration, tip error, against the
            true human pulp gaps; ``*_vs_stream``: the aperture error and the gap curve (rows of
            human gap from, to (mm), median robot pad gap (mm), pair-frames) against the stream's.
        retarget_ms: Per-frame retargeting time, p50 and p99.
        clock_offset_error_ms: Median |estimated server→client clock offset| (the truth is 0 on one machine).
        refinement_deg: Largest installation correction the online refinement made, deg.
        exports: Files written.
        true_betas: The subject's shape.
        hand_frames: The calibrated stream (for pictures).
        true_poses: ``(N, 16, 3)`` ground truth matched to ``hand_frames`` (NaN where none).
        pictures: PNGs written.
    """

    hand: HandSide
    ticks: int = 0
    injected: dict[str, int] = field(default_factory=dict)
    frames_received: int = 0
    gaps: int = 0
    latency_ms: tuple[float, float, float] = (float("nan"),) * 3
    stream_ticks: int = 0
    frames_streamed: int = 0
    frames_compared: int = 0
    e2e_latency_ms: tuple[float, float, float] = (float("nan"),) * 3
    output_latency_ms: tuple[float, float, float] = (float("nan"),) * 3
    input_latency_ms: tuple[float, float, float] = (float("nan"),) * 3
    time_reversals: int = 0
    stream_gap_frames: int = 0
    too_old: int = 0
    sink_dropped: dict[str, int] = field(default_factory=dict)
    stage_cpu_ms: dict[str, float] = field(default_factory=dict)
    stage_wall_ms: dict[str, float] = field(default_factory=dict)
    calibration: CalibrationResult | None = None
    profile_path: Path | None = None
    tracker_offset_ms: tuple[float, float] = (float("nan"), 0.0)
    times_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    joint_error_deg: np.ndarray = field(default_factory=lambda: np.empty((0, 15)))
    joint_fresh: np.ndarray = field(default_factory=lambda: np.empty((0, 15), dtype=bool))
    fingertip_error_mm: np.ndarray = field(default_factory=lambda: np.empty((0, 5)))
    mesh_error_mm: np.ndarray = field(default_factory=lambda: np.empty(0))
    mesh_fresh: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))
    wrist_error_mm: np.ndarray = field(default_factory=lambda: np.empty(0))
    pinch_mm: dict[str, float] = field(default_factory=dict)
    robot: dict[str, Any] = field(default_factory=dict)
    retarget_ms: tuple[float, float] = (float("nan"), float("nan"))
    exports: list[Path] = field(default_factory=list)
    true_betas: np.ndarray = field(default_factory=lambda: np.zeros(10))
    hand_frames: list[HandFrame] = field(default_factory=list)
    true_poses: np.ndarray = field(default_factory=lambda: np.empty((0, 16, 3)))
    pictures: list[Path] = field(default_factory=list)
    clock_offset_error_ms: float = float("nan")
    refinement_deg: float = float("nan")

    @property
    def fresh_joint_error_deg(self) -> np.ndarray:
        """Joint errors where the joint's IMUs were fresh (what a consumer honouring ``joint_valid`` sees)."""
        return self.joint_error_deg[self.joint_fresh]

    @property
    def fresh_mesh_error_mm(self) -> np.ndarray:
        """Mesh errors of the frames whose joints were all valid (no stale joint lagging the hand)."""
        return self.mesh_error_mm[self.mesh_fresh]

    @property
    def compared_fraction(self) -> float:
        """Frames compared / frames streamed (0 when nothing streamed)."""
        return self.frames_compared / self.frames_streamed if self.frames_streamed else 0.0

    def failures(self) -> list[str]:
        """Why this hand's run cannot be trusted (empty when it can)."""
        out = []
        if self.compared_fraction < MIN_COMPARED:
            out.append(f"{self.hand.value}: only {self.frames_compared} of {self.frames_streamed} streamed frames "
                       f"could be compared with ground truth (need {MIN_COMPARED:.0%})")  # fmt: skip
        if not self.e2e_latency_ms[1] <= MAX_P99_MS:
            out.append(f"{self.hand.value}: serial arrival → calibrated hand frame p99 {self.e2e_latency_ms[1]:.1f} ms "
                       f"exceeds {MAX_P99_MS:.0f} ms")  # fmt: skip
        if self.time_reversals:
            out.append(f"{self.hand.value}: {self.time_reversals} streamed frames went back in time")
        return out


def _percentile(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if np.size(values) else float("nan")


@dataclass
class DemoReport:
    """Both hands, and where the time went (stage → seconds)."""

    hands: dict[str, HandReport]
    out_dir: Path
    timings: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict[str, dict[str, object]]:
        """Plain numbers per hand (what ``summary.json`` holds)."""
        out: dict[str, dict[str, object]] = {}
        for name, h in self.hands.items():
            out[name] = {
                "ticks": h.ticks,
                "frames_received": h.frames_received,
                "samples_dropped": h.injected.get("dropped", 0),
                "samples_corrupted": h.injected.get("corrupted", 0),
                "latency_p50_ms": h.latency_ms[0],
                "latency_p99_ms": h.latency_ms[1],
                "calibration_ms": h.calibration.compute_ms if h.calibration else float("nan"),
                "heading_spread_deg": h.calibration.profile.residuals.get("heading_spread_deg") if h.calibration else None,
                "clock_offset_error_ms": h.clock_offset_error_ms,
                "tracker_offset_ms": h.tracker_offset_ms[0],
                "tracker_offset_confidence": h.tracker_offset_ms[1],
                "joint_error_mean_deg": float(h.fresh_joint_error_deg.mean()) if h.fresh_joint_error_deg.size else float("nan"),
                "joint_error_p95_deg": _percentile(h.fresh_joint_error_deg, 95),
                "joint_error_p95_all_deg": _percentile(h.joint_error_deg, 95),
                "stale_joint_share": float(1.0 - h.joint_fresh.mean()) if h.joint_fresh.size else float("nan"),
                "fingertip_error_mean_mm": float(h.fingertip_error_mm.mean()) if h.fingertip_error_mm.size else float("nan"),
                "fingertip_error_p95_mm": _percentile(h.fingertip_error_mm, 95),
                "mesh_error_mean_mm": float(h.fresh_mesh_error_mm.mean()) if h.mesh_fresh.any() else float("nan"),
                "mesh_error_all_mean_mm": float(h.mesh_error_mm.mean()) if h.mesh_error_mm.size else float("nan"),
                "wrist_error_median_mm": _percentile(h.wrist_error_mm, 50),
                "wrist_error_p95_mm": _percentile(h.wrist_error_mm, 95),
                "heldout_pinch_mm": h.pinch_mm,
                "leap_robot": h.robot,
                "online_refinement_max_deg": h.refinement_deg,
                "retarget_p50_ms": h.retarget_ms[0],
                "retarget_p99_ms": h.retarget_ms[1],
                "betas": [float(b) for b in h.calibration.profile.betas] if h.calibration else [],
                "true_betas": [float(b) for b in h.true_betas],
                "stream_ticks": h.stream_ticks,
                "frames_streamed": h.frames_streamed,
                "compared_frames": h.frames_compared,
                "compared_fraction": h.compared_fraction,
                "e2e_latency_p50_ms": h.e2e_latency_ms[0],
                "e2e_latency_p99_ms": h.e2e_latency_ms[1],
                "e2e_latency_max_ms": h.e2e_latency_ms[2],
                "retargeted_latency_p99_ms": h.output_latency_ms[1],
                "input_latency_p50_ms": h.input_latency_ms[0],
                "input_latency_p99_ms": h.input_latency_ms[1],
                "time_reversals": h.time_reversals,
                "stream_gap_frames": h.stream_gap_frames,
                "too_old_skipped": h.too_old,
                "sink_dropped": h.sink_dropped,
                "stage_cpu_ms": h.stage_cpu_ms,
                "stage_wall_ms": h.stage_wall_ms,
                "exports": [p.name for p in h.exports],
            }
        return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _hand_local(pose: np.ndarray) -> np.ndarray:
    """The pose with the wrist at identity: hand-frame comparisons are free of the world gauge."""
    local = np.array(pose, dtype=float)
    local[..., 0, :] = 0.0
    return local


class _HandRun:
    """One hand's pipeline: glove → serve → client → calibration → live pipeline → scoring."""

    def __init__(self, hand: HandSide, seed: int, stream_s: float, out_dir: Path, emit: Callable[[str, object], None],
                 live: bool = True) -> None:  # fmt: skip
        self.hand = hand
        self.live = live
        self.emit = emit
        self.out_dir = out_dir
        self.model = load_hand_model(hand)
        self.betas = subject_betas(seed, self.model.num_betas)
        self.report = HandReport(hand=hand, true_betas=self.betas)
        self.motion, self.spans, performance = session_motion(self.model, self.betas, seed, stream_s)
        self.calibration_s = len(performance.motion) / 100.0
        if self.calibration_s > CALIBRATION_BOUND_S:
            raise RuntimeError(f"a {self.calibration_s:.0f}-s calibration performance exceeds CALIBRATION_BOUND_S")
        self.session_s = len(self.motion) / 100.0
        self.report.stream_ticks = len(self.motion) - len(performance.motion)
        # The simulated user does what the app says, as a real one would: holds each pose until the
        # session has captured it (a refused hold is held again), keeps up the functional motion
        # until it is captured, and waits, hand still, for the solve before using the hand. However busy the machine, no step is missed and the
        # streamed part of the session is all there.
        ends = [end for _, end in performance.spans.values()]
        functional_start, functional_end = performance.spans["functional"]
        self.glove = SimulatedGlove(hand=hand, seed=seed, motion=self.motion, wait_at=[*ends, len(performance.motion)],
                                    moving_waits={functional_end: functional_start})  # fmt: skip
        self.true_hand = FastHand(self.model, self.betas)
        # The tracker's world and its mount on the hand: what the calibration must find.
        self.model_R_trackerworld = axis_angle_to_matrix(np.array([0.0, 0.7 if hand is HandSide.RIGHT else -0.5, 0.1]))
        self.body_T_wrist = np.eye(4)
        self.body_T_wrist[:3, :3] = axis_angle_to_matrix(np.array([0.05, -0.1, 0.15]))
        self.body_T_wrist[:3, 3] = [0.0, -0.035, 0.01]
        self._server: subprocess.Popen | None = None
        self._client: GrpcGloveSource | None = None
        self._aligner: PoseAligner | None = None
        self._tracker = None
        self._closed = False

    def _fail(self, phase: str, why: str) -> DemoError:
        return DemoError(f"{self.hand.value} hand, {phase}: {why}")

    def start(self) -> None:
        """Open the ports, start ``fsglove serve`` and the client, then the glove and the tracker."""
        self.glove.open()
        sync = None if self.live else SyncConfig(latency_ms=LOSSLESS_SYNC_WAIT_MS)
        config = self.glove.write_config(self.out_dir / f"glove_{self.hand.value}.toml", sync)
        port = _free_port()
        self._server = subprocess.Popen(
            [sys.executable, "-m", "fsglove_sdk.cli.main", "serve", "--config", str(config), "--bind", f"127.0.0.1:{port}"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + START_S
        while not _listening(port):
            if self._server.poll() is not None:
                raise self._fail("start", f"fsglove serve exited: {self._server.stderr.read().decode(errors='replace')[-500:]}")
            if time.monotonic() > deadline:
                raise self._fail("start", f"fsglove serve did not listen on 127.0.0.1:{port} within {START_S:g} s")
            time.sleep(0.05)
        # Not live: credit for the whole session, so every frame arrives however slow the consumer.
        backlog = {} if self.live else {"window": LOSSLESS_FRAMES, "queue_frames": LOSSLESS_FRAMES}
        self._client = GrpcGloveSource(f"127.0.0.1:{port}", idle_timeout_s=IDLE_S, **backlog)
        while not all(h.connected for h in self._client.health()):
            if self._server.poll() is not None:
                raise self._fail("start", f"fsglove serve exited: {self._server.stderr.read().decode(errors='replace')[-500:]}")
            if time.monotonic() > deadline:
                raise self._fail("start", f"fsglove serve did not open the glove's ports within {START_S:g} s")
            time.sleep(0.05)
        self.emit("stage", f"{self.hand.value}: fsglove serve on 127.0.0.1:{port} reads 16 virtual serial ports ({self.glove.port_paths[0]}, ...)")
        tracker_cls = load(GROUP_TRACKERS, "sim")
        rest_wrist = self.true_hand.joints_rest[0]
        self._tracker = tracker_cls(self.glove.ground_truth, seed=7, model_R_trackerworld=self.model_R_trackerworld,
                                    body_T_wrist=self.body_T_wrist, wrist_rest_m=rest_wrist)  # fmt: skip
        # The tracker stamps poses with its own clock (here: in step with the host's, 5 ms before
        # they arrive); the offset is estimated from the data after the calibration.
        self._aligner = PoseAligner(self._tracker, body="hand", clock="tracker")
        self.glove.start()

    def run(self) -> None:
        """Calibrate, stream and score; ``close`` in every case."""
        try:
            frames = self._client.frames()
            result, calib_frames = self._calibrate(frames)
            self._align_tracker(calib_frames)
            self.glove.go_on()
            self._stream(frames, result)
        finally:
            self.close()

    def _calibrate(self, frames) -> tuple[CalibrationResult, list]:
        session = CalibrationSession()
        calib_frames = []
        limit = capture_limit_s(self.calibration_s, self.live)
        deadline = time.monotonic() + limit
        shown = None
        progress = None
        captured = []
        try:
            for frame in frames:
                calib_frames.append(frame)
                # Not live: the capture may wait a little for a tracker that lags a busy machine.
                pose = self._aligner.pose_at(frame.frame_time_ns, timeout_s=CAPTURE_TRACKER_WAIT_S, hold_s=TRACKER_HOLD_S)
                progress = session.feed(frame, pose)
                if progress.state is StepState.DONE:
                    captured.append(f"{progress.step.name} at {(frame.frame_time_ns - calib_frames[0].frame_time_ns) / 1e9:.1f} s")
                    self.glove.go_on()
                if (progress.step.name, progress.state, session.last_rejection) != shown:  # changes, not every frame
                    shown = (progress.step.name, progress.state, session.last_rejection)
                    self.emit("progress", (self.hand, progress))
                if session.complete:
                    break
                if time.monotonic() > deadline:
                    why = session.last_rejection or progress.message or progress.state.value
                    raise self._fail("calibration capture", f"step {session.current.name} not done within {limit:.0f} s ({why}); "
                                                            f"captured: {', '.join(captured) or 'nothing'}; the user is {self._user_at()}")  # fmt: skip
        except SourceIdleError as exc:
            raise self._fail("calibration capture", f"the stream went silent during step {session.current.name} ({exc})") from None
        if not session.complete:
            raise self._fail("calibration capture", f"the stream ended during step {session.current.name}")
        self.emit("stage", f"{self.hand.value}: calibration captured; solving pose, shape and tracker alignment")
        ruler = measure_hand(self.model, self.betas)
        rng = np.random.default_rng(int(self.hand is HandSide.LEFT))
        measured = HandMeasurements(ruler.length_m + rng.uniform(-0.002, 0.002), ruler.breadth_m + rng.uniform(-0.002, 0.002))
        mount_prior = self.body_T_wrist[:3, 3] + np.array([0.004, -0.003, 0.002])
        result = calibrate(session.capture, self.model, measurements=measured, mount_body_p_wrist=mount_prior, user="simulated")
        profile_path = save_profile(result.profile, self.out_dir / f"profile_{self.hand.value}.json")
        self.report.calibration, self.report.profile_path = result, profile_path
        return result, calib_frames

    def _user_at(self) -> str:
        """Where the simulated user's script is now (for an error message)."""
        last = self.glove.ground_truth.last()
        if last is None:
            return "not started"
        index = self.glove.motion_index(int(last.frame_index))
        step = next((name for name, (a, b) in self.spans.items() if a <= index < b), "between steps")
        return f"at motion sample {index} ({step}, {self.glove.waited_ticks} ticks waited)"

    def _align_tracker(self, calib_frames: list) -> None:
        gt, gs = dorsal_angular_speed(calib_frames)
        tt, ts = tracker_angular_speed(self._aligner.received, clock="tracker")
        estimate = estimate_time_offset(gt, gs, tt, ts, max_offset_ns=100_000_000)
        self._aligner.set_offset(estimate.offset_ns)
        self.report.tracker_offset_ms = (estimate.offset_ns / 1e6, estimate.confidence)
        self.emit("stage", f"{self.hand.value}: profile {self.report.profile_path.name}; tracker offset "
                           f"{estimate.offset_ns / 1e6:+.1f} ms; streaming")  # fmt: skip

    def _stream(self, frames, result: CalibrationResult) -> None:
        """The live pipeline until the simulated session is over; scoring afterwards, off the live path."""
        profile = result.profile
        # Online refinement is on in the demo: it keeps re-estimating the installations from the
        # hinge and joint-limit priors while the hand moves.
        refiner = OnlineRefiner(profile.link_R_imu, model_joint_frames(self.model), self.hand)
        retargeter = load(GROUP_RETARGETERS, "mink")(robot=f"leap_{self.hand.value}", model=self.model)
        stem = self.out_dir / f"demo_{self.hand.value}"
        # The exporters work in a process of their own: their Python work never holds the
        # interpreter the live stages need.
        # Not live, every frame reaches the exporters: on a busy machine their backlog takes a while to drain.
        close_s = SINK_CLOSE_S * (1 if self.live else LOSSLESS_SLOWDOWN)
        exports = ProcessSink(demo_exporters, (str(stem), str(self.report.profile_path), self.hand.value, self._aligner.clock,
                                               self._aligner.offset_ns),
                              name="exporters", close_s=close_s)  # fmt: skip
        scoring = _ScoringSink(self._client)
        pipeline = Pipeline(
            [TrackerStage(self._aligner, record=True), HandStage(HandTracker(profile, self.model, refiner=refiner)),
             RetargetStage(retargeter)],
            [exports, scoring],
            stop=self._session_over,
            deadline_s=(1 if self.live else LOSSLESS_SLOWDOWN) * (self.session_s - self.calibration_s) + PHASE_MARGIN_S,
            max_age_s=MAX_INPUT_AGE_S if self.live else None,
            sink_close_s=close_s,
        )  # fmt: skip
        live = pipeline.run(frames)
        if live.ended_by == "idle" and not self.glove.finished:
            raise self._fail("stream", f"the stream went silent before the session ended ({live.idle_error})")
        if live.ended_by == "deadline":
            raise self._fail("stream", f"the session did not end within {pipeline.deadline_s:.0f} s")
        r = self.report
        r.frames_streamed = live.frames_out
        if live.frames_out:
            r.e2e_latency_ms = tuple(live.latency_ms(q, "hand_latency_ns") for q in (50, 99, 100))
            r.output_latency_ms = tuple(live.latency_ms(q) for q in (50, 99, 100))
            r.input_latency_ms = tuple(live.latency_ms(q, "input_latency_ns") for q in (50, 99, 100))
        r.time_reversals = live.time_reversals
        r.stream_gap_frames = live.gap_frames
        r.too_old = live.too_old
        r.sink_dropped = live.sink_dropped
        r.stage_cpu_ms = {s.name: s.summary()["cpu_ms_per_item"] for s in live.stages}
        r.stage_wall_ms = {s.name: s.summary()["wall_ms_per_item"] for s in live.stages}
        retarget = next(s for s in live.stages if s.name == "retarget")
        if retarget.items:
            r.retarget_ms = (retarget.wall_ms(50), retarget.wall_ms(99))
        if live.sink_errors:
            raise self._fail("stream", f"sinks failed: {live.sink_errors}")
        r.exports = [Path(f"{stem}{suffix}") for suffix in DEMO_EXPORT_SUFFIXES]
        r.refinement_deg = float(refiner.correction_deg.max())
        self._score(scoring, retargeter)

    def _session_over(self, item: LiveFrame) -> bool:
        """True once the glove has written its last tick and this frame is from the end of it."""
        if not self.glove.finished:
            return False
        last = self.glove.ground_truth.last()
        return last is not None and item.glove.frame_time_ns >= last.host_time_ns - self.glove.period_ns

    def _score(self, scoring: "_ScoringSink", retargeter) -> None:
        """Every streamed frame against the simulator's ground truth."""
        heldout = {f: self.spans[f"heldout_pinch_{f}"] for f in PINCH_FINGERS}
        pinch_mm = {f: [] for f in PINCH_FINGERS}
        robot_results, robot_frames, human_gaps = [], [], []
        groups = self.model.vertex_groups
        times, joint_err, joint_fresh, tip_err, mesh_err, mesh_fresh, wrist_err, true_poses = [], [], [], [], [], [], [], []
        t0 = None
        rest_wrist = self.true_hand.joints_rest[0]
        truth_index = _TruthIndex(self.glove.ground_truth)
        est_hand = FastHand(self.model, self.report.calibration.profile.betas)
        for n, (frame, hand_frame, robot) in enumerate(scoring.items):
            truth = truth_index.find(frame)
            self.report.hand_frames.append(hand_frame)
            true_poses.append(truth.pose if truth is not None else np.full((16, 3), np.nan))
            if truth is None:
                continue
            t0 = frame.frame_time_ns if t0 is None else t0
            times.append((frame.frame_time_ns - t0) / 1e9)
            joint_err.append(np.rad2deg(joint_angle_error(hand_frame.pose[1:], truth.pose[1:])))
            joint_fresh.append(hand_frame.joint_valid[1:])
            true_world_v, _, true_kp = self.true_hand.forward(truth.pose)
            est_tips = hand_frame.keypoints[list(KP_TIPS)] - hand_frame.keypoints[KP_WRIST]
            tip_err.append(np.linalg.norm(est_tips - (true_kp[list(KP_TIPS)] - true_kp[KP_WRIST]), axis=-1) * 1e3)
            if hand_frame.tracked:
                wrist_err.append(np.linalg.norm(hand_frame.world_p_wrist - (rest_wrist + truth.wrist_position)) * 1e3)
            index = self.glove.motion_index(int(truth.frame_index))
            in_pinch = next((f for f, (a, b) in heldout.items() if a + 20 <= index < b), None)
            if in_pinch or n % MESH_EVERY == 0:
                est_v, est_j, _ = est_hand.forward(_hand_local(hand_frame.pose))
                true_v, true_j, _ = self.true_hand.forward(_hand_local(truth.pose))
                est_v = est_v - est_j[0]
                true_v = true_v - true_j[0]
                mesh_err.append(np.linalg.norm(est_v - true_v, axis=-1).mean() * 1e3)
                mesh_fresh.append(bool(hand_frame.joint_valid.all()))
                if in_pinch:
                    pinch_mm[in_pinch].append(1e3 * float(pinch_distance(est_v, groups[PULP_GROUPS[0]], groups[f"pulp_{in_pinch}"])))
            if robot is not None:
                # The robot is scored against the human's true thumb–finger gaps, from its own kinematics.
                human_gaps.append([pinch_distance(true_world_v, groups[PULP_GROUPS[0]], groups[f"pulp_{f}"]) for f in LEAP_FINGERS])
                robot_results.append(robot)
                robot_frames.append(hand_frame)
        r = self.report
        r.frames_compared = len(joint_err)
        r.times_s = np.array(times)
        r.true_poses = np.array(true_poses).reshape(-1, 16, 3)
        r.joint_error_deg = np.array(joint_err).reshape(-1, 15)
        r.joint_fresh = np.array(joint_fresh, dtype=bool).reshape(-1, 15)
        r.fingertip_error_mm = np.array(tip_err).reshape(-1, 5)
        r.mesh_error_mm = np.array(mesh_err)
        r.mesh_fresh = np.array(mesh_fresh, dtype=bool)
        r.wrist_error_mm = np.array(wrist_err)
        r.pinch_mm = {f: float(np.median(v)) for f, v in pinch_mm.items() if v}
        if robot_results and hasattr(retargeter, "evaluate"):
            metrics = retargeter.evaluate(robot_results, np.array(human_gaps, dtype=float), robot_frames)
            r.robot = {k: float(metrics[k]) for k in ROBOT_METRICS}
            # Against the gaps the retargeter was given (the calibrated stream's own pulps): what
            # the retargeter controls, without the calibration's pinch error. An aperture and a gap
            # curve, not a pinch success: a stream whose pulps never come within TOUCH_M has no
            # touching frame.
            given = [[res.diagnostics.pinch_distance_m[f] for f in LEAP_FINGERS] for res in robot_results]
            vs_stream = retargeter.evaluate(robot_results, np.array(given, dtype=float))
            r.robot["aperture_err_mm_vs_stream"] = float(vs_stream["aperture_err_mm"])
            r.robot["gap_curve_vs_stream"] = [list(row) for row in vs_stream["gap_curve"]]
        clock_err = np.abs(np.array(scoring.clock_offsets, dtype=float))
        r.clock_offset_error_ms = float(np.median(clock_err)) / 1e6 if clock_err.size else float("nan")

    def close(self) -> None:
        """Stop everything and collect the counters. Idempotent."""
        if self._closed:
            return
        self._closed = True
        r = self.report
        if self._client is not None:
            summary = self._client.sample_latency.summary()
            r.latency_ms = (summary["p50_ms"], summary["p99_ms"], summary["max_ms"])
            r.frames_received = self._client.counters.frames
            r.gaps = len(self._client.gaps)
            self._client.close()
        self.glove.stop()
        r.ticks = len(self.glove.ground_truth)
        r.injected = self.glove.ground_truth.event_counts()
        if self._aligner is not None:
            self._aligner.close()
        if self._tracker is not None:
            self._tracker.close()
        if self._server is not None:
            self._server.terminate()
            try:
                self._server.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._server.kill()


DEMO_EXPORT_SUFFIXES = (".mcap", ".bvh", ".openvr.jsonl")


def demo_exporters(stem: str, profile_path: str, hand: str, tracker_clock: str = "host", tracker_offset_ns: int = 0) -> list[ExporterSink]:
    """The demo's exporters (MCAP with the raw glove frames and tracker samples, BVH, OpenVR JSON lines) at ``stem`` + suffix.

    The MCAP's metadata says how the live path aligned the tracker (``tracker_clock``, and the
    offset it estimated, ns), so ``fsglove export`` of the recording places the wrist as the session did.
    """
    profile = load_profile(profile_path)
    mcap, bvh, openvr = (f"{stem}{suffix}" for suffix in DEMO_EXPORT_SUFFIXES)
    alignment = {"tracker_clock": tracker_clock, "tracker_offset_ns": str(int(tracker_offset_ns))}
    return [
        ExporterSink(load(GROUP_EXPORTERS, "mcap")(mcap, {"profiles": [profile], "mesh_rate_hz": 2, "metadata": alignment}), raw=True),
        ExporterSink(load(GROUP_EXPORTERS, "bvh")(bvh, {"hand": hand})),
        ExporterSink(load(GROUP_EXPORTERS, "openvr")(openvr, {})),
    ]


class _ScoringSink:
    """Keeps what scoring needs from each streamed frame; the scoring itself runs after the stream."""

    name = "scoring"

    def __init__(self, client: GrpcGloveSource) -> None:
        self._client = client
        self.items: list[tuple] = []
        self.clock_offsets: list[int] = []

    @property
    def count(self) -> int:
        return len(self.items)

    def write(self, item: LiveFrame) -> None:
        self.items.append((item.glove, item.hand, item.robot))
        # The true offset is 0 here (one machine, one clock): what the client estimates is its error.
        self.clock_offsets.append(self._client.clock.offset_at(item.glove.frame_time_ns))

    def close(self) -> None:
        """Nothing to flush: the items stay for scoring."""


class _TruthIndex:
    """Ground-truth ticks found by an IMU sample's device timestamp: the tick it was sent in, exactly."""

    def __init__(self, truth) -> None:
        self._truth = truth
        self._seen = 0
        self._by_stamp: dict[tuple[int, int], object] = {}

    def find(self, frame):
        """The tick of the frame's first fresh sample, or None."""
        k = int(np.argmax(frame.fresh)) if frame.fresh.any() else -1
        if k < 0 or frame.samples[k] is None:
            return None
        key = (k, frame.samples[k].device_time_ns // 1_000_000)
        if key not in self._by_stamp:
            for record in self._truth.since(self._seen):
                self._seen += 1
                for imu, stamp in enumerate(record.device_time_ms):
                    self._by_stamp[(imu, int(stamp))] = record
        return self._by_stamp.get(key)



def _interrupt(*_: object) -> None:
    raise KeyboardInterrupt


def _hand_process(hand: str, seed: int, stream_s: float, out_dir: Path, events: "multiprocessing.Queue", live: bool) -> None:
    """One hand end to end in this (child) process; events, then the report or the error, go to ``events``."""
    # SIGTERM (the parent giving up) unwinds like Ctrl-C, so exports are finalised on the way out.
    signal.signal(signal.SIGTERM, _interrupt)
    side = HandSide.parse(hand)
    try:
        run = _HandRun(side, seed, stream_s, out_dir, lambda kind, payload: events.put((kind, payload)), live)
        try:
            run.start()
            run.run()
        finally:
            run.close()
        r = run.report
        events.put(("stage", f"{hand}: drawing pictures"))
        take = HandTake(r.calibration.profile, r.hand_frames, r.true_poses, r.true_betas)
        r.pictures = sorted(write_pictures(take, run.model, out_dir).pictures.values())
        # The streamed frames stay here; the parent needs the figures.
        r.hand_frames, r.true_poses = [], np.empty((0, 16, 3))
        events.put(("result", r))
    except BaseException as exc:  # reported to the parent, which names the hand and exits non-zero
        message = str(exc) if isinstance(exc, DemoError) else f"{hand} hand: {type(exc).__name__}: {exc}"
        events.put(("error", message))


def run_demo(
    out_dir: Path,
    seed: int = 7,
    stream_s: float = 20.0,
    hands: tuple[str, ...] = ("right", "left"),
    on_event: Callable[[str, object], None] | None = None,
    live: bool = True,
) -> DemoReport:
    """Run each hand end to end in its own process (in parallel) and measure it against ground truth.

    ``on_event(kind, payload)`` receives ``("stage", str)`` and ``("progress", (hand, StepProgress))``.
    ``live=False`` delivers and processes every frame (gRPC credit for the whole session, no
    skipping of old frames) however long a busy machine takes: an accuracy run, not a real-time one.
    Raises ``DemoError`` naming the hand and the phase when one fails or misses its deadline.
    """
    if not stream_s > 0:
        raise ValueError(f"stream_s must be > 0 s, got {stream_s}")
    sides = [HandSide.parse(h).value for h in hands]
    if not sides or len(set(sides)) != len(sides):
        raise ValueError(f"hands must name 'right' and/or 'left' once each, got {list(hands)}")
    emit = on_event or (lambda kind, payload: None)
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")
    events = ctx.Queue()
    procs = {
        hand: ctx.Process(target=_hand_process, args=(hand, seed + i, stream_s, out_dir, events, live), name=f"fsglove-demo-{hand}")
        for i, hand in enumerate(sides)
    }
    # The backstop against a hang outside the phases: their deadlines added up, and the rest's allowance.
    slowdown = 1.0 if live else LOSSLESS_SLOWDOWN
    limit_s = START_S + capture_limit_s(CALIBRATION_BOUND_S, live) + (slowdown * stream_s + PHASE_MARGIN_S) + AFTER_S
    deadline = time.monotonic() + limit_s
    reports: dict[str, HandReport] = {}
    errors: list[str] = []
    try:
        for proc in procs.values():
            proc.start()
        while len(reports) + len(errors) < len(procs):
            try:
                kind, payload = events.get(timeout=1.0)
            except queue.Empty:
                dead = [h for h, p in procs.items() if not p.is_alive() and h not in reports and p.exitcode not in (0, None)]
                if dead and events.empty():
                    errors += [f"{h} hand: its process died (exit code {procs[h].exitcode})" for h in dead]
                    break
                if time.monotonic() > deadline:
                    errors.append(f"demo did not finish within {limit_s:.0f} s")
                    break
                continue
            if kind == "result":
                reports[payload.hand.value] = payload
            elif kind == "error":
                errors.append(payload)
            else:
                emit(kind, payload)
    finally:
        for proc in procs.values():
            proc.join(timeout=15.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5.0)
    if errors:
        raise DemoError("; ".join(errors))
    timings = {"simulate, calibrate, stream, score and draw (both hands in parallel)": time.perf_counter() - start}
    return DemoReport({hand: reports[hand] for hand in sides}, out_dir, timings)
