"""Retargeting simulated motions and pinches onto LEAP (real mink, real MuJoCo)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fsglove_sdk.hand import load_hand_model

from fsglove_retarget.metrics import PINCH_SUCCESS_M, commanded_kinematics
from fsglove_retarget.retargeter import MinkRetargeter, RetargetOptions
from fsglove_retarget.simulated import hand_frames, pinch_sweep, true_pulp_gaps


@pytest.fixture(scope="module")
def leap_right(right_model) -> MinkRetargeter:
    return MinkRetargeter("leap_right", right_model)


def test_tips_follow_scaled_targets_where_reachable(leap_right: MinkRetargeter, motion_frames) -> None:
    # A converged solve (many iterations) tells which targets the LEAP can reach; on those the
    # streaming solve (3 iterations, warm started) must track them closely.
    converged = leap_right.with_options(iterations=30)
    leap_right.reset()
    stream_err, best_err = [], []
    for k, frame in enumerate(motion_frames):
        r = leap_right.step(frame)  # every frame: the streaming solve is warm-started from the last
        assert np.all(r.positions >= leap_right.hand.lower - 1e-9) and np.all(r.positions <= leap_right.hand.upper + 1e-9)
        if k % 3:
            continue  # the converged reference (10x the cost) on every third frame is enough to compare
        b = converged.step(frame)
        # Long fingers away from any pinch (the thumb serves the apertures, scored by the pad gaps).
        for f in ("index", "middle", "ring"):
            if r.diagnostics.pinch_distance_m[f] > leap_right.options.aperture_open_m + 0.01:
                stream_err.append(r.diagnostics.tip_error_m[f])
                best_err.append(b.diagnostics.tip_error_m[f])
    stream_err, best_err = np.array(stream_err), np.array(best_err)
    reachable = best_err < 0.002
    assert reachable.mean() > 0.5
    assert np.percentile(stream_err[reachable], 90) < 0.001
    assert np.median(stream_err[reachable]) < 0.0005


@pytest.mark.parametrize("finger", ["index", "middle", "ring"])
def test_pad_gap_follows_the_human_gap_and_never_interpenetrates(leap_right: MinkRetargeter, right_model, subject_betas, pinch_poses, finger: str) -> None:
    # Issue 15: the old relative task drove the tips to coincide, so every human gap under 20 mm
    # became an interpenetrating robot pinch (median pad gap −5.6 mm at 0–2 mm, −1.4 mm at 15–20 mm).
    pinch = pinch_poses[finger]
    poses = pinch_sweep(pinch, np.zeros_like(pinch))
    fingers = ("index", "middle", "ring")
    human = true_pulp_gaps(right_model, subject_betas, poses, fingers)[:, fingers.index(finger)]
    leap_right.reset()
    results = [leap_right.step(f) for f in hand_frames(right_model, subject_betas, poses)]
    q = np.array([r.positions for r in results])
    robot = commanded_kinematics(leap_right.hand, q, fingers)["pad_gap"][:, fingers.index(finger)]
    held = slice(70, 80)
    assert np.all(human[held] < 0.001)
    assert np.all(robot[held] <= PINCH_SUCCESS_M), "a touching human pinch closes the robot pads"
    assert np.all(robot[held] >= -0.001), "contact at the pad surfaces, not through them"
    assert finger in results[75].diagnostics.pinched
    # Robot gap grows with the human gap: no snapping to contact (the old task gave ≤ 0 mm here),
    # no opening at contact. How closely the aperture follows is bench_retarget's figure; the ring,
    # hardest for the LEAP thumb to reach, keeps a median 2.3 mm on the open-v2 hand: its pad
    # comes at the ring from the side and now rests on the ring's distal links (FingerCollisionLimit)
    # instead of passing through them to the pad (3.3 mm, with the links interpenetrated).
    band = (human > 0.012) & (human < 0.030)
    assert band.sum() > 10 and np.median(robot[band]) > 0.0015
    rho = np.corrcoef(np.argsort(np.argsort(human)), np.argsort(np.argsort(robot)))[0, 1]
    assert rho > 0.8, f"pad gap must rise with the human gap (rank correlation {rho:.2f})"
    assert np.all(robot[-1:] > 0.03) and not results[-1].diagnostics.pinched
    steps = np.abs(np.diff(q, axis=0)).max()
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
        # Targets are the scaled human tips on both sides (apertures act in the robot's own layout, on the IK).
        for f in cr:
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


def test_human_keypoints_share_the_robot_frame(leap_right: MinkRetargeter, right_model, subject_betas) -> None:
    # Issue 15: the report drew the human in its wrist frame and the robot in its base frame. In the
    # robot base frame the flat human hand lies along the robot's zero-pose fingers, bases on bases.
    from fsglove_retarget.robot import chain_points, tip_positions
    from fsglove_retarget.targets import FINGER_KEYPOINTS

    flat = hand_frames(right_model, subject_betas, np.zeros((1, 16, 3)))[0]
    kp = leap_right.human_keypoints(flat)
    hand = leap_right.hand
    longs = ("index", "middle", "ring")
    robot_tips = tip_positions(hand, hand.neutral)
    robot_bases = np.array([chain_points(hand, f, hand.neutral)[0] for f in longs])
    human_bases = kp[[FINGER_KEYPOINTS[f][0] for f in longs]]
    np.testing.assert_allclose(human_bases.mean(0), robot_bases.mean(0), atol=1e-9)
    for f, base in zip(longs, robot_bases):
        robot_dir = robot_tips[f] - base
        human_dir = kp[FINGER_KEYPOINTS[f][3]] - kp[FINGER_KEYPOINTS[f][0]]
        cos = robot_dir @ human_dir / np.linalg.norm(robot_dir) / np.linalg.norm(human_dir)
        assert cos > 0.95, f"{f}: human finger at {np.degrees(np.arccos(cos)):.0f}° from the robot's"


@pytest.fixture(scope="module")
def stuck_middle_pinch():
    """The left LEAP's thumb meets the middle finger's DIP link before its pad on this sweep:
    (model, hand frames, mask of the frames where the human pulps touch)."""
    from fsglove_sdk.sim.pinch import pinch_pose

    model = load_hand_model("left")
    betas = np.zeros(10)
    rng = np.random.default_rng(0)
    pinch_pose(model, betas, "index", rng)  # the middle pinch drawn second from this stream is the one that sticks
    pinch = pinch_pose(model, betas, "middle", rng)
    poses = pinch_sweep(pinch, np.zeros_like(pinch))
    human = true_pulp_gaps(model, betas, poses, ("middle",))[:, 0]
    touching = human < 0.001
    assert touching.sum() > 15
    return model, hand_frames(model, betas, poses), touching


def _run_left(model, frames, options: RetargetOptions, deferred: bool = False) -> tuple[MinkRetargeter, np.ndarray, float]:
    """Positions (T, J) of each frame and the deepest pad in another finger (m); ``deferred``: as teleop runs it."""
    from fsglove_retarget.collision import FingerCollisionLimit

    rt = MinkRetargeter("leap_left", model, options)
    collisions = FingerCollisionLimit(rt.hand, [("thumb", f) for f in ("index", "middle", "ring")])
    q, deepest = [], 0.0
    for frame in frames:
        q.append(rt.step(frame, refine=not deferred).positions)
        deepest = min(deepest, float(collisions.distances(rt._conf.data).min()))
        if deferred:
            rt.refine()
    return rt, np.array(q), deepest


def test_a_pinch_that_meets_the_fingers_middle_link_first_closes(stuck_middle_pinch) -> None:
    # Aimed cap to cap, the plain solve rested on the middle finger's DIP link 3.7 mm short
    # (FingerCollisionLimit); aimed at the pads' own gap it closes, and with the released finger
    # and pinch seeds it closes without a pad deeper than 2 mm in another finger or a jump.
    model, frames, touching = stuck_middle_pinch
    plain_rt, plain_q, _ = _run_left(model, frames, RetargetOptions(reseed_pinch=False, finger_release=0.0, finger_share=1.0))
    plain = commanded_kinematics(plain_rt.hand, plain_q, ("middle",))["pad_gap"][:, 0]
    assert np.median(plain[touching]) <= PINCH_SUCCESS_M, np.round(plain[touching] * 1e3, 1)

    rt, q, deepest = _run_left(model, frames, RetargetOptions())
    gap = commanded_kinematics(rt.hand, q, ("middle",))["pad_gap"][:, 0]
    assert np.mean(gap[touching] <= PINCH_SUCCESS_M) >= 0.9, np.round(gap[touching] * 1e3, 1)
    assert rt.reseeded > 0 and rt.reseed_tries >= rt.reseeded
    assert deepest > -0.002, "no pad deeper than 2 mm in another finger"
    assert np.abs(np.diff(q, axis=0)).max() < 0.5, "the seed is approached in bounded steps, not one jump"


def test_a_reseed_left_for_after_the_frame_still_closes_the_pinch(stuck_middle_pinch) -> None:
    # Teleop's order: each frame's result comes from its own solve; the reseed runs after the
    # goal went out (``refine``) and is the next frame's warm start.
    model, frames, touching = stuck_middle_pinch
    rt, q, deepest = _run_left(model, frames, RetargetOptions(), deferred=True)
    gap = commanded_kinematics(rt.hand, q, ("middle",))["pad_gap"][:, 0]
    assert rt.reseeded > 0 and rt.refines_cut == 0
    assert np.mean(gap[touching] <= PINCH_SUCCESS_M) >= 0.9, np.round(gap[touching] * 1e3, 1)
    assert deepest > -0.002, "no pad deeper than 2 mm in another finger"
    assert np.abs(np.diff(q, axis=0)).max() < 0.5


def test_a_deferred_reseed_is_not_in_the_frames_result_and_respects_its_deadline(stuck_middle_pinch) -> None:
    import time

    model, frames, touching = stuck_middle_pinch
    first = int(np.argmax(touching))
    deferred = MinkRetargeter("leap_left", model, RetargetOptions(command_iterations=None))
    plain = MinkRetargeter("leap_left", model, RetargetOptions(reseed_pinch=False))
    for frame in frames[: first + 1]:
        # Same state on both as long as no reseed was kept: the frame's result is its own solve.
        a, b = deferred.step(frame, refine=False), plain.step(frame)
        np.testing.assert_array_equal(a.positions, b.positions)
        tries = deferred.reseed_tries
        deferred.refine(time.monotonic_ns() - 1)  # a deadline already past: no IK step starts
        assert deferred.reseed_tries == tries
        np.testing.assert_array_equal(deferred._conf.data.qpos, plain._conf.data.qpos)
    assert deferred.refines_cut > 0, "the sweep's touching frames had a reseed pending"
    deferred.refine()  # a refine cut short still consumed what was pending
    assert deferred.reseed_tries == 0


def test_a_command_cut_to_its_first_iteration_leaves_the_next_warm_start_unchanged(right_model, motion_frames) -> None:
    # Teleop commands the frame's first IK iteration and runs the second after the goal went out.
    options = RetargetOptions(reseed_pinch=False)
    cut = MinkRetargeter("leap_right", right_model, options)
    full = MinkRetargeter("leap_right", right_model, replace(options, command_iterations=None))
    first = MinkRetargeter("leap_right", right_model, replace(options, iterations=1))
    behind = 0
    for frame in motion_frames:
        first._conf.update(cut._conf.data.qpos)
        finished = cut.commands_finished
        a, b, c = cut.step(frame, refine=False), full.step(frame, refine=False), first.step(frame)
        np.testing.assert_array_equal(a.positions, b.positions if cut.commands_finished > finished else c.positions)
        behind += not np.array_equal(a.positions, b.positions)
        cut.refine()
        np.testing.assert_array_equal(cut._conf.data.qpos, full._conf.data.qpos)
    assert behind > len(motion_frames) // 2, "most frames' solves were not converged after one iteration"


def test_a_command_cut_short_never_leaves_a_pad_deeper_than_its_bound(right_model, subject_betas) -> None:
    # One linearised IK step can carry a pad through a surface that the next step undoes; a
    # command cut to one iteration must not go out at that step. This motion overshoots on 5 frames.
    from fsglove_sdk.sim import MotionSpec, generate_motion

    from fsglove_retarget.retargeter import COMMAND_MAX_DEPTH_M

    motion = generate_motion(MotionSpec(duration_s=3.0), np.random.default_rng(7))
    rt = MinkRetargeter("leap_right", right_model)
    for frame in hand_frames(right_model, subject_betas, motion.pose, motion.wrist_position, motion.times_ns):
        finished = rt.commands_finished
        result = rt.step(frame, refine=False)
        if rt.commands_finished == finished:
            depth = commanded_kinematics(rt.hand, result.positions[None], ("index", "middle", "ring"))["penetration"][0]
            assert depth <= COMMAND_MAX_DEPTH_M + 1e-9
        rt.refine()
    assert rt.commands_finished > 0
