"""Foxglove live: the hand served over the Foxglove WebSocket protocol by Foxglove's own SDK (``foxglove-sdk``).

A live sink of the stream pipeline (``write(LiveFrame)``/``close()``): each frame
goes out on the SDK's WebSocket server (``foxglove.websocket.v1``), JSON encoded
with Foxglove's schema names, so the Foxglove app shows it in its 3D and plot
panels without a layout of ours. Topics (``<hand>`` is ``right`` or ``left``):

===========================  ============================  ==========================================
topic                        schema                        content, rate
===========================  ============================  ==========================================
``/hand/<hand>/tf``          ``foxglove.FrameTransforms``  world → wrist → joints → tips, every frame
``/hand/<hand>/scene``       ``foxglove.SceneUpdate``      bones every frame; mesh at ``mesh_rate_hz`` (10)
``/glove/<hand>/health``     ``fsglove.ImuHealth``         per IMU: fresh, age, status; joint validity
``/robot/<hand>/joints``     ``fsglove.JointState``        retargeted joint names and positions (rad)
===========================  ============================  ==========================================

The messages are the ones the MCAP exporter writes (``HandScene``), so a live
session and a recording look the same. Message timestamps are the frames' host
times (ns, the SDK's monotonic clock); the WebSocket log time is the same.
Channels are advertised when the first frame of a hand arrives, or at start for
the hands named by option ``hands`` (what ``fsglove stream`` does: a client that
connects while a channel is being added can otherwise be refused its subscription
by the SDK's server, 0.30). The server runs
in the SDK's own threads; a client that cannot keep up loses messages there (the
SDK's bounded per-client queue), never the pipeline.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import GloveFrame, HandSide, ImuStatus
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.plugin_api import Exporter

from fsglove_exporters.address import DEFAULT_HOST, parse_address
from fsglove_exporters.codec import time_of
from fsglove_exporters.foxglove import FRAME_TRANSFORMS_SCHEMA, SCENE_UPDATE_SCHEMA
from fsglove_exporters.hand_scene import HandScene
from fsglove_exporters.models import HandModels

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "FoxgloveLiveSink", "imu_health", "joint_state", "parse_address"]

DEFAULT_PORT = 8765
"""Foxglove's default WebSocket port."""

IMU_HEALTH_SCHEMA: dict[str, Any] = {
    "title": "fsglove.ImuHealth",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "hand": {"enum": ["right", "left"]},
        "seq": {"type": "integer"},
        "imus": {
            "type": "array", "minItems": 16, "maxItems": 16,
            "items": {"type": "object", "properties": {
                "imu": {"type": "integer"}, "fresh": {"type": "boolean"}, "age_ms": {"type": "number"},
                "stale": {"type": "boolean"}, "missing": {"type": "boolean"},
            }},
        },
        "joint_valid": {"type": "array", "items": {"type": "boolean"}, "minItems": 16, "maxItems": 16},
        "tracked": {"type": "boolean"},
    },
}  # fmt: skip

JOINT_STATE_SCHEMA: dict[str, Any] = {
    "title": "fsglove.JointState",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "name": {"type": "array", "items": {"type": "string"}},
        "position": {"type": "array", "items": {"type": "number"}},
    },
}


def imu_health(glove: GloveFrame, hand: HandFrame | None) -> dict[str, Any]:
    """The ``fsglove.ImuHealth`` message of one glove frame (and its hand frame's joint validity)."""
    imus = []
    for k, sample in enumerate(glove.samples):
        status = ImuStatus.MISSING if sample is None else ImuStatus(sample.status)
        imus.append({
            "imu": k, "fresh": bool(glove.fresh[k]), "age_ms": float(glove.age_ns[k]) / 1e6,
            "stale": bool(status & ImuStatus.STALE), "missing": bool(status & ImuStatus.MISSING),
        })  # fmt: skip
    message = {"timestamp": time_of(glove.frame_time_ns), "hand": HandSide.parse(glove.hand).value, "seq": int(glove.seq), "imus": imus}
    if hand is not None:
        message["joint_valid"] = [bool(v) for v in hand.joint_valid]
        message["tracked"] = bool(hand.tracked)
    return message


def joint_state(time_ns: int, robot: Any) -> dict[str, Any]:
    """``fsglove.JointState`` of a retargeting result (``joint_names``, ``positions``)."""
    return {"timestamp": time_of(time_ns), "name": list(robot.joint_names),
            "position": [float(v) for v in np.asarray(robot.positions, dtype=float)]}  # fmt: skip


class FoxgloveLiveSink(Exporter):
    """Serves live frames to Foxglove over WebSocket (a pipeline sink; ``path`` is ``HOST:PORT``).

    Options:
        mesh_rate_hz: Most mesh updates per second and hand (default 10; 0: bones only).
        hands: Hands (``"right"``, ``"left"``) whose channels exist from the start.
        robot: With ``hands``: their robot joint channels exist from the start too.
        name: Server name shown in Foxglove (default ``fsglove``).
        model, mano_dir: Hand model choice (see ``HandModels``).

    Attributes:
        host, port: Where it listens (``port`` is the bound one when 0 was asked for).
        sent: Topic → messages logged.
    """

    name = "foxglove_ws"
    description = "Foxglove live: FrameTransforms, SceneUpdate mesh, IMU health and robot joints over the Foxglove WebSocket protocol"
    file_suffix = ""
    live = True

    def __init__(self, path: str, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(str(path), options)
        import foxglove

        self._foxglove = foxglove
        host, port = parse_address(self.path, DEFAULT_PORT)
        rate = float(self.options.get("mesh_rate_hz", 10))
        if rate < 0:
            raise ValueError(f"foxglove live: mesh_rate_hz must be >= 0, got {rate}")
        self._scene = HandScene(HandModels(self.options), 0 if rate == 0 else round(1e9 / rate))
        self._context = foxglove.Context()
        self._channels: dict[str, Any] = {}
        for hand in self.options.get("hands") or ():
            side = HandSide.parse(hand).value
            topics = [(f"/hand/{side}/tf", FRAME_TRANSFORMS_SCHEMA), (f"/hand/{side}/scene", SCENE_UPDATE_SCHEMA),
                      (f"/glove/{side}/health", IMU_HEALTH_SCHEMA)]  # fmt: skip
            if self.options.get("robot"):
                topics.append((f"/robot/{side}/joints", JOINT_STATE_SCHEMA))
            for topic, schema in topics:
                self._channel(topic, schema)
        try:
            self._server = foxglove.start_server(name=str(self.options.get("name", "fsglove")), host=host, port=port,
                                                 context=self._context)  # fmt: skip
        except Exception as exc:  # the SDK raises its own error type for bind failures
            raise OSError(f"foxglove live: cannot serve on {host}:{port}: {exc}") from None
        self.host, self.port = host, self._server.port
        self.sent: dict[str, int] = {}
        self._closed = False

    @property
    def url(self) -> str:
        """``ws://host:port`` to open in Foxglove (Open connection → Foxglove WebSocket)."""
        return f"ws://{self.host}:{self.port}"

    def _channel(self, topic: str, schema: dict[str, Any]) -> Any:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = self._foxglove.Channel(topic, schema=schema, context=self._context)
        return channel

    def _log(self, topic: str, schema: dict[str, Any], time_ns: int, message: dict[str, Any] | bytes) -> None:
        channel = self._channel(topic, schema)
        data = message if isinstance(message, bytes) else json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        channel.log(data, log_time=max(int(time_ns), 0))
        self.sent[topic] = self.sent.get(topic, 0) + 1

    def write(self, item: Any) -> None:
        """Send one ``LiveFrame`` (its glove, hand and robot parts) or a bare ``HandFrame``."""
        if self._closed:
            raise ValueError(f"foxglove live {self.path}: closed")
        hand = item if isinstance(item, HandFrame) else getattr(item, "hand", None)
        glove = getattr(item, "glove", None)
        robot = getattr(item, "robot", None)
        if hand is None and glove is None:
            raise TypeError(f"FoxgloveLiveSink.write: expected a LiveFrame or HandFrame, got {type(item).__name__}")
        side = (hand.hand if hand is not None else HandSide.parse(glove.hand)).value
        t = hand.frame_time_ns if hand is not None else glove.frame_time_ns
        if hand is not None:
            self._log(f"/hand/{side}/tf", FRAME_TRANSFORMS_SCHEMA, t, self._scene.transforms(hand))
            self._log(f"/hand/{side}/scene", SCENE_UPDATE_SCHEMA, t, self._scene.scene_json(hand, self._scene.mesh_due(hand)))
        if glove is not None:
            self._log(f"/glove/{side}/health", IMU_HEALTH_SCHEMA, t, imu_health(glove, hand))
        if robot is not None:
            self._log(f"/robot/{side}/joints", JOINT_STATE_SCHEMA, t, joint_state(t, robot))

    def close(self) -> None:
        """Stop the server. Idempotent.

        Messages the SDK still queues for a client are dropped (its server has no flush): a
        client that must see the last frames reads them before the stream ends.
        """
        if self._closed:
            return
        self._closed = True
        self._server.stop()
