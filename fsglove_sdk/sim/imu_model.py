"""IMU measurement model: noise profiles, the simulated wearing, and readings from link rotations.

Frames (DESIGN §3, §6):

- model world ``M``: MANO's model frame; +y up, so gravity is −y and a palm-down hand has
  identity global orientation.
- IMU world ``W_i``: the world HI229 ``i`` reports in; z up, heading from its magnetometer.
  ``model_R_imuworld_i = A_i = A_NOMINAL · Rz(heading_i + drift_i(t))`` with
  ``A_NOMINAL = Rx(−90°)``, which takes the IMU world's x/y/z to model x/−z/+y.
- IMU body: FLU as the HI229 defines it; ``link_R_imu_i = C_i`` is the mounting: the
  installation error applied to the nominal mounting (``fsglove_sdk.mounting``).

The true reading satisfies ``model_R_link_i · C_i = A_i · imuworld_R_imu_i`` (DESIGN §6).
The reported orientation then carries, in the body frame, a constant bias rotation, a
dynamic error ``gain_i · ω_body`` (the fusion filter lagging fast motion) and white noise.

acc, gyro and mag are physical: gyro is the body angular velocity of the true IMU
orientation (backward differences of consecutive samples), acc is the body-frame specific
force of the wrist's linear acceleration and gravity (the fingers' own centripetal and
tangential terms are ignored: at 600 deg/s on a 5 cm lever they stay under 0.6 g for
brief flicks), and mag is the Earth field seen through the IMU's own (offset) heading,
which is what makes the device's heading disagree with the others.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Callable

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, HandSide
from fsglove_sdk.mounting import MODEL_R_IMUWORLD_NOMINAL, model_R_imuworld, nominal_link_R_imu
from fsglove_sdk.rotations import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_quat, quat_from_euler_xyz, quat_to_matrix

GRAVITY = 9.81
"""Standard gravity used to express acc in g, m/s²."""

A_NOMINAL = MODEL_R_IMUWORLD_NOMINAL
"""``model_R_imuworld`` with zero heading: ``Rx(−90°)``, IMU-world z-up → model +y-up."""

EARTH_FIELD_UT = 50.0
"""Magnitude of the Earth field in the simulated lab, µT."""

EARTH_INCLINATION = np.deg2rad(60.0)
"""Dip of the field below the horizon (northern hemisphere), rad."""


@dataclass(frozen=True)
class NoiseProfile:
    """How a simulated IMU errs. Angles are RMS over the three axes (a rotation's angle).

    Attributes:
        name: Profile name.
        white_deg: White orientation noise per sample, RMS deg.
        bias_deg: Constant per-IMU orientation bias, RMS deg (random axis).
        dynamic_gain_s: Orientation error per unit body angular rate (a lag), s: at
            600 deg/s the default gives 2.5°.
        dynamic_gain_spread: Relative spread of that gain between IMUs (normal, 1σ).
        heading_deg: Per-IMU heading offset, uniform ±this, deg.
        drift_deg_per_sqrt_min: Heading random walk: its 1σ after one minute, deg.
        installation_deg: Installation error, uniform ±this per Z-Y-X Euler axis, deg.
        gyro_noise_dps: Gyro white noise, 1σ per axis, deg/s.
        gyro_bias_dps: Constant gyro bias, 1σ per axis, deg/s.
        acc_noise_g: Accelerometer white noise, 1σ per axis, g.
        mag_noise_ut: Magnetometer white noise, 1σ per axis, µT.
        timestamp_jitter_ms: Device timestamps jitter uniformly by an integer in ±this, ms.
        loss_rate: Fraction of frames never sent.
        corrupt_rate: Fraction of frames sent with one payload byte flipped.
    """

    name: str
    white_deg: float = 0.3
    bias_deg: float = 0.8
    dynamic_gain_s: float = 2.5 / 600.0
    dynamic_gain_spread: float = 0.2
    heading_deg: float = 10.0
    drift_deg_per_sqrt_min: float = 1.0
    installation_deg: float = 20.0
    gyro_noise_dps: float = 0.1
    gyro_bias_dps: float = 0.2
    acc_noise_g: float = 0.002
    mag_noise_ut: float = 0.3
    timestamp_jitter_ms: int = 1
    loss_rate: float = 0.01
    corrupt_rate: float = 0.002

    def noiseless(self) -> "NoiseProfile":
        """The same wearing errors (heading offsets, installation), with every random error term off."""
        return replace(
            self, name=f"{self.name}-noiseless", white_deg=0.0, bias_deg=0.0, dynamic_gain_s=0.0, drift_deg_per_sqrt_min=0.0,
            gyro_noise_dps=0.0, gyro_bias_dps=0.0, acc_noise_g=0.0, mag_noise_ut=0.0, timestamp_jitter_ms=0,
            loss_rate=0.0, corrupt_rate=0.0,
        )  # fmt: skip


PROFILES = {
    "hi229": NoiseProfile("hi229"),
    "ideal": replace(NoiseProfile("hi229").noiseless(), name="ideal", heading_deg=0.0, installation_deg=0.0),
}
"""Named profiles: ``hi229`` (DESIGN §6 figures) and ``ideal`` (perfect sensors, perfect wearing)."""


def get_profile(profile: "str | NoiseProfile") -> NoiseProfile:
    """A profile by name (or pass one through); ``ValueError`` naming the known ones."""
    if isinstance(profile, NoiseProfile):
        return profile
    try:
        return PROFILES[profile]
    except KeyError:
        raise ValueError(f"unknown noise profile {profile!r}; known: {sorted(PROFILES)}") from None


@dataclass(frozen=True)
class SimulatedWearing:
    """The true errors of one wearing of the glove (the calibration's oracle).

    Attributes:
        heading_rad: ``(16,)`` per-IMU heading offset at t = 0, rad.
        link_R_imu: ``(16, 3, 3)`` installation error ``C_i``.
        imu_bias_rotvec: ``(16, 3)`` constant orientation bias, body frame, axis-angle rad.
        dynamic_gain_s: ``(16,)`` dynamic-error gain per IMU, s.
        gyro_bias_dps: ``(16, 3)`` gyro bias, deg/s.
        clock_offset_ms: ``(16,)`` int64 device clock at the first frame, ms.
    """

    heading_rad: np.ndarray
    link_R_imu: np.ndarray
    imu_bias_rotvec: np.ndarray
    dynamic_gain_s: np.ndarray
    gyro_bias_dps: np.ndarray
    clock_offset_ms: np.ndarray

    @property
    def model_R_imuworld(self) -> np.ndarray:
        """``(16, 3, 3)`` true world alignments ``A_i`` at t = 0 (without drift)."""
        return model_R_imuworld(self.heading_rad)

    def to_arrays(self, prefix: str = "wearing_") -> dict[str, np.ndarray]:
        """Flat arrays for ``np.savez``."""
        return {prefix + f.name: np.asarray(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_arrays(cls, arrays: "dict[str, np.ndarray]", prefix: str = "wearing_") -> "SimulatedWearing":
        """Inverse of ``to_arrays``."""
        return cls(**{f.name: np.asarray(arrays[prefix + f.name]) for f in fields(cls)})


def draw_wearing(
    profile: NoiseProfile, rng: np.random.Generator, hand: HandSide | str = HandSide.RIGHT, num_imus: int = NUM_IMUS
) -> SimulatedWearing:
    """A random wearing under ``profile``: installation errors around the nominal mounting of ``hand``."""
    d = np.deg2rad
    euler = rng.uniform(-1.0, 1.0, (num_imus, 3)) * d(profile.installation_deg)
    return SimulatedWearing(
        heading_rad=rng.uniform(-1.0, 1.0, num_imus) * d(profile.heading_deg),
        link_R_imu=quat_to_matrix(quat_from_euler_xyz(euler[:, 0], euler[:, 1], euler[:, 2])) @ nominal_link_R_imu(hand),
        imu_bias_rotvec=rng.normal(0.0, d(profile.bias_deg) / np.sqrt(3.0), (num_imus, 3)),
        dynamic_gain_s=profile.dynamic_gain_s * np.maximum(0.0, rng.normal(1.0, profile.dynamic_gain_spread, num_imus)),
        gyro_bias_dps=rng.normal(0.0, profile.gyro_bias_dps, (num_imus, 3)),
        clock_offset_ms=rng.integers(1_000, 10_000_000, num_imus).astype(np.int64),
    )


def true_imu_orientations(model_R_link: np.ndarray, link_R_imu: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
    """Error-free readings ``imuworld_R_imu = A_i^T · model_R_link_i · C_i``.

    Args:
        model_R_link: ``(T, 16, 3, 3)`` link rotations.
        link_R_imu: ``(16, 3, 3)`` installation ``C_i``.
        heading_rad: ``(T, 16)`` or ``(16,)`` heading of each IMU world (offset + drift), rad.

    Returns:
        ``(T, 16, 3, 3)``.
    """
    A = model_R_imuworld(heading_rad)
    return np.swapaxes(A, -1, -2) @ model_R_link @ link_R_imu


def body_angular_velocity(imuworld_R_imu: np.ndarray, dt_s: float, previous: np.ndarray | None = None) -> np.ndarray:
    """Body-frame angular velocity by backward differences, rad/s.

    ``ω_k = log(R_{k−1}^T R_k) / dt``, so ``R_k = R_{k−1} · exp(ω_k dt)`` holds exactly.

    Args:
        imuworld_R_imu: ``(T, N, 3, 3)`` orientations.
        dt_s: Sample period, s.
        previous: ``(N, 3, 3)`` orientation before the first sample; ``None``: ω_0 = 0.

    Returns:
        ``(T, N, 3)``.
    """
    before = np.concatenate([(imuworld_R_imu[:1] if previous is None else previous[None]), imuworld_R_imu[:-1]])
    return matrix_to_axis_angle(np.swapaxes(before, -1, -2) @ imuworld_R_imu) / dt_s


def specific_force(model_R_imu: np.ndarray, model_acc: np.ndarray) -> np.ndarray:
    """Accelerometer reading ``R^T (a − g) / 9.81``, g, body frame.

    Args:
        model_R_imu: ``(T, N, 3, 3)`` true IMU orientations in the model world.
        model_acc: ``(T, 3)`` linear acceleration in the model world, m/s² (gravity is −y).

    Returns:
        ``(T, N, 3)``.
    """
    force = (np.asarray(model_acc, dtype=float) + np.array([0.0, GRAVITY, 0.0])) / GRAVITY
    return np.einsum("tnji,tj->tni", model_R_imu, force)


EARTH_FIELD_IMUWORLD = EARTH_FIELD_UT * np.array([np.cos(EARTH_INCLINATION), 0.0, -np.sin(EARTH_INCLINATION)])
"""The field in an IMU world (x = magnetic north, z up), µT."""


def magnetic_field(imuworld_R_imu: np.ndarray) -> np.ndarray:
    """Magnetometer reading ``R^T m``, µT, ``(..., 3)`` from ``(..., 3, 3)`` orientations."""
    return np.einsum("...ji,j->...i", imuworld_R_imu, EARTH_FIELD_IMUWORLD)


def heading_drift(rng: np.random.Generator, n: int, num_imus: int, dt_s: float, sigma_rad_per_sqrt_min: float,
                  start: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """``(n, num_imus)`` random-walk heading drift continuing from ``start`` ``(num_imus,)``, rad."""
    steps = rng.normal(0.0, sigma_rad_per_sqrt_min * np.sqrt(dt_s / 60.0), (n, num_imus))
    return (np.zeros(num_imus) if start is None else start) + np.cumsum(steps, axis=0)


@dataclass(frozen=True)
class ImuReadings:
    """What the 16 IMUs report for T samples, plus the truth behind it.

    Attributes:
        quat: ``(T, 16, 4)`` reported ``imuworld_q_imu`` w,x,y,z.
        acc: ``(T, 16, 3)`` g. gyro: ``(T, 16, 3)`` deg/s. mag: ``(T, 16, 3)`` µT.
        true_quat: ``(T, 16, 4)`` error-free ``imuworld_q_imu``.
        error_rotvec: ``(T, 16, 3)`` total orientation error, body frame, axis-angle rad.
        dynamic_rotvec: ``(T, 16, 3)`` its dynamic part, rad.
        heading_rad: ``(T, 16)`` heading of each IMU world (offset + drift), rad.
    """

    quat: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray
    true_quat: np.ndarray
    error_rotvec: np.ndarray
    dynamic_rotvec: np.ndarray
    heading_rad: np.ndarray


class ImuSimulator:
    """Turns link rotations into IMU readings, chunk after chunk (drift and gyro continue across chunks).

    ``heading_error``, if given, is ``(t_s (T,), imuworld_R_imu (T, N, 3, 3)) → (T, N)``: extra heading of
    each IMU world at session time ``t_s`` (``t0_s`` at the first sample), e.g. drift continuous over a
    whole session or compass deviation (``fsglove_sdk.sim.mismatch``).
    """

    def __init__(
        self, wearing: SimulatedWearing, profile: NoiseProfile, rng: np.random.Generator, rate_hz: float,
        heading_error: "Callable[[np.ndarray, np.ndarray], np.ndarray] | None" = None, t0_s: float = 0.0,
    ) -> None:  # fmt: skip
        self.wearing = wearing
        self.profile = profile
        self.rng = rng
        self.dt_s = 1.0 / rate_hz
        self._drift = np.zeros(len(wearing.heading_rad))
        self._previous: np.ndarray | None = None
        self._heading_error = heading_error
        self._t_s = float(t0_s)

    def measure(self, model_R_link: np.ndarray, model_acc: np.ndarray) -> ImuReadings:
        """Readings for ``model_R_link`` ``(T, 16, 3, 3)`` and wrist acceleration ``(T, 3)`` m/s²."""
        p, w, rng = self.profile, self.wearing, self.rng
        n, k = model_R_link.shape[:2]
        drift = heading_drift(rng, n, k, self.dt_s, np.deg2rad(p.drift_deg_per_sqrt_min), self._drift)
        self._drift = drift[-1]
        heading = w.heading_rad + drift
        if self._heading_error is not None:
            t_s = self._t_s + self.dt_s * np.arange(n)
            heading = heading + self._heading_error(t_s, true_imu_orientations(model_R_link, w.link_R_imu, heading))
        self._t_s += self.dt_s * n
        true_R = true_imu_orientations(model_R_link, w.link_R_imu, heading)
        omega = body_angular_velocity(true_R, self.dt_s, self._previous)
        self._previous = true_R[-1]
        dynamic = w.dynamic_gain_s[:, None] * omega
        white = rng.normal(0.0, np.deg2rad(p.white_deg) / np.sqrt(3.0), (n, k, 3))
        error_R = axis_angle_to_matrix(w.imu_bias_rotvec) @ axis_angle_to_matrix(dynamic) @ axis_angle_to_matrix(white)
        reported = true_R @ error_R
        model_R_imu = model_R_link @ w.link_R_imu
        return ImuReadings(
            quat=matrix_to_quat(reported),
            acc=specific_force(model_R_imu, model_acc) + rng.normal(0.0, p.acc_noise_g, (n, k, 3)),
            gyro=np.rad2deg(omega) + w.gyro_bias_dps + rng.normal(0.0, p.gyro_noise_dps, (n, k, 3)),
            mag=magnetic_field(true_R) + rng.normal(0.0, p.mag_noise_ut, (n, k, 3)),
            true_quat=matrix_to_quat(true_R),
            error_rotvec=matrix_to_axis_angle(error_R),
            dynamic_rotvec=dynamic,
            heading_rad=heading,
        )
