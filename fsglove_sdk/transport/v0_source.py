"""``fsglove-v0://host:18890``: frames from a glove running the original FSGlove hand_server (DESIGN §5).

The original server streams ``IMUPacketArrayStreamResponse``s of synced packets
keyed ``imu_<k>``. It ends a stream after about a second without data and stops
its sensor manager after 60 s without clients, so this source treats a stream
that ends as routine: it re-checks the FIFO status, calls ``SetFIFOStatus(true)``
when it is off, and reopens the stream (with backoff only when the server is
unreachable or refuses).

Times: ``sys_ticks`` is the Pi's wall clock (Unix ns). It is mapped onto this
process's ``time.monotonic_ns`` clock with a one-way offset estimate (sliding
minimum of receive minus send), so frame and sample host times are local. The
HI229 millisecond timestamps become ``device_time_ns``.

Sequence: a frame's ``seq`` follows the server's packet ``seq`` (moved past
the previous run's when the server restarts and its counter starts over), so lost
frames leave a hole. Every hole is a ``StreamGap`` in ``gaps`` (as the gRPC
source reports them): ``"sequence"`` (frames lost in flight), ``"reconnect"``
(across a stream that ended or a connection that failed), ``"server_restart"``
(the server's counter went back; ``missing`` estimated from time), ``"stall"``
(no frame for several periods although the counter did not move). Health
carries each IMU's recent rate and its lost samples (``gaps``); ``reconnects``
counts streams re-established after a failure, not failed attempts
(``counters.failed_attempts``), and ``last_error`` is cleared once data flows again.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

import grpc
import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, GloveFrame, HandSide, ImuHealth, ImuSample, ImuStatus
from fsglove_sdk.frame_queue import FrameQueue
from fsglove_sdk.plugin_api import Source
from fsglove_sdk.transport._gen.fsglove_v0 import imu_packet_pb2 as v0
from fsglove_sdk.transport._gen.fsglove_v0 import imu_packet_pb2_grpc as v0_grpc
from fsglove_sdk.transport.client_source import StreamGap
from fsglove_sdk.transport.clock import OneWayOffsetEstimator
from fsglove_sdk.transport.convert import QUAT_NORM_TOL

log = logging.getLogger(__name__)

DEFAULT_PORT = 18890

STALE_LIMIT_NS = 200_000_000
"""Age past which a carried-over IMU value is MISSING rather than STALE (as the synchronizer's default)."""

STALL_PERIODS = 5
"""A frame arriving this many periods after the previous one, with no sequence step missing, is a stall gap."""

RATE_WINDOW_NS = 1_000_000_000
"""Window of the per-IMU rate in health, ns."""

_KEY = re.compile(r"imu_(\d+)\Z")


class V0PacketError(ValueError):
    """One packet of the original server that cannot be used; the text names the key and the problem."""


def imu_index(key: str) -> int:
    """IMU index of a packet-map key ``imu_<k>``; ``V0PacketError`` for other keys or k outside 0..15."""
    m = _KEY.match(key)
    if m is None:
        raise V0PacketError(f"packet key {key!r}: expected 'imu_<k>'")
    k = int(m.group(1))
    if k >= NUM_IMUS:
        raise V0PacketError(f"packet key {key!r}: IMU index {k} outside 0..{NUM_IMUS - 1}")
    return k


def sample_from_packet(key: str, raw: v0.IMUPacketResponseRaw, shift_ns: int) -> ImuSample:
    """An ``ImuSample`` from one raw packet; ``shift_ns`` moves ``sys_ticks`` onto the local clock.

    Raises:
        V0PacketError: bad key, packet flagged invalid, non-finite or non-unit quaternion,
            non-finite vectors, or no receive time.
    """
    k = imu_index(key)
    if not raw.valid:
        raise V0PacketError(f"packet {key!r}: flagged invalid by the server")
    if raw.sys_ticks <= 0:
        raise V0PacketError(f"packet {key!r}: sys_ticks {raw.sys_ticks} is not a receive time")
    quat = np.array((raw.quat_w, raw.quat_x, raw.quat_y, raw.quat_z))
    if not np.all(np.isfinite(quat)):
        raise V0PacketError(f"packet {key!r}: quaternion {quat.tolist()} is not finite")
    norm = math.sqrt(float(quat @ quat))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise V0PacketError(f"packet {key!r}: quaternion norm {norm:.4g} is not 1 (tolerance {QUAT_NORM_TOL})")
    acc = np.array((raw.accel_x, raw.accel_y, raw.accel_z))
    gyro = np.array((raw.gyro_x, raw.gyro_y, raw.gyro_z))
    mag = np.array((raw.mag_x, raw.mag_y, raw.mag_z))
    for name, v in (("accel", acc), ("gyro", gyro), ("mag", mag)):
        if not np.all(np.isfinite(v)):
            raise V0PacketError(f"packet {key!r}: {name} {v.tolist()} is not finite")
    return ImuSample(
        imu=k,
        device_time_ns=int(raw.timestamp) * 1_000_000,
        host_time_ns=raw.sys_ticks + shift_ns,
        seq=raw.seq,
        quat=quat / norm,
        acc=acc,
        gyro=gyro,
        mag=mag,
    )


@dataclass
class V0Counters:
    """What the source has seen from the original server."""

    frames: int = 0
    responses: int = 0
    invalid_responses: int = 0
    rejected_packets: int = 0
    local_dropped: int = 0
    fifo_arms: int = 0
    stream_restarts: int = 0
    reconnects: int = 0
    failed_attempts: int = 0
    repeated_frames: int = 0
    last_error: str = ""


def _rate_hz(times: deque[int], now_ns: int) -> float:
    """Samples per second over the last ``RATE_WINDOW_NS`` of host receive times."""
    recent = [t for t in times if now_ns - t <= RATE_WINDOW_NS]
    if len(recent) < 2:
        return 0.0
    return (len(recent) - 1) * 1e9 / max(recent[-1] - recent[0], 1)


class FsgloveV0Source(Source):
    """Glove frames from the original hand_server.

    Args:
        target: ``host:port`` of the server (default port 18890).
        hand / glove_id: Identity put on the frames (the original server does not report it).
        queue_frames: Frames buffered for ``frames()``; past that the oldest are dropped and counted.
        reconnect_min_s / reconnect_max_s: Backoff range while the server is unreachable, s.
        start: Connect now (else call ``start()``).
    """

    name = "fsglove-v0"
    description = "frames from the original FSGlove hand_server (fsglove-v0://host:18890)"

    def __init__(
        self,
        target: str,
        *,
        hand: HandSide | str = HandSide.RIGHT,
        glove_id: str = "fsglove-v0",
        queue_frames: int = 1000,
        reconnect_min_s: float = 0.1,
        reconnect_max_s: float = 5.0,
        start: bool = True,
    ) -> None:
        if not target or ":" not in target:
            raise ValueError(f"fsglove-v0 source needs host:port, got {target!r}")
        self.target = target
        self.hand = HandSide.parse(hand)
        self.glove_id = glove_id
        self._reconnect = (reconnect_min_s, reconnect_max_s)
        self.counters = V0Counters()
        self.offset = OneWayOffsetEstimator()
        self._last: list[ImuSample | None] = [None] * NUM_IMUS
        self._seen = np.zeros(NUM_IMUS, dtype=np.int64)
        self._lost = np.zeros(NUM_IMUS, dtype=np.int64)
        self._recent: list[deque[int]] = [deque(maxlen=512) for _ in range(NUM_IMUS)]
        self.gaps: list[StreamGap] = []
        """Holes in the frame sequence, oldest first."""
        self._last_frame: tuple[int, int, int] | None = None  # (server seq, frame seq, frame time ns)
        self._period_ns = 0.0
        self._interrupted = False  # a stream ended or failed since the last frame
        self._queue: FrameQueue[GloveFrame] = FrameQueue(queue_frames)
        self._closed = threading.Event()
        self._connected = threading.Event()
        self._call: grpc.Call | None = None
        self._thread: threading.Thread | None = None
        if start:
            self.start()

    @classmethod
    def from_spec(cls, spec: str) -> "FsgloveV0Source":
        """``//host[:port]?hand=left&glove_id=NAME``."""
        parts = urlsplit("fsglove-v0:" + spec.strip())
        if not parts.hostname:
            raise ValueError(f"fsglove-v0 source {spec!r}: expected //host:port")
        try:
            port = parts.port or DEFAULT_PORT
        except ValueError as exc:
            raise ValueError(f"fsglove-v0 source {spec!r}: {exc}") from None
        q = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
        unknown = sorted(set(q) - {"hand", "glove_id"})
        if unknown:
            raise ValueError(f"fsglove-v0 source {spec!r}: unknown option(s) {unknown}; known: ['glove_id', 'hand']")
        return cls(f"{parts.hostname}:{port}", hand=q.get("hand", "right"), glove_id=q.get("glove_id", "fsglove-v0"))

    def start(self) -> None:
        if self._thread is not None or self._closed.is_set():
            return
        self._thread = threading.Thread(target=self._run, name="fsglove-v0-stream", daemon=True)
        self._thread.start()

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def wait_connected(self, timeout_s: float) -> bool:
        return self._connected.wait(timeout_s)

    def frames(self) -> Iterator[GloveFrame]:
        """Frames in arrival order across stream restarts; ends on ``close()``."""
        return iter(self._queue)

    def health(self) -> list[ImuHealth]:
        """Per-IMU counts as seen through the original server (it reports no port errors)."""
        out = []
        now = time.monotonic_ns()
        for k in range(NUM_IMUS):
            s = self._last[k]
            out.append(
                ImuHealth(
                    imu=k,
                    port=f"{self.target}/imu_{k}",
                    rate_hz=_rate_hz(self._recent[k], now),
                    frames=int(self._seen[k]),
                    gaps=int(self._lost[k]),
                    last_seen_ns=s.host_time_ns if s is not None else 0,
                    connected=self.connected and s is not None,
                    reconnects=self.counters.reconnects,
                    last_error=self.counters.last_error,
                )
            )
        return out

    def close(self) -> None:
        """Cancel the stream and join the thread. Idempotent."""
        if self._closed.is_set():
            return
        self._closed.set()
        call = self._call
        if call is not None:
            call.cancel()
        if self._thread is not None:
            self._thread.join(5.0)
        self._queue.close()

    def _run(self) -> None:
        delay = self._reconnect[0]
        failed = False  # the last attempt failed or gave nothing: data flowing again is a reconnect
        while not self._closed.is_set():
            channel = grpc.insecure_channel(self.target, options=[("grpc.keepalive_time_ms", 10_000)])
            stub = v0_grpc.IMUPacketServiceStub(channel)
            unreachable = False
            try:
                self._arm(stub)
                call = stub.GetPacketArrayStream(v0.IMUPacketRequest(timestamp=0))
                self._call = call
                if self._closed.is_set():
                    call.cancel()
                self._connected.set()
                before = self.counters.responses
                for resp in call:
                    if failed:
                        failed = False
                        self.counters.reconnects += 1
                        self.counters.last_error = ""
                    self._on_response(resp)
                    delay = self._reconnect[0]
                # The server's no-data timeout or idle stop: re-arm and reopen at once,
                # unless the stream gave nothing (then back off rather than spin).
                self.counters.stream_restarts += 1
                if self.counters.responses == before:
                    unreachable = True
                    self.counters.last_error = "stream ended without data"
            except grpc.RpcError as exc:
                code = exc.code()
                if self._closed.is_set() or code == grpc.StatusCode.CANCELLED:
                    break
                unreachable = True
                self.counters.failed_attempts += 1
                self.counters.last_error = f"{code.name}: {exc.details()}"
            except V0PacketError as exc:
                unreachable = True
                self.counters.last_error = str(exc)
            except Exception as exc:  # a message this source cannot digest must not end its thread: retry
                unreachable = True
                self.counters.last_error = f"unexpected {type(exc).__name__}: {exc}"
                log.exception("fsglove-v0://%s: unexpected error", self.target)
            finally:
                self._connected.clear()
                self._call = None
                self._interrupted = True
                channel.close()
            if unreachable and not self._closed.is_set():
                failed = True
                log.warning("fsglove-v0://%s: %s; retrying in %.2f s", self.target, self.counters.last_error, delay)
                self._closed.wait(delay)
                delay = min(delay * 2.0, self._reconnect[1])

    def _arm(self, stub: v0_grpc.IMUPacketServiceStub) -> None:
        status = stub.GetFIFOStatus(v0.Empty(), timeout=2.0)
        if status.status:
            return
        reply = stub.SetFIFOStatus(v0.IMUSetFIFOStatusRequest(status=True), timeout=5.0)
        if not reply.status:
            raise V0PacketError(f"SetFIFOStatus(true) refused: {reply.err or 'no reason given'}")
        self.counters.fifo_arms += 1

    def _on_response(self, resp: v0.IMUPacketArrayStreamResponse) -> None:
        c = self.counters
        c.responses += 1
        if not resp.valid:
            c.invalid_responses += 1
            return
        t_recv = time.monotonic_ns()
        for synced in resp.packets:
            if synced.sys_ticks <= 0:
                c.rejected_packets += len(synced.packets) or 1
                c.last_error = f"synced packet: sys_ticks {synced.sys_ticks} is not a receive time"
                continue
            shift = self.offset.add(synced.sys_ticks, t_recv)
            frame = self._frame(synced, shift)
            if frame is not None:
                self._put(frame)

    def _frame(self, synced: v0.IMUPacketResponseSynced, shift: int) -> GloveFrame | None:
        frame_time = synced.sys_ticks + shift
        fresh = np.zeros(NUM_IMUS, dtype=bool)
        for key, raw in synced.packets.items():
            try:
                s = sample_from_packet(key, raw, shift)
            except V0PacketError as exc:
                self.counters.rejected_packets += 1
                self.counters.last_error = str(exc)
                continue
            if fresh[s.imu]:
                self.counters.rejected_packets += 1
                self.counters.last_error = f"packet {key!r}: IMU {s.imu} twice in one frame"
                continue
            fresh[s.imu] = True
            prev = self._last[s.imu]
            if prev is not None and s.seq > prev.seq + 1:
                self._lost[s.imu] += s.seq - prev.seq - 1
            self._last[s.imu] = s
            self._seen[s.imu] += 1
            self._recent[s.imu].append(s.host_time_ns)
        if not fresh.any():
            return None
        seq = self._sequence(max(self._last[k].seq for k in np.flatnonzero(fresh)), frame_time)
        if seq is None:
            return None
        samples: list[ImuSample | None] = []
        age = np.full(NUM_IMUS, -1, dtype=np.int64)
        for k in range(NUM_IMUS):
            s = self._last[k]
            if s is not None and not fresh[k]:
                a = max(0, frame_time - s.host_time_ns)
                status = ImuStatus.MISSING if a > STALE_LIMIT_NS else ImuStatus.STALE
                s = ImuSample(s.imu, s.device_time_ns, s.host_time_ns, s.seq, s.quat, s.acc, s.gyro, s.mag, int(status))
                age[k] = a
            elif s is not None:
                age[k] = 0
            samples.append(s)
        # The HI229 clocks are per IMU and the original server reports no offset for them: 0 = unknown.
        frame = GloveFrame(frame_time, samples, fresh, age, self.hand, self.glove_id, seq, clock_offset_ns=0)
        self.counters.frames += 1
        return frame

    def _sequence(self, server_seq: int, frame_time: int) -> int | None:
        """The frame's ``seq`` from the server's, recording a ``StreamGap`` for every hole; ``None``: a repeat."""
        interrupted, self._interrupted = self._interrupted, False
        last = self._last_frame
        if last is None:
            self._last_frame = (server_seq, server_seq, frame_time)
            return server_seq
        last_server, last_seq, last_time = last
        period = self._period_ns
        if server_seq == last_server:
            self.counters.repeated_frames += 1
            return None
        if server_seq > last_server:
            missing = server_seq - last_server - 1
            reason = "reconnect" if interrupted else "sequence"
            if missing == 0 and period and frame_time - last_time > STALL_PERIODS * period:
                reason = "stall"
        else:
            # The server's counter started over: it restarted. What was lost is estimated from time.
            missing = max(0, int(round((frame_time - last_time) / period)) - 1) if period else 0
            reason = "server_restart"
        seq = last_seq + missing + 1
        if missing > 0 or reason in ("stall", "server_restart"):
            self.gaps.append(StreamGap(reason, last_seq, seq, missing, last_time, frame_time))
        elif last_time < frame_time < last_time + 1_000_000_000:
            dt = frame_time - last_time
            self._period_ns = dt if period == 0.0 else 0.95 * period + 0.05 * dt
        self._last_frame = (server_seq, seq, frame_time)
        return seq

    def _put(self, frame: GloveFrame) -> None:
        self._queue.put(frame)
        self.counters.local_dropped = self._queue.dropped
