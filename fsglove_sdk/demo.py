"""The end-to-end demo pipeline, without presentation.

For each hand: a simulated user wears a simulated glove streaming HI229 frames
on 16 virtual serial ports; ``fsglove serve`` (its own process) reads them with
the serial driver and serves them over gRPC on loopback; the PC client receives
them, a simulated NatNet tracker on the back of the hand supplies wrist poses;
the guided session captures the calibration (reference poses, functional
motion, pinches, tracker alignment), DiffHCal solves it, and the calibrated
hand stream runs live — retargeted onto a LEAP hand and exported to MCAP, BVH
and OpenVR-style JSON. Everything is measured against the simulator's ground
truth. Plugins are used through the registry, as any application would.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fsglove_sdk.calibration.calibrate import CalibrationResult, calibrate
from fsglove_sdk.calibration.online import OnlineRefiner
from fsglove_sdk.calibration.profile import save_profile
from fsglove_sdk.calibration.session import CalibrationSession
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.anatomy import model_joint_frames
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.measurements import HandMeasurements, measure_hand
from fsglove_sdk.hand.model_data import KP_TIPS, KP_WRIST, PULP_GROUPS
from fsglove_sdk.hand.resolve import load_hand_model
from fsglove_sdk.hand_stream import HandFrame, HandTracker
from fsglove_sdk.metrics import joint_angle_error, pinch_distance
from fsglove_sdk.plugin_api import GROUP_EXPORTERS, GROUP_RETARGETERS, GROUP_TRACKERS
from fsglove_sdk.registry import load
from fsglove_sdk.report import HandTake, write_pictures
from fsglove_sdk.rotations import axis_angle_to_matrix
from fsglove_sdk.sim.calibration_user import PINCH_FINGERS, session_motion, subject_betas
from fsglove_sdk.sim.glove import SimulatedGlove
from fsglove_sdk.tracking import PoseAligner, dorsal_angular_speed, estimate_time_offset, tracker_angular_speed
from fsglove_sdk.transport.client_source import GrpcGloveSource

TRACKER_WAIT_S = 0.03
"""How long a glove frame waits for the tracker pose of its instant (the tracker's latency differs)."""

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
        calibration: The calibration result (profile, residuals).
        profile_path: Where the profile went.
        tracker_offset_ms: Estimated tracker→glove time offset, ms (and its confidence).
        times_s: ``(N,)`` stream time of each compared frame, s.
        joint_error_deg: ``(N, 15)`` joint-angle error against ground truth.
        fingertip_error_mm: ``(N, 5)`` wrist-relative fingertip error.
        mesh_error_mm: ``(M,)`` mean per-vertex error of the hand-frame mesh.
        wrist_error_mm: ``(N,)`` wrist position error (tracker through the calibration).
        pinch_mm: Finger → estimated thumb–finger pad distance in the held-out pinches.
        robot_pinch: Finger → share of held-out pinch frames the LEAP closed.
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
    calibration: CalibrationResult | None = None
    profile_path: Path | None = None
    tracker_offset_ms: tuple[float, float] = (float("nan"), 0.0)
    times_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    joint_error_deg: np.ndarray = field(default_factory=lambda: np.empty((0, 15)))
    fingertip_error_mm: np.ndarray = field(default_factory=lambda: np.empty((0, 5)))
    mesh_error_mm: np.ndarray = field(default_factory=lambda: np.empty(0))
    wrist_error_mm: np.ndarray = field(default_factory=lambda: np.empty(0))
    pinch_mm: dict[str, float] = field(default_factory=dict)
    robot_pinch: dict[str, float] = field(default_factory=dict)
    retarget_ms: tuple[float, float] = (float("nan"), float("nan"))
    exports: list[Path] = field(default_factory=list)
    true_betas: np.ndarray = field(default_factory=lambda: np.zeros(10))
    hand_frames: list[HandFrame] = field(default_factory=list)
    true_poses: np.ndarray = field(default_factory=lambda: np.empty((0, 16, 3)))
    pictures: list[Path] = field(default_factory=list)
    clock_offset_error_ms: float = float("nan")
    refinement_deg: float = float("nan")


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
                "joint_error_mean_deg": float(h.joint_error_deg.mean()) if h.joint_error_deg.size else float("nan"),
                "joint_error_p95_deg": _percentile(h.joint_error_deg, 95),
                "fingertip_error_mean_mm": float(h.fingertip_error_mm.mean()) if h.fingertip_error_mm.size else float("nan"),
                "fingertip_error_p95_mm": _percentile(h.fingertip_error_mm, 95),
                "mesh_error_mean_mm": float(h.mesh_error_mm.mean()) if h.mesh_error_mm.size else float("nan"),
                "wrist_error_median_mm": _percentile(h.wrist_error_mm, 50),
                "wrist_error_p95_mm": _percentile(h.wrist_error_mm, 95),
                "heldout_pinch_mm": h.pinch_mm,
                "leap_pinch_closed": h.robot_pinch,
                "online_refinement_max_deg": h.refinement_deg,
                "retarget_p50_ms": h.retarget_ms[0],
                "retarget_p99_ms": h.retarget_ms[1],
                "betas": [float(b) for b in h.calibration.profile.betas] if h.calibration else [],
                "true_betas": [float(b) for b in h.true_betas],
                "compared_frames": int(len(h.joint_error_deg)),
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
    """One hand's pipeline: glove → serve → client → calibration → stream → retarget → export."""

    def __init__(self, hand: HandSide, seed: int, stream_s: float, out_dir: Path, emit: Callable[[str, object], None]) -> None:
        self.hand = hand
        self.emit = emit
        self.out_dir = out_dir
        self.model = load_hand_model(hand)
        self.betas = subject_betas(seed, self.model.num_betas)
        self.report = HandReport(hand=hand, true_betas=self.betas)
        self.motion, self.spans, _ = session_motion(self.model, self.betas, seed, stream_s)
        self.glove = SimulatedGlove(hand=hand, seed=seed, motion=self.motion)
        self.true_hand = FastHand(self.model, self.betas)
        # The tracker's world and its mount on the hand: what the calibration must find.
        self.model_R_trackerworld = axis_angle_to_matrix(np.array([0.0, 0.7 if hand is HandSide.RIGHT else -0.5, 0.1]))
        self.body_T_wrist = np.eye(4)
        self.body_T_wrist[:3, :3] = axis_angle_to_matrix(np.array([0.05, -0.1, 0.15]))
        self.body_T_wrist[:3, 3] = [0.0, -0.035, 0.01]
        self.error: BaseException | None = None
        self._server: subprocess.Popen | None = None
        self._client: GrpcGloveSource | None = None
        self._aligner: PoseAligner | None = None
        self._tracker = None
        self._closed = False

    def start(self) -> None:
        """Open the ports, start ``fsglove serve`` and the client, then the glove and the tracker."""
        self.glove.open()
        config = self.glove.write_config(self.out_dir / f"glove_{self.hand.value}.toml")
        port = _free_port()
        self._server = subprocess.Popen(
            [sys.executable, "-m", "fsglove_sdk.cli.main", "serve", "--config", str(config), "--bind", f"127.0.0.1:{port}"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + 30.0
        while not _listening(port):
            if self._server.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"fsglove serve did not start: {self._server.stderr.read().decode(errors='replace')[-500:]}")
            time.sleep(0.05)
        self._client = GrpcGloveSource(f"127.0.0.1:{port}")
        while not all(h.connected for h in self._client.health()):
            if self._server.poll() is not None:
                raise RuntimeError(f"fsglove serve exited: {self._server.stderr.read().decode(errors='replace')[-500:]}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.hand.value}: fsglove serve did not open the glove's ports within 30 s")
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
        try:
            self._run()
        except BaseException as exc:  # reported by the caller, after the other hand finished
            self.error = exc
        finally:
            self.close()

    def _run(self) -> None:
        session = CalibrationSession()
        frames = self._client.frames()
        calib_frames = []
        for frame in frames:
            calib_frames.append(frame)
            progress = session.feed(frame, self._aligner.pose_at(frame.frame_time_ns, timeout_s=TRACKER_WAIT_S))
            self.emit("progress", (self.hand, progress))
            if session.complete:
                break
        if not session.complete:
            raise RuntimeError(f"{self.hand.value}: the stream ended during calibration step {session.current.name}")
        self.emit("stage", f"{self.hand.value}: calibration captured; solving pose, shape and tracker alignment")
        ruler = measure_hand(self.model, self.betas)
        rng = np.random.default_rng(int(self.hand is HandSide.LEFT))
        measured = HandMeasurements(ruler.length_m + rng.uniform(-0.002, 0.002), ruler.breadth_m + rng.uniform(-0.002, 0.002))
        mount_prior = self.body_T_wrist[:3, 3] + np.array([0.004, -0.003, 0.002])
        result = calibrate(session.capture, self.model, measurements=measured, mount_body_p_wrist=mount_prior, user="simulated")
        profile_path = save_profile(result.profile, self.out_dir / f"profile_{self.hand.value}.json")
        self.report.calibration, self.report.profile_path = result, profile_path

        gt, gs = dorsal_angular_speed(calib_frames)
        tt, ts = tracker_angular_speed(self._aligner.received, clock="tracker")
        estimate = estimate_time_offset(gt, gs, tt, ts, max_offset_ns=100_000_000)
        self._aligner.set_offset(estimate.offset_ns)
        self.report.tracker_offset_ms = (estimate.offset_ns / 1e6, estimate.confidence)
        self.emit("stage", f"{self.hand.value}: profile {profile_path.name}; tracker offset {estimate.offset_ns / 1e6:+.1f} ms; streaming")
        self._stream(frames, result)

    def _stream(self, frames, result: CalibrationResult) -> None:
        profile = result.profile
        # Online refinement is on in the demo: it keeps re-estimating the installations from the
        # hinge and joint-limit priors while the hand moves.
        refiner = OnlineRefiner(profile.link_R_imu, model_joint_frames(self.model), self.hand)
        tracker = HandTracker(profile, self.model, refiner=refiner)
        est_hand = FastHand(self.model, profile.betas)
        retargeter = load(GROUP_RETARGETERS, "mink")(robot=f"leap_{self.hand.value}", model=self.model)
        stem = self.out_dir / f"demo_{self.hand.value}"
        exporters = [
            load(GROUP_EXPORTERS, "mcap")(f"{stem}.mcap", {"profiles": [profile], "mesh_rate_hz": 2}),
            load(GROUP_EXPORTERS, "bvh")(f"{stem}.bvh", {"hand": self.hand.value}),
            load(GROUP_EXPORTERS, "openvr")(f"{stem}.openvr.jsonl", {}),
        ]
        heldout = {f: self.spans[f"heldout_pinch_{f}"] for f in PINCH_FINGERS}
        pinch_mm = {f: [] for f in PINCH_FINGERS}
        robot_closed = {f: [] for f in PINCH_FINGERS}
        times, joint_err, tip_err, mesh_err, wrist_err, retarget_ns, clock_err, true_poses = [], [], [], [], [], [], [], []
        t0 = None
        rest_wrist = self.true_hand.joints_rest[0]
        truth_index = _TruthIndex(self.glove.ground_truth)
        try:
            for n, frame in enumerate(frames):
                if self.glove.finished and frame.frame_time_ns > self.glove.ground_truth.frames()[-1].host_time_ns:
                    break  # the simulated session is over; the server only repeats stale frames now
                hand_frame = tracker.process(frame, self._aligner.pose_at(frame.frame_time_ns, timeout_s=TRACKER_WAIT_S))
                start = time.perf_counter_ns()
                robot = retargeter.step(hand_frame)
                retarget_ns.append(time.perf_counter_ns() - start)
                exporters[0].write(frame)
                for exporter in exporters:
                    exporter.write(hand_frame)
                # The true offset is 0 here (one machine, one clock): what the client estimates is its error.
                clock_err.append(self._client.clock.offset_at(frame.frame_time_ns))
                truth = truth_index.find(frame)
                self.report.hand_frames.append(hand_frame)
                true_poses.append(truth.pose if truth is not None else np.full((16, 3), np.nan))
                if truth is None or not hand_frame.joint_valid.all():
                    continue
                t0 = frame.frame_time_ns if t0 is None else t0
                times.append((frame.frame_time_ns - t0) / 1e9)
                joint_err.append(np.rad2deg(joint_angle_error(hand_frame.pose[1:], truth.pose[1:])))
                _, _, true_kp = self.true_hand.forward(truth.pose)
                est_tips = hand_frame.keypoints[list(KP_TIPS)] - hand_frame.keypoints[KP_WRIST]
                tip_err.append(np.linalg.norm(est_tips - (true_kp[list(KP_TIPS)] - true_kp[KP_WRIST]), axis=-1) * 1e3)
                if hand_frame.tracked:
                    wrist_err.append(np.linalg.norm(hand_frame.world_p_wrist - (rest_wrist + truth.wrist_position)) * 1e3)
                index = int(truth.frame_index)
                in_pinch = next((f for f, (a, b) in heldout.items() if a + 20 <= index < b), None)
                if in_pinch or n % MESH_EVERY == 0:
                    est_v, est_j, _ = est_hand.forward(_hand_local(hand_frame.pose))
                    true_v, true_j, _ = self.true_hand.forward(_hand_local(truth.pose))
                    est_v = est_v - est_j[0]
                    true_v = true_v - true_j[0]
                    mesh_err.append(np.linalg.norm(est_v - true_v, axis=-1).mean() * 1e3)
                    if in_pinch:
                        groups = self.model.vertex_groups
                        pinch_mm[in_pinch].append(1e3 * float(pinch_distance(est_v, groups[PULP_GROUPS[0]], groups[f"pulp_{in_pinch}"])))
                        robot_closed[in_pinch].append(robot.diagnostics.pinch_weight.get(_robot_finger(in_pinch), 0.0) >= 0.5)
        finally:
            for exporter in exporters:
                exporter.close()
        r = self.report
        r.times_s = np.array(times)
        r.true_poses = np.array(true_poses).reshape(-1, 16, 3)
        r.joint_error_deg = np.array(joint_err).reshape(-1, 15)
        r.fingertip_error_mm = np.array(tip_err).reshape(-1, 5)
        r.mesh_error_mm = np.array(mesh_err)
        r.wrist_error_mm = np.array(wrist_err)
        r.pinch_mm = {f: float(np.median(v)) for f, v in pinch_mm.items() if v}
        r.robot_pinch = {f: float(np.mean(v)) for f, v in robot_closed.items() if v and _robot_finger(f)}
        r.retarget_ms = (float(np.percentile(retarget_ns, 50)) / 1e6, float(np.percentile(retarget_ns, 99)) / 1e6) if retarget_ns else r.retarget_ms
        r.exports = [Path(e.path) for e in exporters]
        r.refinement_deg = float(refiner.correction_deg.max())
        r.clock_offset_error_ms = float(np.median(np.abs(clock_err))) / 1e6 if clock_err else float("nan")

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
            records = self._truth.frames()
            for record in records[self._seen :]:
                for imu, stamp in enumerate(record.device_time_ms):
                    self._by_stamp[(imu, int(stamp))] = record
            self._seen = len(records)
        return self._by_stamp.get(key)


def _robot_finger(human: str) -> str | None:
    """The LEAP finger a human finger drives (the LEAP has no little finger)."""
    return {"index": "index", "middle": "middle", "ring": "ring"}.get(human)


def run_demo(
    out_dir: Path,
    seed: int = 7,
    stream_s: float = 20.0,
    hands: tuple[str, ...] = ("right", "left"),
    on_event: Callable[[str, object], None] | None = None,
) -> DemoReport:
    """Run both hands end to end (in parallel) and measure them against ground truth.

    ``on_event(kind, payload)`` receives ``("stage", str)`` and ``("progress", (hand, StepProgress))``.
    """
    emit = on_event or (lambda kind, payload: None)
    out_dir.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    start = time.perf_counter()
    runs = [_HandRun(HandSide.parse(h), seed + i, stream_s, out_dir, emit) for i, h in enumerate(hands)]
    timings["simulate users (motion, pinches)"] = time.perf_counter() - start
    try:
        t = time.perf_counter()
        for run in runs:
            run.start()
        timings["start servers, clients, trackers"] = time.perf_counter() - t
        t = time.perf_counter()
        threads = [threading.Thread(target=run.run, name=f"demo-{run.hand.value}") for run in runs]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        timings["calibrate + stream (real time)"] = time.perf_counter() - t
    finally:
        for run in runs:
            run.close()
    for run in runs:
        if run.error is not None:
            raise RuntimeError(f"{run.hand.value} hand: {run.error}") from run.error
    t = time.perf_counter()
    for run in runs:
        r = run.report
        emit("stage", f"{run.hand.value}: drawing pictures")
        take = HandTake(r.calibration.profile, r.hand_frames, r.true_poses, r.true_betas)
        r.pictures = sorted(write_pictures(take, run.model, out_dir).pictures.values())
    timings["pictures"] = time.perf_counter() - t
    return DemoReport({run.hand.value: run.report for run in runs}, out_dir, timings)

