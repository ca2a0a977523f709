"""Glove frames straight from a ground-truth motion, faster than real time.

The same IMU model as the pty glove, without the serial path: for calibration
studies and benchmarks that need many subjects. Adds the two slow effects of a
real wearing on top of the ``SimulatedWearing``:

* soft-tissue artefact — each IMU's mounting tilts by up to ``soft_tissue_deg``
  (about a fixed random axis) in proportion to its joint's flexion;
* glove stretch — each mounting rotates slowly, ``stretch_deg_per_min``, about
  a fixed random axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuSample
from fsglove_sdk.hand.anatomy import BEND, JOINT_LIMITS
from fsglove_sdk.rotations import axis_angle_to_matrix
from fsglove_sdk.sim.imu_model import ImuReadings, ImuSimulator, NoiseProfile, SimulatedWearing, get_profile
from fsglove_sdk.sim.motion import Motion


@dataclass(frozen=True)
class WearingDynamics:
    """Slow changes of the mounting while the glove is worn.

    Attributes:
        soft_tissue_deg: Mounting tilt at full flexion of the IMU's joint, deg.
        stretch_deg_per_min: Mounting rotation rate from the glove stretching, deg/min.
        seed: Fixes the random axes.
    """

    soft_tissue_deg: float = 2.0
    stretch_deg_per_min: float = 0.0
    seed: int = 0


def mounting_drift(motion: Motion, dynamics: WearingDynamics) -> np.ndarray:
    """``(T, 16, 3, 3)`` extra link-frame rotation of each mounting over the motion."""
    rng = np.random.default_rng(dynamics.seed)
    axes = rng.normal(size=(2, NUM_IMUS, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    bend_max = np.maximum(JOINT_LIMITS[:, BEND, 1], 1e-6)
    flexion = np.clip(motion.angles[:, :, BEND] / bend_max, -1.0, 1.0)
    flexion[:, 0] = 0.0
    soft = np.deg2rad(dynamics.soft_tissue_deg) * flexion[..., None] * axes[0]
    minutes = (motion.times_ns - motion.times_ns[0]) / 60e9
    stretch = np.deg2rad(dynamics.stretch_deg_per_min) * minutes[:, None, None] * axes[1]
    return axis_angle_to_matrix(soft) @ axis_angle_to_matrix(stretch)


def glove_frames_from_motion(
    motion: Motion,
    wearing: SimulatedWearing,
    profile: NoiseProfile | str = "hi229",
    rng: np.random.Generator | None = None,
    dynamics: WearingDynamics | None = None,
    glove_id: str = "sim",
    t0_ns: int = 0,
    heading_error: "Callable[[np.ndarray, np.ndarray], np.ndarray] | None" = None,
    session_t0_s: float = 0.0,
) -> tuple[list[GloveFrame], ImuReadings]:
    """Every sample of ``motion`` as a fresh ``GloveFrame`` (host time = motion time + ``t0_ns``).

    ``heading_error`` and ``session_t0_s`` (the motion's start in session time, s) pass to
    ``ImuSimulator``: extra heading that continues across the pieces of one session.
    Returns the frames and the raw readings (``true_quat`` etc. for oracles).
    """
    profile = get_profile(profile)
    rng = rng or np.random.default_rng(0)
    dynamics = dynamics or WearingDynamics()
    rate_hz = 1e9 / float(np.median(np.diff(motion.times_ns))) if len(motion) > 1 else 100.0
    model_R_link = motion.link_rotations() @ mounting_drift(motion, dynamics)
    simulator = ImuSimulator(wearing, profile, rng, rate_hz, heading_error, session_t0_s)
    readings = simulator.measure(model_R_link, motion.wrist_acceleration)
    hand = HandSide.parse(motion.hand)
    fresh = np.ones(NUM_IMUS, dtype=bool)
    age = np.zeros(NUM_IMUS, dtype=np.int64)
    frames = []
    for t, time_ns in enumerate(motion.times_ns):
        host = int(time_ns) + t0_ns
        samples = [
            ImuSample(
                imu=k,
                device_time_ns=int(wearing.clock_offset_ms[k]) * 1_000_000 + int(time_ns),
                host_time_ns=host,
                seq=t,
                quat=readings.quat[t, k],
                acc=readings.acc[t, k],
                gyro=readings.gyro[t, k],
                mag=readings.mag[t, k],
            )
            for k in range(NUM_IMUS)
        ]
        frames.append(GloveFrame(host, samples, fresh.copy(), age.copy(), hand, glove_id, t))
    return frames, readings
