"""The live viewer without a browser: state machine on simulated calibration frames, what is drawn, the viser server."""

import dataclasses
import time
import urllib.request

import numpy as np
import pytest

from fsglove_sdk.calibration.calibrate import calibrate
from fsglove_sdk.calibration.profile import load_profile
from fsglove_sdk.calibration.session import DEFAULT_STEPS, CalibrationSession
from fsglove_sdk.datamodel import NUM_IMUS, HandSide, ImuHealth
from fsglove_sdk.frame_queue import SourceIdleError
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.anatomy import model_joint_frames
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.rotations import axis_angle_to_matrix, quat_to_matrix
from fsglove_sdk.sim.imu_model import draw_wearing, get_profile
from fsglove_sdk.sim.motion import MotionSpec, concatenate, generate_motion, hold, move_to
from fsglove_sdk.sim.offline import glove_frames_from_motion
from fsglove_sdk.stream_stats import StreamStats
from fsglove_sdk.viewer.hand_geometry import JOINT_KEYPOINT, bone_segments, imu_axes, joint_frames
from fsglove_sdk.viewer.health import health_markdown, health_rows
from fsglove_sdk.viewer.state import ViewerMode, ViewerState, residual_rows

REFERENCE = DEFAULT_STEPS[:3]


@dataclasses.dataclass
class Scene:
    model: object
    frames: list
    free_frames: list
    free_pose: np.ndarray


def _wrist(x_deg, y_deg):
    a = np.zeros((16, 3))
    a[0] = np.deg2rad([x_deg, y_deg, 0.0])
    return a


@pytest.fixture(scope="module")
def scene():
    """The three reference holds (rest, x-, y-rotation) and free use after, through the HI229 noise model."""
    model = load_hand_model("right")
    frames_rest = model_joint_frames(model)
    rng = np.random.default_rng(5)
    targets = [_wrist(0, 0), _wrist(-90, 0), _wrist(-90, 90)]
    pieces, current = [hold(targets[0], 50)], targets[0]
    for target in targets:
        pieces += [move_to(current, target, 100.0, 150.0, min_duration_s=0.8), hold(target, 160)]
        current = target
    motion = concatenate(pieces, 100.0, "right", frames_rest)
    wearing = draw_wearing(get_profile("hi229"), rng, "right")
    frames, _ = glove_frames_from_motion(motion, wearing, "hi229", rng)
    free = generate_motion(MotionSpec(duration_s=1.0), rng, "right", frames=frames_rest)
    free_frames, _ = glove_frames_from_motion(free, wearing, "hi229", rng, t0_ns=int(motion.times_ns[-1]) + 10_000_000)
    return Scene(model, frames, free_frames, free.pose)


def _state(scene, **kw):
    return ViewerState(lambda hand: scene.model, solver=lambda cap, model: calibrate(cap, model, solve_shape=False),
                       session_factory=lambda: CalibrationSession(REFERENCE), **kw)  # fmt: skip


def test_calibration_guides_through_the_steps_solves_and_accepts(scene, tmp_path):
    captured: list[str] = []
    state = _state(scene, on_captured=captured.append)
    assert state.snapshot().mode is ViewerMode.CALIBRATING
    seen_steps, saw_holding = set(), False
    for frame in scene.frames:
        state.on_frame(frame)
        snap = state.snapshot()
        if snap.calibration is not None and snap.mode is ViewerMode.CALIBRATING:
            seen_steps.add(snap.calibration.name)
            saw_holding |= snap.calibration.state == "holding" and 0 < snap.calibration.progress < 1
            assert 0.0 <= snap.calibration.stillness <= 1.0
    assert seen_steps == {"rest", "x_rotation", "y_rotation"}
    assert saw_holding, "the hold progress never showed between 0 and 1"
    assert state.wait_solved(30.0)
    snap = state.snapshot()
    assert snap.mode is ViewerMode.REVIEW, snap.summary
    assert all(done for _, done in snap.calibration.steps)
    assert captured == ["rest", "x_rotation", "y_rotation", "solved"]  # what a guided user waits for
    assert len(snap.residuals) == NUM_IMUS
    # A clean simulated user holds well within the solver's refusal limit (16°).
    assert max(max(r.hold_deg) for r in snap.residuals) < 12.0
    assert "Worst hold residual" in snap.summary
    np.testing.assert_allclose([r.hold_deg for r in snap.residuals], np.rad2deg(state.result.pose.hold_residual_rad).T)

    saved = state.accept(tmp_path / "me.json")
    assert state.snapshot().mode is ViewerMode.STREAMING and state.snapshot().calibration is None
    profile = load_profile(saved)
    np.testing.assert_allclose(profile.link_R_imu, state.result.profile.link_R_imu, atol=1e-9)
    assert state.snapshot().profile_path == str(saved)
    with pytest.raises(ValueError, match="nothing to accept"):
        state.accept(tmp_path / "again.json")


def test_redo_goes_back_to_the_step_and_recaptures(scene):
    state = _state(scene)
    for frame in scene.frames:
        state.on_frame(frame)
    assert state.wait_solved(30.0)
    state.redo("x_rotation")
    snap = state.snapshot()
    assert snap.mode is ViewerMode.CALIBRATING and snap.calibration.name == "x_rotation"
    assert dict(snap.calibration.steps) == {"rest": True, "x_rotation": False, "y_rotation": False}
    assert snap.residuals == ()
    with pytest.raises(ValueError, match="no step 'wiggle'"):
        state.redo("wiggle")


def test_refusal_is_shown_with_its_reason(scene):
    def refuse(capture, model):
        capture.holds["rest"][3] = np.nan  # IMU 3 gave no data: calibrate refuses naming it
        return calibrate(capture, model, solve_shape=False)

    state = ViewerState(lambda hand: scene.model, solver=refuse, session_factory=lambda: CalibrationSession(REFERENCE))
    for frame in scene.frames:
        state.on_frame(frame)
    assert state.wait_solved(30.0)
    snap = state.snapshot()
    assert snap.mode is ViewerMode.REFUSED
    assert "IMU 3" in snap.summary and "refused" in snap.summary
    with pytest.raises(ValueError, match="nothing to accept"):
        state.accept("never.json")


def test_stream_of_the_other_hand_is_rejected_by_a_profile(scene):
    state = _state(scene)
    for frame in scene.frames:
        state.on_frame(frame)
    state.wait_solved(30.0)
    profile = state.result.profile
    streaming = ViewerState(lambda hand: scene.model, profile)
    left = dataclasses.replace(scene.free_frames[0], hand=HandSide.LEFT)
    with pytest.raises(ValueError, match="left hand but the profile is for the right"):
        streaming.on_frame(left)
    streaming.on_frame(scene.free_frames[0])
    assert streaming.snapshot().frames == 1


def test_residual_rows_check_shapes():
    rows = residual_rows(np.full((3, 16), np.deg2rad(2.0)), np.full(16, np.nan))
    assert rows[5].link == "middle2" and rows[5].hold_deg == pytest.approx((2.0, 2.0, 2.0))
    with pytest.raises(ValueError, match=r"\(3, 16\)"):
        residual_rows(np.zeros((16, 3)), np.zeros(16))


def test_joint_frames_follow_the_pose(scene):
    model = scene.model
    rest = model_joint_frames(model)
    hand = FastHand(model)
    _, joints0, kp0 = hand.forward(np.zeros((16, 3)), with_vertices=False)
    q0, p0 = joint_frames(np.zeros((16, 3)), kp0, rest)
    np.testing.assert_allclose(quat_to_matrix(q0), rest, atol=1e-9)
    np.testing.assert_allclose(p0, joints0, atol=1e-9)
    pose = np.zeros((16, 3))
    pose[0] = [0.0, np.pi / 2, 0.0]
    pose[2] = [0.0, 0.0, -0.8]
    _, joints, kp = hand.forward(pose, with_vertices=False)
    q, p = joint_frames(pose, kp, rest)
    np.testing.assert_allclose(p, joints, atol=1e-9)
    R0 = axis_angle_to_matrix(pose[0])
    R2 = R0 @ axis_angle_to_matrix(pose[2])
    np.testing.assert_allclose(quat_to_matrix(q[1]), R0 @ rest[1], atol=1e-9)
    np.testing.assert_allclose(quat_to_matrix(q[3]), R2 @ rest[3], atol=1e-9)  # index3 inherits index2's bend
    bones = bone_segments(kp)
    assert bones.shape == (20, 2, 3)
    np.testing.assert_allclose(bones[0], kp[[0, 1]])  # wrist → thumb1
    np.testing.assert_allclose(bones[4], kp[[0, 5]])  # wrist → index1
    assert sorted(JOINT_KEYPOINT) == sorted(set(JOINT_KEYPOINT))


def test_imu_axes_replace_missing_readings():
    q = np.tile([0.0, 0.0, 0.0, 2.0], (16, 1))
    q[4] = np.nan
    wxyz, valid = imu_axes(q)
    assert valid.sum() == 15 and not valid[4]
    np.testing.assert_allclose(wxyz[4], [1, 0, 0, 0])
    np.testing.assert_allclose(wxyz[0], [0, 0, 0, 1])


def test_health_rows_flag_a_dead_link_and_a_stale_imu(scene):
    stats = StreamStats()
    for frame in scene.free_frames[:20]:
        f = dataclasses.replace(frame, fresh=frame.fresh.copy())
        f.fresh[7] = False
        stats.add(f)
    health = [ImuHealth(k, f"/dev/pts/{k}", 100.0, 500, crc_errors=2 if k == 2 else 0, connected=k != 9, last_error="EIO" if k == 9 else "")
              for k in range(NUM_IMUS)]  # fmt: skip
    rows = health_rows(health[::-1], stats)
    assert [r.imu for r in rows] == list(range(NUM_IMUS))
    assert rows[7].problem == "stale" and rows[7].stale_percent == pytest.approx(100.0)
    assert rows[9].problem == "link down: EIO"
    assert rows[2].crc_errors == 2 and rows[2].problem == ""
    assert sum(bool(r.problem) for r in rows) == 2
    md = health_markdown(rows, stats.frame_rate_hz)
    assert "| 9 | little3 |" in md and "**link down: EIO**" in md and "100 Hz" not in md.splitlines()[0]


def test_robot_mesh_sits_on_the_mujoco_geoms():
    mujoco = pytest.importorskip("mujoco")
    from fsglove_retarget.robot import load_robot
    from fsglove_retarget.config import robot_config

    from fsglove_sdk.viewer.robot_geometry import posed_vertices, robot_geom_mesh

    robot = load_robot(robot_config("leap_right"))
    mesh = robot_geom_mesh(robot.model)
    data = mujoco.MjData(robot.model)
    data.qpos[:] = robot.qpos_from_named(np.clip(0.6, robot.lower, robot.upper))
    mujoco.mj_kinematics(robot.model, data)
    v = posed_vertices(mesh, data.geom_xpos, data.geom_xmat)
    assert mesh.faces.max() < len(v) and len(mesh.geom_ids) > 0
    for i, g in enumerate(mesh.geom_ids):
        local = v[mesh.vertex_geom == i] - data.geom_xpos[g]
        # Primitives are centred on their geom; the half-extent bounds every vertex.
        np.testing.assert_allclose(local.mean(axis=0), 0.0, atol=1e-6)
        assert np.linalg.norm(local, axis=1).max() <= np.linalg.norm(robot.model.geom_size[g]) * 1.001 + 1e-9


def test_robot_faces_the_way_the_hand_does(scene):
    pytest.importorskip("mink")
    from fsglove_retarget.retargeter import MinkRetargeter

    from fsglove_sdk.hand_stream import HandTracker
    from fsglove_sdk.viewer.robot_view import RobotView

    state = _state(scene)
    for frame in scene.frames:
        state.on_frame(frame)
    state.wait_solved(30.0)
    tracker = HandTracker(state.result.profile, scene.model)
    view = RobotView(MinkRetargeter("leap_right", model=scene.model), scene.model)
    hand_frame = tracker.process(scene.free_frames[-1])
    v = view.update(hand_frame)
    assert v.shape == (len(view.mesh.geom_vertices), 3) and np.isfinite(v).all()
    R = view.model_R_robot(hand_frame.world_q_wrist, hand_frame.betas)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # The robot's long fingers point where the user's rest fingers point after the wrist turns.
    human = view._human_palm(hand_frame.betas)
    np.testing.assert_allclose(R @ view._robot_frame, quat_to_matrix(hand_frame.world_q_wrist) @ human, atol=1e-9)
    centre = v.mean(axis=0) - hand_frame.world_p_wrist
    assert 0.1 < np.linalg.norm(centre) < 0.45  # beside the hand, not on it


def test_viewer_serves_its_page_and_draws_the_stream(scene, tmp_path):
    pytest.importorskip("viser")
    from fsglove_sdk.viewer.app import ViewerApp

    state = _state(scene)
    for frame in scene.frames:
        state.on_frame(frame)
    state.wait_solved(30.0)
    state.accept(tmp_path / "p.json")

    class ListSource:
        """Frames from memory behind the Source interface."""

        def __init__(self, frames):
            self._frames, self.closed = frames, False

        def frames(self):
            yield from self._frames

        def health(self):
            return [ImuHealth(k, "", 100.0, 10, connected=True) for k in range(NUM_IMUS)]

        def close(self):
            self.closed = True

    class SilentAfter(ListSource):
        """Its frames, then silence past the idle limit, as a gRPC source reports it."""

        def frames(self):
            yield from self._frames
            raise SourceIdleError("grpc://pi:50051: no frame for 10 s")

    source = ListSource(scene.free_frames)
    app = ViewerApp(source, state, make_robot=None, port=0, fps=30.0)
    app.start()
    try:
        with urllib.request.urlopen(app.url, timeout=10) as resp:
            page = resp.read().decode()
        assert resp.status == 200 and "<html" in page.lower() and "script" in page
        for _ in range(200):
            app.render_once()
            if app.stream_ended and app.frames_drawn:
                break
        assert app.frames_drawn > 0 and app.render_errors == 0, app.last_error
        assert app.stats.frames == len(scene.free_frames)
    finally:
        app.stop()
    assert source.closed
    app = ViewerApp(SilentAfter(scene.free_frames[:50]), state, make_robot=None, port=0, fps=30.0)
    app.start()
    try:
        deadline = time.monotonic() + 10.0
        while not app.stream_ended and time.monotonic() < deadline:
            app.render_once()  # the first render starts the reader
            time.sleep(0.01)
        assert app.stream_ended and app.stats.frames == 50
        assert app.last_error == "source went silent: grpc://pi:50051: no frame for 10 s"
    finally:
        app.stop()


def test_viser_start_is_tried_again_when_a_process_exits_during_its_process_walk(monkeypatch):
    """viser's start walks every process (is a `yarn start` dev client running?) and raises
    psutil.NoSuchProcess when one exits meanwhile, as on a busy machine: the viewer tries again."""
    viser = pytest.importorskip("viser")
    import psutil
    import viser._client_autobuild as autobuild

    from fsglove_sdk.viewer.app import _start_viser, free_port

    real = autobuild._check_viser_yarn_running
    calls = []

    def exits_once():
        calls.append(1)
        if len(calls) == 1:
            raise psutil.NoSuchProcess(12345)
        return real()

    monkeypatch.setattr(autobuild, "_check_viser_yarn_running", exits_once)
    server = _start_viser(viser, "127.0.0.1", free_port("127.0.0.1"))
    try:
        assert len(calls) == 2
    finally:
        server.stop()
