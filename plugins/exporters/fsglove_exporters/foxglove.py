"""Foxglove messages (JSON encoding): ``foxglove.FrameTransforms`` and ``foxglove.SceneUpdate``.

Field names follow Foxglove's schemas exactly; quaternions are x,y,z,w at this
boundary (the SDK's arrays are w,x,y,z). The schemas below describe the fields
this exporter writes, in Foxglove's names, so Foxglove recognises the topics by
schema name.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fsglove_exporters.codec import time_of

FRAME_TRANSFORMS_SCHEMA_NAME = "foxglove.FrameTransforms"
SCENE_UPDATE_SCHEMA_NAME = "foxglove.SceneUpdate"

LINE_LIST = 2
"""``foxglove.LineType.LINE_LIST``: segments 0-1, 2-3, ..."""

_NUM = {"type": "number"}
_TIME = {
    "type": "object", "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
}  # fmt: skip
_DURATION = {
    "type": "object", "title": "duration",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
}  # fmt: skip
_VEC3 = {"type": "object", "title": "foxglove.Vector3", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_POINT3 = {"type": "object", "title": "foxglove.Point3", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "title": "foxglove.Quaternion", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_COLOR = {"type": "object", "title": "foxglove.Color", "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}
_POSE = {"type": "object", "title": "foxglove.Pose", "properties": {"position": _VEC3, "orientation": _QUAT}}
_INDICES = {"type": "array", "items": {"type": "integer", "minimum": 0}}

FRAME_TRANSFORMS_SCHEMA: dict[str, Any] = {
    "title": FRAME_TRANSFORMS_SCHEMA_NAME,
    "description": "An array of FrameTransform messages",
    "type": "object",
    "properties": {
        "transforms": {
            "type": "array",
            "items": {
                "title": "foxglove.FrameTransform",
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "parent_frame_id": {"type": "string"},
                    "child_frame_id": {"type": "string"},
                    "translation": _VEC3,
                    "rotation": _QUAT,
                },
            },
        }
    },
}

SCENE_UPDATE_SCHEMA: dict[str, Any] = {
    "title": SCENE_UPDATE_SCHEMA_NAME,
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {
        "deletions": {
            "type": "array",
            "items": {
                "title": "foxglove.SceneEntityDeletion",
                "type": "object",
                "properties": {"timestamp": _TIME, "type": {"type": "integer", "enum": [0, 1]}, "id": {"type": "string"}},
            },
        },
        "entities": {
            "type": "array",
            "items": {
                "title": "foxglove.SceneEntity",
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _DURATION,
                    "frame_locked": {"type": "boolean"},
                    "metadata": {
                        "type": "array",
                        "items": {"type": "object", "title": "foxglove.KeyValuePair",
                                  "properties": {"key": {"type": "string"}, "value": {"type": "string"}}},
                    },  # fmt: skip
                    "lines": {
                        "type": "array",
                        "items": {
                            "title": "foxglove.LinePrimitive",
                            "type": "object",
                            "properties": {
                                "type": {"type": "integer", "enum": [0, 1, 2]},
                                "pose": _POSE,
                                "thickness": _NUM,
                                "scale_invariant": {"type": "boolean"},
                                "points": {"type": "array", "items": _POINT3},
                                "color": _COLOR,
                                "colors": {"type": "array", "items": _COLOR},
                                "indices": _INDICES,
                            },
                        },
                    },
                    "triangles": {
                        "type": "array",
                        "items": {
                            "title": "foxglove.TriangleListPrimitive",
                            "type": "object",
                            "properties": {
                                "pose": _POSE,
                                "points": {"type": "array", "items": _POINT3},
                                "color": _COLOR,
                                "colors": {"type": "array", "items": _COLOR},
                                "indices": _INDICES,
                            },
                        },
                    },
                },
            },
        },
    },
}

_IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def quat_xyzw(q_wxyz: np.ndarray) -> dict[str, float]:
    """Foxglove ``Quaternion`` from a ``(4,)`` w,x,y,z quaternion."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def vector3(p: np.ndarray) -> dict[str, float]:
    """Foxglove ``Vector3``/``Point3`` from ``(3,)``."""
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def frame_transform(time_ns: int, parent: str, child: str, parent_p_child: np.ndarray, parent_q_child: np.ndarray) -> dict[str, Any]:
    """One ``FrameTransform``: ``child``'s pose in ``parent`` (m, w,x,y,z in)."""
    return {
        "timestamp": time_of(time_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": vector3(parent_p_child),
        "rotation": quat_xyzw(parent_q_child),
    }


def _points(p: np.ndarray, decimals: int) -> list[dict[str, float]]:
    return [{"x": x, "y": y, "z": z} for x, y, z in np.round(np.asarray(p, dtype=float), decimals).tolist()]


def _entity(time_ns: int, frame_id: str, entity_id: str) -> dict[str, Any]:
    return {
        "timestamp": time_of(time_ns), "frame_id": frame_id, "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False, "metadata": [], "lines": [], "triangles": [],
    }  # fmt: skip


def bones_entity(time_ns: int, frame_id: str, entity_id: str, segments: np.ndarray, decimals: int = 5) -> dict[str, Any]:
    """A ``SceneEntity`` drawing ``segments`` ``(B, 2, 3)`` (m, in ``frame_id``) as one ``LINE_LIST``.

    Coordinates are rounded to ``decimals`` decimals of a metre (display data).
    """
    entity = _entity(time_ns, frame_id, entity_id)
    entity["lines"].append({
        "type": LINE_LIST, "pose": _IDENTITY_POSE, "thickness": 0.003, "scale_invariant": False,
        "points": _points(np.asarray(segments).reshape(-1, 3), decimals),
        "color": {"r": 0.1, "g": 0.4, "b": 0.9, "a": 1.0}, "colors": [], "indices": [],
    })  # fmt: skip
    return entity


def mesh_entity(
    time_ns: int, frame_id: str, entity_id: str, vertices: np.ndarray, faces: np.ndarray,
    color: tuple[float, float, float, float] = (0.9, 0.75, 0.65, 1.0), decimals: int = 5,
) -> dict[str, Any]:  # fmt: skip
    """A ``SceneEntity`` with the mesh ``vertices`` ``(V, 3)`` m, ``faces`` ``(F, 3)`` as an indexed triangle list."""
    r, g, b, a = color
    entity = _entity(time_ns, frame_id, entity_id)
    entity["triangles"].append({
        "pose": _IDENTITY_POSE, "points": _points(vertices, decimals), "color": {"r": r, "g": g, "b": b, "a": a},
        "colors": [], "indices": np.asarray(faces, dtype=np.int64).reshape(-1).tolist(),
    })  # fmt: skip
    return entity
