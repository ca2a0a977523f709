"""VMC protocol sender: the hand and finger bones as OSC over UDP (VSeeFace, VNyan, EVMC4U, Warudo, Unreal).

Each frame goes out as one OSC bundle (``python-osc``) of

- ``/VMC/Ext/Root/Pos`` ``"root", px, py, pz, qx, qy, qz, qw``: the avatar root, left at the origin;
- ``/VMC/Ext/Bone/Pos`` ``name, px, py, pz, qx, qy, qz, qw`` for the hand and its 15 finger bones,
  named as Unity's ``HumanBodyBones`` (``RightHand``, ``RightIndexProximal`` ... ``RightThumbDistal``);
- ``/VMC/Ext/OK`` ``1`` (loaded) and ``/VMC/Ext/T`` the frame time, s.

Axes: Unity's left-handed frame (x right, y up, z forward). The project's model
frame (right hand: fingers −x, back of the hand +y, thumb +z) is right-handed;
the change of basis mirrors x: positions ``(−x, y, z)``, quaternions
``(w, x, −y, −z)`` (sent x, y, z, w). The right hand's flat rest pose then lies
along +x palm down with the thumb forward, and the left hand's along −x: the
T-pose of a normalized Unity humanoid, whose bones have identity local rotation
in T-pose. So each finger bone's rotation is its MANO rotation relative to its
parent (identity in the flat hand), and its position the calibrated skeleton's
offset from its parent (m), both in Unity axes: a receiver's ``localRotation``
and ``localPosition``. The hand bone carries the wrist's world orientation and
position (the tracker's when tracked) as if the forearm were world aligned;
receivers that drive only the fingers ignore it.
"""

from __future__ import annotations

import socket
from collections.abc import Mapping
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand.model_data import FINGER_JOINTS
from fsglove_sdk.hand_stream import HandFrame
from fsglove_sdk.plugin_api import Exporter
from fsglove_sdk.rotations import axis_angle_to_quat

from fsglove_exporters.address import parse_address
from fsglove_exporters.models import HandModels

DEFAULT_PORT = 39539
"""The VMC protocol's default receiver (Performer) port."""

_UNITY_FINGER = {"thumb": "Thumb", "index": "Index", "middle": "Middle", "ring": "Ring", "little": "Little"}
_SEGMENTS = ("Proximal", "Intermediate", "Distal")


def unity_bone_names(hand: HandSide) -> list[str]:
    """Unity ``HumanBodyBones`` names in MANO joint order (thumb CMC → ``ThumbProximal``, as Unity's humanoid maps it)."""
    side = "Right" if hand is HandSide.RIGHT else "Left"
    names = [f"{side}Hand"] + [""] * 15
    for finger, joints in FINGER_JOINTS.items():
        for j, segment in zip(joints, _SEGMENTS):
            names[j] = f"{side}{_UNITY_FINGER[finger]}{segment}"
    return names


def to_unity_position(p: np.ndarray) -> np.ndarray:
    """``(..., 3)`` model-frame positions (right-handed) → Unity's left-handed axes: x mirrored."""
    out = np.array(p, dtype=float)
    out[..., 0] *= -1.0
    return out


def to_unity_quat_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """``(..., 4)`` w,x,y,z model-frame rotations → Unity x,y,z,w after the x-mirror change of basis."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.stack([q[..., 1], -q[..., 2], -q[..., 3], q[..., 0]], axis=-1)


def unity_bones(frame: HandFrame, parent_p_joint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(16, 3)`` local positions (m) and ``(16, 4)`` local rotations (x,y,z,w), Unity axes, MANO joint order.

    Row 0 is the hand bone: the wrist's world position and orientation.
    """
    local_q = axis_angle_to_quat(np.asarray(frame.pose, dtype=float))
    local_q[0] = frame.world_q_wrist
    local_p = np.array(parent_p_joint, dtype=float)
    local_p[0] = frame.world_p_wrist
    return to_unity_position(local_p), to_unity_quat_xyzw(local_q)


class VmcSender(Exporter):
    """Sends live frames as VMC (OSC over UDP) to ``path`` = ``HOST:PORT`` (a pipeline sink).

    Options:
        model, mano_dir: Hand model choice (see ``HandModels``).

    Attributes:
        sent: Bundles sent.
    """

    name = "vmc"
    description = "VMC protocol (OSC over UDP): Unity HumanBodyBones hand and finger bones, Unity axes, default port 39539"
    file_suffix = ""
    live = True

    def __init__(self, path: str, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(str(path), options)
        self.host, self.port = parse_address(self.path, DEFAULT_PORT)
        self._models = HandModels(self.options)
        try:
            family, kind, proto, _, self._address = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)[0]
            self._sock = socket.socket(family, kind, proto)
        except OSError as exc:
            raise OSError(f"vmc: cannot send to {self.host}:{self.port}: {exc}") from None
        self._names: dict[HandSide, list[str]] = {}
        self.sent = 0
        self._closed = False

    @property
    def url(self) -> str:
        return f"osc.udp://{self.host}:{self.port}"

    def bundle(self, frame: HandFrame) -> Any:
        """The OSC bundle of one hand frame."""
        from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
        from pythonosc.osc_message_builder import OscMessageBuilder

        names = self._names.get(frame.hand)
        if names is None:
            names = self._names[frame.hand] = unity_bone_names(frame.hand)
        positions, rotations = unity_bones(frame, self._models.skeleton(frame).parent_p_joint)
        bundle = OscBundleBuilder(IMMEDIATELY)

        def message(address: str, *args: Any) -> None:
            m = OscMessageBuilder(address)
            for a in args:
                m.add_arg(a)
            bundle.add_content(m.build())

        message("/VMC/Ext/OK", 1)
        message("/VMC/Ext/T", float(frame.frame_time_ns / 1e9))
        message("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        for name, p, q in zip(names, positions.tolist(), rotations.tolist()):
            message("/VMC/Ext/Bone/Pos", name, *p, *q)
        return bundle.build()

    def write(self, item: Any) -> None:
        """Send one ``LiveFrame``'s hand frame (or a bare ``HandFrame``); frames without a hand are skipped."""
        if self._closed:
            raise ValueError(f"vmc {self.path}: closed")
        hand = item if isinstance(item, HandFrame) else getattr(item, "hand", None)
        if hand is None:
            return
        self._sock.sendto(self.bundle(hand).dgram, self._address)
        self.sent += 1

    def close(self) -> None:
        """Close the socket. Idempotent."""
        if not self._closed:
            self._closed = True
            self._sock.close()
