"""NOKOV (XINGYING) motion capture through the vendor's Python SDK ``nokovsdk``.

The SDK is not on PyPI (it ships with XINGYING); it is imported only when this
tracker is opened. Its rigid bodies come in millimetres with x,y,z,w quaternions
and the callback may see the same frame twice: ``nokov_pose`` converts to metres
and w,x,y,z, and ``FrameFilter`` drops repeated frames.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import RigidBodyPose
from fsglove_sdk.plugin_api import Tracker
from fsglove_sdk.tracking import HealthCounter, TrackerHealth

MM_TO_M = 1e-3

MISSING_SDK = ("nokov tracker: the vendor SDK module 'nokov.nokovsdk' is not installed; it ships with NOKOV XINGYING "
               "(not on PyPI): install the nokovpy wheel from the XINGYING SDK folder into this environment")  # fmt: skip


def nokov_pose(body: str, x_mm: float, y_mm: float, z_mm: float, qx: float, qy: float, qz: float, qw: float,
               tracker_time_ns: int, host_time_ns: int) -> RigidBodyPose:  # fmt: skip
    """A ``RigidBodyPose`` from NOKOV's rigid-body fields: mm → m, x,y,z,w → w,x,y,z.

    NOKOV reports a lost body with a zero (or non-finite) quaternion or position: such a
    pose is returned with ``valid=False`` and an identity orientation.
    """
    p = np.array([x_mm, y_mm, z_mm], dtype=float) * MM_TO_M
    q = np.array([qw, qx, qy, qz], dtype=float)
    norm = float(np.linalg.norm(q))
    finite = bool(np.all(np.isfinite(p))) and np.isfinite(norm)
    valid = finite and norm > 0.5
    return RigidBodyPose(body, tracker_time_ns, host_time_ns, p if finite else np.zeros(3),
                         q / norm if valid else np.array([1.0, 0.0, 0.0, 0.0]), valid)  # fmt: skip


class FrameFilter:
    """Drops frames whose number does not advance (the SDK's callback repeats frames), counting them."""

    def __init__(self, health: HealthCounter) -> None:
        self.health = health

    def accept(self, frame_number: int, host_time_ns: int) -> bool:
        return self.health.frame(host_time_ns, frame_number)


class NokovTracker(Tracker):
    """Rigid-body poses from a NOKOV server through ``nokovsdk`` (a callback thread of the SDK)."""

    name = "nokov"
    description = "NOKOV XINGYING through the vendor's nokovsdk (not on PyPI)"

    def __init__(self, server: str = "10.1.1.198", queue_size: int = 4096) -> None:
        try:
            from nokov.nokovsdk import PySDKClient  # type: ignore[import-not-found]
        except ImportError:
            raise ModuleNotFoundError(MISSING_SDK, name="nokov") from None
        self._health = HealthCounter(f"nokov://{server}")
        self._filter = FrameFilter(self._health)
        self._queue: queue.Queue[RigidBodyPose] = queue.Queue(maxsize=queue_size)
        self._names: dict[int, str] = {}
        self._stop = threading.Event()
        self._client = PySDKClient()
        self._client.PySetVerbosityLevel(0)
        self._client.PySetDataCallback(self._on_frame, None)
        code = self._client.Initialize(server.encode("utf-8"))
        if code != 0:
            raise ConnectionError(f"nokov tracker: connecting to {server} failed with SDK code {code}")
        self._health.set_connected(True)
        self._names = self._read_names()

    @classmethod
    def from_spec(cls, spec: str) -> "NokovTracker":
        """``//host``."""
        host = spec[2:] if spec.startswith("//") else spec
        return cls(host or "10.1.1.198")

    def _read_names(self) -> dict[int, str]:
        from nokov.nokovsdk import POINTER, DataDescriptions, DataDescriptors  # type: ignore[import-not-found]

        descriptions = POINTER(DataDescriptions)()
        if self._client.PyGetDataDescriptions(descriptions) != 0 or not descriptions:
            self._health.error("nokov: no data descriptions; rigid bodies are named by id")
            return {}
        names = {}
        data = descriptions.contents
        for i in range(data.nDataDescriptions):
            item = data.arrDataDescriptions[i]
            if item.type == DataDescriptors.Descriptor_RigidBody.value:
                body = item.Data.RigidBodyDescription.contents
                names[int(body.ID)] = body.szName.decode("utf-8", errors="replace")
        return names

    def _on_frame(self, frame_pointer: Any, _user: Any) -> None:
        host_ns = time.monotonic_ns()
        if not frame_pointer or self._stop.is_set():
            return
        frame = frame_pointer.contents
        if not self._filter.accept(int(frame.iFrame), host_ns):
            return
        for i in range(frame.nRigidBodies):
            b = frame.RigidBodies[i]
            # The SDK's timestamp unit is not documented; the host receive time stands in for the tracker clock.
            pose = nokov_pose(self._names.get(int(b.ID), str(b.ID)), b.x, b.y, b.z, b.qx, b.qy, b.qz, b.qw, host_ns, host_ns)
            self._health.pose(pose)
            try:
                self._queue.put_nowait(pose)
            except queue.Full:
                self._health.error("poses() is not read fast enough; pose dropped")

    def rigid_bodies(self) -> list[str]:
        return [self._names[k] for k in sorted(self._names)]

    def poses(self) -> Iterator[RigidBodyPose]:
        while not self._stop.is_set():
            try:
                yield self._queue.get(timeout=0.1)
            except queue.Empty:
                continue

    def health(self) -> TrackerHealth:
        return self._health.snapshot()

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._client.Uninitialize()
        self._health.set_connected(False)
