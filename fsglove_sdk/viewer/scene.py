"""The viser scene and panels: draws ``ViewerSnapshot``s and wires the buttons to ``ViewerState``.

Only this module (and ``app``) touch viser. Every update sends a property only
when it changed, so an idle panel costs no websocket traffic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import viser

from fsglove_sdk.viewer.state import REFERENCE_STEPS, CalibrationView, ResidualRow, ViewerMode, ViewerSnapshot, ViewerState

HAND_COLOR = (224, 142, 96)
GHOST_COLOR = (190, 190, 200)
ROBOT_COLOR = (70, 110, 200)
BONE_COLOR = (40, 40, 40)


@dataclass
class HandDrawing:
    """Everything drawn of one human hand in one frame (model world, m).

    Attributes:
        vertices: ``(V, 3)`` posed mesh.
        joint_wxyz / joint_pos: ``(16, 4)`` / ``(16, 3)`` joint frames.
        bones: ``(20, 2, 3)`` keypoint segments.
        calibrated: False for the uncalibrated preview (rest mesh + raw IMU axes).
        robot_vertices: ``(N, 3)`` robot mesh, or None without a robot.
    """

    vertices: np.ndarray
    joint_wxyz: np.ndarray
    joint_pos: np.ndarray
    bones: np.ndarray
    calibrated: bool
    robot_vertices: np.ndarray | None = None


def calibration_markdown(view: CalibrationView) -> str:
    """Step list with the current step marked, its instruction and the latest guidance."""
    marks = []
    for i, (name, done) in enumerate(view.steps):
        mark = "✔" if done else ("▶" if i == view.index else "·")
        marks.append(f"{mark} {name}")
    return (
        f"**Step {view.index + 1}/{len(view.steps)}: {view.name}** ({view.state})\n\n"
        f"{view.instruction}\n\n> {view.message}\n\n" + " · ".join(marks)
    )


def residual_markdown(rows: tuple[ResidualRow, ...], summary: str) -> str:
    """Per-IMU residual table under the solve summary."""
    if not rows:
        return summary
    head = " | ".join(REFERENCE_STEPS)
    lines = [summary, "", f"| IMU | link | {head} | hinge |", "|---:|:---|---:|---:|---:|---:|"]
    for r in rows:
        hinge = "–" if math.isnan(r.hinge_deg) else f"{r.hinge_deg:.1f}"
        lines.append(f"| {r.imu} | {r.link} | " + " | ".join(f"{v:.1f}" for v in r.hold_deg) + f" | {hinge} |")
    return "\n".join(lines)


class ViewerScene:
    """Scene nodes and GUI of one viser server.

    Args:
        server: The running viser server.
        state: The state the buttons act on.
        hand_faces: ``(F, 3)`` human mesh triangles.
        robot_faces: ``(G, 3)`` robot mesh triangles, or None without a robot.
        default_profile_path: Pre-filled "save to" path of the accept button.
    """

    def __init__(self, server: viser.ViserServer, state: ViewerState, hand_faces: np.ndarray,
                 robot_faces: np.ndarray | None, default_profile_path: str) -> None:  # fmt: skip
        self.server = server
        self.state = state
        self._hand_faces = np.asarray(hand_faces, np.uint32)
        self._robot_faces = None if robot_faces is None else np.asarray(robot_faces, np.uint32)
        self._sent: dict[str, object] = {}
        self._hand = None
        self._robot = None
        server.scene.set_up_direction("+y")
        server.scene.add_grid("/grid", width=0.6, height=0.6, cell_size=0.05, section_size=0.1, plane="xz", position=(0.0, -0.05, 0.1))
        self._joints = server.scene.add_batched_axes("/hand/joints", np.tile([1.0, 0, 0, 0], (16, 1)), np.zeros((16, 3)),
                                                     axes_length=0.015, axes_radius=0.0015)  # fmt: skip
        self._bones = server.scene.add_line_segments("/hand/bones", np.zeros((20, 2, 3)), colors=BONE_COLOR, line_width=2.0)
        server.on_client_connect(self._on_connect)

        gui = server.gui
        with gui.add_folder("Calibration"):
            self._steps_md = gui.add_markdown("")
            self._hold_bar = gui.add_progress_bar(0.0, color="green")
            self._still_md = gui.add_markdown("Stillness")
            self._still_bar = gui.add_progress_bar(0.0, color="blue")
            self._residual_md = gui.add_markdown("")
            self._path = gui.add_text("Save profile to", default_profile_path)
            self._accept = gui.add_button("Accept and save", color="green", disabled=True)
            self._redo_step = gui.add_dropdown("Redo from step", state.step_names() or ("rest",))
            self._redo = gui.add_button("Redo step", disabled=True)
            self._recalibrate = gui.add_button("Recalibrate")
            self._status_md = gui.add_markdown("")
        with gui.add_folder("IMU health"):
            self._health_md = gui.add_markdown("waiting for the glove…")
        self._accept.on_click(lambda _: self._act(self._do_accept))
        self._redo.on_click(lambda _: self._act(lambda: self.state.redo(self._redo_step.value)))
        self._recalibrate.on_click(lambda _: self._act(self.state.recalibrate))

    def _on_connect(self, client: viser.ClientHandle) -> None:
        # Above and in front of the fingers, framing the hand (at the origin) and the robot beside it.
        client.camera.position = (-0.35, 0.4, 0.2)
        client.camera.look_at = (-0.05, 0.0, 0.12)

    def _do_accept(self) -> None:
        saved = self.state.accept(self._path.value)
        self._status_md.content = f"Profile saved to `{saved}`."

    def _act(self, action) -> None:
        try:
            action()
        except (ValueError, OSError) as exc:
            self._status_md.content = f"**{exc}**"

    def _set(self, key: str, handle, attr: str, value) -> None:
        if self._sent.get(key) != value:
            setattr(handle, attr, value)
            self._sent[key] = value

    def update_panels(self, snap: ViewerSnapshot, health_md: str) -> None:
        """Calibration and health panels from a snapshot."""
        self._set("health", self._health_md, "content", health_md)
        cal = snap.calibration
        if cal is not None:
            self._set("steps", self._steps_md, "content", calibration_markdown(cal))
            self._set("hold", self._hold_bar, "value", round(100.0 * cal.progress, 1))
            self._set("still", self._still_bar, "value", round(100.0 * cal.stillness, 1))
            self._set("still_md", self._still_md, "content", f"Stillness {100.0 * cal.stillness:.0f} %")
            names = tuple(n for n, _ in cal.steps)
            self._set("redo_options", self._redo_step, "options", names)
        else:
            self._set("steps", self._steps_md, "content", f"Streaming with the profile `{snap.profile_path or '(unsaved)'}`.")
            self._set("hold", self._hold_bar, "value", 0.0)
            self._set("still", self._still_bar, "value", 0.0)
        self._set("residuals", self._residual_md, "content", residual_markdown(snap.residuals, snap.summary))
        self._set("accept", self._accept, "disabled", snap.mode is not ViewerMode.REVIEW)
        self._set("redo", self._redo, "disabled", snap.mode not in (ViewerMode.REVIEW, ViewerMode.REFUSED, ViewerMode.CALIBRATING))
        self._set("recal", self._recalibrate, "disabled", snap.mode is ViewerMode.SOLVING)

    def update_hand(self, drawing: HandDrawing) -> None:
        """The hand mesh, joint frames, bones and robot for one frame."""
        color = HAND_COLOR if drawing.calibrated else GHOST_COLOR
        vertices = np.asarray(drawing.vertices, np.float32)
        with self.server.atomic():
            if self._hand is None or self._sent.get("hand_color") != color:
                if self._hand is not None:
                    self._hand.remove()
                self._hand = self.server.scene.add_mesh_simple("/hand/mesh", vertices, self._hand_faces, color=color,
                                                               opacity=None if drawing.calibrated else 0.6)  # fmt: skip
                self._sent["hand_color"] = color
            else:
                self._hand.vertices = vertices
            self._joints.wxyzs_batched = np.asarray(drawing.joint_wxyz, np.float32)
            self._joints.positions_batched = np.asarray(drawing.joint_pos, np.float32)
            self._bones.points = np.asarray(drawing.bones, np.float32)
            if drawing.robot_vertices is not None and self._robot_faces is not None:
                robot_v = np.asarray(drawing.robot_vertices, np.float32)
                if self._robot is None:
                    self._robot = self.server.scene.add_mesh_simple("/robot/mesh", robot_v, self._robot_faces, color=ROBOT_COLOR)
                else:
                    self._robot.vertices = robot_v
            elif self._robot is not None:
                self._robot.remove()
                self._robot = None
