"""The glove gRPC server: any ``Source`` → ``fsglove.v1.GloveService``.

One pump thread reads the source, serializes each frame once per wire form
(``imus`` for clients that did not ask for more, ``packed`` for those that did,
each built only while some client wants it) and offers it to every subscriber.
A source with ``packed_frames()`` (the serial glove) is read in that form, so the
server path builds no per-sample objects. Each streaming client has its own bounded queue: when a
client reads too slowly its oldest frames are dropped and counted, and the
count travels to that client in every batch; the pump and the other clients
never wait for it.

A server given a ``source_factory`` can rebuild its source from a new config:
``ImuSetup`` closes the source (releasing the serial ports), sends the AT setup
and swaps in the rebuilt source while the streams stay open. Frame numbers carry
on across the swap, skipping the frames the pause cost, so clients see a gap.

Imports stay on the SBC budget: standard library, numpy, grpcio, protobuf.
"""

from __future__ import annotations

import dataclasses
import hmac
import logging
import math
import os
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent import futures
from dataclasses import dataclass, field
from typing import Any

import grpc

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuHealth
from fsglove_sdk.plugin_api import Source
from fsglove_sdk.sync import PackedFrame
from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2 as pb
from fsglove_sdk.transport.convert import HAND_TO_PB, encode_batch, frame_bytes, health_to_message, packed_frame_bytes

log = logging.getLogger(__name__)

SERVER_VERSION = "fsglove.v1/0.1.0"
SERVICE = "fsglove.v1.GloveService"
AUTH_KEY = "authorization"

DEFAULT_QUEUE_FRAMES = 200
"""Frames a client may fall behind before its oldest are dropped (2 s at 100 Hz)."""

DEFAULT_MAX_BATCH = 32
"""Most frames sent in one ``FrameBatch``."""

SUBSCRIBE_QUEUE_FRAMES = 16
"""Frames kept for a ``Subscribe`` client while it has no credit (its newest are sent when credit comes)."""

KEEPALIVE_OPTIONS = (
    ("grpc.keepalive_time_ms", 10_000),
    ("grpc.keepalive_timeout_ms", 5_000),
    ("grpc.keepalive_permit_without_calls", 1),
    ("grpc.http2.min_ping_interval_without_data_ms", 5_000),
    ("grpc.http2.max_pings_without_data", 0),
)
"""HTTP/2 pings every 10 s so a vanished Wi-Fi peer is noticed within ~15 s."""

EXCLUSIVE_PORT = (("grpc.so_reuseport", 0),)
"""gRPC turns SO_REUSEPORT on by default: a second server on the port would then start and take half the clients."""


def parse_bind(bind: str) -> tuple[str, int]:
    """``(host, port)`` of ``host:port`` (``[v6]:port`` too); ``ValueError`` naming what is wrong."""
    host, sep, port_text = bind.rpartition(":")
    if not sep or not host:
        raise ValueError(f"bind address {bind!r}: expected host:port, e.g. 127.0.0.1:50051")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"bind address {bind!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"bind address {bind!r}: port {port} is outside 0..65535")
    return host.strip("[]"), port


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) is reachable only from this machine."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_tls_pair(cert: bytes, key: bytes) -> None:
    """``ValueError`` saying precisely what is wrong with a PEM certificate chain and private key."""
    import ssl
    import tempfile

    if b"-----BEGIN CERTIFICATE-----" not in cert:
        raise ValueError("TLS certificate: not a PEM certificate (no 'BEGIN CERTIFICATE' block)")
    if b"PRIVATE KEY-----" not in key:
        raise ValueError("TLS key: not a PEM private key (no 'BEGIN ... PRIVATE KEY' block)")
    with tempfile.TemporaryDirectory() as folder:
        cert_path, key_path = os.path.join(folder, "cert.pem"), os.path.join(folder, "key.pem")
        for path, data in ((cert_path, cert), (key_path, key)):
            with open(os.open(path, os.O_WRONLY | os.O_CREAT, 0o600), "wb") as fh:
                fh.write(data)
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        try:
            context.load_cert_chain(cert_path, key_path, password=lambda: b"")
        except ssl.SSLError as exc:
            if exc.reason == "KEY_VALUES_MISMATCH":
                raise ValueError("TLS key does not match the certificate (they are not one key pair)") from None
            raise ValueError(f"TLS certificate or key unreadable ({exc.reason or exc}); an encrypted key is not supported") from None

_WAIT_S = 0.25
"""How long a stream handler waits for frames before rechecking that its client is alive."""


@dataclass(frozen=True)
class ServerInfo:
    """What ``Info`` reports about the glove behind the server.

    Attributes:
        glove_id / hand: Identity; when empty, taken from the frames streamed.
        rate_hz: Nominal frame rate, Hz (0 = unknown).
        mode: ``"9axis"`` / ``"6axis"`` / ``""``.
        imu_map: ``(imu, port url, baud)`` per configured IMU.
        source: Human-readable name of what the server reads.
    """

    glove_id: str = ""
    hand: HandSide | None = None
    rate_hz: int = 0
    mode: str = ""
    imu_map: tuple[tuple[int, str, int], ...] = ()
    source: str = ""

    @classmethod
    def from_config(cls, config: object, source: str = "") -> "ServerInfo":
        """From a ``GloveConfig`` (duck-typed so this module does not import the driver)."""
        ports = getattr(config, "ports", ())
        return cls(
            glove_id=config.glove_id,
            hand=config.hand,
            rate_hz=int(config.rate_hz),
            mode=config.mode,
            imu_map=tuple((p.imu, p.url, config.port_baud(p)) for p in ports),
            source=source or f"serial:{getattr(config, 'source', '')}",
        )


SourceFactory = Callable[[Any], Source]
"""Builds a started source from a glove config (e.g. ``SerialGloveSource``)."""


class _Subscription:
    """One client's bounded frame queue. Drops oldest when full; counts the drops.

    With credit (``Subscribe``), at most the granted number of frames leave the queue;
    when the client has less credit than frames wait, the newest go and the older
    ones are dropped, so a slow client's frames stay fresh.
    """

    __slots__ = ("_queue", "_cond", "dropped", "closed", "credit", "packed")

    def __init__(self, maxlen: int, credit: float = math.inf, packed: bool = False) -> None:
        self._queue: deque[bytes] = deque(maxlen=maxlen)
        self._cond = threading.Condition()
        self.dropped = 0
        self.closed = False
        self.credit = credit
        self.packed = packed

    def grant(self, frames: int) -> None:
        with self._cond:
            self.credit += frames
            self._cond.notify()

    def put(self, item: bytes) -> None:
        with self._cond:
            if len(self._queue) == self._queue.maxlen:
                self.dropped += 1
            self._queue.append(item)
            self._cond.notify()

    def take(self, max_n: int, timeout_s: float) -> list[bytes]:
        with self._cond:
            if (not self._queue or self.credit < 1) and not self.closed:
                self._cond.wait(timeout_s)
            allowed = min(max_n, self.credit)
            while len(self._queue) > allowed:
                self._queue.popleft()
                self.dropped += 1
            n = len(self._queue)
            self.credit -= n
            return [self._queue.popleft() for _ in range(n)]

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


@dataclass
class _State:
    streaming: bool = True
    frames_published: int = 0
    setup_state: str = ""
    last_glove_id: str = ""
    last_hand: HandSide | None = None
    subscribers: list[_Subscription] = field(default_factory=list)


class GloveServer:
    """Serve ``source`` over gRPC.

    Args:
        source: Any ``Source``; the server owns it from ``start()`` and closes it in ``stop()``.
        bind: ``host:port`` to listen on (port 0 picks a free one; see ``port``).
        token: Shared secret; when set, calls must carry ``authorization: Bearer <token>``.
        tls_cert / tls_key: PEM server certificate chain and private key (bytes); both or neither.
        info: What ``Info`` reports; by default derived from ``source.config`` when it has one.
        queue_frames: Per-client queue length, frames.
        max_batch: Most frames per batch.
        max_clients: Concurrent streaming clients accepted; more are refused with RESOURCE_EXHAUSTED.
        clock: The server clock, ns; must be the clock the source stamps host times with.
        source_factory: Rebuilds the source from a new ``GloveConfig``; enables ``ImuSetup``
            for a source that exposes its ``config`` (serial gloves).
        setup_pause_s: Pause after each AT command during ``ImuSetup``, s.
    """

    def __init__(
        self,
        source: Source,
        bind: str = "127.0.0.1:50051",
        *,
        token: str | None = None,
        tls_cert: bytes | None = None,
        tls_key: bytes | None = None,
        info: ServerInfo | None = None,
        queue_frames: int = DEFAULT_QUEUE_FRAMES,
        max_batch: int = DEFAULT_MAX_BATCH,
        max_clients: int = 32,
        clock: Callable[[], int] = time.monotonic_ns,
        source_factory: SourceFactory | None = None,
        setup_pause_s: float = 0.1,
    ) -> None:
        if (tls_cert is None) != (tls_key is None):
            raise ValueError("TLS needs both a certificate and a key (got only one)")
        if token is not None and not token.strip():
            raise ValueError("token must not be empty")
        if queue_frames < 1 or max_batch < 1 or max_clients < 1:
            raise ValueError("queue_frames, max_batch and max_clients must be >= 1")
        self.source = source
        self.bind = bind
        self.session_id = secrets.randbits(63) | 1
        self.clock = clock
        self._token = token
        self._tls = (tls_cert, tls_key) if tls_cert is not None else None
        config = getattr(source, "config", None)
        if info is None and config is not None and hasattr(config, "ports"):
            info = ServerInfo.from_config(config)
        self.info = info or ServerInfo(source=type(source).__name__)
        self._queue_frames = queue_frames
        self._max_batch = max_batch
        self._max_clients = max_clients
        self._state = _State()
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._source_factory = source_factory
        self._setup_pause_s = setup_pause_s
        self._setup_lock = threading.Lock()
        self._swap = threading.Condition()
        self._reconfiguring = False
        self._last_frame: tuple[int, int, float] | None = None
        self._pump: threading.Thread | None = None
        self._server: grpc.Server | None = None
        self.port = 0

    @property
    def tls(self) -> bool:
        return self._tls is not None

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._state.subscribers)

    @property
    def frames_published(self) -> int:
        return self._state.frames_published

    def start(self) -> "GloveServer":
        """Bind, start serving and start the pump thread. Raises ``OSError`` when the address is unusable."""
        host, _ = parse_bind(self.bind)
        if self._tls is not None:
            check_tls_pair(self._tls[0], self._tls[1])
        interceptors = [_TokenInterceptor(self._token)] if self._token is not None else []
        server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=self._max_clients + 8, thread_name_prefix="fsglove-rpc"),
            handlers=[_handlers(self)],
            interceptors=interceptors,
            options=[*KEEPALIVE_OPTIONS, *EXCLUSIVE_PORT],
            maximum_concurrent_rpcs=self._max_clients + 8,
        )
        try:
            if self._tls is not None:
                creds = grpc.ssl_server_credentials([(self._tls[1], self._tls[0])])
                port = server.add_secure_port(self.bind, creds)
            else:
                port = server.add_insecure_port(self.bind)
        except RuntimeError:  # newer grpcio raises where older ones returned 0
            port = 0
        if port == 0:
            raise OSError(f"cannot listen on {self.bind}: the port is in use (another fsglove serve?) "
                          f"or {host} is not an address of this machine")  # fmt: skip
        self.port = port
        self._server = server
        server.start()
        self._pump = threading.Thread(target=self._run_pump, name="fsglove-serve-pump", daemon=True)
        self._pump.start()
        return self

    def stop(self, grace_s: float = 0.5) -> None:
        """End every stream, stop the gRPC server and close the source. Idempotent."""
        if self._stopping.is_set():
            return
        self._stopping.set()
        with self._swap:
            self._swap.notify_all()
        with self._lock:
            subs = list(self._state.subscribers)
        for sub in subs:
            sub.close()
        if self._server is not None:
            self._server.stop(grace_s).wait(grace_s + 1.0)
        self.source.close()
        if self._pump is not None:
            self._pump.join(2.0)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until ``stop()`` was called (True) or ``timeout_s`` passed (False)."""
        return self._stopping.wait(timeout_s)

    def __enter__(self) -> "GloveServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run_pump(self) -> None:
        try:
            while not self._stopping.is_set():
                source = self.source
                self._pump_source(source)
                if not self._await_swap(source):
                    break
        finally:
            with self._lock:
                subs = list(self._state.subscribers)
            for sub in subs:
                sub.close()

    def _pump_source(self, source: Source) -> None:
        state = self._state
        offset: int | None = None
        period_ns = 1e9 / self.info.rate_hz if self.info.rate_hz else 0.0
        packed = getattr(source, "packed_frames", None)
        try:
            for frame in packed() if packed is not None else source.frames():
                if self._stopping.is_set():
                    return
                if offset is None:
                    offset = self._seq_offset(frame)
                if offset:
                    frame = dataclasses.replace(frame, seq=frame.seq + offset)
                self._last_frame = (frame.seq, frame.frame_time_ns, period_ns)
                state.last_glove_id = frame.glove_id
                state.last_hand = frame.hand
                if not state.streaming:
                    continue
                self._publish(frame)
        except Exception as exc:  # a failing source ends the stream; clients see it and reconnect
            log.error("source %s failed: %s: %s", type(source).__name__, type(exc).__name__, exc)

    def _seq_offset(self, first: GloveFrame) -> int:
        """Renumbering for a rebuilt source's frames: continue after the last frame, skipping the
        frames the pause cost at the rate the stream had."""
        if self._last_frame is None:
            return 0
        last_seq, last_time, period = self._last_frame
        skipped = max(0, round((first.frame_time_ns - last_time) / period) - 1) if period else 0
        return last_seq + 1 + skipped - first.seq

    def _await_swap(self, ended: Source) -> bool:
        """After ``ended`` stopped yielding: True when a setup swapped in a new source to pump."""
        with self._swap:
            while self._reconfiguring and not self._stopping.is_set():
                self._swap.wait()
            return not self._stopping.is_set() and self.source is not ended

    def _publish(self, frame: GloveFrame | PackedFrame) -> None:
        self._state.frames_published += 1
        packed = classic = None
        with self._lock:
            subs = self._state.subscribers
        for sub in subs:
            if sub.packed:
                if packed is None:
                    packed = packed_frame_bytes(frame)
                sub.put(packed)
            else:
                if classic is None:
                    classic = frame_bytes(frame)
                sub.put(classic)

    def _subscribe(self, maxlen: int, credit: float = math.inf, packed: bool = False) -> _Subscription | None:
        with self._lock:
            if len(self._state.subscribers) >= self._max_clients or self._stopping.is_set():
                return None
            sub = _Subscription(maxlen, credit, packed)
            self._state.subscribers = [*self._state.subscribers, sub]
            return sub

    def _unsubscribe(self, sub: _Subscription) -> None:
        sub.close()
        with self._lock:
            self._state.subscribers = [s for s in self._state.subscribers if s is not sub]

    def _glove_identity(self) -> tuple[str, int]:
        glove_id = self.info.glove_id or self._state.last_glove_id
        hand = self.info.hand or self._state.last_hand
        return glove_id, HAND_TO_PB.get(hand, pb.HAND_UNSPECIFIED) if hand is not None else pb.HAND_UNSPECIFIED

    # RPC handlers -----------------------------------------------------------

    def stream_frames(self, request: pb.StreamRequest, context: grpc.ServicerContext):
        sub = self._subscribe(self._queue_frames, packed=request.packed)
        yield from self._serve(sub, request.max_batch, context)

    def subscribe_rpc(self, request_iterator, context: grpc.ServicerContext):
        """``Subscribe``: frames under the client's credit; a thread reads the credit stream."""
        first = next(request_iterator, None)
        if first is None:
            return
        sub = self._subscribe(SUBSCRIBE_QUEUE_FRAMES, credit=0, packed=first.packed)
        if sub is None:
            yield from self._serve(sub, 0, context)
            return
        sub.grant(first.frames)

        def read_credit() -> None:
            try:
                for credit in request_iterator:
                    sub.grant(credit.frames)
            except (grpc.RpcError, ValueError):
                pass  # the call ended; the handler sees the subscription closed
            finally:
                sub.close()

        threading.Thread(target=read_credit, name="fsglove-serve-credit", daemon=True).start()
        yield from self._serve(sub, first.max_batch, context)

    def _serve(self, sub: _Subscription | None, max_batch: int, context: grpc.ServicerContext):
        """Batches from ``sub`` until the client or the server goes away."""
        max_batch = min(max_batch or self._max_batch, self._max_batch)
        if sub is None:
            context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, f"server full: {self._max_clients} streaming clients")
        context.add_callback(sub.close)
        try:
            while not sub.closed:
                items = sub.take(max_batch, _WAIT_S)
                if not items:
                    continue
                glove_id, hand = self._glove_identity()
                header = pb.FrameBatch(
                    session_id=self.session_id,
                    dropped_frames=sub.dropped,
                    send_time_ns=self.clock(),
                    glove_id=glove_id,
                    hand=hand,
                )
                yield encode_batch(items, header)
        finally:
            self._unsubscribe(sub)

    def info_rpc(self, request: pb.InfoRequest, context: grpc.ServicerContext) -> pb.InfoResponse:
        glove_id, hand = self._glove_identity()
        return pb.InfoResponse(
            glove_id=glove_id,
            hand=hand,
            rate_hz=self.info.rate_hz,
            mode=self.info.mode,
            imu_map=[pb.ImuPort(imu=i, port=p, baud=b) for i, p, b in self.info.imu_map],
            setup_state=self._state.setup_state,
            session_id=self.session_id,
            streaming=self._state.streaming,
            server_version=SERVER_VERSION,
            source=self.info.source,
            clients=self.clients,
        )

    def health_rpc(self, request: pb.HealthRequest, context: grpc.ServicerContext) -> pb.HealthResponse:
        try:
            health = self.source.health()
        except Exception as exc:
            context.abort(grpc.StatusCode.INTERNAL, f"source health failed: {type(exc).__name__}: {exc}")
        return pb.HealthResponse(
            imus=[health_to_message(h) for h in _complete_health(health)],
            server_time_ns=self.clock(),
            frames_published=self._state.frames_published,
        )

    def start_rpc(self, request: pb.StartRequest, context: grpc.ServicerContext) -> pb.StreamingState:
        self._state.streaming = True
        return pb.StreamingState(streaming=True)

    def stop_rpc(self, request: pb.StopRequest, context: grpc.ServicerContext) -> pb.StreamingState:
        self._state.streaming = False
        return pb.StreamingState(streaming=False)

    def imu_setup_rpc(self, request: pb.ImuSetupRequest, context: grpc.ServicerContext) -> pb.ImuSetupResponse:
        for i, k in enumerate(request.imus):
            if k >= NUM_IMUS:
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, f"imus[{i}]: IMU index {k} outside 0..{NUM_IMUS - 1}")
        if request.mode not in ("", "9axis", "6axis"):
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, f"mode must be '9axis' or '6axis', got {request.mode!r}")
        config = getattr(self.source, "config", None)
        if self._source_factory is None or not hasattr(config, "ports"):
            context.abort(
                grpc.StatusCode.FAILED_PRECONDITION,
                f"IMU setup needs a server reading a serial glove (fsglove serve --config glove.toml); "
                f"this one reads {self.info.source!r}, whose IMUs it cannot configure",
            )
        from fsglove_sdk.transport.imu_setup import SetupError, plan_setup

        try:
            plan = plan_setup(config, list(request.imus), request.rate_hz, request.baud, request.mode)
        except SetupError as exc:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(exc))
        if not self._setup_lock.acquire(blocking=False):
            context.abort(grpc.StatusCode.ABORTED, "another IMU setup is running; retry when it has finished")
        try:
            return self._reconfigure(config, plan, context)
        finally:
            self._setup_lock.release()

    def _reconfigure(self, config: Any, plan: Any, context: grpc.ServicerContext) -> pb.ImuSetupResponse:
        from fsglove_sdk.transport.imu_setup import applied_config, send_all

        t0 = self.clock()
        old = self.source
        with self._swap:
            self._reconfiguring = True
        self._state.setup_state = f"running: {len(plan.targets)} IMUs, {plan.rate_hz} Hz, {plan.mode}"
        try:
            old.close()  # releases the ports; the pump waits in _await_swap
            outcomes = send_all(plan, self._setup_pause_s)
            new_config = applied_config(config, plan, outcomes)
            try:
                new = self._source_factory(new_config)
            except Exception as exc:
                self._state.setup_state = f"failed: cannot reopen the glove: {type(exc).__name__}: {exc}"
                log.error("%s", self._state.setup_state)
                context.abort(grpc.StatusCode.INTERNAL, self._state.setup_state)
            with self._swap:
                if self._stopping.is_set():
                    new.close()
                else:
                    self.source = new
                    self.info = ServerInfo.from_config(new_config, source=self.info.source)
        finally:
            with self._swap:
                self._reconfiguring = False
                self._swap.notify_all()
        failed = [o.target.imu for o in outcomes if not o.ok]
        self._state.setup_state = f"done: {len(outcomes) - len(failed)}/{len(outcomes)} IMUs ok" + (
            f", failed {failed}" if failed else ""
        )
        return pb.ImuSetupResponse(
            results=[
                pb.ImuSetupResult(
                    imu=o.target.imu,
                    port=o.target.url,
                    ok=o.ok,
                    message=o.message,
                    exchanges=[
                        pb.AtExchange(command=c.decode("ascii").strip(), replies=r)
                        for c, r in zip(o.result.sent, o.result.replies)
                    ]
                    if o.result is not None
                    else [],
                    baud=new_config.port_baud(new_config.port_for_imu(o.target.imu)),
                )
                for o in outcomes
            ],
            rate_hz=new_config.rate_hz,
            mode=new_config.mode,
            paused_ns=self.clock() - t0,
        )

    def clock_rpc(self, request: pb.ClockRequest, context: grpc.ServicerContext) -> pb.ClockResponse:
        t2 = self.clock()
        return pb.ClockResponse(client_send_ns=request.client_send_ns, server_receive_ns=t2, server_transmit_ns=self.clock())


def _complete_health(health: list[ImuHealth]) -> list[ImuHealth]:
    by_imu = {h.imu: h for h in health if 0 <= h.imu < NUM_IMUS}
    return [by_imu.get(k, ImuHealth(imu=k)) for k in range(NUM_IMUS)]


def _handlers(server: GloveServer) -> grpc.GenericRpcHandler:
    def unary(fn, req_cls):
        return grpc.unary_unary_rpc_method_handler(
            fn, request_deserializer=req_cls.FromString, response_serializer=lambda m: m.SerializeToString()
        )

    return grpc.method_handlers_generic_handler(
        SERVICE,
        {
            # Batches are spliced from pre-serialized frames, so the serializer is the identity.
            "StreamFrames": grpc.unary_stream_rpc_method_handler(
                server.stream_frames, request_deserializer=pb.StreamRequest.FromString, response_serializer=bytes
            ),
            "Subscribe": grpc.stream_stream_rpc_method_handler(
                server.subscribe_rpc, request_deserializer=pb.StreamCredit.FromString, response_serializer=bytes
            ),
            "Info": unary(server.info_rpc, pb.InfoRequest),
            "Health": unary(server.health_rpc, pb.HealthRequest),
            "Start": unary(server.start_rpc, pb.StartRequest),
            "Stop": unary(server.stop_rpc, pb.StopRequest),
            "ImuSetup": unary(server.imu_setup_rpc, pb.ImuSetupRequest),
            "Clock": unary(server.clock_rpc, pb.ClockRequest),
        },
    )


class _TokenInterceptor(grpc.ServerInterceptor):
    """Refuses every call whose ``authorization`` metadata is not ``Bearer <token>``."""

    def __init__(self, token: str) -> None:
        self._expected = f"Bearer {token}".encode()

        def deny(request: object, context: grpc.ServicerContext) -> None:
            context.abort(grpc.StatusCode.UNAUTHENTICATED, "missing or wrong token (authorization: Bearer <token>)")

        self._deny = grpc.unary_unary_rpc_method_handler(deny)

    def intercept_service(self, continuation, handler_call_details):
        for key, value in handler_call_details.invocation_metadata or ():
            if key == AUTH_KEY:
                got = value.encode() if isinstance(value, str) else value
                if hmac.compare_digest(got, self._expected):
                    return continuation(handler_call_details)
                break
        return self._deny


def read_token_file(path: str) -> str:
    """The token in ``path`` (surrounding whitespace stripped); ``ValueError`` naming the file if unusable."""
    try:
        with open(path, encoding="utf-8") as fh:
            token = fh.read().strip()
    except OSError as exc:
        raise ValueError(f"token file {path}: {exc.strerror or exc}") from None
    if not token:
        raise ValueError(f"token file {path}: empty")
    if os.name == "posix" and os.stat(path).st_mode & 0o077:
        log.warning("token file %s is readable by group/others; chmod 600 it", path)
    return token
