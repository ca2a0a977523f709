"""A minimal NatNet server: answers connect and model-definition requests, streams frames.

It is what the simulated tracker speaks through, so a NatNet client reads simulator
truth over real UDP sockets. Unicast frames go to every client that connected, from
the command socket; with a multicast group they go to ``group:data_port``.
"""

from __future__ import annotations

import socket
import threading

from fsglove_trackers.natnet_protocol import (
    NAT_CONNECT,
    NAT_DISCONNECT,
    NAT_REQUEST,
    NAT_REQUEST_MODELDEF,
    NAT_UNRECOGNIZED_REQUEST,
    MocapFrame,
    NatNetError,
    Version,
    check_version,
    encode_frame,
    encode_model_definitions,
    encode_packet,
    encode_server_info,
    split_packet,
)


class NatNetServer:
    """Serves NatNet on ``host:command_port`` (0 picks a free port; see ``address``).

    Args:
        rigid_bodies: id → name, sent as the model definitions.
        host: Address to bind.
        command_port: Command port.
        natnet_version: Bitstream version the frames are encoded in.
        clock_frequency_hz: Tick rate of the frame stamps, announced in the server info.
        multicast_group: Stream frames to this group instead of to the connected clients.
        data_port: Port of the multicast stream.
    """

    def __init__(
        self,
        rigid_bodies: dict[int, str],
        host: str = "127.0.0.1",
        command_port: int = 0,
        natnet_version: tuple[int, int, int, int] = (4, 1, 0, 0),
        clock_frequency_hz: int = 1_000_000_000,
        multicast_group: str | None = None,
        data_port: int = 1511,
    ) -> None:
        self.version: Version = (natnet_version[0], natnet_version[1])
        check_version(self.version)
        self.rigid_bodies = dict(rigid_bodies)
        self.natnet_version = natnet_version
        self.clock_frequency_hz = int(clock_frequency_hz)
        self.multicast_group = multicast_group
        self.data_port = int(data_port)
        self.bad_requests = 0
        self._clients: list[tuple[str, int]] = []
        self._lock = threading.Lock()
        self._connected = threading.Condition(self._lock)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            self._sock.bind((host, command_port))
            self._sock.settimeout(0.1)
            if multicast_group is not None:
                self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
                self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        except BaseException:
            self._sock.close()
            raise
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="fsglove-natnet-server", daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` of the command socket."""
        return self._sock.getsockname()

    @property
    def clients(self) -> list[tuple[str, int]]:
        with self._lock:
            return list(self._clients)

    def wait_for_client(self, timeout_s: float) -> bool:
        """Block until at least one client connected; False on timeout."""
        with self._connected:
            return self._connected.wait_for(lambda: bool(self._clients), timeout_s)

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                packet = split_packet(data)
            except NatNetError:
                self.bad_requests += 1
                continue
            self._answer(packet.message_id, addr)

    def _answer(self, message_id: int, addr: tuple[str, int]) -> None:
        if message_id == NAT_CONNECT:
            with self._connected:
                if addr not in self._clients:
                    self._clients.append(addr)
                self._connected.notify_all()
            info = encode_server_info("fsglove-natnet-sim", (0, 1, 0, 0), self.natnet_version, self.clock_frequency_hz,
                                      self.data_port, self.multicast_group)  # fmt: skip
            self._reply(info, addr)
        elif message_id == NAT_REQUEST_MODELDEF:
            self._reply(encode_model_definitions(self.rigid_bodies, self.version), addr)
        elif message_id == NAT_DISCONNECT:
            with self._lock:
                if addr in self._clients:
                    self._clients.remove(addr)
        elif message_id == NAT_REQUEST:
            self._reply(encode_packet(NAT_UNRECOGNIZED_REQUEST), addr)

    def _reply(self, packet: bytes, addr: tuple[str, int]) -> None:
        try:
            self._sock.sendto(packet, addr)
        except OSError:
            self.bad_requests += 1

    def send_frame(self, frame: MocapFrame) -> int:
        """Encode and send one frame; returns how many destinations it went to."""
        return self.send_raw(encode_frame(frame, self.version))

    def send_raw(self, packet: bytes) -> int:
        """Send an already encoded packet to the frame destinations."""
        targets = [(self.multicast_group, self.data_port)] if self.multicast_group else self.clients
        sent = 0
        for addr in targets:
            try:
                self._sock.sendto(packet, addr)
                sent += 1
            except OSError:
                continue
        return sent

    def close(self) -> None:
        """Stop serving and close the socket. Idempotent."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()
