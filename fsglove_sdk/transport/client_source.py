"""``grpc://host:port``: glove frames from a ``fsglove serve`` server, as a ``Source``.

A stream thread connects, estimates the clock offset with a burst of NTP
exchanges, subscribes, and reconnects with exponential backoff whenever the
server or the network goes away. A control thread keeps probing the clock and
polling health. Every frame's host times (frame time, sample receive times)
are moved from the server's clock onto this process's ``time.monotonic_ns``
clock with the current offset estimate, slewed (at most 2 % of the time elapsed)
so that a new estimate never sends frame times back, and ``clock_offset_ns`` becomes
the IMU-device → local offset; device times are left as the IMU stamped them.

Sequence jumps, reconnects and server restarts are recorded as ``StreamGap``s.

Frames are asked for in the packed form (``PackedImus``); a server that predates
it sends ``ImuState``s, and either form is decoded.

Flow control: the stream is a ``Subscribe`` call under credit. The client grants
``window`` frames, and one more for each frame its consumer takes, so at most
``window`` frames are ever in flight or queued here: a consumer slower than the
glove gets the newest frames (the server drops the older ones and says so, and the
holes become gaps), never a growing backlog. A server without ``Subscribe`` is
streamed with ``StreamFrames`` instead.

Every wait has a deadline: when no frame arrives for ``idle_timeout_s`` (server
silent, unreachable or not streaming), ``frames()`` raises ``SourceIdleError``.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

import grpc
import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuHealth
from fsglove_sdk.frame_queue import FrameQueue
from fsglove_sdk.plugin_api import Source
from fsglove_sdk.transport._gen.fsglove.v1 import glove_pb2 as pb
from fsglove_sdk.transport.client import GloveClient, RemoteInfo, make_channel
from fsglove_sdk.transport.clock import ClockOffsetEstimator, SlewedOffset
from fsglove_sdk.transport.convert import PB_TO_HAND, MessageError, frame_from_message

log = logging.getLogger(__name__)

DEFAULT_PORT = 50051

_FATAL = (grpc.StatusCode.UNAUTHENTICATED, grpc.StatusCode.PERMISSION_DENIED, grpc.StatusCode.UNIMPLEMENTED)
"""Refusals that retrying cannot fix."""


DEFAULT_WINDOW = 4
"""Frames in flight or queued at most (40 ms at 100 Hz): what a slow consumer's newest frame can lag by, in frames.

Credit goes back two frames at a time, so four frames in flight sustain 100 Hz over a link with up to ~20 ms
round trip, with one credit message per two frames (each one costs the glove server a gRPC receive and a
thread wake-up); raise it (``window=``) for a slower link or a recorder that must not lose frames."""

DEFAULT_IDLE_S = 10.0
"""Silence after which ``frames()`` gives up, s."""


class TransportError(RuntimeError):
    """The stream cannot continue (refused token, incompatible server); the text says why."""


class _Credit:
    """The request stream of one ``Subscribe`` call: the first grant, then the consumer's.

    Credit goes back in steps of half the window, not frame by frame: half the messages
    (each one wakes threads on both ends), and the server still never has more than
    ``window`` frames out.
    """

    def __init__(self, window: int, max_batch: int = 0, packed: bool = True) -> None:
        self._grants: queue.SimpleQueue[int | None] = queue.SimpleQueue()
        self._first = pb.StreamCredit(frames=window, max_batch=max_batch, packed=packed)
        self._closed = False
        self._step = max(1, window // 2)
        self._owed = 0
        self._lock = threading.Lock()

    def grant(self, frames: int) -> None:
        with self._lock:
            self._owed += frames
            if self._owed < self._step:
                return
            frames, self._owed = self._owed, 0
        self._grants.put(frames)

    def close(self) -> None:
        self._closed = True
        self._grants.put(None)

    def __iter__(self) -> Iterator[pb.StreamCredit]:
        yield self._first
        while not self._closed:
            try:
                frames = self._grants.get(timeout=0.5)
            except queue.Empty:
                continue
            if frames is None:
                return
            yield pb.StreamCredit(frames=frames)


@dataclass(frozen=True)
class StreamGap:
    """A hole in the frame sequence.

    Attributes:
        reason: ``"sequence"`` (frames lost in flight or to a full server queue),
            ``"reconnect"`` (connection lost and re-established to the same server),
            ``"server_restart"`` (a new server session; ``missing`` estimated from time).
        after_seq / next_seq: Last frame seq before and first after the gap.
        missing: Frames lost.
        start_ns / end_ns: Local frame times of the frames either side, ns.
    """

    reason: str
    after_seq: int
    next_seq: int
    missing: int
    start_ns: int
    end_ns: int


class LatencyStats:
    """Recent latencies in a ring buffer (ns) with percentile summaries."""

    def __init__(self, capacity: int = 10_000) -> None:
        self._values: deque[int] = deque(maxlen=capacity)
        self.count = 0

    def add(self, latency_ns: int) -> None:
        self._values.append(latency_ns)
        self.count += 1

    def percentile_ms(self, q: float) -> float:
        """``q``-th percentile (0..100) of the recent latencies, ms; NaN when empty."""
        if not self._values:
            return float("nan")
        return float(np.percentile(np.fromiter(self._values, dtype=np.int64), q)) / 1e6

    def summary(self) -> dict[str, float]:
        """``p50_ms``, ``p99_ms``, ``max_ms`` over the buffer and the total ``count``."""
        return {
            "p50_ms": self.percentile_ms(50),
            "p99_ms": self.percentile_ms(99),
            "max_ms": self.percentile_ms(100),
            "count": float(self.count),
        }


@dataclass
class TransportCounters:
    """What the client has seen. Frame counts are frames, times ns."""

    frames: int = 0
    batches: int = 0
    rejected: int = 0
    out_of_order: int = 0
    server_dropped: int = 0
    local_dropped: int = 0
    missing: int = 0
    reconnects: int = 0
    last_error: str = ""


class GrpcGloveSource(Source):
    """Frames from a remote glove server.

    Args:
        target: ``host:port``.
        token: Shared token of the server, if it wants one.
        tls: Use TLS; ``root_certs`` (PEM) signs the server certificate (system roots if ``None``),
            ``server_name`` overrides the name checked against it.
        queue_frames: Frames buffered for ``frames()``; past that the oldest are dropped and counted.
        window: Frames in flight or queued at most (flow-control credit); larger for lossless
            recording over a high-latency link, smaller for fresher frames.
        idle_timeout_s: ``frames()`` raises ``SourceIdleError`` after this long without a frame, s.
        reconnect_min_s / reconnect_max_s: Backoff range between connection attempts, s.
        clock_interval_s: Period of clock probes, s; ``clock_burst`` probes run at each connect.
        health_interval_s: Period of health polls, s.
        start: Connect now (else call ``start()``).
    """

    name = "grpc"
    description = "frames from an fsglove serve server (grpc://host:port?token=...)"

    def __init__(
        self,
        target: str,
        *,
        token: str | None = None,
        tls: bool = False,
        root_certs: bytes | None = None,
        server_name: str | None = None,
        queue_frames: int = 1000,
        window: int = DEFAULT_WINDOW,
        idle_timeout_s: float = DEFAULT_IDLE_S,
        reconnect_min_s: float = 0.1,
        reconnect_max_s: float = 5.0,
        clock_interval_s: float = 1.0,
        clock_burst: int = 8,
        health_interval_s: float = 1.0,
        start: bool = True,
    ) -> None:
        if not target or ":" not in target:
            raise ValueError(f"grpc source needs host:port, got {target!r}")
        if window < 1:
            raise ValueError(f"grpc source: window must be >= 1 frame, got {window}")
        self.target = target
        self._token = token
        self._tls = tls
        self._root_certs = root_certs
        self._server_name = server_name
        self._reconnect = (reconnect_min_s, reconnect_max_s)
        self._clock_interval = clock_interval_s
        self._clock_burst = max(1, clock_burst)
        self._health_interval = health_interval_s
        self.counters = TransportCounters()
        self.gaps: list[StreamGap] = []
        self.frame_latency = LatencyStats()
        """Local receive time minus the frame's time (server frame time mapped onto the local clock)."""
        self.sample_latency = LatencyStats()
        """Local receive time minus the earliest fresh sample's server receive time (mapped)."""
        self.clock = ClockOffsetEstimator()
        self.shift = SlewedOffset()
        """The server → local offset applied to frames: ``clock``'s estimate, slewed so frame times never step back."""
        self.remote_info: RemoteInfo | None = None
        self._health = [ImuHealth(imu=k) for k in range(NUM_IMUS)]
        self._queue: FrameQueue[GloveFrame] = FrameQueue(queue_frames, idle_timeout_s, f"grpc://{target}")
        self._window = int(window)
        self._credit: _Credit | None = None
        self._closed = threading.Event()
        self._connected = threading.Event()
        self._client: GloveClient | None = None
        self._call: grpc.Call | None = None
        self._session = 0
        self._identity: tuple[str, HandSide | None] | None = None  # (glove id, hand) of the first server
        self._last: tuple[int, int, int] | None = None  # (session, seq, local frame time)
        self._reconnected = False
        self._period_ns = 0.0
        self._legacy = False
        self._threads: list[threading.Thread] = []
        if start:
            self.start()

    @classmethod
    def from_spec(cls, spec: str) -> "GrpcGloveSource":
        """``//host:port?token=T&token_file=F&tls=1&ca=ca.pem&server_name=N&queue=1000&window=3&idle=10``."""
        parts = urlsplit("grpc:" + spec.strip())
        if not parts.hostname:
            raise ValueError(f"grpc source {spec!r}: expected //host:port")
        try:
            port = parts.port or DEFAULT_PORT
        except ValueError as exc:
            raise ValueError(f"grpc source {spec!r}: {exc}") from None
        q = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
        known = {"token", "token_file", "tls", "ca", "server_name", "queue", "window", "idle"}
        unknown = sorted(set(q) - known)
        if unknown:
            raise ValueError(f"grpc source {spec!r}: unknown option(s) {unknown}; known: {sorted(known)}")
        token = q.get("token") or None
        if "token_file" in q:
            from fsglove_sdk.transport.server import read_token_file

            token = read_token_file(q["token_file"])
        root = None
        if "ca" in q:
            try:
                with open(q["ca"], "rb") as fh:
                    root = fh.read()
            except OSError as exc:
                raise ValueError(f"grpc source: ca file {q['ca']}: {exc.strerror or exc}") from None
        tls = q.get("tls", "0").lower() in ("1", "true", "yes") or root is not None
        host = parts.hostname if ":" not in parts.hostname else f"[{parts.hostname}]"
        try:
            queue_frames = int(q.get("queue", 1000))
            window = int(q.get("window", DEFAULT_WINDOW))
            idle = float(q.get("idle", DEFAULT_IDLE_S))
        except ValueError:
            raise ValueError(f"grpc source {spec!r}: queue and window must be integers, idle a number of seconds") from None
        if not (queue_frames >= 1 and window >= 1 and idle > 0 and not math.isnan(idle)):
            raise ValueError(f"grpc source {spec!r}: queue and window must be >= 1 and idle > 0 s")
        return cls(f"{host}:{port}", token=token, tls=tls, root_certs=root, server_name=q.get("server_name"),
                   queue_frames=queue_frames, window=window, idle_timeout_s=idle)  # fmt: skip

    def start(self) -> None:
        """Start the stream and control threads."""
        if self._threads or self._closed.is_set():
            return
        for fn, name in ((self._run_stream, "fsglove-grpc-stream"), (self._run_control, "fsglove-grpc-control")):
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def wait_connected(self, timeout_s: float) -> bool:
        """True once a stream is open (within ``timeout_s``)."""
        return self._connected.wait(timeout_s)

    def frames(self) -> Iterator[GloveFrame]:
        """Frames in order across reconnects; ends on ``close()``.

        Raises ``TransportError`` if refused, ``SourceIdleError`` after ``idle_timeout_s`` without a frame.
        Each frame taken earns the server's credit for one more.
        """
        for frame in self._queue:
            credit = self._credit
            if credit is not None:
                credit.grant(1)
            yield frame

    def health(self) -> list[ImuHealth]:
        """Last polled per-IMU health of the remote glove (16 entries, ``last_seen_ns`` on the local clock)."""
        return list(self._health)

    def close(self) -> None:
        """Cancel the stream, close the channel and join the threads. Idempotent."""
        if self._closed.is_set():
            return
        self._closed.set()
        call = self._call
        if call is not None:
            call.cancel()
        for t in self._threads:
            t.join(5.0)
        self._queue.close()

    def _client_for(self) -> GloveClient:
        channel = make_channel(self.target, tls=self._tls, root_certs=self._root_certs, server_name=self._server_name)
        return GloveClient(channel, self._token)

    def _run_stream(self) -> None:
        delay = self._reconnect[0]
        while not self._closed.is_set():
            client = self._client_for()
            reason = "server ended the stream"
            try:
                info = client.info()
                identity = (info.glove_id, info.hand)
                if info.glove_id and info.hand is not None:  # a server reports them once its first frame is in
                    if self._identity is not None and identity != self._identity:
                        raise TransportError(f"grpc://{self.target}: a different glove answers at this address (was "
                                             f"{_glove_name(self._identity)}, now {_glove_name(identity)}); its frames "
                                             "are not mixed into this stream: reconnect to use it")  # fmt: skip
                    self._identity = identity
                if info.session_id != self._session:
                    self.clock = ClockOffsetEstimator()
                    self.shift.reset()
                    self._session = info.session_id
                self.remote_info = info
                for _ in range(self._clock_burst):
                    self._probe(client)
                self._client = client
                call = self._open_stream(client)
                self._call = call
                if self._closed.is_set():
                    call.cancel()
                sub_dropped = 0
                self._connected.set()
                for batch in call:
                    sub_dropped = self._on_batch(batch, info, sub_dropped)
                    delay = self._reconnect[0]
            except grpc.RpcError as exc:
                code = exc.code()
                if self._closed.is_set() or code == grpc.StatusCode.CANCELLED:
                    break
                if code in _FATAL:
                    self._fail(TransportError(f"grpc://{self.target}: refused ({code.name}): {exc.details()}"))
                    break
                reason = f"{code.name}: {exc.details()}" + _tls_hint(self._tls, exc.details() or "")
            except TransportError as exc:
                self._fail(exc)
                break
            finally:
                self._connected.clear()
                self._client = None
                self._call = None
                if self._credit is not None:
                    self._credit.close()
                    self._credit = None
                client.channel.close()
            if self._closed.is_set():
                break
            self.counters.reconnects += 1
            self.counters.last_error = reason
            self._reconnected = True
            log.warning("grpc://%s: %s; reconnecting in %.2f s", self.target, reason, delay)
            self._closed.wait(delay)
            delay = min(delay * 2.0, self._reconnect[1])

    def _open_stream(self, client: GloveClient) -> "grpc.Call":
        """``Subscribe`` under credit; ``StreamFrames`` when the server predates it."""
        if self.remote_info is not None and not self._legacy:
            credit = _Credit(self._window)
            call = client.subscribe(iter(credit))
            self._call = call  # so close() can cancel it while it waits for the first batch
            if self._closed.is_set():
                call.cancel()
            try:
                # The first batch (or the refusal) tells whether the server knows Subscribe.
                first = next(call)
            except grpc.RpcError as exc:
                credit.close()
                if exc.code() != grpc.StatusCode.UNIMPLEMENTED:
                    raise
                self._legacy = True
            except StopIteration:
                credit.close()
                return iter(())
            else:
                self._credit = credit
                return _Prepended(first, call)
        return client.stream(packed=True)

    def _run_control(self) -> None:
        next_health = 0.0
        while not self._closed.wait(self._clock_interval):
            client = self._client
            if client is None:
                continue
            try:
                self._probe(client)
                now = time.monotonic()
                if now >= next_health:
                    shift = self.clock.offset_at(time.monotonic_ns())
                    self._health = client.health(shift)
                    next_health = now + self._health_interval
            except grpc.RpcError:
                continue  # the stream thread sees the same failure and reconnects
            except MessageError as exc:
                self.counters.last_error = str(exc)
            except ValueError:
                continue  # "closed channel": close() or a reconnect replaced it between two calls

    def _probe(self, client: GloveClient) -> None:
        ex = client.clock_exchange()
        self.clock.add(ex.t1, ex.t2, ex.t3, ex.t4)

    def _on_batch(self, batch: pb.FrameBatch, info: RemoteInfo, sub_dropped: int) -> int:
        t_recv = time.monotonic_ns()
        c = self.counters
        c.batches += 1
        if batch.dropped_frames > sub_dropped:
            c.server_dropped += batch.dropped_frames - sub_dropped
            sub_dropped = batch.dropped_frames
        target = self.clock.offset_at(t_recv)
        shift = self.shift.apply(target, batch.frames[0].frame_time_ns) if batch.frames else target
        glove_id = batch.glove_id or info.glove_id or "glove"
        hand = PB_TO_HAND.get(batch.hand) or info.hand or HandSide.RIGHT
        if self._identity is None:
            self._identity = (glove_id, hand)
        elif (glove_id, hand) != self._identity:
            raise TransportError(f"grpc://{self.target}: a different glove answers at this address (was "
                                 f"{_glove_name(self._identity)}, now {_glove_name((glove_id, hand))}); its frames are "
                                 "not mixed into this stream: reconnect to use it")  # fmt: skip
        refused = 0
        for msg in batch.frames:
            try:
                frame = frame_from_message(msg, glove_id, hand, shift)
            except MessageError as exc:
                c.rejected += 1
                c.last_error = str(exc)
                log.warning("grpc://%s: rejected frame: %s", self.target, exc)
                refused += 1
                continue
            if not self._check_order(batch.session_id, frame, info):
                refused += 1
                continue
            c.frames += 1
            self.frame_latency.add(t_recv - frame.frame_time_ns)
            fresh = [s.host_time_ns for k, s in enumerate(frame.samples) if s is not None and frame.fresh[k]]
            if fresh:
                self.sample_latency.add(t_recv - min(fresh))
            self._put(frame)
        if refused and self._credit is not None:
            self._credit.grant(refused)  # no consumer will take these: their credit comes back now
        return sub_dropped

    def _check_order(self, session: int, frame: GloveFrame, info: RemoteInfo) -> bool:
        last = self._last
        if last is not None:
            last_session, last_seq, last_time = last
            if session == last_session:
                if frame.seq <= last_seq:
                    self.counters.out_of_order += 1
                    return False
                missing = frame.seq - last_seq - 1
                reason = "reconnect" if self._reconnected else "sequence"
            else:
                period = 1e9 / info.rate_hz if info.rate_hz else self._period_ns
                missing = max(0, int(round((frame.frame_time_ns - last_time) / period)) - 1) if period else 0
                reason = "server_restart"
            if missing > 0 or reason == "server_restart":
                self.gaps.append(StreamGap(reason, last_seq, frame.seq, missing, last_time, frame.frame_time_ns))
                self.counters.missing += missing
            elif last_time < frame.frame_time_ns < last_time + 1_000_000_000:
                # Running frame period, for sizing restart gaps when the server does not report a rate.
                dt = frame.frame_time_ns - last_time
                self._period_ns = dt if self._period_ns == 0.0 else 0.95 * self._period_ns + 0.05 * dt
        self._reconnected = False
        self._last = (session, frame.seq, frame.frame_time_ns)
        return True

    def _put(self, frame: GloveFrame) -> None:
        self._queue.put(frame)
        self.counters.local_dropped = self._queue.dropped

    def _fail(self, error: TransportError) -> None:
        log.error("%s", error)
        self._queue.close(error)


def _glove_name(identity: tuple[str, HandSide | None]) -> str:
    glove_id, hand = identity
    return f"{hand.value if hand else 'unknown'}-hand glove {glove_id or '(no id)'!r}"


def _tls_hint(tls: bool, details: str) -> str:
    """What a TLS/plaintext mismatch looks like from this side, said in words."""
    if tls and "WRONG_VERSION_NUMBER" in details:
        return " (the server does not speak TLS: connect without tls/ca, or start it with --tls-cert/--tls-key)"
    if not tls and "Socket closed" in details:
        return " (if the server uses TLS, connect with ?ca=CERT.pem or ?tls=1)"
    return ""


class _Prepended:
    """A streaming call with its first message already taken: iterates it again, cancels the call."""

    def __init__(self, first: pb.FrameBatch, call: "grpc.Call") -> None:
        self._first: pb.FrameBatch | None = first
        self._call = call

    def __iter__(self) -> Iterator[pb.FrameBatch]:
        if self._first is not None:
            first, self._first = self._first, None
            yield first
        yield from self._call

    def cancel(self) -> bool:
        return self._call.cancel()
