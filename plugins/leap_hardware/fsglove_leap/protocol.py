"""Dynamixel Protocol 2.0 packets, written from the protocol's definition (not from the SDK).

Packet: ``FF FF FD 00`` header, ID, length (u16 LE: instruction + parameters + 2 CRC bytes),
instruction, parameters, CRC-16 (polynomial 0x8005, initial 0, MSB first, no reflection, no
final XOR; u16 LE) over everything before it. Inside instruction + parameters, every
``FF FF FD`` is followed by a stuffing byte ``FD`` (counted in the length, covered by the CRC)
so the header never appears in the body. A status packet has instruction ``0x55``, then an
error byte, then its parameters. The simulated bus speaks this; tests check it against the
``dynamixel-sdk`` package so the two implementations vouch for each other.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_STATUS = 0x55

ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ERR_ALERT = 0x80
"""Status error byte: bits 0–6 hold one of the codes above, bit 7 flags a hardware alert."""

MAX_PACKET_LENGTH = 1024
"""Longest length field accepted; longer ones are treated as line noise."""


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE = _crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/BUYPASS (poly 0x8005, init 0, MSB first) of ``data``, continuing from ``crc``."""
    table = _TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ b) & 0xFF]
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in ``body`` (instruction + parameters)."""
    out = bytearray()
    run = 0
    for b in body:
        out.append(b)
        if b == 0xFD and run >= 2:
            out.append(0xFD)
            run = 0
        elif b == 0xFF:
            run += 1
        else:
            run = 0
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the stuffing byte after every ``FF FF FD`` in ``body``."""
    out = bytearray()
    i, n = 0, len(body)
    while i < n:
        b = body[i]
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF and i + 1 < n and body[i + 1] == 0xFD:
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def encode(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """One complete packet: header, id, length, stuffed body, CRC."""
    body = stuff(bytes([instruction]) + bytes(params))
    head = HEADER + bytes([dxl_id]) + (len(body) + 2).to_bytes(2, "little")
    packet = head + body
    return packet + crc16(packet).to_bytes(2, "little")


def encode_status(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet (instruction 0x55) with ``error`` and ``params``."""
    return encode(dxl_id, INST_STATUS, bytes([error]) + bytes(params))


@dataclass(frozen=True)
class Packet:
    """A decoded packet: ``instruction`` and the unstuffed ``params`` (for status packets the error byte is ``params[0]``)."""

    dxl_id: int
    instruction: int
    params: bytes


class PacketParser:
    """Incremental decoder of a byte stream into packets; bad packets are counted and skipped.

    ``feed`` returns the packets completed by the new bytes. Bytes before a header are skipped
    (``skipped_bytes``); a packet whose CRC fails or whose length is impossible is dropped
    (``crc_errors``, ``length_errors``) and decoding resumes after its header.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.crc_errors = 0
        self.length_errors = 0
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> list[Packet]:
        buf = self._buf
        buf += data
        out: list[Packet] = []
        while True:
            start = buf.find(HEADER)
            if start < 0:
                keep = 3 if len(buf) >= 3 else len(buf)  # a header may straddle two reads
                self.skipped_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                return out
            if start:
                self.skipped_bytes += start
                del buf[:start]
            if len(buf) < 7:
                return out
            length = int.from_bytes(buf[5:7], "little")
            if length < 3 or length > MAX_PACKET_LENGTH:
                self.length_errors += 1
                del buf[:4]
                continue
            total = 7 + length
            if len(buf) < total:
                return out
            packet = bytes(buf[:total])
            if crc16(packet[:-2]) != int.from_bytes(packet[-2:], "little"):
                self.crc_errors += 1
                del buf[:4]
                continue
            del buf[:total]
            body = unstuff(packet[7:-2])
            out.append(Packet(packet[4], body[0], body[1:]))
