"""The live viewer: a glove source, the viewer state and the viser scene, on their own threads.

The source is read on a reader thread, through the live pipeline with one stage that
only feeds ``ViewerState`` (cheap), so the glove stream never waits for drawing; with
live senders (``fsglove view --foxglove``) a second stage calibrates every frame for them
and they are the pipeline's sinks. The render loop draws the newest
frame at most ``fps`` times a second: calibrated hand, joint frames, retargeted
robot, panels.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from fsglove_sdk.datamodel import GloveFrame
from fsglove_sdk.hand.anatomy import model_joint_frames
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.pipeline import LiveFrame, Pipeline, PipelineReport, RetargetStage, Sink
from fsglove_sdk.stream_stats import StreamStats
from fsglove_sdk.viewer.hand_geometry import bone_segments, imu_axes, joint_frames
from fsglove_sdk.viewer.health import health_markdown, health_rows
from fsglove_sdk.viewer.state import ViewerMode, ViewerState


def _start_viser(viser, host: str, port: int, tries: int = 3):
    """``viser.ViserServer`` on ``host:port`` (it takes the next port up when one is taken).

    Its start walks every process on the machine to see whether a ``yarn start`` dev client
    runs, and fails when one of them exits during the walk (``psutil.NoSuchProcess``, which
    viser does not catch): a busy machine starts and ends processes all the time, so that is
    tried again.
    """
    import psutil

    for _ in range(tries - 1):
        try:
            return viser.ViserServer(host=host, port=port, verbose=False)
        except psutil.NoSuchProcess:
            continue
    return viser.ViserServer(host=host, port=port, verbose=False)


def free_port(host: str) -> int:
    """A TCP port on ``host`` that nothing listens on right now."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


class _StateStage:
    """Feeds each frame to the viewer state (calibration session, newest frame); a frame the state
    refuses is counted and dropped. Drawing happens at the render rate, on the newest frame."""

    name = "viewer-state"

    def __init__(self, app: "ViewerApp") -> None:
        self.app = app

    def step(self, item: LiveFrame) -> LiveFrame | None:
        app = self.app
        app.stats.add(item.glove)
        try:
            app.state.on_frame(item.glove)
        except ValueError as exc:
            app.rejected_frames += 1
            app.last_error = str(exc)
            return None
        return item


class _SenderHandStage:
    """Calibrates every frame for the live senders once the viewer streams with a profile.

    The senders (``--foxglove``) get each glove frame at the glove's rate: with its hand
    frame when a profile exists, the glove frame alone (IMU health) while calibrating.
    A profile accepted later takes over from the next frame. With ``make_retargeter``
    (hand model → retargeter) every calibrated frame is also retargeted for them, by a
    retargeter of its own: the drawn robot's is the render loop's.
    """

    name = "sender-hand"

    def __init__(self, state: ViewerState, make_retargeter: Callable | None = None) -> None:
        self.state = state
        self.make_retargeter = make_retargeter
        self._tracker = None
        self._retarget = None
        self._profile = None

    def step(self, item: LiveFrame) -> LiveFrame:
        profile = self.state.profile
        if profile is not None and self.state.mode is ViewerMode.STREAMING:
            if self._profile is not profile:
                from fsglove_sdk.hand_stream import HandTracker

                model = self.state.model(profile.hand)
                self._tracker = HandTracker(profile, model)
                if self.make_retargeter is not None:
                    self._retarget = RetargetStage(self.make_retargeter(model))
                self._profile = profile
            item.hand = self._tracker.process(item.glove)
            item.hand_ns = time.monotonic_ns()
            if self._retarget is not None:
                item = self._retarget.step(item)
        return item


class ViewerApp:
    """Serves the viewer for one source.

    Args:
        source: An opened ``Source`` (the app closes it on ``stop``).
        state: The viewer state (calibrating, or streaming with a profile).
        make_robot: Hand model → ``RobotView`` (or None for no robot); called once the hand is known.
        host / port: Where viser listens (port 0: a free one).
        fps: Scene update limit, Hz.
        default_profile_path: Pre-filled path of the accept button.
        sinks: Live senders (pipeline sinks, e.g. the Foxglove server) fed every glove frame,
            calibrated once a profile exists; the app's reader closes them when it ends.
        make_sender_retargeter: Hand model → retargeter whose joints the senders also get (None: none).
    """

    def __init__(self, source, state: ViewerState, make_robot: Callable | None = None, host: str = "127.0.0.1",
                 port: int = 8080, fps: float = 30.0, default_profile_path: str = "profile.json",
                 sinks: Sequence[Sink] = (), make_sender_retargeter: Callable | None = None) -> None:  # fmt: skip
        self.source = source
        self.state = state
        self.make_robot = make_robot
        self.host = host
        self.port = port
        self.fps = fps
        self.default_profile_path = default_profile_path
        self.sinks = list(sinks)
        self.make_sender_retargeter = make_sender_retargeter
        self.sender_report: PipelineReport | None = None
        self.stats = StreamStats()
        self.rejected_frames = 0
        self.render_errors = 0
        self.last_error = ""
        self.frames_drawn = 0
        self._stop = threading.Event()
        self._ended = threading.Event()
        self._reader: threading.Thread | None = None
        self._server = None
        self._scene = None
        self._tracker = None
        self._tracker_profile = None
        self._robot = None
        self._rest_frames = None
        self._rest_joints = None
        self._rest_keypoints = None
        self._next_health = 0.0
        self._health_md = "waiting for the glove…"

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{self.host}:{self._server.get_port() if self._server else self.port}/"

    @property
    def stream_ended(self) -> bool:
        """The source has no more frames."""
        return self._ended.is_set()

    def start(self) -> None:
        """Start the viser server and the reader thread; returns at once."""
        import viser

        from fsglove_sdk.viewer.scene import ViewerScene

        self._server = _start_viser(viser, self.host, self.port or free_port(self.host))
        hand = self.state.profile.hand if self.state.profile is not None else None
        if hand is None:
            hand = self._first_frame_hand()
        model = self.state.model(hand)
        self._rest_frames = model_joint_frames(model)
        _, self._rest_joints, self._rest_keypoints = FastHand(model).forward(np.zeros((16, 3)), with_vertices=False)
        self._robot = self.make_robot(model) if self.make_robot is not None else None
        self._scene = ViewerScene(self._server, self.state, model.faces, None if self._robot is None else self._robot.faces,
                                  self.default_profile_path)  # fmt: skip

    def _first_frame_hand(self):
        """Start reading and wait for the first frame: the stream says which hand to draw."""
        self._start_reader()
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not self._ended.is_set():
            snap = self.state.snapshot()
            if snap.hand is not None:
                return snap.hand
            time.sleep(0.01)
        raise RuntimeError(f"the source gave no glove frame within 30 s ({self.last_error or 'no error reported'})")

    def _start_reader(self) -> None:
        if self._reader is None:
            self._reader = threading.Thread(target=self._read, name="viewer-reader", daemon=True)
            self._reader.start()

    def _read(self) -> None:
        # Every frame reaches the state: the calibration session judges holds on consecutive frames.
        stages: list = [_StateStage(self)] + ([_SenderHandStage(self.state, self.make_sender_retargeter)] if self.sinks else [])
        pipeline = Pipeline(stages, self.sinks, stop=lambda item: self._stop.is_set())
        try:
            report = self.sender_report = pipeline.run(self.source.frames())
            if report.ended_by == "idle":
                self.last_error = f"source went silent: {report.idle_error}"
        except OSError as exc:
            self.last_error = f"source failed: {exc}"
        finally:
            self._ended.set()

    def render_once(self) -> None:
        """Draw the newest frame and the panels once."""
        if self._reader is None:
            self._start_reader()
        snap = self.state.snapshot()
        now = time.monotonic()
        if now >= self._next_health:
            md = health_markdown(health_rows(self.source.health(), self.stats), self.stats.frame_rate_hz)
            if self.rejected_frames:
                md += f"\n\n**{self.rejected_frames} frames rejected**: {self.last_error}"
            self._health_md = md
            self._next_health = now + 0.5
        self._scene.update_panels(snap, self._health_md)
        frame = self.state.latest_frame()
        if frame is None:
            return
        try:
            drawing = self._drawing(frame, snap.mode)
        except (ValueError, FloatingPointError) as exc:
            self.render_errors += 1
            self.last_error = f"frame {frame.seq}: {exc}"
            return
        self._scene.update_hand(drawing)
        self.frames_drawn += 1

    def _drawing(self, frame: GloveFrame, mode: ViewerMode):
        from fsglove_sdk.viewer.scene import HandDrawing

        profile = self.state.profile
        if mode is not ViewerMode.STREAMING or profile is None:
            model = self.state.model(frame.hand)
            wxyz, _ = imu_axes(frame.quaternions())
            return HandDrawing(model.v_template, wxyz, self._rest_joints, bone_segments(self._rest_keypoints), calibrated=False)
        if self._tracker is None or self._tracker_profile is not profile:
            from fsglove_sdk.hand_stream import HandTracker

            self._tracker = HandTracker(profile, self.state.model(profile.hand), with_vertices=True)
            self._tracker_profile = profile
        hand_frame = self._tracker.process(frame)
        wxyz, pos = joint_frames(hand_frame.pose, hand_frame.keypoints, self._rest_frames)
        robot_v = self._robot.update(hand_frame) if self._robot is not None else None
        return HandDrawing(hand_frame.vertices, wxyz, pos, bone_segments(hand_frame.keypoints), True, robot_v)

    def run(self, duration_s: float | None = None) -> None:
        """Render at ``fps`` until ``stop``, Ctrl-C, or ``duration_s``; the stream ending leaves the last frame up."""
        period = 1.0 / self.fps
        end = None if duration_s is None else time.monotonic() + duration_s
        next_t = time.monotonic()
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            self.render_once()
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))
            next_t = max(next_t, time.monotonic() - period)

    def stop(self) -> None:
        """Stop rendering, close the source and the server, join the reader (which closes the senders)."""
        self._stop.set()
        self.source.close()
        if self._reader is not None:
            self._reader.join(5.0)
        else:  # the pipeline never ran, so it closed no sender
            for sink in self.sinks:
                sink.close()
        if self._server is not None:
            self._server.stop()
