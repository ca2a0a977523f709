"""An independent NatNet packet generator for the tests (full frames: every section populated)."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field


@dataclass
class Body:
    id: int
    pos: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]
    error: float = 0.0005
    valid: bool = True


@dataclass
class Frame:
    number: int
    bodies: list[Body]
    timestamp: float = 1.25
    mid_exposure: int = 0
    received: int = 0
    transmit: int = 0
    params: int = 0
    marker_sets: list[tuple[str, int]] = field(default_factory=list)
    legacy_markers: int = 0
    skeletons: list[list[Body]] = field(default_factory=list)
    assets: list[tuple[list[Body], int]] = field(default_factory=list)
    labeled_markers: int = 0
    force_plates: list[list[int]] = field(default_factory=list)
    devices: list[list[int]] = field(default_factory=list)


def _body(b: Body) -> bytes:
    return struct.pack("<i", b.id) + struct.pack("<fff", *b.pos) + struct.pack("<ffff", *b.quat_xyzw) + \
        struct.pack("<f", b.error) + struct.pack("<h", 1 if b.valid else 0)  # fmt: skip


def _list(count: int, content: bytes, sized: bool) -> bytes:
    return struct.pack("<i", count) + (struct.pack("<i", len(content)) if sized else b"") + content


def _labeled(i: int) -> bytes:
    return struct.pack("<i", (1 << 16) | i) + struct.pack("<3f", 0.1 * i, 0.2, 0.3) + struct.pack("<f", 0.014) + \
        struct.pack("<h", 0) + struct.pack("<f", 0.0001)  # fmt: skip


def frame_payload(f: Frame, major: int, minor: int) -> bytes:
    sized = (major, minor) >= (4, 1)
    out = struct.pack("<i", f.number)
    ms = b"".join(name.encode() + b"\0" + struct.pack("<i", n) + b"".join(struct.pack("<3f", j, j, j) for j in range(n))
                  for name, n in f.marker_sets)  # fmt: skip
    out += _list(len(f.marker_sets), ms, sized)
    out += _list(f.legacy_markers, b"".join(struct.pack("<3f", 1, 2, 3) for _ in range(f.legacy_markers)), sized)
    out += _list(len(f.bodies), b"".join(_body(b) for b in f.bodies), sized)
    sk = b"".join(struct.pack("<ii", 100 + i, len(bones)) + b"".join(_body(b) for b in bones) for i, bones in enumerate(f.skeletons))
    out += _list(len(f.skeletons), sk, sized)
    if sized:
        assets = b"".join(struct.pack("<ii", 200 + i, len(bones)) + b"".join(_body(b) for b in bones)
                          + struct.pack("<i", nm) + b"".join(_labeled(j) for j in range(nm))
                          for i, (bones, nm) in enumerate(f.assets))  # fmt: skip
        out += _list(len(f.assets), assets, sized)
    out += _list(f.labeled_markers, b"".join(_labeled(j) for j in range(f.labeled_markers)), sized)
    for group in (f.force_plates, f.devices):
        content = b""
        for i, channels in enumerate(group):
            content += struct.pack("<ii", i + 1, len(channels))
            for n in channels:
                content += struct.pack("<i", n) + b"".join(struct.pack("<f", 0.5) for _ in range(n))
        out += _list(len(group), content, sized)
    out += struct.pack("<II", 0x01020304, 0) + struct.pack("<d", f.timestamp)
    out += struct.pack("<QQQ", f.mid_exposure, f.received, f.transmit)
    if major >= 4:
        out += struct.pack("<II", 12, 34)
    out += struct.pack("<h", f.params)
    return out


def packet(message_id: int, payload: bytes) -> bytes:
    return struct.pack("<HH", message_id, len(payload)) + payload


def frame_packet(f: Frame, major: int, minor: int) -> bytes:
    return packet(7, frame_payload(f, major, minor))


def server_info(major: int, minor: int, freq: int = 1_000_000_000, with_connection: bool = True) -> bytes:
    body = b"Motive".ljust(256, b"\0") + bytes([3, 1, 0, 0]) + bytes([major, minor, 0, 0])
    if with_connection:
        body += struct.pack("<QH?4B", freq, 1511, False, 239, 255, 42, 99)
    return packet(1, body)


def model_definitions(bodies: dict[int, str], major: int, minor: int, with_markerset: bool = True) -> bytes:
    sized = (major, minor) >= (4, 1)
    items = []
    if with_markerset:
        items.append((0, b"all\0" + struct.pack("<i", 2) + b"m1\0m2\0"))
    for rid, name in bodies.items():
        desc = name.encode() + b"\0" + struct.pack("<ii3f", rid, -1, 0.0, 0.0, 0.0)
        desc += struct.pack("<i", 2) + struct.pack("<6f", 0.01, 0, 0, 0, 0.02, 0) + struct.pack("<2i", 0, 0)
        if major >= 4:
            desc += b"a\0b\0"
        items.append((1, desc))
    out = struct.pack("<i", len(items))
    for kind, desc in items:
        out += struct.pack("<i", kind) + (struct.pack("<i", len(desc)) if sized else b"") + desc
    return packet(5, out)
