"""HI229 setup over AT commands, and a port scan that reports what answers at which baud.

Setup order (DESIGN §4), each command ending in CR LF and followed by a pause:

1. ``AT+EOUT=0``    stop streaming, so replies are not buried in frames
2. ``AT+MODE=1|0``  9-axis (magnetometer heading) or 6-axis
3. ``AT+SETPTL=91`` output the 0x91 IMUSOL item
4. ``AT+ODR=<hz>``  output rate
5. ``AT+BAUD=<b>``  line rate: stored, applied at reset, so everything up to and
   including ``AT+RST`` still goes at the current baud
6. ``AT+EOUT=1``    resume streaming
7. ``AT+RST``       reset; the module comes back at the new baud and settings
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import serial

from fsglove_sdk.driver.config import MAX_LINE_LOAD, MODES, SUPPORTED_BAUDS, SUPPORTED_RATES_HZ, line_load, required_baud
from fsglove_sdk.protocol.hi229 import HEADER_SIZE, MAX_PAYLOAD, SYNC, Hi229Decoder

EOL = b"\r\n"

REPLY_TIMEOUT_S = 0.5
"""Longest wait for a command's ``OK``, s (an HI229 answers within milliseconds)."""

READ_POLL_S = 0.01
"""Read timeout while waiting for a reply, s."""


def setup_sequence(rate_hz: int, baud: int, mode: str) -> list[bytes]:
    """The AT commands that configure one HI229, in order, each ending in CR LF.

    Raises:
        ValueError: unsupported rate, baud or mode, or a rate the baud cannot carry.
    """
    if rate_hz not in SUPPORTED_RATES_HZ:
        raise ValueError(f"rate {rate_hz} Hz is not an HI229 rate; use one of {list(SUPPORTED_RATES_HZ)}")
    if baud not in SUPPORTED_BAUDS:
        raise ValueError(f"baud {baud} is not an HI229 baud; use one of {list(SUPPORTED_BAUDS)}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
    if line_load(rate_hz, baud) > MAX_LINE_LOAD:
        raise ValueError(f"{rate_hz} Hz needs baud {required_baud(rate_hz)} or more, not {baud}")
    commands = [
        "AT+EOUT=0",
        f"AT+MODE={1 if mode == '9axis' else 0}",
        "AT+SETPTL=91",
        f"AT+ODR={rate_hz}",
        f"AT+BAUD={baud}",
        "AT+EOUT=1",
        "AT+RST",
    ]
    return [c.encode("ascii") + EOL for c in commands]


@dataclass
class SetupResult:
    """What ``send_setup`` sent and heard back.

    Attributes:
        url: Port URL.
        sent: Commands written, in order.
        replies: Text lines received after each command (same length as ``sent``).
    """

    url: str
    sent: list[bytes] = field(default_factory=list)
    replies: list[list[str]] = field(default_factory=list)

    @property
    def all_ok(self) -> bool:
        """True when every command but the reset got an ``OK`` line back."""
        return all(any(r.strip().upper() == "OK" for r in rep) for rep in self.replies[:-1])


def send_setup(
    port_url: str,
    current_baud: int,
    rate_hz: int,
    baud: int,
    mode: str,
    pause_s: float = 0.1,
    reply_timeout_s: float = REPLY_TIMEOUT_S,
) -> SetupResult:
    """Configure the HI229 on ``port_url`` (open at ``current_baud``); returns commands and replies.

    Each command but the reset waits at least ``pause_s`` and at most ``reply_timeout_s`` (s) for
    its ``OK``: a reply is prompt on the wire, but a busy host may read it late.

    Raises:
        ValueError: bad settings (see ``setup_sequence``).
        serial.SerialException: the port cannot be opened or written.
    """
    commands = setup_sequence(rate_hz, baud, mode)
    result = SetupResult(url=port_url)
    with serial.serial_for_url(port_url, baudrate=current_baud, timeout=READ_POLL_S) as ser:
        ser.reset_input_buffer()
        for command in commands:
            ser.write(command)
            ser.flush()
            # The reset answers nothing; every other command waits for its OK (bounded).
            wait_s = 0.0 if command == commands[-1] else max(pause_s, reply_timeout_s)
            result.sent.append(command)
            result.replies.append(_read_reply(ser, pause_s, wait_s))
    return result


def _read_reply(ser: serial.SerialBase, pause_s: float, reply_timeout_s: float) -> list[str]:
    """Text lines heard after a command: for ``pause_s`` at least, and on until an ``OK`` line
    or ``reply_timeout_s`` (a busy host can see a prompt reply late; it must not be credited
    to the next command)."""
    start = time.monotonic()
    data = bytearray()
    while True:
        elapsed = time.monotonic() - start
        if elapsed >= pause_s:
            lines = _text_lines(_without_frames(bytes(data)))
            if elapsed >= reply_timeout_s or any(line.upper() == "OK" for line in lines):
                return lines
        data += ser.read(ser.in_waiting or 1)


def _without_frames(data: bytes) -> bytes:
    """``data`` with HI229 frames cut out: frames still in flight share the bytes of a reply."""
    out = bytearray()
    i = 0
    while (j := data.find(SYNC, i)) >= 0:
        out += data[i:j]
        if j + 4 > len(data):
            return bytes(out)  # a frame cut off by the end of what was read
        length = int.from_bytes(data[j + 2 : j + 4], "little")
        i = j + HEADER_SIZE + length if length <= MAX_PAYLOAD else j + len(SYNC)
    rest = data[i:]
    return bytes(out + (rest[:-1] if rest.endswith(SYNC[:1]) else rest))


@dataclass
class ScanResult:
    """What answered on one port at one baud.

    Attributes:
        url: Port URL.
        baud: Baud it answered at (the first candidate that did), ``None`` for noise or silence.
        frames: HI229 frames decoded.
        ids: Device ids seen in the frames, sorted.
        rate_hz: Frame rate from device timestamps (arrival times if none), 0 if under two frames.
        tags: Payload item tags seen, sorted.
        text: Printable text lines seen (AT replies, banners), at most 10.
        crc_errors: Frames with a bad CRC (a wrong baud shows as noise, not CRC errors).
        bytes_read: Bytes received at that baud.
        error: Why the port could not be read, "" if it could.
        tried: Bauds tried, in order.
    """

    url: str
    baud: int | None = None
    frames: int = 0
    ids: list[int] = field(default_factory=list)
    rate_hz: float = 0.0
    tags: list[int] = field(default_factory=list)
    text: list[str] = field(default_factory=list)
    crc_errors: int = 0
    bytes_read: int = 0
    error: str = ""
    tried: list[int] = field(default_factory=list)

    @property
    def answer(self) -> str:
        """One word: ``"hi229"``, ``"text"``, ``"noise"``, ``"silent"`` or ``"error"``."""
        if self.error:
            return "error"
        if self.frames:
            return "hi229"
        if self.text:
            return "text"
        return "noise" if self.bytes_read else "silent"


def scan_port(url: str, bauds: Sequence[int] = (115200, 921600, 460800, 230400, 9600), listen_s: float = 0.5) -> ScanResult:
    """Open ``url`` at each candidate baud, listen ``listen_s``, and report the first that answers.

    HI229 frames win over text; a baud that only yields unframed bytes is noise and
    the next is tried. Nothing is written to the port.
    """
    tried: list[int] = []
    best: ScanResult | None = None
    noisiest = ScanResult(url=url)
    for baud in bauds:
        tried.append(baud)
        attempt = _listen(url, baud, listen_s)
        if attempt.error or attempt.frames:
            best = attempt
            break
        if attempt.text and best is None:
            best = attempt
        if attempt.bytes_read > noisiest.bytes_read:
            noisiest = attempt
    result = best if best is not None else noisiest
    if result.answer in ("noise", "silent"):
        result.baud = None
    result.tried = tried
    return result


def _listen(url: str, baud: int, listen_s: float) -> ScanResult:
    result = ScanResult(url=url)
    decoder = Hi229Decoder()
    raw = bytearray()
    stamps: list[float] = []
    device_ms: list[int] = []
    ids: set[int] = set()
    tags: set[int] = set()
    try:
        with serial.serial_for_url(url, baudrate=baud, timeout=0.02) as ser:
            ser.reset_input_buffer()
            end = time.monotonic() + listen_s
            while time.monotonic() < end:
                data = ser.read(ser.in_waiting or 1)
                if not data:
                    continue
                now = time.monotonic()
                raw += data
                for rec in decoder.feed(data):
                    stamps.append(now)
                    if rec.timestamp_ms is not None:
                        device_ms.append(rec.timestamp_ms)
                    if rec.imu_id >= 0:
                        ids.add(rec.imu_id)
                    tags.update(rec.tags)
    except (serial.SerialException, OSError, ValueError) as exc:
        result.error = str(exc)
        return result
    result.baud = baud
    result.frames = decoder.frames
    result.crc_errors = decoder.crc_errors
    result.bytes_read = len(raw)
    result.ids = sorted(ids)
    result.tags = sorted(tags)
    # Device timestamps are exact; arrival times only when the frames carry none.
    if len(device_ms) >= 2 and all(b > a for a, b in zip(device_ms, device_ms[1:])):
        result.rate_hz = _rate(t / 1000.0 for t in device_ms)
    else:
        result.rate_hz = _rate(stamps)
    if not decoder.frames:
        result.text = _text_lines(bytes(raw))[:10]
    return result


def _rate(stamps: Iterable[float]) -> float:
    s = list(stamps)
    if len(s) < 2 or s[-1] <= s[0]:
        return 0.0
    return (len(s) - 1) / (s[-1] - s[0])


def _text_lines(data: bytes) -> list[str]:
    """Printable ASCII lines in ``data``; lines with non-text bytes are dropped."""
    out = []
    for line in data.replace(b"\r", b"\n").split(b"\n"):
        line = line.strip()
        if line and all(32 <= b < 127 for b in line):
            out.append(line.decode("ascii"))
    return out
