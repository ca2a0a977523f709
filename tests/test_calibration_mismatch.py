"""The mismatch cohort: subjects who depart from the solvers' model; the never-crash and self-diagnosis contracts."""

from dataclasses import replace

import numpy as np
import pytest

from fsglove_sdk.calibration.calibrate import calibrate, diagnose_pose_calibration
from fsglove_sdk.calibration.pose_solver import PoseCalibration, PoseSolverOptions
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.anatomy import model_joint_frames
from fsglove_sdk.rotations import axis_angle_to_matrix
from fsglove_sdk.sim.calibration_study import calibrate_method, evaluate, simulate_subject
from fsglove_sdk.sim.mismatch import FAMILIES, MismatchSpec, apply_anatomy, draw_mismatch, heading_error, subject_model
from fsglove_sdk.sim.motion import static_pose


@pytest.fixture(scope="module")
def model():
    return load_hand_model("right")


def test_switched_off_mismatch_is_the_ideal_cohort_draw_for_draw(model):
    ideal = simulate_subject(model, 5, 2.0, 2.0, held_out_pinches=False)
    off = simulate_subject(model, 5, 2.0, 2.0, held_out_pinches=False, mismatch=MismatchSpec.off())
    for name in ideal.capture.holds:
        np.testing.assert_allclose(off.capture.holds[name], ideal.capture.holds[name], atol=1e-12)
    np.testing.assert_allclose(off.free_quats, ideal.free_quats, atol=1e-12)
    assert off.ruler == ideal.ruler


def test_only_switches_on_one_family():
    off = MismatchSpec.off().as_dict()
    for family in FAMILIES:
        changed = {k for k, v in MismatchSpec.only(family).as_dict().items() if v != off[k]}
        assert changed, family
        assert changed <= set(MismatchSpec().as_dict())
    with pytest.raises(ValueError, match="unknown mismatch family 'wrist'"):
        MismatchSpec.only("wrist")


def test_hinge_axes_of_a_mismatch_subject_are_its_own(model):
    frames = model_joint_frames(model)
    drawn = draw_mismatch(MismatchSpec.only("hinge_axes"), 6)
    angles = np.zeros((16, 3))
    pip = 2
    angles[pip, 2] = np.deg2rad(60.0)  # the subject means a pure PIP bend
    motion = apply_anatomy(static_pose(angles, 0.05, 100.0, "right", frames), frames, drawn)
    axis = motion.pose[0, pip] / np.linalg.norm(motion.pose[0, pip])
    own = (drawn.frame_tilt[pip] @ frames[pip])[:, 2]
    np.testing.assert_allclose(axis, own, atol=1e-9)  # a perfect hinge about the subject's own axis ...
    tilt = np.rad2deg(np.arccos(abs(axis @ frames[pip][:, 2])))
    assert 0.1 < tilt < 15.0  # ... which is not the model's
    assert np.allclose(motion.pose[0, 1], 0.0) and np.allclose(motion.pose[0, 3], 0.0)


@pytest.mark.parametrize("hand", ["right", "left"])
def test_subject_links_have_their_own_lengths_outside_the_shape_space(hand):
    model = load_hand_model(hand)
    drawn = draw_mismatch(MismatchSpec.only("bone_lengths"), 4)
    assert 0.01 < np.std(drawn.link_scale[1:]) < 0.06
    own = subject_model(model, drawn)
    parents = np.asarray(model.parents)

    def lengths(m):
        joints = m.J_regressor @ m.v_template
        return np.linalg.norm(joints[1:] - joints[parents[1:]], axis=1)

    expected = np.where(parents[1:] > 0, drawn.link_scale[np.maximum(parents[1:], 0)], 1.0)
    np.testing.assert_allclose(lengths(own) / lengths(model), expected, atol=0.005)
    # Longer or shorter, not thicker: each fingertip moves along its finger by the links' change.
    tips = model.tip_vertices()
    moved_mm = np.linalg.norm(own.v_template[tips] - model.v_template[tips], axis=1) * 1e3
    assert 0.1 < moved_mm.max() < 8.0
    # No combination of shape coefficients gives these lengths exactly: the residual of the
    # best least-squares β fit of the skeleton stays.
    J_dirs = np.einsum("jv,vcs->jcs", model.J_regressor, model.shapedirs).reshape(-1, model.num_betas)
    delta = (own.J_regressor @ own.v_template - model.J_regressor @ model.v_template).ravel()
    beta, *_ = np.linalg.lstsq(J_dirs, delta, rcond=None)
    assert np.linalg.norm(J_dirs @ beta - delta) > 0.3 * np.linalg.norm(delta)
    assert subject_model(model, draw_mismatch(MismatchSpec.off(), 4)) is model


def test_heading_error_is_continuous_drift_plus_compass_deviation():
    drawn = draw_mismatch(MismatchSpec.only("heading_drift"), 3)
    extra = heading_error(drawn)
    R = np.broadcast_to(np.eye(3), (3, 16, 3, 3))
    t = np.array([0.0, 30.0, 60.0])
    out = extra(t, R)
    np.testing.assert_allclose(out, drawn.drift_rad_per_s * t[:, None], atol=1e-15)
    magnetic = draw_mismatch(MismatchSpec.only("magnetic"), 3)
    turned = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]))
    a = heading_error(magnetic)(np.zeros(1), np.broadcast_to(np.eye(3), (1, 16, 3, 3)))
    b = heading_error(magnetic)(np.zeros(1), np.broadcast_to(turned, (1, 16, 3, 3)))
    assert np.abs(a - b).max() > np.deg2rad(0.1)  # the error depends on the IMU's own heading


def test_own_hinge_axes_are_kept_only_when_the_subject_has_them(model):
    """The per-user hinge axes pass the likelihood-ratio test for a subject whose axes are tilted 6°
    (and lower its error), and not for one whose hinges are the model's."""
    ideal = simulate_subject(model, 103, 2.0, 10.0, held_out_pinches=False)
    assert not calibrate(ideal.capture, model, solve_shape=False).pose.hinge_axes_estimated
    tilted = simulate_subject(model, 103, 2.0, 10.0, held_out_pinches=False,
                              mismatch=replace(MismatchSpec.only("hinge_axes"), hinge_tilt_deg=6.0))  # fmt: skip
    kept = calibrate(tilted.capture, model, solve_shape=False)
    model_axes = calibrate(tilted.capture, model, solve_shape=False, pose_options=PoseSolverOptions(hinge_axis_sigma=None))
    assert kept.pose.hinge_axes_estimated and not model_axes.pose.hinge_axes_estimated
    error = {name: evaluate(tilted, model, r.profile, shape_metrics=False)["joint_deg"].mean() for name, r in
             (("own", kept), ("model", model_axes))}  # fmt: skip
    assert error["own"] < error["model"] - 0.8, error


def test_six_axis_subjects_calibrate_without_failures(model):
    subject = simulate_subject(model, 7, 2.0, 5.0, held_out_pinches=False, mismatch=MismatchSpec.only("six_axis"))
    assert np.ptp(subject.wearing.heading_rad) > np.deg2rad(60)  # arbitrary headings
    for method in ("ours", "three-pose only", "shared A (paper)"):
        error = evaluate(subject, model, calibrate_method(subject, model, method, solve_shape=False).profile, shape_metrics=False)["joint_deg"]
        assert np.all(np.isfinite(error))
    ours = evaluate(subject, model, calibrate_method(subject, model, "ours", solve_shape=False).profile, shape_metrics=False)["joint_deg"]
    assert ours.mean() < 6.0  # per-IMU headings absorb arbitrary 6-axis headings


def _pose_with_residuals(hinge_deg, hold_deg) -> PoseCalibration:
    eye = np.broadcast_to(np.eye(3), (16, 3, 3)).copy()
    return PoseCalibration(HandSide.RIGHT, eye, eye, np.zeros(16), np.broadcast_to(np.eye(3), (3, 3, 3)).copy(),
                           np.deg2rad(hold_deg), np.deg2rad(hinge_deg), np.deg2rad(hinge_deg))  # fmt: skip


def test_diagnosis_names_the_finger_whose_residuals_are_high():
    hinge = np.full(16, np.nan)
    hinge[[2, 3, 5, 6, 8, 9, 11, 12, 14, 15]] = 0.8
    hold = np.full((3, 16), 2.0)
    assert diagnose_pose_calibration(_pose_with_residuals(hinge, hold)) == {}
    hinge[[5, 6]] = 2.5  # the middle finger's PIP and DIP do not move like hinges
    warnings = diagnose_pose_calibration(_pose_with_residuals(hinge, hold))
    assert list(warnings) == ["middle"]
    assert "middle" in warnings["middle"] and "2.5°" in warnings["middle"]


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_mismatch_cohort_small(model):
    """Four mismatch subjects: no method fails, ours beats the three poses alone (figures in the README)."""
    errors = {"ours": [], "three-pose only": []}
    for seed in range(400, 404):
        subject = simulate_subject(model, seed, 2.0, 20.0, held_out_pinches=False, mismatch=MismatchSpec())
        for method in errors:
            profile = calibrate_method(subject, model, method, solve_shape=False).profile
            errors[method].append(evaluate(subject, model, profile, shape_metrics=False)["joint_deg"])
    ours, three = (np.concatenate(errors[m]) for m in errors)
    assert np.isfinite(ours).all() and np.isfinite(three).all()
    assert ours.mean() < three.mean()
    assert ours.mean() < 6.5  # measured ~5 on the 20-subject run (README)
