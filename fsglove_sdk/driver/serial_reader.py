"""Read the glove's serial ports, one thread per port, and turn HI229 frames into ``ImuSample``s.

Each port carries one IMU; its index comes from the config, never from the
frame's id byte (modules are swapped and re-flashed, wiring is what counts).
Device timestamps (u32 ms) are unwrapped to int ns; host time is
``time.monotonic_ns()`` when the bytes were read.

A port that fails (read error, device unplugged, pty closed) is closed,
reported in health (``connected=False``, ``last_error``) and reopened with
exponential backoff until it answers again.
"""

from __future__ import annotations

import errno
import os
import select
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np
import serial

from fsglove_sdk.datamodel import NUM_IMUS, ImuHealth, ImuSample, ImuStatus
from fsglove_sdk.driver.config import GloveConfig, PortConfig
from fsglove_sdk.protocol.hi229 import Hi229Decoder, Hi229Record

RATE_WINDOW_NS = 1_000_000_000
"""Sliding window for the per-IMU rate estimate, ns."""

READ_CHUNK = 4096
"""Most bytes taken from a port per read."""

_U32 = 1 << 32
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


class _Port:
    """State of one port: its serial object, decoder and health counters (owned by its thread)."""

    def __init__(self, config: PortConfig, baud: int, period_ms: float) -> None:
        self.config = config
        self.baud = baud
        self.period_ms = period_ms
        self.decoder = Hi229Decoder()
        self.serial: serial.SerialBase | None = None
        self.thread: threading.Thread | None = None
        self.connected = False
        self.opens = 0
        self.last_error = ""
        self.samples = 0
        self.invalid = 0
        self.gaps = 0
        self.last_seen_ns = 0
        self.recent: deque[int] = deque()
        self.prev_ts: int | None = None
        self.wrap_ns = 0
        self.lock = threading.Lock()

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


class SerialGloveReader:
    """Reads every port of a glove config and calls ``on_sample`` for each decoded sample.

    ``on_sample`` runs on the port threads (up to 16 at once): it must be thread-safe
    and quick. ``start()`` opens the ports; ``stop()`` joins the threads and closes the
    ports (idempotent). Usable as a context manager.

    Args:
        config: Glove config (ports, rate, baud).
        on_sample: Called with every valid ``ImuSample``.
        read_timeout_s: Longest a port thread blocks before checking for ``stop()``.
        backoff_s: ``(first, longest)`` wait between reopen attempts of a failed port, s.
    """

    def __init__(
        self,
        config: GloveConfig,
        on_sample: Callable[[ImuSample], None] | None = None,
        *,
        read_timeout_s: float = 0.1,
        backoff_s: tuple[float, float] = (0.05, 1.0),
    ) -> None:
        self.config = config
        self.on_sample = on_sample
        self.read_timeout_s = read_timeout_s
        self.backoff_s = backoff_s
        period_ms = 1000.0 / config.rate_hz
        self._ports = [_Port(p, config.port_baud(p), period_ms) for p in config.ports]
        self._by_imu = {p.config.imu: p for p in self._ports}
        self._stop = threading.Event()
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
        """Start one reader thread per port. A port that cannot open yet is retried in the background."""
        if self._started:
            return
        self._started = True
        self._stop.clear()
        for port in self._ports:
            port.thread = threading.Thread(
                target=self._run_port, args=(port,), name=f"fsglove-serial-imu{port.config.imu}", daemon=True
            )
            port.thread.start()

    def stop(self) -> None:
        """Stop the threads and close the ports. Idempotent."""
        self._stop.set()
        for port in self._ports:
            if port.thread is not None:
                port.thread.join()
                port.thread = None
            self._close(port)

    def health(self, now_ns: int | None = None) -> list[ImuHealth]:
        """Health of all 16 IMUs (index = IMU); IMUs without a port are reported disconnected."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        out = []
        for k in range(NUM_IMUS):
            port = self._by_imu.get(k)
            if port is None:
                out.append(ImuHealth(imu=k))
                continue
            with port.lock:
                recent = port.recent
                while recent and now - recent[0] > RATE_WINDOW_NS:
                    recent.popleft()
                rate = len(recent) * 1e9 / RATE_WINDOW_NS
            out.append(
                ImuHealth(
                    imu=k,
                    port=port.config.url,
                    rate_hz=rate,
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
        return {p.config.imu: p.invalid for p in self._ports}

    def _run_port(self, port: _Port) -> None:
        backoff = self.backoff_s[0]
        while not self._stop.is_set():
            if port.serial is None and not self._open(port):
                if self._stop.wait(backoff):
                    return
                backoff = min(backoff * 2, self.backoff_s[1])
                continue
            backoff = self.backoff_s[0]
            try:
                self._read_until_error(port)
            except (serial.SerialException, OSError, ValueError) as exc:
                port.last_error = f"read failed on {port.config.url}: {exc}"
                self._close(port)

    def _open(self, port: _Port) -> bool:
        try:
            port.serial = serial.serial_for_url(port.config.url, baudrate=port.baud, timeout=self.read_timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            port.last_error = f"cannot open {port.config.url}: {exc}"
            return False
        port.decoder.reset()
        port.opens += 1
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

    def _read_until_error(self, port: _Port) -> None:
        ser = port.serial
        assert ser is not None
        try:
            fd = ser.fileno()
        except (AttributeError, NotImplementedError, serial.SerialException, OSError, ValueError):
            fd = None
        if fd is not None:
            self._read_fd(port, fd)
        else:
            self._read_generic(port, ser)

    def _read_fd(self, port: _Port, fd: int) -> None:
        # One poll + one read per wake-up: half the syscalls of pyserial's read path.
        poller = select.poll()
        poller.register(fd, select.POLLIN | select.POLLERR | select.POLLHUP)
        timeout_ms = int(self.read_timeout_s * 1000)
        stop = self._stop
        read = os.read
        while not stop.is_set():
            if not poller.poll(timeout_ms):
                continue
            try:
                data = read(fd, READ_CHUNK)
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EINTR):
                    continue
                raise
            if not data:
                raise serial.SerialException("device returned no data (disconnected)")
            self._feed(port, data, time.monotonic_ns())

    def _read_generic(self, port: _Port, ser: serial.SerialBase) -> None:
        stop = self._stop
        while not stop.is_set():
            data = ser.read(ser.in_waiting or 1)
            if data:
                self._feed(port, data, time.monotonic_ns())

    def _feed(self, port: _Port, data: bytes, host_ns: int) -> None:
        records = port.decoder.feed(data)
        if not records:
            return
        on_sample = self.on_sample
        imu = port.config.imu
        for rec in records:
            sample = self._sample(port, imu, rec, host_ns)
            if sample is None:
                port.invalid += 1
                continue
            port.samples += 1
            with port.lock:
                port.recent.append(host_ns)
                if len(port.recent) > 4 * self.config.rate_hz:
                    port.recent.popleft()
            port.last_seen_ns = host_ns
            if on_sample is not None:
                on_sample(sample)

    @staticmethod
    def _sample(port: _Port, imu: int, rec: Hi229Record, host_ns: int) -> ImuSample | None:
        if rec.timestamp_ms is None:
            return None
        # Unwrap before judging the payload: an unusable sample still marks its slot as received.
        device_ns = port.device_time_ns(rec.timestamp_ms)
        quat = rec.quat
        if quat is None or not np.isfinite(quat).all():
            return None
        return ImuSample(
            imu=imu,
            device_time_ns=device_ns,
            host_time_ns=host_ns,
            seq=port.samples,
            quat=quat,
            acc=rec.acc if rec.acc is not None else _ZERO3,
            gyro=rec.gyro if rec.gyro is not None else _ZERO3,
            mag=rec.mag if rec.mag is not None else _ZERO3,
            status=ImuStatus.OK,
        )
