"""A simulated dorsal tracker that speaks NatNet over loopback.

It turns simulator ground truth (the wrist's orientation and position in the model
world) into the pose a rigid body on the back of the hand would have in a tracker
world, adds tracker noise, and streams it through a ``NatNetServer`` after a
latency; its own ``poses()`` come from a ``NatNetTracker`` client on loopback, so
everything downstream reads real NatNet packets from real sockets.

Frames: ``trackerworld_T_body = trackerworld_T_model · model_T_wrist · wrist_T_body``
with ``model_R_trackerworld`` the profile's ``A'`` and ``body_T_wrist`` its mount
(``CalibrationProfile.tracker_T_wrist``); the tracker world shares the model world's origin.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from fsglove_sdk.datamodel import RigidBodyPose
from fsglove_sdk.plugin_api import Tracker
from fsglove_sdk.rotations import axis_angle_to_matrix, matrix_to_quat, quat_to_matrix
from fsglove_sdk.sim import GroundTruth, Motion, MotionSpec, generate_motion
from fsglove_sdk.tracking import TrackerHealth

from fsglove_trackers.natnet import NatNetTracker
from fsglove_trackers.natnet_protocol import MocapFrame, RigidBodySample
from fsglove_trackers.natnet_server import NatNetServer

BODY_ID = 1


@dataclass(frozen=True)
class TrackerNoise:
    """How the simulated tracker errs.

    Attributes:
        position_m: White position noise, 1σ per axis, m.
        rotation_deg: White orientation noise, RMS angle, deg.
        latency_s: Delay from the true instant to sending the frame, s.
        clock_offset_ns: The tracker clock reads true host time plus this, ns.
        dropout_rate: Fraction of frames not sent.
    """

    position_m: float = 0.0005
    rotation_deg: float = 0.1
    latency_s: float = 0.005
    clock_offset_ns: int = 0
    dropout_rate: float = 0.0


def dorsal_body_poses(model_R_wrist: np.ndarray, model_p_wrist: np.ndarray, model_R_trackerworld: np.ndarray,
                      body_T_wrist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Tracker-world pose of the dorsal rigid body from the wrist's model-world pose.

    Args:
        model_R_wrist: ``(T, 3, 3)`` wrist orientation in the model world.
        model_p_wrist: ``(T, 3)`` wrist joint position in the model world, m.
        model_R_trackerworld: ``(3, 3)`` ``A'``.
        body_T_wrist: ``(4, 4)`` wrist pose in the body frame, m.

    Returns:
        ``(T, 3)`` ``trackerworld_p_body``, m, and ``(T, 4)`` ``trackerworld_q_body`` w,x,y,z.
    """
    tracker_R_model = np.asarray(model_R_trackerworld, dtype=float).T
    body_R_wrist, body_p_wrist = body_T_wrist[:3, :3], body_T_wrist[:3, 3]
    R = tracker_R_model @ np.asarray(model_R_wrist, dtype=float) @ body_R_wrist.T
    p = np.einsum("ij,tj->ti", tracker_R_model, np.asarray(model_p_wrist, dtype=float)) - R @ body_p_wrist
    return p, matrix_to_quat(R)


class SimulatedTracker(Tracker):
    """Simulator truth as a NatNet-streaming dorsal tracker.

    Args:
        truth: A ``Motion`` played in real time from ``start``, or a live ``GroundTruth``
            of a running simulated glove, followed tick by tick (pose times = tick host times).
        noise: Noise, latency and clock offset.
        seed: Noise and dropout seed.
        model_R_trackerworld: ``(3, 3)`` ``A'``; identity if ``None``.
        body_T_wrist: ``(4, 4)`` mount; identity if ``None``.
        wrist_rest_m: ``(3,)`` the model's rest wrist joint; the truth's wrist position is a
            translation from it.
        body: Rigid-body name in the model definitions.
        natnet_version: Bitstream version of the stream.
    """

    name = "sim"
    description = "simulated dorsal tracker from simulator truth, streamed over loopback NatNet"

    def __init__(
        self,
        truth: Motion | GroundTruth,
        noise: TrackerNoise | None = None,
        seed: int = 0,
        model_R_trackerworld: np.ndarray | None = None,
        body_T_wrist: np.ndarray | None = None,
        wrist_rest_m: np.ndarray | None = None,
        body: str = "hand",
        natnet_version: tuple[int, int, int, int] = (4, 1, 0, 0),
    ) -> None:
        self.truth = truth
        self.noise = noise or TrackerNoise()
        self.model_R_trackerworld = np.eye(3) if model_R_trackerworld is None else np.asarray(model_R_trackerworld, float)
        self.body_T_wrist = np.eye(4) if body_T_wrist is None else np.asarray(body_T_wrist, float)
        self.wrist_rest_m = np.zeros(3) if wrist_rest_m is None else np.asarray(wrist_rest_m, float)
        self.body = body
        self._rng = np.random.default_rng(seed)
        self.sent: list[tuple[int, np.ndarray, np.ndarray]] = []
        """``(true time ns, trackerworld_p_body, trackerworld_q_body)`` of every frame sent, before noise."""
        self.server = NatNetServer({BODY_ID: body}, natnet_version=natnet_version)
        self._stop = threading.Event()
        self.finished = threading.Event()
        """Set once a ``Motion`` has been played to its end."""
        try:
            self.client = NatNetTracker("127.0.0.1", self.server.address[1], local_ip="127.0.0.1")
        except BaseException:
            self.server.close()
            raise
        self._thread = threading.Thread(target=self._run, name="fsglove-sim-tracker", daemon=True)
        self._thread.start()

    @classmethod
    def from_spec(cls, spec: str) -> "SimulatedTracker":
        """``"seed=0,rate=240,duration=10,latency_ms=5,offset_ms=0,noise_mm=0.5,noise_deg=0.1"`` (random motion)."""
        keys = {"seed": int, "rate": float, "duration": float, "latency_ms": float, "offset_ms": float,
                "noise_mm": float, "noise_deg": float, "dropout": float}  # fmt: skip
        values: dict[str, float] = {"seed": 0, "rate": 240.0, "duration": 10.0, "latency_ms": 5.0, "offset_ms": 0.0,
                                    "noise_mm": 0.5, "noise_deg": 0.1, "dropout": 0.0}  # fmt: skip
        for part in (p.strip() for p in spec.split(",") if p.strip()):
            key, _, value = part.partition("=")
            if key not in keys:
                raise ValueError(f"sim tracker: unknown option {key!r} in {spec!r}; use {sorted(keys)}")
            try:
                values[key] = keys[key](value)
            except ValueError:
                raise ValueError(f"sim tracker: {key}={value!r} is not a valid {keys[key].__name__}") from None
        seed = int(values["seed"])
        motion = generate_motion(MotionSpec(duration_s=values["duration"], rate_hz=values["rate"]), np.random.default_rng(seed))
        noise = TrackerNoise(values["noise_mm"] / 1000.0, values["noise_deg"], values["latency_ms"] / 1000.0,
                             round(values["offset_ms"] * 1e6), values["dropout"])  # fmt: skip
        return cls(motion, noise, seed)

    def _samples(self) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
        """``(true host time, model_R_wrist, model_p_wrist)`` as the truth becomes due or available."""
        if isinstance(self.truth, Motion):
            motion = self.truth
            R = motion.link_rotations()[:, 0]
            t0 = time.monotonic_ns() - int(motion.times_ns[0])
            for i in range(len(motion)):
                yield t0 + int(motion.times_ns[i]), R[i], self.wrist_rest_m + motion.wrist_position[i]
            self.finished.set()
            return
        # A tick's host write time is late whenever the glove's writer thread was; the instant the
        # pose belongs to is the tick's place on the glove's schedule: the earliest write seen so
        # far, minus its index, fixes that schedule.
        seen = 0
        period_ns = round(1e9 / self.truth.rate_hz)
        schedule_ns: int | None = None
        while not self._stop.is_set():
            for record in self.truth.since(seen):
                seen += 1
                start = int(record.host_time_ns) - int(record.frame_index) * period_ns
                schedule_ns = start if schedule_ns is None else min(schedule_ns, start)
                due = schedule_ns + int(record.frame_index) * period_ns
                yield due, record.model_R_link[0], self.wrist_rest_m + record.wrist_position
            self._stop.wait(0.002)

    def _run(self) -> None:
        n = self.noise
        frame_number = 0
        for t_true, R, p in self._samples():
            if self._stop.is_set():
                return
            frame_number += 1
            if n.dropout_rate and self._rng.random() < n.dropout_rate:
                continue
            p_body, q_body = dorsal_body_poses(R[None], p[None], self.model_R_trackerworld, self.body_T_wrist)
            p_body, q_body = p_body[0], q_body[0]
            self.sent.append((t_true, p_body, q_body))
            noisy_p = p_body + self._rng.normal(0.0, n.position_m, 3)
            rotvec = self._rng.normal(0.0, np.deg2rad(n.rotation_deg) / np.sqrt(3.0), 3)
            noisy_q = matrix_to_quat(axis_angle_to_matrix(rotvec) @ quat_to_matrix(q_body))
            due = t_true + round(n.latency_s * 1e9)
            wait = due - time.monotonic_ns()
            if wait > 0 and self._stop.wait(wait / 1e9):
                return
            stamp = t_true + n.clock_offset_ns
            w, x, y, z = (float(v) for v in noisy_q)
            self.server.send_frame(MocapFrame(
                frame_number, [RigidBodySample(BODY_ID, tuple(float(v) for v in noisy_p), (x, y, z, w), 0.0002, True)],
                stamp / 1e9, stamp, stamp, time.monotonic_ns() + n.clock_offset_ns, 0,
            ))  # type: ignore[arg-type]  # fmt: skip
        if self.finished.is_set() and not self._stop.wait(0.05):
            # The last frames have crossed loopback by now: end the client's stream.
            self.client.close()

    def rigid_bodies(self) -> list[str]:
        return self.client.rigid_bodies()

    def poses(self) -> Iterator[RigidBodyPose]:
        """Poses as the NatNet client decodes them; a played ``Motion`` ends the stream shortly after its end."""
        return self.client.poses()

    def health(self) -> TrackerHealth:
        return self.client.health()

    def close(self) -> None:
        """Stop streaming and close client and server. Idempotent."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.client.close()
        self.server.close()
