"""HTC Vive / SteamVR trackers through the ``openvr`` Python bindings (optional extra ``openvr``).

SteamVR's tracking space is right-handed, +y up, −z forward, metres; poses come as
``HmdMatrix34_t``, a 3×4 row-major ``[R | p]``. The tracker world here is that space
unchanged (the calibration solves ``model_R_trackerworld``); ``steamvr_pose``
converts one matrix into a ``RigidBodyPose`` and rejects matrices that are not rigid.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import RigidBodyPose
from fsglove_sdk.plugin_api import Tracker
from fsglove_sdk.rotations import matrix_to_quat
from fsglove_sdk.tracking import HealthCounter, TrackerHealth

RIGID_TOLERANCE = 1e-3
"""How far ``RᵀR`` may be from identity (and det R from 1) for a matrix to count as a rotation."""

MISSING_BINDINGS = "openvr tracker: the 'openvr' Python bindings are not installed; pip install 'fsglove-trackers[openvr]'"


def matrix34(m: Any) -> np.ndarray:
    """A ``(3, 4)`` float array from an ``HmdMatrix34_t`` (its ``.m``) or any 3×4 nested sequence."""
    rows = getattr(m, "m", m)
    out = np.array([[float(rows[r][c]) for c in range(4)] for r in range(3)])
    return out


def steamvr_pose(m: Any | Sequence[Sequence[float]], body: str, tracker_time_ns: int, host_time_ns: int,
                 valid: bool = True) -> RigidBodyPose:  # fmt: skip
    """A ``RigidBodyPose`` in SteamVR's tracking space from a 3×4 row-major ``[R | p]``.

    ``valid`` carries the runtime's ``bPoseIsValid``; a non-finite or non-rigid matrix
    also gives ``valid=False`` with an identity orientation and zero position.
    """
    M = matrix34(m)
    R, p = M[:, :3], M[:, 3]
    rigid = bool(np.all(np.isfinite(M))) and np.allclose(R.T @ R, np.eye(3), atol=RIGID_TOLERANCE) and \
        abs(np.linalg.det(R) - 1.0) < RIGID_TOLERANCE  # fmt: skip
    if not rigid:
        return RigidBodyPose(body, tracker_time_ns, host_time_ns, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), False)
    return RigidBodyPose(body, tracker_time_ns, host_time_ns, p.copy(), matrix_to_quat(R), bool(valid))


class OpenVRTracker(Tracker):
    """Polls SteamVR for tracked-device poses (generic trackers by default) at ``rate_hz``.

    Bodies are named by device serial number. SteamVR predicts poses for "now", so the
    tracker time is the host time of the poll.
    """

    name = "openvr"
    description = "HTC Vive / SteamVR trackers through the openvr bindings (optional extra)"

    def __init__(self, rate_hz: float = 250.0, all_devices: bool = False) -> None:
        try:
            import openvr  # type: ignore[import-not-found]
        except ImportError:
            raise ModuleNotFoundError(MISSING_BINDINGS, name="openvr") from None
        self._openvr = openvr
        self._vr = openvr.init(openvr.VRApplication_Other)
        self.period_s = 1.0 / rate_hz
        self.all_devices = all_devices
        self._health = HealthCounter("openvr")
        self._health.set_connected(True)
        self._stop = threading.Event()

    @classmethod
    def from_spec(cls, spec: str) -> "OpenVRTracker":
        """``""``, ``"rate=250"``, ``"all"`` (every device, not only generic trackers)."""
        kwargs: dict[str, object] = {}
        for part in (p.strip() for p in spec.split(",") if p.strip()):
            key, _, value = part.partition("=")
            if key == "rate":
                kwargs["rate_hz"] = float(value)
            elif key == "all":
                kwargs["all_devices"] = True
            else:
                raise ValueError(f"openvr tracker: unknown option {key!r}; use rate=, all")
        return cls(**kwargs)  # type: ignore[arg-type]

    def _devices(self) -> list[tuple[int, str]]:
        ovr, vr = self._openvr, self._vr
        out = []
        for i in range(ovr.k_unMaxTrackedDeviceCount):
            kind = vr.getTrackedDeviceClass(i)
            if kind == ovr.TrackedDeviceClass_Invalid:
                continue
            if self.all_devices or kind == ovr.TrackedDeviceClass_GenericTracker:
                out.append((i, vr.getStringTrackedDeviceProperty(i, ovr.Prop_SerialNumber_String)))
        return out

    def rigid_bodies(self) -> list[str]:
        return [name for _, name in self._devices()]

    def poses(self) -> Iterator[RigidBodyPose]:
        ovr, vr = self._openvr, self._vr
        devices = self._devices()
        while not self._stop.is_set():
            host_ns = time.monotonic_ns()
            raw = vr.getDeviceToAbsoluteTrackingPose(ovr.TrackingUniverseStanding, 0, ovr.k_unMaxTrackedDeviceCount)
            self._health.frame(host_ns)
            for index, name in devices:
                p = raw[index]
                ok = bool(p.bPoseIsValid) and bool(p.bDeviceIsConnected) and p.eTrackingResult == ovr.TrackingResult_Running_OK
                pose = steamvr_pose(p.mDeviceToAbsoluteTracking, name, host_ns, host_ns, ok)
                self._health.pose(pose)
                yield pose
            self._stop.wait(max(0.0, self.period_s - (time.monotonic_ns() - host_ns) / 1e9))

    def health(self) -> TrackerHealth:
        return self._health.snapshot()

    def close(self) -> None:
        if not self._stop.is_set():
            self._stop.set()
            self._openvr.shutdown()
