"""Read the glove's serial ports from one thread and turn HI229 frames into samples.

One reader thread waits on every port at once (epoll; poll where there is no
epoll) and reads whichever is ready without blocking, so 16 ports cost one thread
and one wake-up per burst of frames instead of 16 threads and 16 wake-ups. A
port whose object has no file descriptor (pyserial URLs such as ``loop://``) is
read by a thread of its own, which takes the reader's lock around every call
back, so callers always see one caller at a time.

Each port carries one IMU; its index comes from the config, never from the
frame's id byte (modules are swapped and re-flashed, wiring is what counts).
Device timestamps (u32 ms) are unwrapped to int ns; host time is
``time.monotonic_ns()`` when the reader woke to read the bytes.

Samples leave in one of two forms: ``on_item`` gets the raw 76-byte IMUSOL item
with its times (the glove server's path: no per-sample arrays or objects), or,
when only ``on_sample`` is given, an ``ImuSample``.

A port that fails (read error, device unplugged, pty closed) is closed,
reported in health (``connected=False``, ``last_error``) and reopened with
exponential backoff until it answers again.
"""

from __future__ import annotations

import errno
import os
import select
import struct
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np
import serial

from fsglove_sdk.datamodel import NUM_IMUS, ImuHealth, ImuSample, ImuStatus
from fsglove_sdk.driver.config import GloveConfig, PortConfig
from fsglove_sdk.protocol.hi229 import IMUSOL_TIME_QUAT, Hi229Decoder

RATE_WINDOW_NS = 1_000_000_000
"""Sliding window for the per-IMU rate estimate, ns."""

READ_CHUNK = 1024
"""Most bytes taken from a port per read: 12 frames, so a backlog is read round the ports in steps of
~120 ms, well inside the synchronizer's horizon, and every IMU's part of a frame is in before it closes."""
BACKLOG_SETTLE_S = 0.005
"""After a backlog, how long the reader waits for more before flushing, s: a pty (or USB serial)
driver hands a backlog on a few KB at a time from its own kernel worker, so a port can look
drained for a moment while the rest of its backlog is still on its way."""

ItemCallback = Callable[[int, int, int, int, bytes], None]
"""``on_item(imu, device_time_ns, host_time_ns, seq, item)`` with a raw 76-byte IMUSOL item."""

WakeCallback = Callable[[int], "int | None"]
"""``on_wake(now_ns)`` after each wake-up; returns the host time (ns) to wake up next, or ``None``."""

_U32 = 1 << 32
_IMUSOL_FLOATS = struct.Struct("<12x16f")
_EVENTS_IN = select.POLLIN | select.POLLERR | select.POLLHUP


class _Port:
    """State of one port: its serial object, decoder and health counters (owned by the reader)."""

    def __init__(self, config: PortConfig, baud: int, period_ms: float, rate_hz: float) -> None:
        self.config = config
        self.imu = config.imu
        self.baud = baud
        self.period_ms = period_ms
        self.next_step_ms = 1.5 * period_ms  # a step shorter than this missed no sample
        self.decoder = Hi229Decoder()
        self.serial: serial.SerialBase | None = None
        self.fd: int | None = None
        self.thread: threading.Thread | None = None
        self.connected = False
        self.opens = 0
        self.last_error = ""
        self.samples = 0
        self.invalid = 0
        self.gaps = 0
        self.last_seen_ns = 0
        self.recent: deque[int] = deque(maxlen=max(1, int(4 * rate_hz)))
        self.prev_ts: int | None = None
        self.wrap_ns = 0
        self.retry_at = 0
        self.backoff = 0.0

    def device_time_ns(self, ts_ms: int) -> int:
        """Unwrap the u32 ms counter to ns; count gaps from steps longer than the period."""
        prev = self.prev_ts
        if prev is not None:
            step = ts_ms - prev
            if step < -(_U32 >> 1):
                self.wrap_ns += _U32 * 1_000_000
                step += _U32
            if step > 0:
                missed = int(step / self.period_ms + 0.5) - 1
                if missed > 0:
                    self.gaps += missed
        self.prev_ts = ts_ms
        return self.wrap_ns + ts_ms * 1_000_000


class _Poller:
    """``epoll`` where the platform has it, else ``poll``; timeouts in seconds."""

    def __init__(self) -> None:
        self._epoll = getattr(select, "epoll", None)
        self._p = self._epoll() if self._epoll is not None else select.poll()
        self._mask = (select.EPOLLIN | select.EPOLLERR | select.EPOLLHUP) if self._epoll is not None else _EVENTS_IN

    def register(self, fd: int) -> None:
        self._p.register(fd, self._mask)

    def unregister(self, fd: int) -> None:
        try:
            self._p.unregister(fd)
        except (KeyError, OSError, ValueError):
            pass

    def poll(self, timeout_s: float) -> list[tuple[int, int]]:
        if self._epoll is not None:
            return self._p.poll(timeout_s)
        return self._p.poll(timeout_s * 1000.0)

    def close(self) -> None:
        if self._epoll is not None:
            self._p.close()


class SerialGloveReader:
    """Reads every port of a glove config from one thread and hands on each decoded sample.

    Callbacks run on the reader thread, one at a time, and must be quick. ``start()``
    opens the ports; ``stop()`` joins the thread and closes the ports (idempotent).
    Usable as a context manager.

    Args:
        config: Glove config (ports, rate, baud).
        on_sample: Called with every valid ``ImuSample`` (when ``on_item`` is not given).
        on_item: Called with every valid sample as a raw IMUSOL item (see ``ItemCallback``).
        on_wake: Called after every wake-up with the host time; its answer sets the next wake-up.
        read_timeout_s: Longest the thread sleeps before checking for ``stop()`` and reopening ports.
        backoff_s: ``(first, longest)`` wait between reopen attempts of a failed port, s.
    """

    def __init__(
        self,
        config: GloveConfig,
        on_sample: Callable[[ImuSample], None] | None = None,
        *,
        on_item: ItemCallback | None = None,
        on_wake: WakeCallback | None = None,
        read_timeout_s: float = 0.1,
        backoff_s: tuple[float, float] = (0.05, 1.0),
    ) -> None:
        self.config = config
        self.on_sample = on_sample
        self.on_item = on_item
        self.on_wake = on_wake
        self.read_timeout_s = read_timeout_s
        self.backoff_s = backoff_s
        period_ms = 1000.0 / config.rate_hz
        self._ports = [_Port(p, config.port_baud(p), period_ms, config.rate_hz) for p in config.ports]
        self._by_imu = {p.imu: p for p in self._ports}
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._stop_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = -1, -1
        self._started = False

    def __enter__(self) -> "SerialGloveReader":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._started and not self._stop.is_set()

    def start(self) -> None:
        """Start the reader thread. A port that cannot open yet is retried in the background."""
        if self._started:
            return
        self._started = True
        self._stop.clear()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._thread = threading.Thread(target=self._run, name="fsglove-serial", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the threads and close the ports. Idempotent, and safe from several threads at once."""
        self._stop.set()
        # One closer at a time: a second would close descriptor numbers the process may already
        # have handed to someone else (another library's epoll, a file being written).
        with self._stop_lock:
            if self._wake_w >= 0:
                try:
                    os.write(self._wake_w, b"x")
                except OSError:
                    pass
            if self._thread is not None:
                self._thread.join()
                self._thread = None
            for port in self._ports:
                if port.thread is not None:
                    port.thread.join()
                    port.thread = None
                self._close(port)
            for fd in (self._wake_r, self._wake_w):
                if fd >= 0:
                    os.close(fd)
            self._wake_r = self._wake_w = -1

    def health(self, now_ns: int | None = None) -> list[ImuHealth]:
        """Health of all 16 IMUs (index = IMU); IMUs without a port are reported disconnected."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        out = []
        for k in range(NUM_IMUS):
            port = self._by_imu.get(k)
            if port is None:
                out.append(ImuHealth(imu=k))
                continue
            # list() copies the deque in one step under the GIL, so the reader may keep appending.
            recent = [t for t in list(port.recent) if now - t <= RATE_WINDOW_NS]
            out.append(
                ImuHealth(
                    imu=k,
                    port=port.config.url,
                    rate_hz=len(recent) * 1e9 / RATE_WINDOW_NS,
                    frames=port.samples,
                    crc_errors=port.decoder.crc_errors,
                    bytes_skipped=port.decoder.bytes_skipped,
                    gaps=port.gaps,
                    last_seen_ns=port.last_seen_ns,
                    connected=port.connected,
                    reconnects=max(0, port.opens - 1),
                    last_error=port.last_error,
                )
            )
        return out

    def invalid_records(self) -> dict[int, int]:
        """Per IMU, CRC-valid records skipped for carrying no usable quaternion or timestamp."""
        return {p.imu: p.invalid for p in self._ports}

    @property
    def threads(self) -> int:
        """Threads this reader runs now (one, plus one per port without a file descriptor)."""
        return int(self._thread is not None) + sum(p.thread is not None for p in self._ports)

    # The reader thread ------------------------------------------------------

    def _run(self) -> None:
        poller = _Poller()
        poller.register(self._wake_r)
        by_fd: dict[int, _Port] = {}
        stop = self._stop
        read = os.read
        clock = time.monotonic_ns
        lock = self._lock
        wake_r = self._wake_r
        timeout_ns = int(self.read_timeout_s * 1e9)
        next_wake: int | None = None
        next_retry = 0
        try:
            while not stop.is_set():
                now = clock()
                if now >= next_retry:
                    next_retry = self._open_due(now, poller, by_fd)
                until = min(now + timeout_ns, next_retry)
                if next_wake is not None and next_wake < until:
                    until = next_wake
                # Wake strictly after the deadline: flush() emits only frames whose deadline has passed.
                ready = poller.poll(max(0.0, (until - now) / 1e9 + 1e-6))
                with lock:
                    # A full chunk means a backlog (this thread was held up): every port is then read
                    # in turn, a chunk each, until all are drained, and only then flushed, so the
                    # backlog comes out as complete frames at their own times rather than closed
                    # after the first chunk of a few ports, the rest of it late. The ports are polled
                    # again once the lock is held: the ones that became ready while this thread waited
                    # for it are in the first round too, so no port runs a chunk ahead of another. Also
                    # after a wait that returned nothing: a process stopped past the wait's timeout
                    # (a busy machine) wakes with the timeout's empty answer and ports full of data,
                    # which the flush below would otherwise declare late.
                    ready = poller.poll(0)
                    settle = False  # a full chunk came since the last settling wait
                    while ready:
                        backlog = False
                        for fd, _ in ready:
                            port = by_fd.get(fd)
                            if port is None:
                                continue
                            try:
                                data = read(fd, READ_CHUNK)
                            except BlockingIOError:
                                continue
                            except OSError as exc:
                                if exc.errno == errno.EINTR:
                                    continue
                                self._fail(port, f"read failed on {port.config.url}: {exc}", poller, by_fd, clock())
                                next_retry = min(next_retry, port.retry_at)
                                continue
                            # Receipt time is taken after the read: a sample must never be stamped
                            # before it arrived (a thread held up between poll and read would do that).
                            now = clock()
                            if not data:
                                self._fail(port, f"read failed on {port.config.url}: device returned no data (disconnected)",
                                           poller, by_fd, now)  # fmt: skip
                                next_retry = min(next_retry, port.retry_at)
                                continue
                            self._feed(port, data, now)
                            backlog = backlog or len(data) == READ_CHUNK
                        if backlog:
                            settle = True
                            ready = poller.poll(0)
                        elif settle:
                            settle = False
                            # Polled again without waiting when the wait returns nothing: stopped past
                            # its timeout, the process wakes with an empty answer and full ports.
                            ready = poller.poll(BACKLOG_SETTLE_S) or poller.poll(0)
                        else:
                            ready = ()
                    now = clock()
                    if self.on_wake is not None:
                        next_wake = self.on_wake(now)
        finally:
            for port in by_fd.values():
                poller.unregister(port.fd)
            poller.close()

    def _open_due(self, now: int, poller: _Poller, by_fd: dict[int, _Port]) -> int:
        """Open the ports whose retry time has come; the next retry time (ns), far away when none is due."""
        next_retry = now + 3_600 * 10**9
        for port in self._ports:
            if port.serial is not None or port.thread is not None:
                continue
            if port.retry_at <= now:
                if self._open(port):
                    self._watch(port, poller, by_fd)
                    continue
                self._schedule_retry(port, now)
            next_retry = min(next_retry, port.retry_at)
        return next_retry

    def _watch(self, port: _Port, poller: _Poller, by_fd: dict[int, _Port]) -> None:
        ser = port.serial
        assert ser is not None
        try:
            fd = ser.fileno()
        except (AttributeError, NotImplementedError, serial.SerialException, OSError, ValueError):
            fd = None
        if fd is None:
            port.thread = threading.Thread(target=self._run_generic, args=(port,), name=f"fsglove-serial-imu{port.imu}",
                                           daemon=True)  # fmt: skip
            port.thread.start()
            return
        os.set_blocking(fd, False)
        port.fd = fd
        by_fd[fd] = port
        poller.register(fd)

    def _schedule_retry(self, port: _Port, now: int) -> None:
        first, longest = self.backoff_s
        port.backoff = first if port.backoff <= 0 else min(port.backoff * 2, longest)
        port.retry_at = now + int(port.backoff * 1e9)

    def _fail(self, port: _Port, error: str, poller: _Poller, by_fd: dict[int, _Port], now: int) -> None:
        port.last_error = error
        if port.fd is not None:
            poller.unregister(port.fd)
            by_fd.pop(port.fd, None)
            port.fd = None
        self._close(port)
        port.backoff = 0.0
        self._schedule_retry(port, now)

    def _run_generic(self, port: _Port) -> None:
        """A port without a file descriptor: blocking reads on a thread of its own."""
        stop = self._stop
        ser = port.serial
        while not stop.is_set():
            if ser is None:
                if stop.wait(port.backoff or self.backoff_s[0]):
                    return
                if not self._open(port):
                    self._schedule_retry(port, time.monotonic_ns())
                    continue
                ser = port.serial
                port.backoff = 0.0
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, ValueError) as exc:
                port.last_error = f"read failed on {port.config.url}: {exc}"
                self._close(port)
                ser = None
                continue
            if data:
                now = time.monotonic_ns()
                with self._lock:
                    self._feed(port, data, now)
                    if self.on_wake is not None:
                        self.on_wake(now)

    def _open(self, port: _Port) -> bool:
        try:
            port.serial = serial.serial_for_url(port.config.url, baudrate=port.baud, timeout=self.read_timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            port.last_error = f"cannot open {port.config.url}: {exc}"
            return False
        port.decoder.reset()
        port.opens += 1
        port.backoff = 0.0
        port.connected = True
        return True

    def _close(self, port: _Port) -> None:
        port.connected = False
        ser, port.serial = port.serial, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    def _feed(self, port: _Port, data: bytes, host_ns: int) -> None:
        items = port.decoder.feed_items(data)
        if not items:
            return
        on_item = self.on_item
        imu = port.imu
        recent = port.recent
        for item in items:
            if type(item) is not bytes:
                # Short items (0x90..0xF0) carry no timestamp: nothing to place in time.
                port.invalid += 1
                continue
            ts_ms, w, x, y, z = IMUSOL_TIME_QUAT.unpack_from(item)
            # Unwrap before judging the payload: an unusable sample still marks its slot as received.
            prev = port.prev_ts
            if prev is not None and 0 < ts_ms - prev < port.next_step_ms:
                port.prev_ts = ts_ms
                device_ns = port.wrap_ns + ts_ms * 1_000_000
            else:
                device_ns = port.device_time_ns(ts_ms)
            q = w + x + y + z
            if q - q != 0.0:  # NaN or inf in the quaternion (a finite sum of float32 values cannot overflow)
                port.invalid += 1
                continue
            seq = port.samples
            port.samples = seq + 1
            recent.append(host_ns)
            port.last_seen_ns = host_ns
            if on_item is not None:
                on_item(imu, device_ns, host_ns, seq, item)
            elif self.on_sample is not None:
                self.on_sample(_sample(imu, device_ns, host_ns, seq, item))


def _sample(imu: int, device_ns: int, host_ns: int, seq: int, item: bytes) -> ImuSample:
    """``ImuSample`` of a raw IMUSOL item (float64 arrays of its float32 values)."""
    data = np.array(_IMUSOL_FLOATS.unpack_from(item), dtype=np.float64)
    return ImuSample(imu, device_ns, host_ns, seq, data[12:16], data[0:3], data[3:6], data[6:9], ImuStatus.OK)
