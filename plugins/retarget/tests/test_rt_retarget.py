"""Retargeting simulated motions and pinches onto LEAP (real mink, real MuJoCo)."""

from __future__ import annotations

import numpy as np
import pytest

from fsglove_sdk.hand import load_hand_model

from fsglove_retarget.retargeter import MinkRetargeter, RetargetOptions
from fsglove_retarget.robot import tip_positions
from fsglove_retarget.simulated import hand_frames

PINCH_GAP_M = 0.010
"""Issue 7: a human pinch gives a robot tip distance of at most 10 mm."""


@pytest.fixture(scope="module")
def leap_right(right_model) -> MinkRetargeter:
    return MinkRetargeter("leap_right", right_model)


def test_tips_follow_scaled_targets_where_reachable(leap_right: MinkRetargeter, motion_frames) -> None:
    # A converged solve (many iterations) tells which targets the LEAP can reach; on those the
    # streaming solve (3 iterations, warm started) must track them closely.
    converged = leap_right.with_options(iterations=30)
    leap_right.reset()
    stream_err, best_err = [], []
    for frame in motion_frames:
        r = leap_right.step(frame)
        b = converged.step(frame)
        for f in ("index", "middle", "ring", "thumb"):
            if r.diagnostics.pinch_weight.get(f, 0.0) == 0.0 and max(r.diagnostics.pinch_weight.values()) == 0.0:
                stream_err.append(r.diagnostics.tip_error_m[f])
                best_err.append(b.diagnostics.tip_error_m[f])
        assert np.all(r.positions >= leap_right.hand.lower - 1e-9) and np.all(r.positions <= leap_right.hand.upper + 1e-9)
    stream_err, best_err = np.array(stream_err), np.array(best_err)
    reachable = best_err < 0.002
    assert reachable.mean() > 0.5
    assert np.percentile(stream_err[reachable], 90) < 0.001
    assert np.median(stream_err[reachable]) < 0.0005


def _robot_gap(rt: MinkRetargeter, positions: np.ndarray, finger: str) -> float:
    tips = tip_positions(rt.hand, positions)
    return float(np.linalg.norm(tips["thumb"] - tips[finger]))


@pytest.mark.parametrize("finger", ["index", "middle", "ring"])
def test_human_pinch_closes_robot_pinch_and_releases(leap_right: MinkRetargeter, right_model, subject_betas, pinch_poses, finger: str) -> None:
    leap_right.reset()
    pinch = pinch_poses[finger]
    open_hand = np.zeros_like(pinch)
    # Open → pinch over 20 frames (0.2 s), hold 10 frames, then release over 20 frames.
    s = np.linspace(0.0, 1.0, 20)[:, None, None]
    poses = np.concatenate([open_hand + s * (pinch - open_hand), np.repeat(pinch[None], 10, 0), pinch + s * (open_hand - pinch)])
    results = [leap_right.step(f) for f in hand_frames(right_model, subject_betas, poses)]
    held = results[29]
    assert held.diagnostics.pinch_weight[finger] == 1.0
    assert held.diagnostics.pinched == (finger,)
    assert _robot_gap(leap_right, held.positions, finger) <= PINCH_GAP_M
    released = results[-1]
    assert released.diagnostics.pinch_weight[finger] == 0.0
    assert _robot_gap(leap_right, released.positions, finger) > 0.03
    weights = np.array([r.diagnostics.pinch_weight[finger] for r in results[29:]])
    assert np.all(np.diff(weights) <= 1e-12), "release must be monotone (smooth blend, no chatter)"
    steps = np.abs(np.diff([r.positions for r in results], axis=0)).max()
    assert steps < 0.5, "joint steps between 100 Hz frames stay bounded through pinch and release"


def test_left_hand_mirrors_right(right_model, subject_betas, motion_frames) -> None:
    left_model = load_hand_model("left")
    mirror_aa = np.array([1.0, -1.0, -1.0])
    poses = np.array([f.pose for f in motion_frames[::6]])
    right = MinkRetargeter("leap_right", right_model, RetargetOptions(iterations=10))
    left = MinkRetargeter("leap_left", left_model, RetargetOptions(iterations=10))
    r_frames = hand_frames(right_model, subject_betas, poses)
    l_frames = hand_frames(left_model, subject_betas, poses * mirror_aa)
    diffs, flex = [], []
    flexion = [str(j) for j in (1, 2, 3, 5, 6, 7, 9, 10, 11)]
    for fr, fl in zip(r_frames, l_frames):
        rr, rl = right.step(fr), left.step(fl)
        # In each hand's canonical palm frame the left targets are the right ones with the normal flipped.
        cr = right.canonical_targets(rr)
        cl = left.canonical_targets(rl)
        pinching = max(rr.diagnostics.pinch_weight.values()) > 0.0  # a pinch blends in the robot's own layout
        for f in ([] if pinching else cr):
            diffs.append(np.linalg.norm(cr[f] - cl[f] * np.array([1.0, 1.0, -1.0])))
        assert rr.diagnostics.pinch_weight == pytest.approx(rl.diagnostics.pinch_weight, abs=1e-6)
        nr, nl = rr.named(), rl.named()
        flex.append([nr[j] - nl[j] for j in flexion])
    assert len(diffs) > 40 and np.max(diffs) < 1e-6
    # The LEAP left hand reuses the right's finger modules (not mirrored), so joint angles agree only roughly.
    assert np.median(np.abs(flex)) < 0.05


def test_nan_and_unreachable_input_give_bounded_output(leap_right: MinkRetargeter, motion_frames) -> None:
    import dataclasses

    leap_right.reset()
    good = leap_right.step(motion_frames[0])
    bad = dataclasses.replace(motion_frames[1], keypoints=np.full((21, 3), np.nan))
    held = leap_right.step(bad)
    assert not held.diagnostics.valid_input and "not finite" in held.diagnostics.message
    assert held.positions == pytest.approx(good.positions)
    assert leap_right.invalid_frames == 1
    assert not leap_right.step(object()).diagnostics.valid_input
    far = dataclasses.replace(motion_frames[2], keypoints=motion_frames[2].keypoints * 1e3)
    r = leap_right.step(far)
    assert r.diagnostics.valid_input and np.isfinite(r.positions).all()
    assert np.all(r.positions >= leap_right.hand.lower - 1e-9) and np.all(r.positions <= leap_right.hand.upper + 1e-9)
    assert max(r.diagnostics.tip_error_m.values()) > 0.01
    assert np.isfinite(leap_right.step(motion_frames[3]).positions).all()


def test_plugin_protocol_by_entry_point(motion_frames) -> None:
    from fsglove_sdk.plugin_api import GROUP_RETARGETERS
    from fsglove_sdk.registry import load

    cls = load(GROUP_RETARGETERS, "mink")
    rt = cls("leap_right")
    named = rt.retarget(motion_frames[0])
    assert list(named) == rt.joint_names() and len(named) == 16
