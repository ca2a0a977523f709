"""From a calibration capture to a checked profile: pose, shape and dorsal calibration.

The result is refused — with the reason — when its residuals say it is wrong:
an IMU that gave no data, a hold that was not held, an IMU on the wrong link,
or a glove on the other hand.
"""

from __future__ import annotations

import datetime as _dt
import time
from dataclasses import dataclass, field

import numpy as np

from fsglove_sdk import __version__
from fsglove_sdk.calibration.dorsal import DorsalAlignment, align_dorsal_tracker
from fsglove_sdk.calibration.pose_solver import PoseCalibration, PoseSolverOptions, link_rotations_from_imus, solve_pose_calibration
from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.calibration.session import CalibrationCapture
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.anatomy import model_joint_frames, pose_from_link_rotations
from fsglove_sdk.hand.model_data import FINGER_JOINTS, JOINT_NAMES, HandModelData
from fsglove_sdk.mounting import nominal_link_R_imu
from fsglove_sdk.rotations import matrix_to_quat, quat_angle, quat_to_matrix

REFERENCE_STEPS = ("rest", "x_rotation", "y_rotation")


class CalibrationRefused(ValueError):
    """The capture cannot give a trustworthy calibration; the message says why and what to redo."""


@dataclass(frozen=True)
class CalibrationLimits:
    """When a calibration is refused.

    Attributes:
        hold_residual_deg: Largest per-IMU residual in a reference hold.
        hinge_residual_deg: Largest RMS twist/spread of a near-hinge joint over the functional motion.
        mounting_deg: Largest plausible installation error from the nominal mounting.
    """

    hold_residual_deg: float = 16.0
    hinge_residual_deg: float = 8.0
    mounting_deg: float = 50.0


@dataclass(frozen=True)
class DiagnosisThresholds:
    """When a finger's calibration is flagged as probably poor (a warning, not a refusal).

    A finger is flagged when ``hinge / hinge_scale_deg + hold / hold_scale_deg > 2``, with ``hinge``
    the mean RMS twist/spread of its near-hinge joints about the model's axes over the functional
    motion (``PoseCalibration.hinge_model_residual_rad``) and ``hold`` the
    mean residual of its IMUs in the three reference holds (degrees). The scales were set on the
    simulated ideal and mismatch cohorts (``fsglove_sdk.sim.mismatch``, development seeds 100–113,
    140 fingers: those over 5° true mean joint error flagged 91 %, those under 3° 1.4 %); the
    benchmark reports both rates on held-out seeds.
    """

    hinge_scale_deg: float = 1.1
    hold_scale_deg: float = 3.6


def diagnose_pose_calibration(pose: PoseCalibration, thresholds: DiagnosisThresholds | None = None) -> dict[str, str]:
    """Finger → warning for each finger whose residuals say its calibration is probably poor (DiagnosisThresholds)."""
    thresholds = thresholds or DiagnosisThresholds()
    hinge = np.rad2deg(pose.hinge_model_residual_rad)
    hold = np.rad2deg(pose.hold_residual_rad)
    out = {}
    for finger, chain in FINGER_JOINTS.items():
        joints = np.array(chain)
        finite = hinge[joints][np.isfinite(hinge[joints])]
        h = float(finite.mean()) if finite.size else 0.0
        r = float(hold[:, joints].mean())
        if h / thresholds.hinge_scale_deg + r / thresholds.hold_scale_deg > 2.0:
            out[finger] = (
                f"the {finger} calibration is probably poor (hinge residual {h:.1f}°, hold residual {r:.1f}°): "
                f"redo the reference poses with that finger straight and relaxed, and bend it fully in the functional motion"
            )
    return out


@dataclass(frozen=True)
class CalibrationResult:
    """A calibration and how it was reached.

    Attributes:
        profile: The profile to save and stream with.
        pose: The pose-calibration solution (residuals per IMU and step).
        pinch_poses: Finger → ``(16, 3)`` calibrated pose of each pinch hold.
        shape: The shape solver's result, or None when shape calibration was skipped.
        dorsal: The tracker alignment, or None without tracker poses.
        compute_ms: Solver time, ms.
        warnings: Finger → why its calibration is probably poor (``diagnose_pose_calibration``); empty when none is.
    """

    profile: CalibrationProfile
    pose: PoseCalibration
    pinch_poses: dict[str, np.ndarray] = field(default_factory=dict)
    shape: object | None = None
    dorsal: DorsalAlignment | None = None
    compute_ms: float = 0.0
    warnings: dict[str, str] = field(default_factory=dict)


def check_capture(capture: CalibrationCapture) -> None:
    """Refuse a capture with missing data, naming the IMU and the step."""
    for name in REFERENCE_STEPS:
        if name not in capture.holds:
            raise CalibrationRefused(f"the {name} hold was not captured; redo that step")
        missing = np.flatnonzero(np.isnan(capture.holds[name]).any(axis=1))
        if missing.size:
            k = int(missing[0])
            raise CalibrationRefused(f"IMU {k} ({JOINT_NAMES[k]}) gave no data during the {name} hold; check its cable and redo")


def check_pose_calibration(pose: PoseCalibration, limits: CalibrationLimits) -> None:
    """Refuse a pose calibration whose residuals or mountings are implausible."""
    mounting = np.rad2deg(quat_angle(matrix_to_quat(pose.link_R_imu), matrix_to_quat(nominal_link_R_imu(pose.hand))))
    other = HandSide.LEFT if pose.hand is HandSide.RIGHT else HandSide.RIGHT
    if np.mean(mounting > limits.mounting_deg) > 0.5:
        raise CalibrationRefused(
            f"most IMUs sit far from their nominal mounting (median {np.median(mounting):.0f}°): "
            f"is this the {other.value} glove? Calibrate it as the {other.value} hand."
        )
    residual = np.rad2deg(pose.hold_residual_rad)
    step, k = np.unravel_index(np.argmax(residual), residual.shape)
    if residual[step, k] > limits.hold_residual_deg:
        raise CalibrationRefused(
            f"IMU {k} ({JOINT_NAMES[k]}) disagrees with the others by {residual[step, k]:.1f}° in the "
            f"{REFERENCE_STEPS[step]} hold: the pose was not held with straight fingers, or the IMU "
            f"is mounted on the wrong link. Redo the reference poses."
        )
    worst = np.nanargmax(np.where(np.isnan(pose.hinge_residual_rad), -1, pose.hinge_residual_rad))
    hinge = np.rad2deg(pose.hinge_residual_rad[worst])
    if np.isfinite(hinge) and hinge > limits.hinge_residual_deg:
        raise CalibrationRefused(
            f"joint {worst} ({JOINT_NAMES[worst]}) does not move like a hinge ({hinge:.1f}° RMS twist/spread): "
            f"IMU {worst} or its parent may be on the wrong link. Check the port map and redo."
        )
    if (mounting > limits.mounting_deg).any():
        k = int(np.argmax(mounting))
        raise CalibrationRefused(
            f"IMU {k} ({JOINT_NAMES[k]}) is {mounting[k]:.0f}° from its nominal mounting: "
            f"it is on the wrong link or mounted backwards"
        )


def calibrate(
    capture: CalibrationCapture,
    model: HandModelData,
    *,
    measurements=None,
    mount_body_p_wrist: np.ndarray | None = None,
    user: str = "",
    solve_shape: bool = True,
    pose_options: PoseSolverOptions | None = None,
    limits: CalibrationLimits | None = None,
) -> CalibrationResult:
    """Solve and check a calibration from a completed session's capture.

    Args:
        capture: What the session collected.
        model: Hand model of the capture's hand (its shape space is what β refers to).
        measurements: Optional ruler measurements for the shape solver.
        mount_body_p_wrist: ``(3,)`` configured tracker mount offset, m (needed with tracker poses).
        user: Name stored in the profile.
        solve_shape: Estimate β from the pinches (else β = 0).
        pose_options: Pose-solver weights.
        limits: When to refuse.

    Raises:
        CalibrationRefused: With the reason and what to redo.
    """
    limits = limits or CalibrationLimits()
    hand = HandSide.parse(capture.hand or model.hand)
    if hand is not model.hand:
        raise CalibrationRefused(f"the capture is of the {hand.value} hand but the model is {model.hand.value}")
    check_capture(capture)
    start = time.perf_counter()
    frames = model_joint_frames(model)
    functional = capture.functional if len(capture.functional) else None
    if functional is not None:
        functional = functional[~np.isnan(functional).any(axis=(1, 2))]
    pose = solve_pose_calibration(capture.reference_holds(), frames, hand, functional, pose_options)
    try:
        check_pose_calibration(pose, limits)
    except CalibrationRefused:
        # A glove on the other hand can look almost plausible (a 180° heading absorbs the
        # mirrored mounting); the other hand's fit tells.
        other = HandSide.LEFT if hand is HandSide.RIGHT else HandSide.RIGHT
        alt = solve_pose_calibration(capture.reference_holds(), frames, other, functional, pose_options)
        if alt.cost < 0.5 * pose.cost:
            raise CalibrationRefused(
                f"the data fit a {other.value} hand far better than a {hand.value} one (cost {alt.cost:.0f} vs "
                f"{pose.cost:.0f}): is this the {other.value} glove? Calibrate it as the {other.value} hand."
            ) from None
        raise

    pinch_poses = {
        finger: pose_from_link_rotations(link_rotations_from_imus(q, pose))
        for finger, q in capture.pinches.items()
        if not np.isnan(q).any()
    }
    betas = np.zeros(model.num_betas)
    shape = None
    if solve_shape and pinch_poses:
        from fsglove_sdk.calibration.shape import solve_shape as _solve_shape

        fingers = list(pinch_poses)
        shape = _solve_shape(model, np.stack([pinch_poses[f] for f in fingers]), fingers, measurements)
        betas = np.asarray(shape.betas, dtype=float)

    dorsal = None
    tracked = [name for name in REFERENCE_STEPS if name in capture.tracker]
    if tracked and len(tracked) < len(REFERENCE_STEPS):
        missing = ", ".join(n for n in REFERENCE_STEPS if n not in tracked)
        raise CalibrationRefused(f"the tracker gave no poses during the {missing} hold(s), so it cannot be aligned; check the tracker and redo")
    if tracked:
        model_R_wrist = link_rotations_from_imus(capture.reference_holds(), pose)[:, 0]
        bodies = [capture.tracker[name] for name in REFERENCE_STEPS]
        dorsal = align_dorsal_tracker(
            model_R_wrist,
            np.stack([quat_to_matrix(b.world_q_body) for b in bodies]),
            np.stack([b.world_p_body for b in bodies]),
            np.zeros(3) if mount_body_p_wrist is None else mount_body_p_wrist,
        )
    compute_ms = (time.perf_counter() - start) * 1e3
    warnings = diagnose_pose_calibration(pose)

    residuals = {
        "hold_residual_deg": {n: np.rad2deg(pose.hold_residual_rad[i]).round(3).tolist() for i, n in enumerate(REFERENCE_STEPS)},
        "hinge_residual_deg": np.rad2deg(pose.hinge_residual_rad).round(3).tolist(),
        "hinge_model_residual_deg": np.rad2deg(pose.hinge_model_residual_rad).round(3).tolist(),
        "hinge_axes_estimated": pose.hinge_axes_estimated,
        "heading_spread_deg": round(pose.heading_spread_deg(), 3),
        "hold_spread_deg": {n: np.asarray(v).round(3).tolist() for n, v in capture.hold_spread_deg.items()},
        "compute_ms": round(compute_ms, 2),
        "warnings": list(warnings.values()),
    }
    if shape is not None:
        residuals["pinch_gap_mm"] = np.asarray(shape.gap_after_mm).round(2).tolist()
        residuals["shape_fallback"] = bool(shape.used_fallback)
    if dorsal is not None:
        residuals["tracker_rotation_residual_deg"] = np.rad2deg(dorsal.rotation_residual_rad).round(3).tolist()
        residuals["tracker_pivot_residual_mm"] = round(dorsal.pivot_residual_m * 1e3, 2)
    profile = CalibrationProfile(
        hand=hand,
        model_R_imuworld=pose.model_R_imuworld,
        link_R_imu=pose.link_R_imu,
        betas=betas,
        user=user,
        glove_id=capture.glove_id,
        model_id=model.name,
        created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        model_R_trackerworld=dorsal.model_R_trackerworld if dorsal else np.eye(3),
        tracker_T_wrist=dorsal.body_T_wrist if dorsal else np.eye(4),
        residuals=residuals,
        software_version=__version__,
    )
    return CalibrationResult(profile, pose, pinch_poses, shape, dorsal, compute_ms, warnings)

