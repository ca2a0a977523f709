"""OptiTrack Motive over NatNet, spoken directly over UDP (no vendor SDK).

The client binds a command socket, sends ``NAT_CONNECT`` to the server's command
port (1510) and reads the ``NAT_SERVERINFO`` reply for the bitstream version, then
asks for the model definitions (rigid-body names). Unicast servers send frames to
the command socket; multicast servers send them to the group (239.255.42.99) on the
data port (1511), which a second socket joins. Unicast clients send keep-alives.

Motive's world is y-up, metres, right-handed; positions are passed on in that
frame (times ``scale``) and quaternions are reordered from x,y,z,w to w,x,y,z.

Only packets sent from the configured server's address are used; server info
is accepted only in a supported bitstream version, and once connected only with
the version it first gave (a spoofed reply cannot change how frames are read).
Every packet that is refused, from anywhere, is counted in health, and no packet
can end the receiver.
"""

from __future__ import annotations

import queue
import select
import socket
import threading
import time
from collections.abc import Iterator
from urllib.parse import parse_qs, urlsplit

import numpy as np

from fsglove_sdk.datamodel import RigidBodyPose
from fsglove_sdk.plugin_api import Tracker
from fsglove_sdk.tracking import HealthCounter, TrackerHealth

from fsglove_trackers.natnet_protocol import (
    DEFAULT_COMMAND_PORT,
    DEFAULT_DATA_PORT,
    NAT_FRAMEOFDATA,
    NAT_KEEPALIVE,
    NAT_MODELDEF,
    NAT_REQUEST_MODELDEF,
    NAT_SERVERINFO,
    MocapFrame,
    NatNetError,
    RigidBodySample,
    ServerInfo,
    check_version,
    encode_connect,
    encode_packet,
    parse_frame,
    parse_model_definitions,
    parse_server_info,
    split_packet,
)

KEEPALIVE_S = 1.0
_MODELS_CHANGED = 0x02
_SPEC_KEYS = {"multicast": str, "data_port": int, "local": str, "timeout": float, "scale": float}


def natnet_pose(sample: RigidBodySample, body: str, tracker_time_ns: int, host_time_ns: int, scale: float = 1.0) -> RigidBodyPose:
    """A ``RigidBodyPose`` from one NatNet rigid body: x,y,z,w → w,x,y,z; position × ``scale`` (to m).

    A body Motive does not track, or one with a non-finite or zero quaternion, is
    returned with ``valid=False`` and an identity orientation.
    """
    x, y, z, w = sample.quat_xyzw
    q = np.array([w, x, y, z], dtype=float)
    p = np.asarray(sample.position, dtype=float) * scale
    norm = float(np.linalg.norm(q))
    usable = sample.tracking_valid and np.isfinite(norm) and norm > 0.5 and bool(np.all(np.isfinite(p)))
    return RigidBodyPose(
        body=body,
        tracker_time_ns=tracker_time_ns,
        host_time_ns=host_time_ns,
        world_p_body=p if np.all(np.isfinite(p)) else np.zeros(3),
        world_q_body=q / norm if usable else np.array([1.0, 0.0, 0.0, 0.0]),
        valid=bool(usable),
    )


def frame_time_ns(frame: MocapFrame, clock_frequency_hz: int) -> int:
    """The frame's time on the tracker clock, ns: camera mid-exposure when sent, else Motive's timestamp."""
    if frame.stamp_mid_exposure and clock_frequency_hz > 0:
        return frame.stamp_mid_exposure * 1_000_000_000 // clock_frequency_hz
    return round(frame.timestamp_s * 1e9)


def multicast_membership(group: str, interface: str = "0.0.0.0") -> bytes:
    """The ``IP_ADD_MEMBERSHIP`` option value (``struct ip_mreq``) joining ``group`` on ``interface``."""
    try:
        return socket.inet_aton(group) + socket.inet_aton(interface)
    except OSError:
        raise ValueError(f"natnet: multicast group {group!r} / interface {interface!r} is not a dotted IPv4 address") from None


def open_multicast_socket(group: str, port: int, interface: str = "0.0.0.0") -> socket.socket:
    """A UDP socket bound to ``port`` that has joined ``group`` on ``interface``."""
    if not socket.inet_aton(group)[0] & 0xF0 == 0xE0:
        raise ValueError(f"natnet: {group} is not a multicast address (224.0.0.0/4)")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("", port))
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, multicast_membership(group, interface))
    except BaseException:
        sock.close()
        raise
    return sock


class NatNetTracker(Tracker):
    """Rigid-body poses from a NatNet server (Motive 2.2+/3.x, NatNet 3.x and 4.x bitstreams).

    Args:
        server: Server address.
        command_port: Server command port.
        multicast_group: Join this group for data (multicast servers); ``None`` for unicast.
        data_port: Data port of a multicast stream.
        local_ip: Interface to bind and join on; by default loopback for a server on this machine,
            every interface otherwise (replies come from the server's address, the only one listened to).
        connect_timeout_s: How long to wait for ``NAT_SERVERINFO``.
        scale: Factor from Motive's length unit to metres (1 when Motive streams metres).
        queue_size: Poses buffered for ``poses()``; the oldest are dropped beyond it (counted).

    Raises:
        TimeoutError: The server did not answer ``NAT_CONNECT``.
        NatNetError: It answered with an unsupported bitstream version.
    """

    name = "natnet"
    description = "OptiTrack Motive over NatNet 3.x/4.x UDP, unicast or multicast (no vendor SDK)"

    def __init__(
        self,
        server: str = "127.0.0.1",
        command_port: int = DEFAULT_COMMAND_PORT,
        multicast_group: str | None = None,
        data_port: int = DEFAULT_DATA_PORT,
        local_ip: str | None = None,
        connect_timeout_s: float = 2.0,
        scale: float = 1.0,
        queue_size: int = 4096,
    ) -> None:
        if isinstance(command_port, bool) or not isinstance(command_port, int) or not 0 < command_port <= 65535:
            raise ValueError(f"natnet: command port {command_port!r} is outside 1..65535")
        try:
            self._server_ip = socket.gethostbyname(server)
        except (OSError, UnicodeError) as exc:
            raise ValueError(f"natnet: cannot resolve server {server!r}: {exc}") from None
        self.server = (server, int(command_port))
        if local_ip is None:
            local_ip = "127.0.0.1" if self._server_ip.startswith("127.") and multicast_group is None else "0.0.0.0"
        self.multicast_group = multicast_group
        self.scale = float(scale)
        self._health = HealthCounter(f"natnet://{server}:{command_port}" + (f" (multicast {multicast_group})" if multicast_group else ""))
        self._queue: queue.Queue[RigidBodyPose | None] = queue.Queue(maxsize=queue_size)
        self._names: dict[int, str] = {}
        self._names_lock = threading.Lock()
        self._info: ServerInfo | None = None
        self._got_info = threading.Event()
        self._refused_info: NatNetError | None = None
        self._got_models = threading.Event()
        self._stop = threading.Event()
        self.overflow = 0
        """Poses dropped because ``poses()`` was not read fast enough."""
        self._command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        self._sockets = [self._command]
        try:
            self._command.bind((local_ip, 0))
            if multicast_group is not None:
                self._sockets.append(open_multicast_socket(multicast_group, data_port, local_ip))
        except BaseException:
            self._close_sockets()
            raise
        self._thread = threading.Thread(target=self._run, name="fsglove-natnet", daemon=True)
        self._thread.start()
        try:
            self._connect(connect_timeout_s)
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_spec(cls, spec: str) -> "NatNetTracker":
        """``//host[:port][?multicast=239.255.42.99&data_port=1511&local=IP&timeout=2&scale=1]``."""
        url = urlsplit(spec if spec.startswith("//") else "//" + spec)
        kwargs: dict[str, object] = {}
        for key, values in parse_qs(url.query, keep_blank_values=True).items():
            if key not in _SPEC_KEYS:
                raise ValueError(f"natnet tracker: unknown option {key!r} in {spec!r}; use {sorted(_SPEC_KEYS)}")
            try:
                kwargs[key] = _SPEC_KEYS[key](values[-1])
            except ValueError:
                raise ValueError(f"natnet tracker: {key}={values[-1]!r} is not a valid {_SPEC_KEYS[key].__name__}") from None
        try:
            port = url.port or DEFAULT_COMMAND_PORT
        except ValueError:
            raise ValueError(f"natnet tracker: bad port in {spec!r}") from None
        return cls(
            server=url.hostname or "127.0.0.1", command_port=port,
            multicast_group=kwargs.get("multicast") or None, data_port=kwargs.get("data_port", DEFAULT_DATA_PORT),
            local_ip=kwargs.get("local"), connect_timeout_s=kwargs.get("timeout", 2.0), scale=kwargs.get("scale", 1.0),
        )  # type: ignore[arg-type]  # fmt: skip

    @property
    def server_info(self) -> ServerInfo | None:
        return self._info

    def _connect(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not self._got_info.is_set():
            self._send(encode_connect())
            if self._got_info.wait(min(0.5, max(0.0, deadline - time.monotonic()))):
                break
            if self._refused_info is not None:
                raise self._refused_info
            if time.monotonic() >= deadline:
                raise TimeoutError(f"natnet: no NAT_SERVERINFO from {self.server[0]}:{self.server[1]} within {timeout_s:g} s "
                                   "(is Motive streaming, and in the same unicast/multicast mode?)")  # fmt: skip
        assert self._info is not None
        self._health.set_connected(True)
        self._send(encode_packet(NAT_REQUEST_MODELDEF))
        self._got_models.wait(min(1.0, timeout_s))

    def _send(self, packet: bytes) -> None:
        try:
            self._command.sendto(packet, self.server)
        except OSError as exc:
            self._health.error(f"send to {self.server[0]}:{self.server[1]}: {exc}")

    def _run(self) -> None:
        last_keepalive = time.monotonic()
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select(self._sockets, [], [], 0.1)
            except (OSError, ValueError):
                return
            for sock in readable:
                try:
                    data, sender = sock.recvfrom(65536)
                except OSError as exc:
                    if self._stop.is_set():
                        return
                    self._health.error(f"receive: {exc}")
                    continue
                self._handle(data, time.monotonic_ns(), sender)
            if self.multicast_group is None and time.monotonic() - last_keepalive > KEEPALIVE_S and self._got_info.is_set():
                self._send(encode_packet(NAT_KEEPALIVE))
                last_keepalive = time.monotonic()

    def _handle(self, data: bytes, host_time_ns: int, sender: tuple[str, int] | None = None) -> None:
        """One datagram from ``sender``; anything unusable is counted in health, nothing raises."""
        if sender is not None and sender[0] != self._server_ip:
            self._health.bad(f"packet from {sender[0]}:{sender[1]} ignored (server is {self._server_ip})")
            return
        try:
            self._packet(data, host_time_ns)
        except NatNetError as exc:
            self._health.bad(str(exc))
        except Exception as exc:  # never let one datagram end the receiver: count it and go on
            self._health.bad(f"unusable packet: {type(exc).__name__}: {exc}")

    def _packet(self, data: bytes, host_time_ns: int) -> None:
        packet = split_packet(data)
        if packet.message_id == NAT_SERVERINFO:
            info = parse_server_info(packet.payload)
            try:
                check_version(info.version)
            except NatNetError as exc:
                self._refused_info = exc
                raise
            if self._info is not None and info.version != self._info.version:
                raise NatNetError(f"server info with NatNet {info.version[0]}.{info.version[1]} ignored: the server "
                                  f"connected with {self._info.version[0]}.{self._info.version[1]}")  # fmt: skip
            self._info = info
            self._got_info.set()
        elif self._info is None:
            return
        elif packet.message_id == NAT_MODELDEF:
            models = parse_model_definitions(packet.payload, self._info.version)
            with self._names_lock:
                self._names.update(models.rigid_bodies)
            self._got_models.set()
        elif packet.message_id == NAT_FRAMEOFDATA:
            self._frame(parse_frame(packet.payload, self._info.version), host_time_ns)

    def _frame(self, frame: MocapFrame, host_time_ns: int) -> None:
        if not self._health.frame(host_time_ns, frame.frame_number):
            return
        if frame.params & _MODELS_CHANGED:
            self._send(encode_packet(NAT_REQUEST_MODELDEF))
        assert self._info is not None
        t = frame_time_ns(frame, self._info.clock_frequency_hz)
        with self._names_lock:
            names = [self._names.get(b.id, str(b.id)) for b in frame.rigid_bodies]
        for body, name in zip(frame.rigid_bodies, names):
            pose = natnet_pose(body, name, t, host_time_ns, self.scale)
            self._health.pose(pose)
            self._put(pose)

    def _put(self, pose: RigidBodyPose) -> None:
        while True:
            try:
                self._queue.put_nowait(pose)
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()
                    self.overflow += 1
                except queue.Empty:
                    pass

    def rigid_bodies(self) -> list[str]:
        """Names from the model definitions, by id."""
        with self._names_lock:
            return [self._names[k] for k in sorted(self._names)]

    def poses(self) -> Iterator[RigidBodyPose]:
        """Poses in arrival order; ends after ``close``."""
        while True:
            try:
                pose = self._queue.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            if pose is None:
                return
            yield pose

    def health(self) -> TrackerHealth:
        return self._health.snapshot()

    def _close_sockets(self) -> None:
        for sock in self._sockets:
            sock.close()

    def close(self) -> None:
        """Stop the receiver and close the sockets. Idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._close_sockets()
        self._health.set_connected(False)
        self._put(None)  # type: ignore[arg-type]
