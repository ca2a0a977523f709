"""Calibration accuracy on simulated subjects: one subject's session, the methods, the metrics.

A subject (shape β ~ N(0, I), a random wearing of the glove under a noise
profile) performs the calibration sequence, then ``free_s`` seconds of free
motion, then four held-out pinches. Each method turns the capture into a
profile; the free motion and the pinches, seen through the simulated glove and
that profile, are compared with the ground truth. Used by
``benchmarks/bench_calibration.py`` and the cohort tests.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fsglove_sdk.calibration.calibrate import CalibrationLimits, CalibrationRefused, calibrate
from fsglove_sdk.calibration.contacts import PINCH_FINGERS, pinch_contact
from fsglove_sdk.calibration.online import OnlineRefiner, OnlineRefinerOptions
from fsglove_sdk.calibration.pose_solver import PoseSolverOptions
from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.calibration.session import CalibrationCapture, CalibrationSession
from fsglove_sdk.hand.anatomy import link_rotations, model_joint_frames, pose_from_link_rotations, pose_to_anatomical
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.measurements import HandMeasurements, measure_hand
from fsglove_sdk.hand.model_data import HandModelData
from fsglove_sdk.metrics import fingertip_error, joint_angle_error, pinch_distance
from fsglove_sdk.rotations import quat_normalize, quat_to_matrix
from fsglove_sdk.sim.calibration_user import UserSpec, perform_calibration, subject_betas
from fsglove_sdk.sim.imu_model import SimulatedWearing, draw_wearing, get_profile
from fsglove_sdk.sim.mismatch import (
    MismatchSpec,
    SubjectMismatch,
    apply_anatomy,
    draw_mismatch,
    heading_error,
    shifted_contact_model,
    subject_model,
)
from fsglove_sdk.sim.motion import Motion, MotionSpec, generate_motion, static_pose
from fsglove_sdk.sim.offline import WearingDynamics, glove_frames_from_motion

METHODS = ("ours", "shared A (paper)", "three-pose only", "beta = 0", "oracle", "best constant")
"""``ours``: full calibration with shape and ruler measurements; ``shared A (paper)``: one heading for all
IMUs, three poses only; ``three-pose only``: per-IMU headings, no functional motion, no priors;
``beta = 0``: ours without shape; ``oracle``: the true ``A_i``, ``C_i`` (at t = 0) and β;
``best constant``: the constant ``A_i``, ``C_i`` that best explain the free motion itself, fitted
to its ground truth (``best_constant_alignment``), with the true β — a floor for any calibration
that, like every method here, streams with constant ``A_i`` and ``C_i``."""

_BASELINE_LIMITS = CalibrationLimits(hold_residual_deg=np.inf, hinge_residual_deg=np.inf, mounting_deg=180.0)
_POSE_OPTIONS = {
    "ours": PoseSolverOptions(),
    "shared A (paper)": PoseSolverOptions(shared_heading=True, use_functional=False, use_priors=False),
    "three-pose only": PoseSolverOptions(use_functional=False, use_priors=False),
    "beta = 0": PoseSolverOptions(),
}
PINCH_HOLD_S = 0.5


@dataclass(frozen=True)
class SimulatedSubject:
    """One subject's calibration capture, free motion and held-out pinches.

    Attributes:
        seed: Subject id (``subject_betas(seed)``).
        betas: ``(S,)`` true shape.
        wearing: The true wearing (oracle).
        capture: What the calibration session collected.
        ruler: Hand length and breadth as the subject measured them.
        free: Ground-truth free motion.
        free_quats: ``(T, 16, 4)`` glove readings of the free motion.
        free_times_ns: ``(T,)`` frame times, ns.
        pinch_truth: ``(4, 16, 3)`` held-out pinch poses (``PINCH_FINGERS`` order).
        pinch_quats: ``(4, 16, 4)`` mean glove reading of each held-out pinch.
        mismatch: The subject's departures from the solvers' model (None: the ideal cohort).
    """

    seed: int
    betas: np.ndarray
    wearing: SimulatedWearing
    capture: CalibrationCapture
    ruler: HandMeasurements
    free: Motion
    free_quats: np.ndarray
    free_times_ns: np.ndarray
    pinch_truth: np.ndarray
    pinch_quats: np.ndarray
    mismatch: SubjectMismatch | None = None


def _quats(frames) -> np.ndarray:
    return np.stack([[s.quat for s in f.samples] for f in frames])


def _mean_quat(q: np.ndarray) -> np.ndarray:
    """``(16, 4)`` mean of ``(N, 16, 4)`` nearby unit quaternions (sign-aligned to the first)."""
    sign = np.sign(np.sum(q * q[:1], axis=-1, keepdims=True))
    return quat_normalize((q * sign).sum(axis=0))


def simulate_subject(
    model: HandModelData,
    seed: int,
    sigma_deg: float = 2.0,
    free_s: float = 60.0,
    stretch_deg_per_min: float = 0.0,
    ruler_error_m: float = 2e-3,
    held_out_pinches: bool = True,
    mismatch: MismatchSpec | None = None,
    aligned_headings: bool = False,
) -> SimulatedSubject:
    """Simulate subject ``seed``: calibration at finger imprecision ``sigma_deg``, then free motion.

    The same seed gives the same subject, wearing, free motion and pinches at every
    ``sigma_deg`` (only the finger imprecision of the reference holds scales).
    ``stretch_deg_per_min`` stretches the glove during the free motion. ``mismatch``: the
    subject departs from the solvers' model (``fsglove_sdk.sim.mismatch``; its ruler error
    replaces ``ruler_error_m``); None gives the ideal cohort, unchanged draw for draw.
    ``aligned_headings``: every IMU world starts at the same heading (no per-IMU offsets; drift and
    compass deviation as drawn), the assumption of a single shared ``A``.
    """
    hand = model.hand
    frames = model_joint_frames(model)
    profile = get_profile("hi229")
    betas = subject_betas(seed, model.num_betas)
    rng = np.random.default_rng([seed, 1])
    drawn = None if mismatch is None else draw_mismatch(mismatch, seed)
    user = UserSpec(finger_sigma_deg=sigma_deg)
    contact_model = model
    if drawn is not None:
        user = replace(user, posture_shared_fraction=mismatch.posture_shared_fraction, air_flexion_deg=mismatch.air_flexion_deg, posture_seed=seed)
        contact_model = shifted_contact_model(subject_model(model, drawn), betas, drawn)
        ruler_error_m = mismatch.ruler_error_mm * 1e-3
    performance = perform_calibration(contact_model, betas, rng, user)
    wearing = draw_wearing(profile, rng, hand)
    calib_motion = performance.motion
    if drawn is not None:
        calib_motion = apply_anatomy(calib_motion, frames, drawn)
        if drawn.headings_rad is not None:
            wearing = replace(wearing, heading_rad=drawn.headings_rad)
    if aligned_headings:
        wearing = replace(wearing, heading_rad=np.zeros_like(wearing.heading_rad))
    dynamics = _dynamics(seed, drawn)
    heading = None if drawn is None else heading_error(drawn)
    calib_frames, _ = glove_frames_from_motion(calib_motion, wearing, profile, rng, dynamics, heading_error=heading)
    session = CalibrationSession()
    for frame in calib_frames:
        session.feed(frame)
    if not session.complete:
        raise RuntimeError(f"simulated subject {seed}: the calibration session did not complete")
    truth = measure_hand(subject_model(model, drawn), betas)
    ruler = HandMeasurements(
        truth.length_m + rng.uniform(-ruler_error_m, ruler_error_m), truth.breadth_m + rng.uniform(-ruler_error_m, ruler_error_m)
    )
    session_s = len(calib_motion) / MotionSpec().rate_hz
    free, free_quats, free_times = _free_motion(model, seed, wearing, free_s, stretch_deg_per_min, drawn, session_s)
    pinch_truth = np.zeros((len(PINCH_FINGERS), 16, 3))
    pinch_quats = np.zeros((len(PINCH_FINGERS), 16, 4))
    if held_out_pinches:
        from fsglove_sdk.sim.pinch import pinch_pose

        rng_pinch = np.random.default_rng([seed, 3])
        for i, finger in enumerate(PINCH_FINGERS):
            # The true pinch pose is where the subject's pads touch: the subject's own anatomy is in it already.
            pinch_truth[i] = pinch_pose(contact_model, betas, finger, rng_pinch)
            held = static_pose(pose_to_anatomical(pinch_truth[i], frames, hand), PINCH_HOLD_S, 100.0, hand, frames)
            t0 = session_s + free_s + i * PINCH_HOLD_S
            glove, _ = glove_frames_from_motion(held, wearing, profile, rng_pinch, dynamics, heading_error=heading, session_t0_s=t0)
            # The first samples carry the step into the pose; the rest are a still hold.
            pinch_quats[i] = _mean_quat(_quats(glove)[len(glove) // 2 :])
    return SimulatedSubject(
        seed, betas, wearing, session.capture, ruler, free, free_quats, free_times, pinch_truth, pinch_quats, drawn
    )


def _dynamics(seed: int, drawn: SubjectMismatch | None, stretch_deg_per_min: float = 0.0) -> WearingDynamics:
    soft = WearingDynamics().soft_tissue_deg if drawn is None else drawn.spec.soft_tissue_deg
    return WearingDynamics(soft_tissue_deg=soft, stretch_deg_per_min=stretch_deg_per_min, seed=seed)


def _free_motion(model: HandModelData, seed: int, wearing: SimulatedWearing, free_s: float, stretch_deg_per_min: float,
                 drawn: SubjectMismatch | None = None, session_t0_s: float = 0.0):  # fmt: skip
    rng = np.random.default_rng([seed, 2])
    model_frames = model_joint_frames(model)
    free = generate_motion(MotionSpec(duration_s=free_s), rng, model.hand, frames=model_frames)
    heading = None
    if drawn is not None:
        free = apply_anatomy(free, model_frames, drawn)
        heading = heading_error(drawn)
    dynamics = _dynamics(seed, drawn, stretch_deg_per_min)
    frames, _ = glove_frames_from_motion(free, wearing, "hi229", rng, dynamics, heading_error=heading, session_t0_s=session_t0_s)
    return free, _quats(frames), np.array([f.frame_time_ns for f in frames])


def with_stretch(subject: SimulatedSubject, model: HandModelData, stretch_deg_per_min: float) -> SimulatedSubject:
    """The same subject, calibration and free motion, with the glove stretching during the free motion."""
    free_s = len(subject.free) / MotionSpec().rate_hz
    if subject.mismatch is not None:
        raise ValueError("with_stretch: only for ideal-cohort subjects")
    free, quats, times = _free_motion(model, subject.seed, subject.wearing, free_s, stretch_deg_per_min)
    return replace(subject, free=free, free_quats=quats, free_times_ns=times)


@dataclass(frozen=True)
class MethodResult:
    """A method's profile for one subject.

    Attributes:
        profile: What the method would stream with.
        compute_ms: Calibration compute time, ms (0 for the oracle).
        refused: The default refusal checks rejected it (baselines are then kept anyway, for comparison).
    """

    profile: CalibrationProfile
    compute_ms: float
    refused: bool


def best_constant_alignment(model_R_link: np.ndarray, imuworld_R_imu: np.ndarray, model_R_imuworld: np.ndarray,
                            iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Constant ``A_i``, ``C_i`` that best map the readings onto the true link rotations.

    Minimises ``Σ_t ||A_i · imuworld_R_imu(t) − model_R_link(t) · C_i||²_F`` per IMU (chordal) by
    alternating the two closed-form projections; ``A_i`` is a full rotation (not heading only),
    so the result is at least as good as any constant alignment a calibration could return.

    Args:
        model_R_link: ``(T, 16, 3, 3)`` true link rotations in the model world.
        imuworld_R_imu: ``(T, 16, 3, 3)`` the glove's readings of the same frames.
        model_R_imuworld: ``(16, 3, 3)`` start (the true alignment at t = 0: the alternation is local).
        iterations: Alternations (each lowers the cost; 20 settle to well below 0.01°).

    Returns:
        ``model_R_imuworld`` ``(16, 3, 3)`` and ``link_R_imu`` ``(16, 3, 3)``.
    """

    def project(M: np.ndarray) -> np.ndarray:
        U, _, Vt = np.linalg.svd(M)
        D = np.ones(M.shape[:-1])
        D[..., -1] = np.sign(np.linalg.det(U @ Vt))
        return (U * D[..., None, :]) @ Vt

    Rt = np.swapaxes(imuworld_R_imu, -1, -2)
    A = model_R_imuworld
    for _ in range(iterations):
        C = project(np.sum(np.swapaxes(model_R_link, -1, -2) @ A[None] @ imuworld_R_imu, axis=0))
        A = project(np.sum(model_R_link @ C[None] @ Rt, axis=0))
    return A, C


def calibrate_method(subject: SimulatedSubject, model: HandModelData, method: str, solve_shape: bool = True) -> MethodResult:
    """Calibrate ``subject`` with ``method`` (one of ``METHODS``)."""
    if method == "oracle":
        w = subject.wearing
        profile = CalibrationProfile(hand=model.hand, model_R_imuworld=w.model_R_imuworld, link_R_imu=w.link_R_imu, betas=subject.betas)
        return MethodResult(profile, 0.0, False)
    if method == "best constant":
        A, C = best_constant_alignment(link_rotations(subject.free.pose), quat_to_matrix(subject.free_quats), subject.wearing.model_R_imuworld)
        return MethodResult(CalibrationProfile(hand=model.hand, model_R_imuworld=A, link_R_imu=C, betas=subject.betas), 0.0, False)
    if method not in _POSE_OPTIONS:
        raise ValueError(f"unknown calibration method {method!r}; known: {METHODS}")
    shape = solve_shape and method != "beta = 0"
    kwargs = dict(measurements=subject.ruler, solve_shape=shape, pose_options=_POSE_OPTIONS[method])
    refused = False
    try:
        result = calibrate(subject.capture, model, **kwargs)
    except CalibrationRefused:
        refused = True
        result = calibrate(subject.capture, model, limits=_BASELINE_LIMITS, **kwargs)
    return MethodResult(result.profile, result.compute_ms, refused)


def stream_poses(quats: np.ndarray, profile: CalibrationProfile, times_ns: np.ndarray | None = None,
                 refiner: OnlineRefiner | None = None) -> np.ndarray:  # fmt: skip
    """``(T, 16, 3)`` poses the stream gives for readings ``(T, 16, 4)`` (as ``HandTracker``, batched)."""
    model_R_imu = profile.model_R_imuworld @ quat_to_matrix(quats)
    if refiner is None:
        C = np.broadcast_to(profile.link_R_imu, model_R_imu.shape)
    else:
        C = np.stack([refiner.observe(int(t), R) for t, R in zip(times_ns, model_R_imu)])
    return pose_from_link_rotations(model_R_imu @ np.swapaxes(C, -1, -2))


def _wrist_relative(points: np.ndarray, wrist: np.ndarray) -> np.ndarray:
    return points - wrist[..., None, :]


def evaluate(
    subject: SimulatedSubject,
    model: HandModelData,
    profile: CalibrationProfile,
    eval_every: int = 5,
    shape_metrics: bool = True,
    refiner_options: OnlineRefinerOptions | None = None,
    refine: bool = False,
) -> dict[str, np.ndarray]:
    """Errors of ``profile`` on the subject's free motion and held-out pinches.

    Returns:
        ``joint_deg`` ``(T, 15)`` joint-angle error (joints 1..15); with ``shape_metrics`` also
        ``tip_mm`` ``(T', 5)`` wrist-relative fingertip error, ``mesh_mm`` ``(T',)`` mean vertex error of the
        tracked mesh and ``shape_mm`` ``(T',)`` of the estimated shape in the true pose (both wrist-relative,
        every ``eval_every``-th frame), ``pinch_mm`` ``(4,)`` pinch distance of the held-out pinches.
    """
    refiner = OnlineRefiner(profile.link_R_imu, model_joint_frames(model), model.hand, refiner_options) if refine else None
    poses = stream_poses(subject.free_quats, profile, subject.free_times_ns, refiner)
    truth = subject.free.pose
    out = {"joint_deg": np.rad2deg(joint_angle_error(poses[:, 1:], truth[:, 1:]))}
    if not shape_metrics:
        return out
    est_hand = FastHand(model, profile.betas)
    true_hand = FastHand(subject_model(model, subject.mismatch), subject.betas)
    sel = slice(None, None, eval_every)
    v_est, j_est, kp_est = est_hand.forward(poses[sel])
    v_true, j_true, kp_true = true_hand.forward(truth[sel])
    v_shape, j_shape, _ = est_hand.forward(truth[sel])
    out["tip_mm"] = fingertip_error(kp_est, kp_true, wrist_relative=True) * 1e3
    v_true = _wrist_relative(v_true, j_true[:, 0])
    out["mesh_mm"] = np.linalg.norm(_wrist_relative(v_est, j_est[:, 0]) - v_true, axis=-1).mean(axis=-1) * 1e3
    out["shape_mm"] = np.linalg.norm(_wrist_relative(v_shape, j_shape[:, 0]) - v_true, axis=-1).mean(axis=-1) * 1e3
    pinch_est = stream_poses(subject.pinch_quats, profile)
    v_pinch, _, _ = est_hand.forward(pinch_est)
    groups = model.vertex_groups
    out["pinch_mm"] = np.array([
        pinch_distance(v_pinch[i], groups[pinch_contact(f).group_a], groups[pinch_contact(f).group_b]) * 1e3
        for i, f in enumerate(PINCH_FINGERS)
    ])  # fmt: skip
    return out
