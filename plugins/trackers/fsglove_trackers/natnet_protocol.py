"""NatNet (OptiTrack Motive) packets: parsing for the 3.x and 4.x layouts, and the few we send.

Every packet is ``uint16 message id, uint16 payload bytes, payload`` (little endian).
A frame of data (``NAT_FRAMEOFDATA``) holds, in order: frame number; marker sets;
legacy markers; rigid bodies; skeletons; assets (4.1+); labeled markers; force
plates; devices; and a suffix with timecode, timestamps and flags. From 4.1 on
every list count is followed by its size in bytes, which is checked here.
Quaternions are sent x,y,z,w; this module returns them as sent and leaves the
conversion to the tracker. Parsing never reads past the packet: a short or
inconsistent packet raises ``NatNetError`` naming the field and byte offset.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

SUPPORTED_MAJORS = (3, 4)
"""NatNet bitstream major versions this module reads."""

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"

MAX_COUNT = 100_000
"""Largest list count accepted before a packet is called corrupt."""

_HEADER = struct.Struct("<HH")
_RIGID_BODY = struct.Struct("<i3f4ffh")
_LABELED_MARKER_SIZE = 26
_SENDER_NAME_SIZE = 256

DESCRIPTOR_MARKERSET, DESCRIPTOR_RIGIDBODY, DESCRIPTOR_SKELETON = 0, 1, 2
DESCRIPTOR_FORCEPLATE, DESCRIPTOR_DEVICE, DESCRIPTOR_CAMERA, DESCRIPTOR_ASSET = 3, 4, 5, 6


class NatNetError(ValueError):
    """A NatNet packet that cannot be used; the message names the field and the byte offset."""


Version = tuple[int, int]


@dataclass(frozen=True)
class RigidBodySample:
    """One rigid body of a frame as sent: position (Motive units, m by default), quaternion x,y,z,w."""

    id: int
    position: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]
    mean_error: float
    tracking_valid: bool


@dataclass(frozen=True)
class MocapFrame:
    """The parts of a ``NAT_FRAMEOFDATA`` packet a dorsal tracker needs.

    Attributes:
        frame_number: Motive's frame counter.
        rigid_bodies: Top-level rigid bodies (skeleton and asset bones are skipped).
        timestamp_s: Seconds since Motive started (double from 2.7 on).
        stamp_mid_exposure: Camera mid-exposure time, server high-resolution clock ticks (0 = unknown).
        stamp_data_received: When the camera data reached the server, ticks.
        stamp_transmit: When the server sent the frame, ticks.
        params: Frame flags (bit 0 recording, bit 1 tracked models changed).
    """

    frame_number: int
    rigid_bodies: list[RigidBodySample]
    timestamp_s: float
    stamp_mid_exposure: int
    stamp_data_received: int
    stamp_transmit: int
    params: int


@dataclass(frozen=True)
class ServerInfo:
    """A ``NAT_SERVERINFO`` reply.

    Attributes:
        app_name: Server application ("Motive").
        app_version: 4 bytes.
        natnet_version: 4 bytes: the bitstream version frames are sent in.
        clock_frequency_hz: Ticks per second of the frame stamps (0 when not sent).
        data_port: UDP port of the data stream (0 when not sent).
        multicast: Whether the server streams multicast.
        multicast_group: Dotted address of the group ("" when not sent).
    """

    app_name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_frequency_hz: int = 0
    data_port: int = 0
    multicast: bool = False
    multicast_group: str = ""

    @property
    def version(self) -> Version:
        return self.natnet_version[0], self.natnet_version[1]


@dataclass(frozen=True)
class Packet:
    """A packet split into id and payload."""

    message_id: int
    payload: bytes


@dataclass
class ModelDefinitions:
    """Rigid-body names from a ``NAT_MODELDEF`` reply, id → name."""

    rigid_bodies: dict[int, str] = field(default_factory=dict)


class _Reader:
    """Bounds-checked little-endian reads from one packet payload."""

    def __init__(self, data: bytes, what: str) -> None:
        self.data = memoryview(data)
        self.offset = 0
        self.what = what

    def need(self, n: int, name: str) -> None:
        if self.offset + n > len(self.data):
            raise NatNetError(
                f"{self.what}: truncated in {name} at byte {self.offset}: need {n} bytes, {len(self.data) - self.offset} left"
            )

    def unpack(self, fmt: struct.Struct, name: str) -> tuple:
        self.need(fmt.size, name)
        values = fmt.unpack_from(self.data, self.offset)
        self.offset += fmt.size
        return values

    def i32(self, name: str) -> int:
        return self.unpack(_I32, name)[0]

    def count(self, name: str, item_size: int = 1) -> int:
        start = self.offset
        n = self.i32(name)
        if n < 0 or n > MAX_COUNT:
            raise NatNetError(f"{self.what}: {name} = {n} at byte {start} is not a plausible count")
        if item_size and n * item_size > len(self.data) - self.offset:
            raise NatNetError(
                f"{self.what}: {name} = {n} at byte {start} needs {n * item_size} bytes, {len(self.data) - self.offset} left"
            )
        return n

    def skip(self, n: int, name: str) -> None:
        self.need(n, name)
        self.offset += n

    def cstring(self, name: str) -> str:
        end = bytes(self.data[self.offset :]).find(b"\0")
        if end < 0:
            raise NatNetError(f"{self.what}: {name} at byte {self.offset} has no terminating NUL")
        raw = bytes(self.data[self.offset : self.offset + end])
        self.offset += end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise NatNetError(f"{self.what}: {name} at byte {self.offset - end - 1} is not UTF-8") from None


_I32 = struct.Struct("<i")
_F32 = struct.Struct("<f")
_U64 = struct.Struct("<Q")
_SUFFIX_3 = struct.Struct("<IIdQQQ")
_PRECISION = struct.Struct("<II")
_I16 = struct.Struct("<h")


def split_packet(data: bytes) -> Packet:
    """Header check: ``NatNetError`` when shorter than the header or than its declared payload."""
    if len(data) < _HEADER.size:
        raise NatNetError(f"packet of {len(data)} bytes is shorter than the 4-byte NatNet header")
    message_id, size = _HEADER.unpack_from(data)
    if len(data) - _HEADER.size < size:
        raise NatNetError(f"message {message_id}: truncated: header declares {size} payload bytes, got {len(data) - 4}")
    return Packet(message_id, bytes(data[_HEADER.size : _HEADER.size + size]))


def _has_sizes(version: Version) -> bool:
    return version >= (4, 1)


def check_version(version: Version) -> None:
    """``NatNetError`` unless ``version`` is a 3.x or 4.x bitstream."""
    if version[0] not in SUPPORTED_MAJORS:
        raise NatNetError(f"NatNet {version[0]}.{version[1]} is not supported; this client reads 3.x and 4.x")


def _sized(r: _Reader, version: Version, name: str, item_size: int = 1) -> tuple[int, int | None]:
    """A list count and, from 4.1 on, its byte size; returns ``(count, end offset or None)``."""
    n = r.count(f"{name} count", item_size)
    if not _has_sizes(version):
        return n, None
    size = r.i32(f"{name} byte size")
    if size < 0 or size > len(r.data) - r.offset:
        raise NatNetError(f"{r.what}: {name} byte size {size} at byte {r.offset - 4} exceeds the {len(r.data) - r.offset} bytes left")
    return n, r.offset + size


def _end(r: _Reader, end: int | None, name: str) -> None:
    if end is not None and r.offset != end:
        raise NatNetError(f"{r.what}: {name} declared to end at byte {end} but its contents end at byte {r.offset}")


def _rigid_body(r: _Reader, name: str) -> RigidBodySample:
    rid, x, y, z, qx, qy, qz, qw, err, params = r.unpack(_RIGID_BODY, name)
    return RigidBodySample(rid, (x, y, z), (qx, qy, qz, qw), err, bool(params & 1))


def parse_frame(payload: bytes, version: Version) -> MocapFrame:
    """Parse a ``NAT_FRAMEOFDATA`` payload sent in bitstream ``version`` (3.x or 4.x)."""
    check_version(version)
    r = _Reader(payload, f"NatNet {version[0]}.{version[1]} frame")
    frame_number = r.i32("frame number")

    n, end = _sized(r, version, "marker set", 5)
    for i in range(n):
        r.cstring(f"marker set {i} name")
        markers = r.count(f"marker set {i} marker count", 12)
        r.skip(12 * markers, f"marker set {i} markers")
    _end(r, end, "marker sets")

    n, end = _sized(r, version, "legacy marker", 12)
    r.skip(12 * n, "legacy markers")
    _end(r, end, "legacy markers")

    n, end = _sized(r, version, "rigid body", _RIGID_BODY.size)
    bodies = [_rigid_body(r, f"rigid body {i}") for i in range(n)]
    _end(r, end, "rigid bodies")

    n, end = _sized(r, version, "skeleton", 8)
    for i in range(n):
        r.i32(f"skeleton {i} id")
        bones = r.count(f"skeleton {i} rigid body count", _RIGID_BODY.size)
        r.skip(bones * _RIGID_BODY.size, f"skeleton {i} rigid bodies")
    _end(r, end, "skeletons")

    if _has_sizes(version):
        n, end = _sized(r, version, "asset", 12)
        for i in range(n):
            r.i32(f"asset {i} id")
            bones = r.count(f"asset {i} rigid body count", _RIGID_BODY.size)
            r.skip(bones * _RIGID_BODY.size, f"asset {i} rigid bodies")
            markers = r.count(f"asset {i} marker count", _LABELED_MARKER_SIZE)
            r.skip(markers * _LABELED_MARKER_SIZE, f"asset {i} markers")
        _end(r, end, "assets")

    n, end = _sized(r, version, "labeled marker", _LABELED_MARKER_SIZE)
    r.skip(n * _LABELED_MARKER_SIZE, "labeled markers")
    _end(r, end, "labeled markers")

    for section in ("force plate", "device"):
        n, end = _sized(r, version, section, 8)
        for i in range(n):
            r.i32(f"{section} {i} id")
            channels = r.count(f"{section} {i} channel count", 4)
            for c in range(channels):
                frames = r.count(f"{section} {i} channel {c} frame count", 4)
                r.skip(4 * frames, f"{section} {i} channel {c} values")
        _end(r, end, f"{section}s")

    _, _, timestamp, mid, received, transmit = r.unpack(_SUFFIX_3, "frame suffix")
    if version[0] >= 4:
        r.unpack(_PRECISION, "precision timestamp")
    (params,) = r.unpack(_I16, "frame parameters")
    return MocapFrame(frame_number, bodies, timestamp, mid, received, transmit, params)


def parse_server_info(payload: bytes) -> ServerInfo:
    """Parse a ``NAT_SERVERINFO`` payload (the connection block is optional, as older servers omit it)."""
    r = _Reader(payload, "NatNet server info")
    r.need(_SENDER_NAME_SIZE + 8, "sender")
    raw = bytes(r.data[:_SENDER_NAME_SIZE]).split(b"\0", 1)[0]
    name = raw.decode("utf-8", errors="replace")
    r.offset = _SENDER_NAME_SIZE
    app = tuple(r.unpack(_B4, "application version"))
    natnet = tuple(r.unpack(_B4, "NatNet version"))
    if len(payload) - r.offset < _CONNECTION.size:
        return ServerInfo(name, app, natnet)  # type: ignore[arg-type]
    freq, port, multicast, *group = r.unpack(_CONNECTION, "connection info")
    return ServerInfo(name, app, natnet, freq, port, bool(multicast), ".".join(str(b) for b in group))  # type: ignore[arg-type]


_B4 = struct.Struct("<4B")
_CONNECTION = struct.Struct("<QH?4B")


def _skip_rigid_body_description(r: _Reader, version: Version, where: str) -> tuple[int, str]:
    name = r.cstring(f"{where} name")
    rid = r.i32(f"{where} id")
    r.skip(4 + 12, f"{where} parent and offset")
    markers = r.count(f"{where} marker count", 16)
    r.skip(16 * markers, f"{where} marker offsets and labels")
    if version[0] >= 4:
        for m in range(markers):
            r.cstring(f"{where} marker {m} name")
    return rid, name


def parse_model_definitions(payload: bytes, version: Version) -> ModelDefinitions:
    """Rigid-body names from a ``NAT_MODELDEF`` payload.

    From 4.1 on unknown descriptors are skipped by their declared size; before that
    only marker sets, rigid bodies, skeletons and cameras can be stepped over, and
    any other descriptor ends parsing with the names found so far.
    """
    check_version(version)
    r = _Reader(payload, f"NatNet {version[0]}.{version[1]} model definitions")
    out = ModelDefinitions()
    n = r.count("descriptor count", 4)
    for i in range(n):
        kind = r.i32(f"descriptor {i} type")
        end = None
        if _has_sizes(version):
            size = r.i32(f"descriptor {i} byte size")
            if size < 0 or size > len(r.data) - r.offset:
                raise NatNetError(f"{r.what}: descriptor {i} byte size {size} exceeds the {len(r.data) - r.offset} bytes left")
            end = r.offset + size
        if kind == DESCRIPTOR_RIGIDBODY:
            rid, name = _skip_rigid_body_description(r, version, f"descriptor {i} rigid body")
            out.rigid_bodies[rid] = name
        elif end is not None:
            r.offset = end
        elif kind == DESCRIPTOR_MARKERSET:
            r.cstring(f"descriptor {i} marker set name")
            for m in range(r.count(f"descriptor {i} marker count", 1)):
                r.cstring(f"descriptor {i} marker {m} name")
        elif kind == DESCRIPTOR_SKELETON:
            r.cstring(f"descriptor {i} skeleton name")
            r.i32(f"descriptor {i} skeleton id")
            for b in range(r.count(f"descriptor {i} bone count", 1)):
                _skip_rigid_body_description(r, version, f"descriptor {i} bone {b}")
        elif kind == DESCRIPTOR_CAMERA:
            r.cstring(f"descriptor {i} camera name")
            r.skip(28, f"descriptor {i} camera pose")
        else:
            return out
        _end(r, end, f"descriptor {i}")
    return out


def encode_packet(message_id: int, payload: bytes = b"") -> bytes:
    """Header plus payload; ``ValueError`` when the payload exceeds the 16-bit size field."""
    if len(payload) > 0xFFFF:
        raise ValueError(f"NatNet payload of {len(payload)} bytes exceeds the 65535-byte limit")
    return _HEADER.pack(message_id, len(payload)) + payload


def encode_connect(app_name: str = "fsglove", app_version: tuple[int, int, int, int] = (0, 1, 0, 0),
                   requested: tuple[int, int, int, int] = (0, 0, 0, 0)) -> bytes:  # fmt: skip
    """``NAT_CONNECT``: the client's sender block, then the connection options (subscribed-only flag,
    requested bitstream version; zeros ask for the server's own)."""
    sender = app_name.encode("utf-8")[: _SENDER_NAME_SIZE - 1].ljust(_SENDER_NAME_SIZE, b"\0")
    options = struct.pack("<?4B", False, *requested)
    return encode_packet(NAT_CONNECT, sender + bytes(app_version) + bytes(requested) + options + b"\0\0")


def encode_server_info(app_name: str, app_version: tuple[int, int, int, int], natnet_version: tuple[int, int, int, int],
                       clock_frequency_hz: int, data_port: int, multicast_group: str | None) -> bytes:  # fmt: skip
    """``NAT_SERVERINFO`` with the connection block."""
    name = app_name.encode("utf-8")[: _SENDER_NAME_SIZE - 1].ljust(_SENDER_NAME_SIZE, b"\0")
    group = [int(b) for b in (multicast_group or "0.0.0.0").split(".")]
    body = name + bytes(app_version) + bytes(natnet_version)
    return encode_packet(NAT_SERVERINFO, body + _CONNECTION.pack(clock_frequency_hz, data_port, multicast_group is not None, *group))


def encode_model_definitions(rigid_bodies: dict[int, str], version: Version) -> bytes:
    """``NAT_MODELDEF`` listing rigid bodies only (no markers)."""
    check_version(version)
    out = bytearray(_I32.pack(len(rigid_bodies)))
    for rid, name in rigid_bodies.items():
        desc = name.encode("utf-8") + b"\0" + struct.pack("<ii3fi", rid, -1, 0.0, 0.0, 0.0, 0)
        out += _I32.pack(DESCRIPTOR_RIGIDBODY)
        if _has_sizes(version):
            out += _I32.pack(len(desc))
        out += desc
    return encode_packet(NAT_MODELDEF, bytes(out))


def encode_frame(frame: MocapFrame, version: Version) -> bytes:
    """``NAT_FRAMEOFDATA`` with ``frame``'s rigid bodies and every other list empty."""
    check_version(version)
    sized = _has_sizes(version)

    def section(count: int, body: bytes) -> bytes:
        return _I32.pack(count) + (_I32.pack(len(body)) if sized else b"") + body

    bodies = b"".join(
        _RIGID_BODY.pack(b.id, *b.position, *b.quat_xyzw, b.mean_error, 1 if b.tracking_valid else 0) for b in frame.rigid_bodies
    )
    out = bytearray(_I32.pack(frame.frame_number))
    out += section(0, b"") + section(0, b"") + section(len(frame.rigid_bodies), bodies) + section(0, b"")
    if sized:
        out += section(0, b"")
    out += section(0, b"") + section(0, b"") + section(0, b"")
    out += _SUFFIX_3.pack(0, 0, frame.timestamp_s, frame.stamp_mid_exposure, frame.stamp_data_received, frame.stamp_transmit)
    if version[0] >= 4:
        out += _PRECISION.pack(0, 0)
    out += _I16.pack(frame.params)
    return encode_packet(NAT_FRAMEOFDATA, bytes(out))
