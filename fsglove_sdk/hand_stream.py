"""The calibrated hand stream: glove frames + a profile → MANO hand frames.

Per frame: IMU readings → link rotations through the calibration
(``model_R_link = A_i · imuworld_R_imu · C_iᵀ``) → the 48-DoF pose (each joint
relative to its parent) → keypoints (and the mesh on request) of the user's
shape. A dorsal tracker pose, when given, supplies the wrist position.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable, Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from fsglove_sdk.calibration.imu_to_pose import ImuToPose, pose_from_link_quats
from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuStatus, RigidBodyPose
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.model_data import JOINT_PARENTS, HandModelData
from fsglove_sdk.rotations import axis_angle_to_quat, matrix_to_quat, quat_conjugate, quat_multiply, quat_to_matrix


@dataclass(slots=True)
class HandFrame:
    """One calibrated hand pose.

    Attributes:
        hand: Hand side.
        glove_id: Glove the frame came from.
        seq: Glove frame sequence number.
        frame_time_ns: Host time the frame stands for, ns.
        device_time_ns: Device timestamp of the dorsal IMU's sample, ns (0 if unknown).
        clock_offset_ns: Estimated device→host clock offset, ns.
        pose: ``(16, 3)`` axis-angle, MANO order, each joint relative to its parent;
            joint 0 is the wrist's orientation in the model world.
        betas: ``(S,)`` shape of the user.
        world_q_wrist: ``(4,)`` wrist orientation in the model world, w,x,y,z.
        world_p_wrist: ``(3,)`` wrist joint position in the model world, m (from the tracker;
            the model's rest wrist position without one).
        keypoints: ``(21, 3)`` OpenPose-order keypoints in the model world, m.
        joint_valid: ``(16,)`` False where a joint's rotation rests on a stale or missing IMU.
        tracked: True when the wrist position came from a tracker.
        vertices: ``(V, 3)`` posed mesh in the model world, m, when requested.
    """

    hand: HandSide
    glove_id: str
    seq: int
    frame_time_ns: int
    device_time_ns: int
    clock_offset_ns: int
    pose: np.ndarray
    betas: np.ndarray
    world_q_wrist: np.ndarray
    world_p_wrist: np.ndarray
    keypoints: np.ndarray
    joint_valid: np.ndarray
    tracked: bool = False
    vertices: np.ndarray | None = None


def joint_validity(imu_ok: np.ndarray) -> np.ndarray:
    """``(16,)`` joint validity from ``(16,)`` IMU usability: a joint needs its own and its parent's IMU."""
    parent_ok = np.where(JOINT_PARENTS >= 0, imu_ok[np.maximum(JOINT_PARENTS, 0)], True)
    return imu_ok & parent_ok


class WrongHandError(ValueError):
    """A glove frame of the other hand than the tracker's profile: calibrating it would give a mirrored pose."""


_MISSING = int(ImuStatus.MISSING)


class HandTracker:
    """Turns glove frames of one hand into ``HandFrame``s with a calibration profile.

    A frame of the other hand raises ``WrongHandError`` (a left profile cannot
    calibrate a right glove).

    Joints resting on a stale IMU keep that IMU's last reading and are flagged;
    joints whose IMU is missing hold their last valid rotation (identity if none)
    and are flagged — never invented.

    With a ``refiner`` (e.g. ``fsglove_sdk.calibration.online.OnlineRefiner``),
    every frame's IMU orientations in the model world feed
    ``refiner.observe(time_ns, model_R_imu (16, 3, 3), usable (16,))``, and the
    installations ``C_i`` it returns replace the profile's for that frame.
    """

    def __init__(
        self, profile: CalibrationProfile, model: HandModelData, with_vertices: bool = False, refiner: object | None = None
    ) -> None:
        if model.hand is not profile.hand:
            raise ValueError(f"profile is for the {profile.hand.value} hand but the model is {model.hand.value}")
        self.profile = profile
        self.model = model
        self.with_vertices = with_vertices
        self.refiner = refiner
        self._hand = FastHand(model, profile.betas)
        self._model_q_imuworld = matrix_to_quat(profile.model_R_imuworld)
        self._refined_link_R_imu: np.ndarray | None = None  # the installations ``_refined_imu_q_link`` inverts
        self._refined_imu_q_link: np.ndarray | None = None
        self._to_pose = ImuToPose(profile.model_R_imuworld, profile.link_R_imu)
        self._last_pose = np.zeros((NUM_IMUS, 3))
        self._rest_wrist = self._hand.joints_rest[0].copy()

    def wrist_position(self, tracker_pose: RigidBodyPose) -> np.ndarray:
        """Wrist joint position in the model world from a dorsal tracker pose, m."""
        p = self.profile
        trackerworld_p_wrist = tracker_pose.world_p_body + quat_to_matrix(tracker_pose.world_q_body) @ p.tracker_T_wrist[:3, 3]
        return p.model_R_trackerworld @ trackerworld_p_wrist

    def process(self, frame: GloveFrame, tracker_pose: RigidBodyPose | None = None) -> HandFrame:
        """Calibrate one glove frame; ``tracker_pose`` (aligned to the frame time) places the wrist."""
        if frame.hand is not self.profile.hand and HandSide.parse(frame.hand) is not self.profile.hand:
            raise WrongHandError(f"glove {frame.glove_id!r} streams the {HandSide.parse(frame.hand).value} hand but the "
                                 f"calibration profile is for the {self.profile.hand.value} hand; use that hand's profile")  # fmt: skip
        quats = np.empty((NUM_IMUS, 4))
        usable = np.zeros(NUM_IMUS, dtype=bool)
        for k, sample in enumerate(frame.samples):
            if sample is not None and not int(sample.status) & _MISSING:
                quats[k] = sample.quat
                usable[k] = True
            else:
                quats[k] = (1.0, 0.0, 0.0, 0.0)
        if self.refiner is None:
            pose = self._to_pose.pose(quats)
        else:
            model_q_imu = quat_multiply(self._model_q_imuworld, quats)
            link_R_imu = self.refiner.observe(frame.frame_time_ns, quat_to_matrix(model_q_imu), usable & frame.fresh)
            pose = pose_from_link_quats(quat_multiply(model_q_imu, self._imu_q_link(link_R_imu)))
        computed = joint_validity(usable)
        pose[~computed] = self._last_pose[~computed]
        self._last_pose[computed] = pose[computed]

        tracked = tracker_pose is not None and tracker_pose.valid
        world_p_wrist = self.wrist_position(tracker_pose) if tracked else self._rest_wrist
        vertices, _, keypoints = self._hand.forward(pose, transl=world_p_wrist - self._rest_wrist, with_vertices=self.with_vertices)
        dorsal = frame.samples[0]
        return HandFrame(
            hand=self.profile.hand,
            glove_id=frame.glove_id,
            seq=frame.seq,
            frame_time_ns=frame.frame_time_ns,
            device_time_ns=dorsal.device_time_ns if dorsal is not None else 0,
            clock_offset_ns=frame.clock_offset_ns,
            pose=pose,
            betas=self.profile.betas,
            world_q_wrist=axis_angle_to_quat(pose[0]),
            world_p_wrist=np.asarray(world_p_wrist, dtype=float),
            keypoints=keypoints,
            joint_valid=computed & joint_validity(frame.fresh & usable),
            tracked=tracked,
            vertices=vertices,
        )

    def _imu_q_link(self, link_R_imu: np.ndarray) -> np.ndarray:
        """``(16, 4)`` inverse installations as quaternions; converted again only when the refiner changed them."""
        if self._refined_link_R_imu is None or not np.array_equal(link_R_imu, self._refined_link_R_imu):
            self._refined_link_R_imu = np.array(link_R_imu, dtype=float)
            self._refined_imu_q_link = quat_conjugate(matrix_to_quat(self._refined_link_R_imu))
        return self._refined_imu_q_link

    def stream(self, frames: Iterable[GloveFrame]) -> Iterator[HandFrame]:
        """Iterator API: one ``HandFrame`` per glove frame."""
        for frame in frames:
            yield self.process(frame)

    def run(self, frames: Iterable[GloveFrame], on_frame: Callable[[HandFrame], object]) -> int:
        """Callback API: call ``on_frame`` for each hand frame; returns the count."""
        n = 0
        for hand_frame in self.stream(frames):
            on_frame(hand_frame)
            n += 1
        return n

    async def astream(self, frames: Iterable[GloveFrame]) -> AsyncIterator[HandFrame]:
        """asyncio API: reads the (blocking) glove iterator in a worker thread."""
        iterator = iter(frames)
        sentinel = object()
        while True:
            frame = await asyncio.to_thread(next, iterator, sentinel)
            if frame is sentinel:
                return
            yield self.process(frame)
