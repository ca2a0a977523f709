"""Generic UDP JSON tracker: any system sends one JSON object per pose to a UDP port.

The packet (UTF-8 JSON, one object per datagram)::

    {"v": 1, "body": "hand", "t_ns": 123456789, "p": [0.1, 0.2, 0.3],
     "q": [1.0, 0.0, 0.0, 0.0], "valid": true, "frame": 42}

- ``v``: packet version, must be 1.
- ``body``: rigid-body name, non-empty string.
- ``t_ns``: sender's timestamp, integer ns.
- ``p``: position, 3 finite numbers, metres.
- ``q``: orientation, 4 finite numbers, w,x,y,z, norm within 1 ± 0.01 (then normalised).
- ``valid`` (optional, default true): false when the sender lost the body.
- ``frame`` (optional): sender's frame counter, for dropout and duplicate counting.

No other keys are allowed. A packet breaking any rule is counted and skipped,
whatever it holds: sizes, nesting, integers and the number of distinct bodies are
bounded, and every numeric conversion is guarded, so no datagram can end the
receiver. Without a host the receiver binds loopback only.
"""

from __future__ import annotations

import json
import math
import queue
import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from fsglove_sdk.datamodel import RigidBodyPose
from fsglove_sdk.plugin_api import Tracker
from fsglove_sdk.tracking import HealthCounter, TrackerHealth

PACKET_VERSION = 1
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 9763
MAX_PACKET = 4096
MAX_BODY_NAME = 128
"""Longest rigid-body name, characters."""
MAX_BODIES = 64
"""Distinct bodies tracked; packets naming further ones are counted as bad (bounds memory)."""
_INT64 = 1 << 63
_REQUIRED = {"v", "body", "t_ns", "p", "q"}
_OPTIONAL = {"valid", "frame"}


class PacketError(ValueError):
    """A UDP JSON packet that breaks the format; the message names the field."""


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _numbers(value: Any, n: int, key: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise PacketError(f"{key!r} must be a list of {n} numbers, got {_short(value)}")
    out = np.empty(n)
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise PacketError(f"{key!r} must hold {n} finite numbers, got {_short(value)}")
        try:
            out[i] = float(v)  # an int too large for a double raises OverflowError here
        except OverflowError:
            raise PacketError(f"{key!r}[{i}] is too large for a number") from None
        if not math.isfinite(out[i]):
            raise PacketError(f"{key!r} must hold {n} finite numbers, got {_short(value)}")
    return out


def _int64(value: Any, key: str, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise PacketError(f"{key!r} must be an integer{what}, got {_short(value)}")
    if not -_INT64 <= value < _INT64:
        raise PacketError(f"{key!r} is outside the 64-bit integer range")
    return value


def parse_packet(data: bytes, host_time_ns: int) -> tuple[RigidBodyPose, int | None]:
    """One pose (and the sender's frame counter, if any) from a datagram; ``PacketError`` says what is wrong."""
    if len(data) > MAX_PACKET:
        raise PacketError(f"packet of {len(data)} bytes exceeds {MAX_PACKET}")
    try:
        obj = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise PacketError(f"not UTF-8 JSON: {exc}") from None
    except RecursionError:
        raise PacketError("JSON nested too deeply") from None
    except ValueError as exc:  # JSONDecodeError, and integers past Python's digit limit
        raise PacketError(f"not UTF-8 JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise PacketError(f"packet must be a JSON object, got {type(obj).__name__}")
    missing = _REQUIRED - obj.keys()
    if missing:
        raise PacketError(f"missing key(s) {sorted(missing)}")
    unknown = obj.keys() - _REQUIRED - _OPTIONAL
    if unknown:
        raise PacketError(f"unknown key(s) {sorted(unknown)}")
    if type(obj["v"]) is not int or obj["v"] != PACKET_VERSION:
        raise PacketError(f"'v' must be {PACKET_VERSION}, got {_short(obj['v'])}")
    body = obj["body"]
    if not isinstance(body, str) or not body or len(body) > MAX_BODY_NAME:
        raise PacketError(f"'body' must be a non-empty string of at most {MAX_BODY_NAME} characters, got {_short(body)}")
    t = _int64(obj["t_ns"], "t_ns", " (ns)")
    p = _numbers(obj["p"], 3, "p")
    q = _numbers(obj["q"], 4, "q")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 0.01:
        raise PacketError(f"'q' must be a unit quaternion w,x,y,z (norm {norm:.4f})")
    valid = obj.get("valid", True)
    if not isinstance(valid, bool):
        raise PacketError(f"'valid' must be true or false, got {_short(valid)}")
    frame = obj.get("frame")
    if frame is not None:
        frame = _int64(frame, "frame", "")
    return RigidBodyPose(body, t, host_time_ns, p, q / norm, valid), frame


def encode_packet(pose: RigidBodyPose, frame: int | None = None) -> bytes:
    """The datagram for ``pose`` (what a sender writes)."""
    obj: dict[str, Any] = {"v": PACKET_VERSION, "body": pose.body, "t_ns": int(pose.tracker_time_ns),
                           "p": [float(v) for v in pose.world_p_body], "q": [float(v) for v in pose.world_q_body],
                           "valid": bool(pose.valid)}  # fmt: skip
    if frame is not None:
        obj["frame"] = int(frame)
    return json.dumps(obj).encode("utf-8")


class UdpJsonTracker(Tracker):
    """Poses from UDP JSON datagrams on ``host:port`` (0 picks a free port; see ``address``).

    Duplicate and dropout counting uses each body's ``frame`` counter when sent.
    """

    name = "udp-json"
    description = "one JSON pose per UDP datagram (documented format, strictly validated)"

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, queue_size: int = 4096) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"udp-json tracker: port {port!r} is outside 0..65535")
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            self._sock.bind((host, port))
        except (OSError, OverflowError) as exc:
            self._sock.close()
            raise OSError(f"udp-json tracker: cannot bind {host}:{port}: {getattr(exc, 'strerror', None) or exc}") from None
        self._sock.settimeout(0.1)
        self._health = HealthCounter(f"udp-json://{host}:{self.address[1]}")
        self._health.set_connected(True)
        self._counters: dict[str, HealthCounter] = {}
        self._bodies: list[str] = []
        self._queue: queue.Queue[RigidBodyPose] = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fsglove-udp-json", daemon=True)
        self._thread.start()

    @classmethod
    def from_spec(cls, spec: str) -> "UdpJsonTracker":
        """``//host:port``, ``host:port`` or ``port`` (default 127.0.0.1:9763; give ``0.0.0.0:PORT`` for the network)."""
        text = spec[2:] if spec.startswith("//") else spec
        host, _, port = text.rpartition(":") if ":" in text else ("", "", text)
        try:
            number = int(port) if port else DEFAULT_PORT
        except ValueError:
            raise ValueError(f"udp-json tracker: bad port {port!r} in {spec!r}") from None
        return cls(host or DEFAULT_HOST, number)

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(MAX_PACKET + 1)
            except socket.timeout:
                continue
            except OSError:
                return
            host_ns = time.monotonic_ns()
            try:
                self._receive(data, host_ns)
            except PacketError as exc:
                self._health.bad(f"udp-json packet: {exc}")
            except Exception as exc:  # never let one datagram end the receiver: count it and go on
                self._health.bad(f"udp-json packet: unexpected {type(exc).__name__}: {exc}")

    def _receive(self, data: bytes, host_ns: int) -> None:
        pose, frame = parse_packet(data, host_ns)
        counter = self._counters.get(pose.body)
        if counter is None:
            if len(self._counters) >= MAX_BODIES:
                raise PacketError(f"body {pose.body!r} is one more than the {MAX_BODIES} bodies this receiver tracks")
            counter = self._counters[pose.body] = HealthCounter(pose.body)
            self._bodies.append(pose.body)
        if not counter.frame(host_ns, frame):
            self._health.frame(host_ns, None)
            return
        self._health.frame(host_ns, None)
        self._health.pose(pose)
        try:
            self._queue.put_nowait(pose)
        except queue.Full:
            self._health.error("poses() is not read fast enough; pose dropped")

    def rigid_bodies(self) -> list[str]:
        """Bodies seen so far, in order of first appearance."""
        return list(self._bodies)

    def poses(self) -> Iterator[RigidBodyPose]:
        while not (self._stop.is_set() and self._queue.empty()):
            try:
                yield self._queue.get(timeout=0.1)
            except queue.Empty:
                continue

    def health(self) -> TrackerHealth:
        """Overall counts; dropouts and duplicates summed over the bodies' frame counters."""
        h = self._health.snapshot()
        per_body = [c.snapshot() for c in list(self._counters.values())]
        h.dropouts = sum(b.dropouts for b in per_body)
        h.duplicates = sum(b.duplicates for b in per_body)
        return h

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()
        self._health.set_connected(False)
