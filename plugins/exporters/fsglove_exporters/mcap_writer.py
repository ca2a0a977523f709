"""MCAP exporter: hand frames for Foxglove, raw glove frames, tracker poses, profiles as metadata.

Topics (``<hand>`` is ``right`` or ``left``):

===========================  ============================  ==========================================
topic                        schema                        content
===========================  ============================  ==========================================
``/hand/<hand>/pose``        ``fsglove.HandPose``          48-DoF pose, β, wrist pose, keypoints, status
``/hand/<hand>/tf``          ``foxglove.FrameTransforms``  world → wrist → every joint → fingertips
``/hand/<hand>/scene``       ``foxglove.SceneUpdate``      bones as lines, posed mesh as triangles
``/glove/<hand>/imu``        ``fsglove.GloveFrame``        every field of every IMU sample (lossless)
``/tracker/<body>``          ``fsglove.RigidBodyPose``     dorsal tracker samples
===========================  ============================  ==========================================

Messages are JSON, log times are the frames' host times in ns, chunks are zstd.
Callers add channels of their own with ``add_channel`` (a topic and a JSON Schema)
and ``write_message`` (``fsglove teleop --record`` writes the robot's commanded and
measured joints that way, beside the glove data).
A chunk is closed when it reaches ``chunk_size`` bytes or ``chunk_seconds`` of
wall time, and written straight to the file descriptor, so a killed writer loses
at most the open chunk.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from typing import Any

from fsglove_sdk import __version__ as sdk_version
from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.datamodel import GloveFrame, HandSide, RigidBodyPose
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.plugin_api import Exporter

from fsglove_exporters import __version__
from fsglove_exporters.codec import (
    GLOVE_FRAME_SCHEMA,
    HAND_POSE_SCHEMA,
    RIGID_BODY_SCHEMA,
    dumps,
    encode_glove_frame,
    encode_hand_frame,
    encode_rigid_body,
)
from fsglove_exporters.foxglove import FRAME_TRANSFORMS_SCHEMA, SCENE_UPDATE_SCHEMA
from fsglove_exporters.hand_scene import BONES, WORLD_FRAME, HandScene, joint_frame_id
from fsglove_exporters.models import HandModels

PROFILE_METADATA_PREFIX = "fsglove.profile."
"""Metadata record ``fsglove.profile.<hand>`` holds ``{"profile": <profile JSON>}``."""
RECORDING_METADATA = "fsglove.recording"
__all__ = ["BONES", "WORLD_FRAME", "McapExporter", "joint_frame_id", "topic_for"]


def topic_for(kind: str, name: str) -> str:
    """Topic of a ``kind`` (``pose``, ``tf``, ``scene``, ``imu``, ``tracker``) for a hand or body ``name``."""
    if kind == "imu":
        return f"/glove/{name}/imu"
    if kind == "tracker":
        return f"/tracker/{name}"
    return f"/hand/{name}/{kind}"


class _DirectFile:
    """Unbuffered file for the MCAP writer: each write reaches the OS at once (survives SIGKILL)."""

    def __init__(self, path: str) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class McapExporter(Exporter):
    """Streams hand frames, glove frames and tracker poses into one MCAP file.

    ``write`` takes a ``HandFrame``, a ``GloveFrame`` or a ``RigidBodyPose``.

    Options:
        profiles: ``CalibrationProfile`` or a list of them, stored as metadata.
        metadata: ``{str: str}`` written into the ``fsglove.recording`` record.
        chunk_size: Bytes of uncompressed messages per chunk (default 1 MiB).
        chunk_seconds: Longest a chunk stays open, wall seconds (default 1.0).
        mesh_rate_hz: Posed mesh messages per second of stream time (default 10; 0: bones only).
        model, mano_dir: Hand model choice (see ``HandModels``).
    """

    name = "mcap"
    description = "MCAP for Foxglove: pose, TF, scene, raw IMU, tracker channels; profiles as metadata"
    file_suffix = ".mcap"

    def __init__(self, path: str, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(str(path), options)
        from mcap.writer import CompressionType, Writer

        opts = self.options
        self.chunk_seconds = float(opts.get("chunk_seconds", 1.0))
        self.mesh_period_ns = 0 if not opts.get("mesh_rate_hz", 10) else round(1e9 / float(opts.get("mesh_rate_hz", 10)))
        self._models = HandModels(opts)
        self._file = _DirectFile(self.path)
        self._writer = Writer(self._file, chunk_size=int(opts.get("chunk_size", 1 << 20)), compression=CompressionType.ZSTD)
        self._writer.start(profile="fsglove", library=f"fsglove-exporters {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._channel_schema: dict[str, str] = {}
        self._schema_bodies: dict[str, dict[str, Any]] = {}
        self._custom: set[str] = set()
        self._sequence: dict[str, int] = {}
        self._scene = HandScene(self._models, self.mesh_period_ns)
        self._chunk_opened = time.monotonic()
        self._closed = False
        self.counts: dict[str, int] = {}
        """Messages written per topic."""
        meta = {"software": f"fsglove-sdk {sdk_version}", "exporter": f"fsglove-exporters {__version__}", "format_version": "1"}
        meta.update({str(k): str(v) for k, v in dict(opts.get("metadata") or {}).items()})
        self._writer.add_metadata(RECORDING_METADATA, meta)
        profiles = opts.get("profiles") or []
        for profile in [profiles] if isinstance(profiles, CalibrationProfile) else profiles:
            self.add_profile(profile)

    def add_profile(self, profile: CalibrationProfile) -> None:
        """Store a calibration profile as ``fsglove.profile.<hand>`` metadata."""
        self._writer.add_metadata(PROFILE_METADATA_PREFIX + profile.hand.value, {"profile": json.dumps(profile.to_dict())})

    def _channel(self, topic: str, schema: Mapping[str, Any]) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name = schema["title"]
            if name not in self._schemas:
                self._schemas[name] = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
                self._schema_bodies[name] = dict(schema)
            cid = self._channels[topic] = self._writer.register_channel(topic, "json", self._schemas[name])
            self._channel_schema[topic] = name
        return cid

    def add_channel(self, topic: str, schema: Mapping[str, Any]) -> None:
        """Declare a JSON channel of the caller's own, for ``write_message``.

        Args:
            topic: MCAP topic, e.g. ``/robot/leap_right/commanded``. The exporter's own topics
                (``topic_for``) are taken by their built-in schemas.
            schema: A JSON Schema (draft 2020-12 object); its ``title`` names the MCAP schema
                (``"fsglove.JointState"``). Two channels may share a title only with the same schema.

        Declaring a topic again with the same schema does nothing; anything else is a ``ValueError``.
        """
        if self._closed:
            raise ValueError(f"{self.path}: exporter is closed")
        if not isinstance(topic, str) or not topic.startswith("/"):
            raise ValueError(f"{self.path}: add_channel topic must be a string starting with '/', got {topic!r}")
        if not isinstance(schema, Mapping) or not isinstance(schema.get("title"), str) or not schema["title"]:
            raise ValueError(f"{self.path}: add_channel({topic!r}): schema must be a JSON Schema object with a non-empty 'title'")
        name = schema["title"]
        if name in self._schema_bodies and self._schema_bodies[name] != dict(schema):
            raise ValueError(f"{self.path}: add_channel({topic!r}): schema {name!r} is already registered with a different body")
        if topic in self._channel_schema:
            if self._channel_schema[topic] != name:
                raise ValueError(f"{self.path}: add_channel({topic!r}): topic already has schema {self._channel_schema[topic]!r}, not {name!r}")
            return
        if topic.startswith(("/glove/", "/tracker/", "/hand/")):
            raise ValueError(f"{self.path}: add_channel({topic!r}): /glove/, /tracker/ and /hand/ topics are the exporter's own")
        try:
            json.dumps(dict(schema))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{self.path}: add_channel({topic!r}): schema is not JSON ({exc})") from None
        self._channel(topic, schema)
        self._custom.add(topic)

    def write_message(self, topic: str, time_ns: int, message: Mapping[str, Any]) -> None:
        """Append one JSON ``message`` to a channel declared with ``add_channel``.

        Args:
            topic: The declared topic.
            time_ns: Log and publish time, host clock ns (the clock of the frames' ``host_time_ns``).
            message: JSON-serialisable mapping (finite numbers only; NaN or infinity is a ``ValueError``).
                It is not validated against the schema here (that costs more than the write).
        """
        if self._closed:
            raise ValueError(f"{self.path}: exporter is closed")
        if topic not in self._custom:
            raise ValueError(f"{self.path}: write_message({topic!r}): no such channel; declare it with add_channel first")
        try:
            self._add(topic, self._schema_bodies[self._channel_schema[topic]], time_ns, message)
        except TypeError as exc:
            raise ValueError(f"{self.path}: {topic} message at {time_ns} ns is not JSON ({exc})") from None
        self._flush_if_due()

    def _add(self, topic: str, schema: Mapping[str, Any], time_ns: int, message: Mapping[str, Any]) -> None:
        cid = self._channel(topic, schema)
        try:
            data = dumps(message)
        except ValueError:
            raise ValueError(f"{self.path}: {topic} message at {time_ns} ns holds NaN or infinity; JSON cannot carry it") from None
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        t = max(int(time_ns), 0)
        self._writer.add_message(cid, log_time=t, data=data, publish_time=t, sequence=seq)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write(self, frame: Any) -> None:
        """Append a ``HandFrame``, ``GloveFrame`` or ``RigidBodyPose``."""
        if self._closed:
            raise ValueError(f"{self.path}: exporter is closed")
        if isinstance(frame, HandFrame):
            self._write_hand(frame)
        elif isinstance(frame, GloveFrame):
            hand = HandSide.parse(frame.hand)
            self._add(topic_for("imu", hand.value), GLOVE_FRAME_SCHEMA, frame.frame_time_ns, encode_glove_frame(frame))
        elif isinstance(frame, RigidBodyPose):
            self._add(topic_for("tracker", frame.body), RIGID_BODY_SCHEMA, frame.host_time_ns, encode_rigid_body(frame))
        else:
            raise TypeError(f"McapExporter.write: expected HandFrame, GloveFrame or RigidBodyPose, got {type(frame).__name__}")
        self._flush_if_due()

    def _flush_if_due(self) -> None:
        if time.monotonic() - self._chunk_opened >= self.chunk_seconds:
            self.flush()

    def _write_hand(self, frame: HandFrame) -> None:
        hand, t = frame.hand, frame.frame_time_ns
        self._add(topic_for("pose", hand.value), HAND_POSE_SCHEMA, t, encode_hand_frame(frame))
        self._add(topic_for("tf", hand.value), FRAME_TRANSFORMS_SCHEMA, t, self._scene.transforms(frame))
        self._add(topic_for("scene", hand.value), SCENE_UPDATE_SCHEMA, t, self._scene.scene(frame, self._scene.mesh_due(frame)))

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS."""
        if not self._closed:
            self._writer.flush()
            self._chunk_opened = time.monotonic()

    def close(self) -> None:
        """Write the summary and footer and close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()
