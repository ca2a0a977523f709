"""A minimal Foxglove WebSocket protocol client for the tests (the ``websockets`` package, not the SDK).

Speaks the protocol's ops as documented by Foxglove: ``serverInfo`` and ``advertise``
(JSON text), ``subscribe`` (JSON text from the client), ``messageData`` (binary:
opcode 0x01, uint32 subscription id, uint64 log time, payload; little endian).
"""

import json
import struct
import time

import numpy as np
from websockets.sync.client import connect

from fsglove_sdk.rotations import quat_to_matrix

SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
MESSAGE_DATA = 0x01


class FoxgloveClient:
    def __init__(self, url, timeout_s=10.0):
        self.ws = connect(url, subprotocols=SUBPROTOCOLS, open_timeout=timeout_s, max_size=None).__enter__()
        self.server_info = None
        self.channels = {}
        self._subscriptions = {}

    def _handle_text(self, text):
        msg = json.loads(text)
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["topic"]] = ch

    def wait_for_topics(self, topics, timeout_s=10.0):
        """Read server messages until every topic is advertised."""
        deadline = time.monotonic() + timeout_s
        while not set(topics) <= set(self.channels):
            left = deadline - time.monotonic()
            assert left > 0, f"not advertised: {set(topics) - set(self.channels)}; have {sorted(self.channels)}"
            try:
                msg = self.ws.recv(timeout=left)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                self._handle_text(msg)

    def subscribe(self, topics):
        subs = []
        for topic in topics:
            sub_id = len(self._subscriptions) + 1
            self._subscriptions[sub_id] = topic
            subs.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, count, timeout_s=10.0):
        """``count`` decoded ``messageData`` as ``(topic, log_time_ns, decoded JSON, receive monotonic ns)``."""
        out = []
        deadline = time.monotonic() + timeout_s
        while len(out) < count:
            left = deadline - time.monotonic()
            assert left > 0, f"got {len(out)} of {count} messages"
            try:
                msg = self.ws.recv(timeout=left)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                self._handle_text(msg)
                continue
            received = time.monotonic_ns()
            assert msg[0] == MESSAGE_DATA, f"unexpected binary opcode {msg[0]}"
            sub_id, log_time = struct.unpack_from("<IQ", msg, 1)
            out.append((self._subscriptions[sub_id], log_time, json.loads(msg[13:]), received))
        return out

    def close(self):
        self.ws.close()


def free_port():
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def connect_when_served(proc, url, timeout_s=30.0):
    """A client of ``url`` once the command ``proc`` (a ``Popen``) serves it; fails with its output if it exits first."""
    deadline = time.monotonic() + timeout_s
    while True:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{url} was not served within {timeout_s} s"
        try:
            return FoxgloveClient(url, timeout_s=2)
        except OSError:
            time.sleep(0.2)


def world_point(transforms, frame):
    """World position of ``frame``'s origin through a received FrameTransforms parent chain, m."""
    by_child = {t["child_frame_id"]: t for t in transforms}
    p = np.zeros(3)
    while frame != "world":
        t = by_child[frame]
        tr, q = t["translation"], t["rotation"]
        p = quat_to_matrix(np.array([q["w"], q["x"], q["y"], q["z"]])) @ p + np.array([tr["x"], tr["y"], tr["z"]])
        frame = t["parent_frame_id"]
    return p
