"""A hand frame as Foxglove messages: ``foxglove.FrameTransforms`` and ``foxglove.SceneUpdate`` (JSON dicts).

One builder for the MCAP file and the live WebSocket server, so both carry the
same frames and entities. Frames: ``world`` → ``<hand>_wrist`` → every MANO joint
(``<hand>_index1`` ...) → ``<hand>_<finger>_tip``, translations from the
calibrated skeleton (m), rotations each joint's relative to its parent. The scene
holds the bones as one line list every frame and the posed mesh (an indexed
triangle list in ``world``) at most every ``mesh_period_ns``; frames between mesh
updates carry only the bones, so the last mesh stays shown.
"""

from __future__ import annotations

from typing import Any

import json

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.model_data import (
    FINGERS,
    JOINT_NAMES,
    JOINT_PARENTS,
    KP_INDEX_1,
    KP_LITTLE_1,
    KP_MIDDLE_1,
    KP_RING_1,
    KP_THUMB_1,
    KP_WRIST,
)
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.rotations import axis_angle_to_quat

from fsglove_exporters.foxglove import bones_entity, frame_transform, mesh_entity
from fsglove_exporters.models import HandModels
from fsglove_exporters.skeleton import TIP_PARENTS

WORLD_FRAME = "world"
KP_FINGER_BASES = (KP_THUMB_1, KP_INDEX_1, KP_MIDDLE_1, KP_RING_1, KP_LITTLE_1)

BONES = np.array([(KP_WRIST if i == 0 else base + i - 1, base + i) for base in KP_FINGER_BASES for i in range(4)])
"""``(20, 2)`` keypoint pairs of the bones: wrist → finger base, then along each finger to its tip."""

_IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])
_POINT_FORMAT = '{"x":%.5f,"y":%.5f,"z":%.5f},'


def joint_frame_id(hand: HandSide, joint: int) -> str:
    """TF frame of MANO joint ``joint`` of ``hand`` (``right_wrist``, ``right_index1`` ...)."""
    return f"{hand.value}_{JOINT_NAMES[joint]}"


class HandScene:
    """Builds the Foxglove messages of hand frames, caching each hand's model and mesh evaluator.

    Args:
        models: Hand models and calibrated skeletons per hand.
        mesh_period_ns: Least time between mesh updates of one hand, ns; 0 never sends the mesh.
    """

    def __init__(self, models: HandModels, mesh_period_ns: int) -> None:
        self.models = models
        self.mesh_period_ns = int(mesh_period_ns)
        self._fast: dict[HandSide, FastHand] = {}
        self._last_mesh_ns: dict[HandSide, int] = {}
        self._indices_json: dict[HandSide, str] = {}

    def transforms(self, frame: HandFrame) -> dict[str, Any]:
        """``foxglove.FrameTransforms`` of the wrist (in ``world``), every joint and each fingertip."""
        hand, t = frame.hand, frame.frame_time_ns
        skel = self.models.skeleton(frame)
        local_q = axis_angle_to_quat(np.asarray(frame.pose, dtype=float))
        transforms = [frame_transform(t, WORLD_FRAME, joint_frame_id(hand, 0), frame.world_p_wrist, frame.world_q_wrist)]
        for j in range(1, 16):
            transforms.append(frame_transform(t, joint_frame_id(hand, int(JOINT_PARENTS[j])), joint_frame_id(hand, j),
                                              skel.parent_p_joint[j], local_q[j]))  # fmt: skip
        for f, finger in enumerate(FINGERS):
            transforms.append(frame_transform(t, joint_frame_id(hand, int(TIP_PARENTS[f])), f"{hand.value}_{finger}_tip",
                                              skel.distal_p_tip[f], _IDENTITY_Q))  # fmt: skip
        return {"transforms": transforms}

    def mesh_due(self, frame: HandFrame) -> bool:
        """True when this frame of its hand should carry the mesh (and marks it sent).

        Mesh times keep to a grid of ``mesh_period_ns`` from the first one, so frame jitter
        does not lower the mesh rate; after a gap of two periods the grid restarts.
        """
        last = self._last_mesh_ns.get(frame.hand)
        t = frame.frame_time_ns
        if not self.mesh_period_ns or (last is not None and t - last < self.mesh_period_ns):
            return False
        self._last_mesh_ns[frame.hand] = t if last is None or t - last >= 2 * self.mesh_period_ns else last + self.mesh_period_ns
        return True

    def _vertices(self, frame: HandFrame) -> np.ndarray:
        if frame.vertices is not None:
            return frame.vertices
        skel = self.models.skeleton(frame)
        fast = self._fast.get(frame.hand)
        if fast is None:
            fast = self._fast[frame.hand] = FastHand(self.models.model(frame.hand), skel.betas)
        return fast.forward(frame.pose, transl=np.asarray(frame.world_p_wrist) - skel.rest_joints[0])[0]

    def scene_json(self, frame: HandFrame, with_mesh: bool) -> bytes:
        """``scene(frame, with_mesh)`` as compact JSON bytes, the mesh spliced in as text.

        The same message; the mesh's 778 points are formatted in one pass and its (constant)
        indices encoded once per hand, which makes a mesh message several times cheaper than
        encoding the dict (the live path sends one every 100 ms).
        """
        message = self.scene(frame, False)
        if with_mesh:
            model = self.models.model(frame.hand)
            entity = mesh_entity(frame.frame_time_ns, WORLD_FRAME, f"{frame.hand.value}_mesh", np.zeros((0, 3)), np.zeros((0, 3)))
            message["entities"].append(entity)
        text = json.dumps(message, separators=(",", ":"), allow_nan=False)
        if not with_mesh:
            return text.encode()
        indices = self._indices_json.get(frame.hand)
        if indices is None:
            indices = self._indices_json[frame.hand] = json.dumps(np.asarray(model.faces, dtype=np.int64).reshape(-1).tolist(), separators=(",", ":"))
        vertices = np.round(np.asarray(self._vertices(frame), dtype=float), 5)
        if not np.isfinite(vertices).all():
            raise ValueError(f"hand frame seq {frame.seq}: mesh vertices are not finite")
        points = (_POINT_FORMAT * len(vertices))[:-1] % tuple(vertices.reshape(-1).tolist())
        head, sep, tail = text.rpartition('"points":[],')
        tail = tail.replace('"indices":[]', '"indices":' + indices, 1)
        return (head + '"points":[' + points + "]," + tail).encode()

    def scene(self, frame: HandFrame, with_mesh: bool) -> dict[str, Any]:
        """``foxglove.SceneUpdate``: the bones, and the posed mesh when ``with_mesh``."""
        hand, t = frame.hand, frame.frame_time_ns
        entities = [bones_entity(t, WORLD_FRAME, f"{hand.value}_bones", np.asarray(frame.keypoints, dtype=float)[BONES])]
        if with_mesh:
            entities.append(mesh_entity(t, WORLD_FRAME, f"{hand.value}_mesh", self._vertices(frame), self.models.model(hand).faces))
        return {"deletions": [], "entities": entities}
