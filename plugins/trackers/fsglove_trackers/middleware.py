"""Trackers in their own process, delivering poses over a Unix-domain socket.

A tracker's receive loop (and the vendor SDK it may load) then never competes with
the hand stream for the interpreter. The parent listens on a ``SOCK_SEQPACKET``
socket in a private temporary directory; the child opens the tracker from its spec,
connects, and sends one fixed-layout message per pose. SEQPACKET keeps message
boundaries and is reliable: a slow reader blocks the sender instead of losing poses.

Message layout (little endian): kind ``u8``; then for a pose: seq ``u64``,
tracker time ``i64``, host receive time ``i64``, send time ``i64`` (``CLOCK_MONOTONIC``,
which both processes share), valid ``u8``, position ``3 f64``, quaternion ``4 f64``,
and the body name in UTF-8; for ready / error: UTF-8 text.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import socket
import struct
import tempfile
import threading
import time
from collections import deque
from collections.abc import Iterator

import numpy as np

from fsglove_sdk.datamodel import RigidBodyPose
from fsglove_sdk.plugin_api import Tracker
from fsglove_sdk.tracking import HealthCounter, TrackerHealth, open_tracker

POSE, END, ERROR, READY = 0, 1, 2, 3
_POSE = struct.Struct("<BQqqqB3d4d")
MAX_MESSAGE = 4096


def encode_pose(seq: int, pose: RigidBodyPose, send_time_ns: int) -> bytes:
    """One pose message."""
    p, q = pose.world_p_body, pose.world_q_body
    return _POSE.pack(POSE, seq, pose.tracker_time_ns, pose.host_time_ns, send_time_ns, bool(pose.valid),
                      p[0], p[1], p[2], q[0], q[1], q[2], q[3]) + pose.body.encode("utf-8")  # fmt: skip


def decode_pose(message: bytes) -> tuple[int, RigidBodyPose, int]:
    """``(seq, pose, send time ns)`` from a pose message; ``ValueError`` when malformed."""
    if len(message) < _POSE.size or message[0] != POSE:
        raise ValueError(f"tracker IPC: malformed pose message of {len(message)} bytes")
    kind, seq, t_tracker, t_host, t_send, valid, *values = _POSE.unpack_from(message)
    body = message[_POSE.size :].decode("utf-8", errors="replace")
    return seq, RigidBodyPose(body, t_tracker, t_host, np.array(values[:3]), np.array(values[3:]), bool(valid)), t_send


def run_tracker_process(spec: str, path: str) -> None:
    """Child entry point: open ``spec``, connect to ``path`` and forward every pose until the parent goes."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    sock.connect(path)
    try:
        tracker = open_tracker(spec)
    except Exception as exc:  # reported to the parent, which raises it
        sock.send(bytes([ERROR]) + f"{type(exc).__name__}: {exc}".encode("utf-8")[: MAX_MESSAGE - 1])
        sock.close()
        return
    try:
        sock.send(bytes([READY]) + json.dumps(tracker.rigid_bodies()).encode("utf-8")[: MAX_MESSAGE - 1])
        for seq, pose in enumerate(tracker.poses()):
            sock.send(encode_pose(seq, pose, time.monotonic_ns()))
        sock.send(bytes([END]))
    except (BrokenPipeError, ConnectionResetError):
        pass
    finally:
        tracker.close()
        sock.close()


class ProcessTracker(Tracker):
    """Runs the tracker ``spec`` in a child process and yields its poses here.

    Args:
        spec: Any ``--tracker`` spec (``"natnet://10.0.0.2"``, ``"replay:poses.jsonl,realtime"``...).
        startup_timeout_s: How long the child may take to import and open the tracker.

    Attributes:
        ipc_latency_ns: Send-to-receive time of the recent poses (the IPC's own cost), ns.
        gaps: Poses missing from the sequence numbers (0 unless the child was killed mid-send).
    """

    name = "process"
    description = "any tracker in its own process, poses over a Unix-domain socket"

    def __init__(self, spec: str, startup_timeout_s: float = 20.0) -> None:
        self.spec = spec
        self._dir = tempfile.mkdtemp(prefix="fsglove-tracker-")
        self._path = os.path.join(self._dir, "poses.sock")
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._listener.bind(self._path)
        self._listener.listen(1)
        self._listener.settimeout(startup_timeout_s)
        self._process = multiprocessing.get_context("spawn").Process(
            target=run_tracker_process, args=(spec, self._path), name=f"fsglove-tracker {spec}", daemon=True
        )
        self._process.start()
        self._health = HealthCounter(f"process:{spec}")
        self.ipc_latency_ns: deque[int] = deque(maxlen=10_000)
        self.gaps = 0
        self._closed = threading.Event()
        self._conn: socket.socket | None = None
        try:
            self._conn, _ = self._listener.accept()
            self._conn.settimeout(None)
            first = self._conn.recv(MAX_MESSAGE)
        except (socket.timeout, OSError) as exc:
            self.close()
            raise TimeoutError(f"tracker process for {spec!r} did not start within {startup_timeout_s:g} s ({exc})") from None
        if not first or first[0] == ERROR:
            self.close()
            raise RuntimeError(f"tracker process for {spec!r} failed: {first[1:].decode('utf-8', errors='replace') or 'exited'}")
        self._bodies = json.loads(first[1:].decode("utf-8"))
        self._health.set_connected(True)

    @classmethod
    def from_spec(cls, spec: str) -> "ProcessTracker":
        """The inner tracker's spec: ``process:natnet://host`` runs ``natnet://host`` in a child."""
        if not spec:
            raise ValueError("process tracker: give the tracker to run, e.g. process:natnet://127.0.0.1")
        return cls(spec)

    def rigid_bodies(self) -> list[str]:
        return list(self._bodies)

    def poses(self) -> Iterator[RigidBodyPose]:
        expected = 0
        conn = self._conn
        while conn is not None and not self._closed.is_set():
            try:
                message = conn.recv(MAX_MESSAGE)
            except OSError:
                return
            received = time.monotonic_ns()
            if not message or message[0] == END:
                return
            if message[0] != POSE:
                self._health.bad(f"tracker IPC: unexpected message kind {message[0]}")
                continue
            try:
                seq, pose, sent = decode_pose(message)
            except ValueError as exc:
                self._health.bad(str(exc))
                continue
            self.gaps += seq - expected
            expected = seq + 1
            self.ipc_latency_ns.append(received - sent)
            self._health.frame(received)
            self._health.pose(pose)
            yield pose

    def health(self) -> TrackerHealth:
        h = self._health.snapshot()
        h.dropouts = self.gaps
        return h

    def close(self) -> None:
        """Disconnect, stop the child and remove the socket. Idempotent."""
        if self._closed.is_set():
            return
        self._closed.set()
        if self._conn is not None:
            self._conn.close()
        self._listener.close()
        self._process.join(timeout=3.0)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=2.0)
        shutil.rmtree(self._dir, ignore_errors=True)
        self._health.set_connected(False)
