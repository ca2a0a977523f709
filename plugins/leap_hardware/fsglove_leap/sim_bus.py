"""A simulated LEAP hand bus on a real pty: 16 XC330 servos speaking Dynamixel Protocol 2.0.

The driver opens ``SimulatedLeapBus.port`` exactly as it opens a U2D2 adapter. A thread reads
instruction packets from the pty's device side (``protocol.PacketParser``), answers ping, read,
write, sync read and sync write from each servo's control-table image, and integrates each
servo's motion: with torque on, a first-order approach to Goal Position (time constant
``tau_s``) capped at ``max_velocity_rad_s``, drawing a current proportional to the position
error and limited by Goal Current and Current Limit (a saturated servo moves proportionally
slower); with torque off the servo stays where it is. Fault injection for tests: missing IDs,
every n-th status packet corrupted or dropped, and ``unplug`` (the pty closes under the driver).
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from fsglove_leap import control_table as ct
from fsglove_leap import protocol as p

_EEPROM_END = ct.TORQUE_ENABLE.address
"""Registers below Torque Enable are EEPROM: writable only with torque off."""

_READ_ONLY = [r for r in ct.REGISTERS if not r.writable]


@dataclass
class ServoState:
    """One simulated servo: its control-table image and motor angle (rad, π = home)."""

    dxl_id: int
    table: bytearray
    position_rad: float
    velocity_rad_s: float = 0.0
    current_a: float = 0.0

    def get(self, reg: ct.Register) -> int:
        raw = int.from_bytes(self.table[reg.address : reg.address + reg.size], "little")
        return ct.to_signed(raw, reg.size) if reg.signed else raw

    def set(self, reg: ct.Register, value: int) -> None:
        self.table[reg.address : reg.address + reg.size] = ct.to_unsigned(value, reg.size).to_bytes(reg.size, "little")


@dataclass
class BusStats:
    """What the simulated bus saw and did."""

    instructions: int = 0
    status_sent: int = 0
    corrupted_sent: int = 0
    dropped_sent: int = 0
    sync_writes: int = 0
    torque_writes: int = 0
    errors_returned: int = 0
    parse_crc_errors: int = 0


@dataclass
class GoalRecord:
    """One Goal Position write as the bus received it: host time (s), servo id, motor angle (rad)."""

    time_s: float
    dxl_id: int
    goal_rad: float


@dataclass
class SimOptions:
    """Servo model and fault injection.

    Attributes:
        ids: Servo IDs on the bus.
        missing_ids: IDs that never answer (unplugged servos).
        initial_rad: Motor angle each servo starts at (scalar or one per id), rad.
        tau_s: First-order time constant of the position loop, s.
        max_velocity_rad_s: No-load speed cap, rad/s.
        stiffness_a_per_rad: Current drawn per rad of position error, A/rad.
        idle_current_a: Current with torque on and no error, A.
        corrupt_every: Corrupt every n-th status packet (0: never).
        drop_every: Drop every n-th status packet (0: never).
    """

    ids: tuple[int, ...] = tuple(range(16))
    missing_ids: tuple[int, ...] = ()
    initial_rad: float | tuple[float, ...] = math.pi
    tau_s: float = 0.03
    max_velocity_rad_s: float = 10.0
    stiffness_a_per_rad: float = 2.0
    idle_current_a: float = 0.01
    corrupt_every: int = 0
    drop_every: int = 0


@dataclass
class _Faults:
    corrupt_every: int = 0
    drop_every: int = 0
    count: int = field(default=0)


class SimulatedLeapBus:
    """The simulated servos behind a pty; ``port`` is the path the driver opens.

    Args:
        options: Servo model and faults (``SimOptions``).
        clock: Monotonic seconds for the dynamics (injectable for tests).
    """

    def __init__(self, options: SimOptions | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.options = opts = options or SimOptions()
        self._clock = clock
        initial = np.broadcast_to(np.asarray(opts.initial_rad, dtype=float), (len(opts.ids),))
        self.servos: dict[int, ServoState] = {}
        for dxl_id, q in zip(opts.ids, initial):
            if dxl_id in opts.missing_ids:
                continue
            s = ServoState(dxl_id, bytearray(ct.CONTROL_TABLE_SIZE), float(q))
            s.set(ct.MODEL_NUMBER, ct.XC330_M288_MODEL)
            s.set(ct.FIRMWARE_VERSION, 52)
            s.set(ct.ID, dxl_id)
            s.set(ct.BAUD_RATE, 3)
            s.set(ct.RETURN_DELAY_TIME, 250)
            s.set(ct.OPERATING_MODE, 3)
            s.set(ct.CURRENT_LIMIT, 910)
            s.set(ct.MAX_POSITION_LIMIT, 4095)
            s.set(ct.MIN_POSITION_LIMIT, 0)
            s.set(ct.POSITION_P_GAIN, 400)
            s.set(ct.GOAL_CURRENT, 910)
            s.set(ct.GOAL_POSITION, int(ct.rad_to_ticks(q)))
            self._refresh_present(s)
            self.servos[dxl_id] = s
        self.faults = _Faults(opts.corrupt_every, opts.drop_every)
        self.stats = BusStats()
        self.goals: deque[GoalRecord] = deque(maxlen=200_000)
        self.torque_log: deque[tuple[float, int, int]] = deque(maxlen=10_000)
        """(time s, id, 0/1) for every Torque Enable write."""
        self._parser = p.PacketParser()
        self._lock = threading.Lock()
        self._last_t = clock()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fsglove-sim-leap", daemon=True)
        self._thread.start()

    # -- state for tests and display -------------------------------------------------------

    def positions(self) -> dict[int, float]:
        """Servo id → motor angle now, rad."""
        with self._lock:
            self._advance()
            return {i: s.position_rad for i, s in self.servos.items()}

    def torque(self) -> dict[int, bool]:
        """Servo id → torque enabled."""
        with self._lock:
            return {i: bool(s.get(ct.TORQUE_ENABLE)) for i, s in self.servos.items()}

    def register(self, dxl_id: int, reg: ct.Register) -> int:
        """A register value of one servo."""
        with self._lock:
            return self.servos[dxl_id].get(reg)

    def set_faults(self, corrupt_every: int = 0, drop_every: int = 0) -> None:
        """Change the status-packet faults while running."""
        with self._lock:
            self.faults = _Faults(corrupt_every, drop_every)

    # -- servo dynamics --------------------------------------------------------------------

    def _advance(self) -> None:
        now = self._clock()
        dt = now - self._last_t
        self._last_t = now
        if dt <= 0.0:
            return
        o = self.options
        decay = 1.0 - math.exp(-dt / o.tau_s)
        for s in self.servos.values():
            if not s.get(ct.TORQUE_ENABLE):
                s.velocity_rad_s = 0.0
                s.current_a = 0.0
                self._refresh_present(s)
                continue
            goal = float(ct.ticks_to_rad(s.get(ct.GOAL_POSITION)))
            error = goal - s.position_rad
            demand = o.stiffness_a_per_rad * error
            limit = min(s.get(ct.GOAL_CURRENT), s.get(ct.CURRENT_LIMIT)) * ct.CURRENT_UNIT_A
            # A saturated current loop moves the servo proportionally slower than its position loop asks.
            share = 1.0 if abs(demand) <= limit or demand == 0.0 else limit / abs(demand)
            step = error * decay * share
            cap = o.max_velocity_rad_s * dt
            step = max(-cap, min(cap, step))
            s.position_rad += step
            s.velocity_rad_s = step / dt
            s.current_a = math.copysign(min(abs(demand), limit), demand) + math.copysign(o.idle_current_a, demand or 1.0)
            self._refresh_present(s)

    @staticmethod
    def _refresh_present(s: ServoState) -> None:
        s.set(ct.PRESENT_POSITION, int(ct.rad_to_ticks(s.position_rad)))
        s.set(ct.PRESENT_VELOCITY, int(round(s.velocity_rad_s / ct.VELOCITY_UNIT_RAD_S)))
        s.set(ct.PRESENT_CURRENT, int(round(s.current_a / ct.CURRENT_UNIT_A)))

    # -- protocol --------------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.005)
                data = os.read(self._master, 4096) if ready else b""
            except (OSError, ValueError):
                return  # unplugged
            with self._lock:
                self._advance()
                for packet in self._parser.feed(data):
                    self.stats.instructions += 1
                    self._handle(packet)
                self.stats.parse_crc_errors = self._parser.crc_errors

    def _send(self, dxl_id: int, error: int, params: bytes = b"") -> None:
        packet = bytearray(p.encode_status(dxl_id, error, params))
        f = self.faults
        f.count += 1
        if f.drop_every and f.count % f.drop_every == 0:
            self.stats.dropped_sent += 1
            return
        if f.corrupt_every and f.count % f.corrupt_every == 0:
            packet[-1] ^= 0x5A
            self.stats.corrupted_sent += 1
        if error:
            self.stats.errors_returned += 1
        self.stats.status_sent += 1
        try:
            os.write(self._master, bytes(packet))
        except OSError:
            pass

    def _targets(self, dxl_id: int) -> Iterable[ServoState]:
        if dxl_id == p.BROADCAST_ID:
            return list(self.servos.values())
        s = self.servos.get(dxl_id)
        return [s] if s is not None else []

    def _handle(self, packet: p.Packet) -> None:
        inst, params = packet.instruction, packet.params
        broadcast = packet.dxl_id == p.BROADCAST_ID
        if inst == p.INST_PING:
            for s in self._targets(packet.dxl_id):
                self._send(s.dxl_id, 0, s.get(ct.MODEL_NUMBER).to_bytes(2, "little") + bytes([s.get(ct.FIRMWARE_VERSION)]))
        elif inst == p.INST_READ:
            s = self.servos.get(packet.dxl_id)
            if s is None:
                return
            if len(params) != 4:
                self._send(s.dxl_id, p.ERR_DATA_LENGTH)
                return
            addr, n = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
            if addr + n > ct.CONTROL_TABLE_SIZE:
                self._send(s.dxl_id, p.ERR_ACCESS)
                return
            self._send(s.dxl_id, 0, bytes(s.table[addr : addr + n]))
        elif inst == p.INST_WRITE:
            if len(params) < 3:
                for s in self._targets(packet.dxl_id):
                    self._send(s.dxl_id, p.ERR_DATA_LENGTH)
                return
            addr = int.from_bytes(params[0:2], "little")
            for s in self._targets(packet.dxl_id):
                error = self._write(s, addr, params[2:])
                if not broadcast:
                    self._send(s.dxl_id, error)
        elif inst == p.INST_SYNC_WRITE:
            self.stats.sync_writes += 1
            if len(params) < 4:
                return
            addr, n = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
            body = params[4:]
            for k in range(0, len(body) - n, n + 1):
                s = self.servos.get(body[k])
                if s is not None:
                    self._write(s, addr, body[k + 1 : k + 1 + n])
        elif inst == p.INST_SYNC_READ:
            if len(params) < 5:
                return
            addr, n = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
            for dxl_id in params[4:]:
                s = self.servos.get(dxl_id)
                if s is None:
                    continue
                if addr + n > ct.CONTROL_TABLE_SIZE:
                    self._send(dxl_id, p.ERR_ACCESS)
                else:
                    self._send(dxl_id, 0, bytes(s.table[addr : addr + n]))
        elif not broadcast and packet.dxl_id in self.servos:
            self._send(packet.dxl_id, p.ERR_INSTRUCTION)

    def _write(self, s: ServoState, addr: int, data: bytes) -> int:
        end = addr + len(data)
        if end > ct.CONTROL_TABLE_SIZE:
            return p.ERR_ACCESS
        if any(r.address < end and addr < r.address + r.size for r in _READ_ONLY):
            return p.ERR_ACCESS
        if addr < _EEPROM_END and s.get(ct.TORQUE_ENABLE):
            return p.ERR_ACCESS  # EEPROM is locked while torque is on, as on the real servo
        now = self._clock()
        s.table[addr:end] = data
        if addr <= ct.TORQUE_ENABLE.address < end:
            self.stats.torque_writes += 1
            self.torque_log.append((now, s.dxl_id, s.get(ct.TORQUE_ENABLE)))
        if addr <= ct.GOAL_POSITION.address < end:
            self.goals.append(GoalRecord(now, s.dxl_id, float(ct.ticks_to_rad(s.get(ct.GOAL_POSITION)))))
        return 0

    # -- lifecycle -------------------------------------------------------------------------

    def unplug(self) -> None:
        """Close the pty under the driver (a pulled USB cable). Idempotent."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = -1

    close = unplug

    def __enter__(self) -> "SimulatedLeapBus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
