"""Thin client of ``fsglove.v1.GloveService``: channel setup, auth metadata and the control calls."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import grpc

from fsglove_sdk.datamodel import HandSide, ImuHealth
from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2 as pb
from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2_grpc as pb_grpc
from fsglove_sdk.transport.clock import ClockExchange
from fsglove_sdk.transport.convert import PB_TO_HAND, health_from_message

CHANNEL_OPTIONS = (
    ("grpc.keepalive_time_ms", 10_000),
    ("grpc.keepalive_timeout_ms", 5_000),
    ("grpc.keepalive_permit_without_calls", 1),
    ("grpc.http2.max_pings_without_data", 0),
    ("grpc.max_receive_message_length", 16 * 1024 * 1024),
)


@dataclass(frozen=True)
class RemoteInfo:
    """``Info`` as the client sees it; ``hand`` is ``None`` when the server does not know yet."""

    glove_id: str
    hand: HandSide | None
    rate_hz: int
    mode: str
    imu_map: tuple[tuple[int, str, int], ...]
    setup_state: str
    session_id: int
    streaming: bool
    server_version: str
    source: str
    clients: int


def make_channel(target: str, *, tls: bool = False, root_certs: bytes | None = None, server_name: str | None = None) -> grpc.Channel:
    """An insecure or TLS channel to ``host:port`` with keepalive.

    ``root_certs`` is the PEM bundle that signs the server certificate (system roots when ``None``);
    ``server_name`` overrides the host name checked against the certificate.
    """
    options = list(CHANNEL_OPTIONS)
    if not tls:
        return grpc.insecure_channel(target, options=options)
    if server_name:
        options.append(("grpc.ssl_target_name_override", server_name))
    return grpc.secure_channel(target, grpc.ssl_channel_credentials(root_certificates=root_certs), options=options)


class GloveClient:
    """Control calls on one channel. Every call raises ``grpc.RpcError`` on failure.

    Args:
        channel: From ``make_channel``.
        token: Shared token sent as ``authorization: Bearer <token>``; ``None`` sends none.
        timeout_s: Deadline of unary calls, s.
    """

    def __init__(self, channel: grpc.Channel, token: str | None = None, timeout_s: float = 2.0) -> None:
        self.channel = channel
        self.stub = pb_grpc.GloveServiceStub(channel)
        self.metadata = (("authorization", f"Bearer {token}"),) if token else ()
        self.timeout_s = timeout_s

    def info(self) -> RemoteInfo:
        r = self.stub.Info(pb.InfoRequest(), timeout=self.timeout_s, metadata=self.metadata)
        return RemoteInfo(
            glove_id=r.glove_id,
            hand=PB_TO_HAND.get(r.hand),
            rate_hz=r.rate_hz,
            mode=r.mode,
            imu_map=tuple((p.imu, p.port, p.baud) for p in r.imu_map),
            setup_state=r.setup_state,
            session_id=r.session_id,
            streaming=r.streaming,
            server_version=r.server_version,
            source=r.source,
            clients=r.clients,
        )

    def health(self, shift_ns: int = 0) -> list[ImuHealth]:
        """Per-IMU health, ``last_seen_ns`` moved onto the local clock by ``shift_ns``."""
        r = self.stub.Health(pb.HealthRequest(), timeout=self.timeout_s, metadata=self.metadata)
        return [health_from_message(h, shift_ns) for h in r.imus]

    def start(self) -> bool:
        return self.stub.Start(pb.StartRequest(), timeout=self.timeout_s, metadata=self.metadata).streaming

    def stop(self) -> bool:
        return self.stub.Stop(pb.StopRequest(), timeout=self.timeout_s, metadata=self.metadata).streaming

    def imu_setup(self, imus: list[int] | None = None, rate_hz: int = 0, baud: int = 0, mode: str = "") -> pb.ImuSetupResponse:
        req = pb.ImuSetupRequest(imus=imus or [], rate_hz=rate_hz, baud=baud, mode=mode)
        return self.stub.ImuSetup(req, timeout=max(self.timeout_s, 30.0), metadata=self.metadata)

    def clock_exchange(self) -> ClockExchange:
        """One NTP exchange: ``t1``/``t4`` from ``time.monotonic_ns``, ``t2``/``t3`` from the server."""
        t1 = time.monotonic_ns()
        r = self.stub.Clock(pb.ClockRequest(client_send_ns=t1), timeout=self.timeout_s, metadata=self.metadata)
        t4 = time.monotonic_ns()
        return ClockExchange(t1, r.server_receive_ns, r.server_transmit_ns, t4)

    def stream(self, max_batch: int = 0, packed: bool = False) -> "grpc.Call | Iterator[pb.FrameBatch]":
        """The frame stream call (iterate it for batches; ``cancel()`` ends it); ``packed`` asks for ``PackedImus``."""
        return self.stub.StreamFrames(pb.StreamRequest(max_batch=max_batch, packed=packed), metadata=self.metadata)

    def subscribe(self, credit: "Iterator[pb.StreamCredit]") -> "grpc.Call | Iterator[pb.FrameBatch]":
        """The flow-controlled frame stream: the server sends only the frames ``credit`` grants."""
        return self.stub.Subscribe(credit, metadata=self.metadata)
