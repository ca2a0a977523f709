"""The retargeted robot hand placed beside the human hand for drawing.

The robot's palm frame is turned onto the human hand's rest palm frame and then
carried by the human wrist orientation, so the robot faces the way the user's
hand does; it sits ``offset_m`` (model world) from the wrist.
"""

from __future__ import annotations

import numpy as np

from fsglove_sdk.hand.model_data import HandModelData
from fsglove_sdk.rotations import quat_to_matrix
from fsglove_sdk.viewer.robot_geometry import GeomMesh, palm_frame, posed_vertices, robot_geom_mesh

FINGER_BASE_TIP_KEYPOINTS = {"index": (5, 8), "middle": (9, 12), "ring": (13, 16), "little": (17, 20), "thumb": (1, 4)}
"""OpenPose keypoints at each finger's base and tip."""


class RobotView:
    """Retargets hand frames and poses the robot's mesh in the model world.

    Args:
        retargeter: A ``MinkRetargeter`` (anything with ``step(hand_frame)``, ``hand`` a
            ``RobotHand`` and ``config.fingers``).
        model: The human hand model the frames come from.
        offset_m: ``(3,)`` robot palm position relative to the human wrist, model world, m.
    """

    def __init__(self, retargeter, model: HandModelData, offset_m: np.ndarray = (0.0, 0.0, 0.25)) -> None:
        import mujoco
        from fsglove_retarget.robot import chain_points

        self.retargeter = retargeter
        self.model = model
        self.offset_m = np.asarray(offset_m, float)
        robot = retargeter.hand
        self._mj_model = robot.model
        self._data = mujoco.MjData(robot.model)
        self._mujoco = mujoco
        self.mesh: GeomMesh = robot_geom_mesh(robot.model)
        self._fingers = [f.human for f in retargeter.config.fingers if f.human != "thumb"]
        chains = [chain_points(robot, f.name, robot.neutral) for f in retargeter.config.fingers if f.human != "thumb"]
        self._robot_frame = palm_frame(np.stack([c[0] for c in chains]), np.stack([c[-1] for c in chains]))
        self._robot_centre = np.mean([c[0] for c in chains], axis=0)
        self._human_frame: dict[bytes, np.ndarray] = {}
        self.last_result = None

    @property
    def faces(self) -> np.ndarray:
        """``(F, 3)`` triangles of the robot mesh."""
        return self.mesh.faces

    def _human_palm(self, betas: np.ndarray) -> np.ndarray:
        key = np.asarray(betas, float).tobytes()
        if key not in self._human_frame:
            from fsglove_sdk.hand.fast import FastHand

            _, _, kp = FastHand(self.model, betas).forward(np.zeros((16, 3)), with_vertices=False)
            bases = [FINGER_BASE_TIP_KEYPOINTS[f][0] for f in self._fingers]
            tips = [FINGER_BASE_TIP_KEYPOINTS[f][1] for f in self._fingers]
            self._human_frame = {key: palm_frame(kp[bases], kp[tips])}
        return self._human_frame[key]

    def model_R_robot(self, world_q_wrist: np.ndarray, betas: np.ndarray) -> np.ndarray:
        """``(3, 3)`` rotation from the robot's world into the model world for this wrist orientation."""
        return quat_to_matrix(np.asarray(world_q_wrist, float)) @ self._human_palm(betas) @ self._robot_frame.T

    def update(self, hand_frame) -> np.ndarray:
        """Retarget ``hand_frame``; ``(N, 3)`` robot mesh vertices in the model world, m."""
        result = self.retargeter.step(hand_frame)
        self.last_result = result
        robot = self.retargeter.hand
        self._data.qpos[:] = robot.qpos_from_named(result.positions)
        self._mujoco.mj_kinematics(self._mj_model, self._data)
        robot_v = posed_vertices(self.mesh, self._data.geom_xpos, self._data.geom_xmat)
        R = self.model_R_robot(hand_frame.world_q_wrist, hand_frame.betas)
        return (robot_v - self._robot_centre) @ R.T + np.asarray(hand_frame.world_p_wrist, float) + self.offset_m
