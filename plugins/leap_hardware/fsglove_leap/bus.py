"""Dynamixel Protocol 2.0 bus I/O on ``dynamixel-sdk``: the thin layer the LEAP output drives.

Opens the port, pings servos, writes registers (checked), sync-writes Goal Position and
sync-reads Present Current/Velocity/Position. Failed or corrupt status packets are counted
and the read returns ``None``; a port that cannot be opened, a servo that does not answer,
or a port that disappears raises ``LeapBusError`` with a one-line message naming it.
"""

from __future__ import annotations

import termios
import time
from collections.abc import Sequence
from dataclasses import dataclass

import dynamixel_sdk as dxl
import numpy as np
import serial

from fsglove_leap import control_table as ct


_IO_ERRORS = (serial.SerialException, OSError, termios.error)
"""What pyserial and termios raise when the port disappears under an open handle."""

RETRY_BACKOFF_S = 0.005
"""Wait after the first unconfirmed register write of a servo, s; doubled after each further one, up to 80 ms."""

RETRY_WINDOW_S = 1.0
"""An unconfirmed register write is tried again until this long after its first try, s (and at least
``attempts`` times): a busy host may leave a status packet unread for longer than a few backoffs."""


class LeapBusError(RuntimeError):
    """The bus cannot be used: wrong port, missing servo, lost port, refused write."""


@dataclass
class BusCounters:
    """Traffic and failures on the bus."""

    goal_writes: int = 0
    reads_ok: int = 0
    rx_corrupt: int = 0
    rx_timeout: int = 0
    rx_other: int = 0
    servo_errors: int = 0
    reads_dropped: int = 0


class _Port(dxl.PortHandler):
    """``PortHandler`` whose status-packet timeout uses the adapter's real USB latency timer.

    The SDK assumes the FTDI default of 16 ms (twice that per packet); a U2D2 set to 1 ms
    (see docs/teleop.md) lets a missing status packet cost a few ms instead of ~34.
    """

    def __init__(self, port_name: str, latency_timer_ms: float) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = latency_timer_ms

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 (SDK name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * self.latency_timer_ms + 2.0


def _id_list(ids: Sequence[int]) -> str:
    """``0–15`` for a contiguous run, else ``3, 7``."""
    ids = sorted(ids)
    if len(ids) > 2 and ids == list(range(ids[0], ids[-1] + 1)):
        return f"{ids[0]}–{ids[-1]}"
    return ", ".join(str(i) for i in ids)


class DynamixelBus:
    """One serial port with a fixed set of Protocol 2.0 servos.

    Args:
        port: Serial device (``/dev/ttyUSB0``, or a simulated bus's pty).
        ids: Servo IDs, in the order of every array this class takes or returns.
        baudrate: Line rate (LEAP: 4 Mbaud).
        latency_timer_ms: The USB adapter's latency timer, ms (sets status timeouts).
    """

    def __init__(self, port: str, ids: Sequence[int], baudrate: int = 4_000_000, latency_timer_ms: float = 16.0) -> None:
        self.port_name = port
        self.ids = tuple(int(i) for i in ids)
        self.baudrate = baudrate
        self.latency_timer_ms = latency_timer_ms
        self.counters = BusCounters()
        self._port = _Port(port, latency_timer_ms)
        self._ph = dxl.PacketHandler(2.0)
        self._goal = dxl.GroupSyncWrite(self._port, self._ph, ct.GOAL_POSITION.address, ct.GOAL_POSITION.size)
        for i in self.ids:
            self._goal.addParam(i, [0, 0, 0, 0])
        blk = ct.PRESENT_BLOCK
        self._present = dxl.GroupSyncRead(self._port, self._ph, blk.address, blk.size)
        for i in self.ids:
            self._present.addParam(i)
        self.is_open = False
        self.read_pending = False
        """A Sync Read was requested and its replies are not collected yet."""
        self._requested_at = 0.0
        self.requested_ns = 0
        """``time.monotonic_ns()`` as the latest Sync Read instruction had gone out (the servos sample then)."""

    def _lost(self, exc: BaseException) -> LeapBusError:
        return LeapBusError(f"{self.port_name}: serial port lost ({exc}); is the adapter unplugged?")

    def open(self) -> None:
        """Open the port at ``baudrate``; ``LeapBusError`` naming the port if it cannot be."""
        try:
            ok = self._port.setBaudRate(self.baudrate)
        except (*_IO_ERRORS, ValueError) as exc:
            reason = getattr(exc, "strerror", None) or str(exc)
            raise LeapBusError(f"{self.port_name}: cannot open serial port ({reason})") from None
        if not ok:
            raise LeapBusError(f"{self.port_name}: baud rate {self.baudrate} is not one Dynamixel servos support")
        self.is_open = True

    def ping_all(self, attempts: int = 5, min_s: float = 0.5) -> dict[int, int]:
        """Ping every servo; servo id → model number. ``LeapBusError`` naming the IDs that never answered.

        A status packet seen after its timeout (a busy host) costs a try, not the servo: only an ID
        silent in every try is missing. The tries go on for at least ``attempts`` rounds and
        ``min_s`` seconds: with a low latency timer a try lasts a few ms, which a busy host can
        miss five times in a row. A missing ID costs about 0.5 s.
        """
        models: dict[int, int] = {}
        missing = list(self.ids)
        end = time.monotonic() + min_s
        tries = 0
        while missing and (tries < attempts or time.monotonic() < end):
            tries += 1
            for i in list(missing):
                try:
                    model, result, _ = self._ph.ping(self._port, i)
                except _IO_ERRORS as exc:
                    raise self._lost(exc) from None
                if result == dxl.COMM_SUCCESS:
                    models[i] = model
                    missing.remove(i)
        if missing:
            raise LeapBusError(f"{self.port_name}: no answer from servo ID {_id_list(missing)} "
                               f"(expected IDs {_id_list(self.ids)}); check power, wiring, baud rate and IDs")  # fmt: skip
        return models

    def write(self, reg: ct.Register, values: int | Sequence[int], ids: Sequence[int] | None = None, attempts: int = 5) -> None:
        """Write ``reg`` on each servo (one value, or one per id) and check every status packet.

        A lost, late or corrupt status packet is retried (at least ``attempts`` tries, for at least
        ``RETRY_WINDOW_S``; a write is idempotent); a servo that answers with an error byte is not.
        """
        self.drop_pending_read()
        ids = self.ids if ids is None else tuple(ids)
        vals = [int(values)] * len(ids) if np.ndim(values) == 0 else [int(v) for v in values]
        fn = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx, 4: self._ph.write4ByteTxRx}[reg.size]
        for i, v in zip(ids, vals):
            give_up = time.monotonic() + RETRY_WINDOW_S
            attempt = 0
            while True:
                try:
                    result, error = fn(self._port, i, reg.address, ct.to_unsigned(v, reg.size))
                except _IO_ERRORS as exc:
                    raise self._lost(exc) from None
                if result == dxl.COMM_SUCCESS:
                    break
                self.counters.rx_timeout += result == dxl.COMM_RX_TIMEOUT
                self.counters.rx_corrupt += result == dxl.COMM_RX_CORRUPT
                attempt += 1
                if attempt >= attempts and time.monotonic() >= give_up:
                    break
                # A reply late past the SDK's few-ms timeout (a busy host) gets more time before the
                # next try, which clears it from the port: 5, 10, 20, 40, 80, 80 … ms.
                time.sleep(RETRY_BACKOFF_S * 2 ** min(attempt - 1, 4))
            if result != dxl.COMM_SUCCESS:
                raise LeapBusError(f"{self.port_name}: servo {i} did not confirm {reg.name} = {v} ({self._ph.getTxRxResult(result)})")
            if error:
                self.counters.servo_errors += 1
                raise LeapBusError(f"{self.port_name}: servo {i} refused {reg.name} = {v} ({self._ph.getRxPacketError(error)})")

    def drop_pending_read(self) -> None:
        """Forget a requested Sync Read whose replies will not be collected (the next packet clears them)."""
        if self.read_pending:
            # Half duplex: let the servos finish their replies on the wire before anything else goes out.
            quiet_at = self._requested_at + self.reply_time_s
            if (now := time.monotonic()) < quiet_at:
                time.sleep(quiet_at - now)
            self.read_pending = False
            self._port.is_using = False  # the SDK keeps the port busy until the replies are read
            self.counters.reads_dropped += 1

    def broadcast_torque_off(self) -> None:
        """One broadcast Torque Enable = 0 packet (no status packets come back); a pending read is dropped."""
        self.drop_pending_read()
        try:
            self._ph.write1ByteTxOnly(self._port, dxl.BROADCAST_ID, ct.TORQUE_ENABLE.address, 0)
        except _IO_ERRORS as exc:
            raise self._lost(exc) from None

    def sync_write_goals(self, ticks: np.ndarray) -> None:
        """One Sync Write of Goal Position (ticks, one per id); collect a pending read first, or it is dropped."""
        self.drop_pending_read()
        for i, t in zip(self.ids, ticks.tolist()):
            self._goal.changeParam(i, list(ct.to_unsigned(t, 4).to_bytes(4, "little")))
        try:
            result = self._goal.txPacket()
        except _IO_ERRORS as exc:
            raise self._lost(exc) from None
        if result != dxl.COMM_SUCCESS:
            raise LeapBusError(f"{self.port_name}: goal position sync write failed ({self._ph.getTxRxResult(result)})")
        self.counters.goal_writes += 1

    def sync_read_present(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(position ticks, velocity units, current mA)`` per id, or ``None`` (counted) when a status packet failed."""
        return self.collect_present() if self.request_present() else None

    @property
    def reply_bytes(self) -> int:
        """Bytes of the status packets of one present-block Sync Read (without byte stuffing)."""
        return len(self.ids) * (11 + ct.PRESENT_BLOCK.size)

    @property
    def reply_time_s(self) -> float:
        """Wire time of the status packets of one present-block Sync Read, s (no USB latency)."""
        return self.reply_bytes * 10 / self.baudrate

    def replies_arrived(self) -> bool:
        """Whether the status packets of the pending read are all in the host's buffer (a cheap ioctl, no read)."""
        try:
            return self._port.ser.in_waiting >= self.reply_bytes
        except _IO_ERRORS as exc:
            raise self._lost(exc) from None

    def request_present(self) -> bool:
        """Send the Sync Read instruction of the present block; ``collect_present`` takes the replies.

        Nothing else may be sent before they are collected (a new packet clears what has arrived).
        False (counted) when the instruction could not be sent.
        """
        try:
            result = self._present.txPacket()
        except _IO_ERRORS as exc:
            raise self._lost(exc) from None
        if result != dxl.COMM_SUCCESS:
            self.counters.rx_other += 1
            return False
        self.read_pending = True
        self._requested_at = time.monotonic()
        self.requested_ns = time.monotonic_ns()
        return True

    def collect_present(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The replies to ``request_present``: like ``sync_read_present``.

        Waits for status packets still on their way, up to the SDK's packet timeout counted from
        the request (wire time + twice the USB latency timer + 2 ms).
        """
        self.read_pending = False
        try:
            result = self._present.rxPacket()
        except _IO_ERRORS as exc:
            raise self._lost(exc) from None
        if result != dxl.COMM_SUCCESS:
            if result == dxl.COMM_RX_CORRUPT:
                self.counters.rx_corrupt += 1
            elif result == dxl.COMM_RX_TIMEOUT:
                self.counters.rx_timeout += 1
            else:
                self.counters.rx_other += 1
            return None
        n = len(self.ids)
        pos, vel, cur = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
        get = self._present.getData
        for k, i in enumerate(self.ids):
            cur[k] = ct.to_signed(get(i, ct.PRESENT_CURRENT.address, 2), 2)
            vel[k] = ct.to_signed(get(i, ct.PRESENT_VELOCITY.address, 4), 4)
            pos[k] = ct.to_signed(get(i, ct.PRESENT_POSITION.address, 4), 4)
        self.counters.reads_ok += 1
        return pos, vel, cur

    def close(self) -> None:
        """Close the port. Idempotent; a port that is already gone is not an error here."""
        if self.is_open:
            self.is_open = False
            try:
                self._port.closePort()
            except _IO_ERRORS:
                pass
