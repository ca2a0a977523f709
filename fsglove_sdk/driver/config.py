"""Per-hand glove configuration: which serial port carries which IMU, at what rate.

A glove is described by one TOML file (DESIGN §3, §4)::

    [glove]
    id = "fsglove-r01"
    hand = "right"
    rate_hz = 100
    baud = 115200
    mode = "9axis"            # or "6axis"

    [sync]
    slop_ms = 4.0             # approximate-time slop
    stale_limit_ms = 200      # past this an IMU is MISSING, not STALE
    latency_ms = 10.0         # optional: extra wait for a stalled IMU before a frame goes out without it

    [[ports]]
    url = "/dev/ttyCH9344USB0"   # any pyserial ``serial_for_url`` URL
    imu = 12
    baud = 115200                # optional per-port override

Every problem is a ``ConfigError`` naming the file, the key and what is wrong.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fsglove_sdk.datamodel import NUM_IMUS, HandSide

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

SUPPORTED_RATES_HZ = (1, 5, 10, 25, 50, 100, 200, 400)
"""Output rates the HI229 accepts for ``AT+ODR``."""

SUPPORTED_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
"""Line rates the HI229 accepts for ``AT+BAUD``."""

MODES = ("9axis", "6axis")
"""Fusion modes: 9-axis uses the magnetometer for heading, 6-axis does not."""

IMUSOL_FRAME_BYTES = 82
"""Bytes on the wire for one 0x91 IMUSOL frame (6 header + 76 payload)."""

BITS_PER_BYTE = 10
"""UART 8N1: start bit, 8 data bits, stop bit."""

MAX_LINE_LOAD = 0.9
"""Fraction of the line a stream may use before frames start queueing in the device."""


class ConfigError(ValueError):
    """A glove config that cannot be used; the message names the file, key and problem."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {problem}")


@dataclass(frozen=True)
class PortConfig:
    """One serial port and the IMU index wired to it.

    Attributes:
        url: pyserial ``serial_for_url`` URL (device path, ``loop://``, ``socket://host:port``).
        imu: IMU index 0..15 (MANO link) carried by this port.
        baud: Per-port line rate override, or ``None`` for the glove's rate.
    """

    url: str
    imu: int
    baud: int | None = None


@dataclass(frozen=True)
class SyncConfig:
    """Synchronizer settings.

    Attributes:
        slop_ms: Half-width of the window a sample may fall in around a frame's time, ms.
        stale_limit_ms: Age after which a non-updating IMU is MISSING instead of STALE, ms.
        latency_ms: Extra wait past ``frame time + slop`` before a frame is emitted incomplete, ms.
    """

    slop_ms: float = 4.0
    stale_limit_ms: float = 200.0
    latency_ms: float = 10.0

    @property
    def slop_ns(self) -> int:
        return int(round(self.slop_ms * 1e6))

    @property
    def stale_limit_ns(self) -> int:
        return int(round(self.stale_limit_ms * 1e6))

    @property
    def latency_ns(self) -> int:
        return int(round(self.latency_ms * 1e6))


@dataclass(frozen=True)
class GloveConfig:
    """A whole glove: identity, stream settings and the port → IMU map.

    Attributes:
        glove_id: Glove identifier, carried on every frame.
        hand: Which hand the glove is for.
        rate_hz: IMU output rate, Hz.
        baud: Default line rate, baud.
        mode: ``"9axis"`` or ``"6axis"``.
        sync: Synchronizer settings.
        ports: Port map, in file order.
        source: Where the config came from (file path or a label), for messages.
    """

    glove_id: str
    hand: HandSide
    rate_hz: int
    baud: int
    mode: str
    sync: SyncConfig = field(default_factory=SyncConfig)
    ports: tuple[PortConfig, ...] = ()
    source: str = "<config>"

    def __post_init__(self) -> None:
        object.__setattr__(self, "hand", HandSide.parse(self.hand))

    def port_baud(self, port: PortConfig) -> int:
        """Line rate for ``port``: its override, else the glove's."""
        return port.baud if port.baud is not None else self.baud

    def port_for_imu(self, imu: int) -> PortConfig | None:
        """The port carrying IMU ``imu``, or ``None`` if no port maps to it."""
        for port in self.ports:
            if port.imu == imu:
                return port
        return None

    @property
    def period_ns(self) -> int:
        """Nominal sample period, ns."""
        return int(round(1e9 / self.rate_hz))


def bundled_config(hand: str | HandSide) -> Path:
    """Path of the config shipped for ``hand`` (``fsglove_sdk/configs/<hand>.toml``)."""
    return Path(__file__).resolve().parent.parent / "configs" / f"{HandSide.parse(hand).value}.toml"


def required_baud(rate_hz: float) -> int | None:
    """Smallest supported baud that carries ``rate_hz`` IMUSOL frames, or ``None`` if none does."""
    need = rate_hz * IMUSOL_FRAME_BYTES * BITS_PER_BYTE
    for baud in SUPPORTED_BAUDS:
        if need <= MAX_LINE_LOAD * baud:
            return baud
    return None


def line_load(rate_hz: float, baud: int) -> float:
    """Fraction of a ``baud`` line used by ``rate_hz`` IMUSOL frames."""
    return rate_hz * IMUSOL_FRAME_BYTES * BITS_PER_BYTE / baud


_GLOVE_KEYS = {"id", "hand", "rate_hz", "baud", "mode"}
_SYNC_KEYS = {"slop_ms", "stale_limit_ms", "latency_ms"}
_PORT_KEYS = {"url", "imu", "baud"}
_TOP_KEYS = {"glove", "sync", "ports"}


def load_config(path: str | Path) -> GloveConfig:
    """Read and validate a glove TOML file.

    Raises:
        ConfigError: the file is missing, not valid TOML (with line) or not a valid config.
    """
    source = str(path)
    try:
        text = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(source, "", f"cannot read file: {exc.strerror or exc}") from None
    return config_from_toml(text, source)


def config_from_toml(text: bytes, source_name: str = "<config>") -> GloveConfig:
    """Parse and validate glove TOML bytes; ``ConfigError`` names ``source_name``, the key and the problem."""
    source = source_name
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(source, "", f"not UTF-8 text (byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "", f"TOML syntax error: {exc}") from None
    except RecursionError:
        raise ConfigError(source, "", "arrays or tables nested too deeply") from None
    return parse_config(data, source)


def parse_config(data: dict[str, Any], source_name: str = "<config>") -> GloveConfig:
    """Validate a parsed TOML mapping into a ``GloveConfig``.

    Raises:
        ConfigError: naming ``source_name``, the offending key and the problem.
    """
    src = source_name
    if not isinstance(data, dict):
        raise ConfigError(src, "", f"expected a table at top level, got {type(data).__name__}")
    _reject_unknown(src, "", data, _TOP_KEYS)

    glove = _table(src, data, "glove", required=True)
    _reject_unknown(src, "glove", glove, _GLOVE_KEYS)
    glove_id = _get(src, glove, "glove", "id", str)
    if not glove_id.strip():
        raise ConfigError(src, "glove.id", "must not be empty")
    hand_text = _get(src, glove, "glove", "hand", str)
    try:
        hand = HandSide.parse(hand_text)
    except ValueError:
        raise ConfigError(src, "glove.hand", f"must be 'right' or 'left', got {hand_text!r}") from None
    rate_hz = _get(src, glove, "glove", "rate_hz", int)
    if rate_hz not in SUPPORTED_RATES_HZ:
        raise ConfigError(src, "glove.rate_hz", f"{rate_hz} Hz is not an HI229 rate; use one of {list(SUPPORTED_RATES_HZ)}")
    baud = _get(src, glove, "glove", "baud", int)
    _check_baud(src, "glove.baud", baud, rate_hz)
    mode = _get(src, glove, "glove", "mode", str, default="9axis")
    if mode not in MODES:
        raise ConfigError(src, "glove.mode", f"must be one of {list(MODES)}, got {mode!r}")

    sync_table = _table(src, data, "sync", required=False)
    _reject_unknown(src, "sync", sync_table, _SYNC_KEYS)
    defaults = SyncConfig()
    slop_ms = _get(src, sync_table, "sync", "slop_ms", float, default=defaults.slop_ms)
    stale_ms = _get(src, sync_table, "sync", "stale_limit_ms", float, default=defaults.stale_limit_ms)
    latency_ms = _get(src, sync_table, "sync", "latency_ms", float, default=defaults.latency_ms)
    period_ms = 1000.0 / rate_hz
    if not 0.0 < slop_ms <= period_ms / 2:
        raise ConfigError(src, "sync.slop_ms", f"must be > 0 and at most half the {period_ms:g} ms period, got {slop_ms:g}")
    if latency_ms < 0.0:
        raise ConfigError(src, "sync.latency_ms", f"must be >= 0, got {latency_ms:g}")
    if stale_ms <= period_ms:
        raise ConfigError(src, "sync.stale_limit_ms", f"must exceed the {period_ms:g} ms period, got {stale_ms:g}")
    sync = SyncConfig(slop_ms=slop_ms, stale_limit_ms=stale_ms, latency_ms=latency_ms)

    ports = _parse_ports(src, data.get("ports", []), rate_hz)
    return GloveConfig(
        glove_id=glove_id,
        hand=hand,
        rate_hz=rate_hz,
        baud=baud,
        mode=mode,
        sync=sync,
        ports=ports,
        source=src,
    )


def dump_config(config: GloveConfig) -> str:
    """TOML text that ``load_config`` reads back to an equal ``GloveConfig`` (bar ``source``)."""
    lines = [
        "[glove]",
        f"id = {_toml_str(config.glove_id)}",
        f"hand = {_toml_str(config.hand.value)}",
        f"rate_hz = {config.rate_hz}",
        f"baud = {config.baud}",
        f"mode = {_toml_str(config.mode)}",
        "",
        "[sync]",
        f"slop_ms = {config.sync.slop_ms!r}",
        f"stale_limit_ms = {config.sync.stale_limit_ms!r}",
        f"latency_ms = {config.sync.latency_ms!r}",
    ]
    for port in config.ports:
        lines += ["", "[[ports]]", f"url = {_toml_str(port.url)}", f"imu = {port.imu}"]
        if port.baud is not None:
            lines.append(f"baud = {port.baud}")
    return "\n".join(lines) + "\n"


def _parse_ports(src: str, raw: Any, rate_hz: int) -> tuple[PortConfig, ...]:
    if not isinstance(raw, list):
        raise ConfigError(src, "ports", f"must be an array of tables ([[ports]]), got {type(raw).__name__}")
    if not raw:
        raise ConfigError(src, "ports", "no [[ports]] entries; at least one port is needed")
    if len(raw) > NUM_IMUS:
        raise ConfigError(src, "ports", f"{len(raw)} entries; a glove has at most {NUM_IMUS}")
    ports: list[PortConfig] = []
    url_at: dict[str, int] = {}
    imu_at: dict[int, int] = {}
    for i, entry in enumerate(raw):
        key = f"ports[{i}]"
        if not isinstance(entry, dict):
            raise ConfigError(src, key, f"must be a table, got {type(entry).__name__}")
        _reject_unknown(src, key, entry, _PORT_KEYS)
        url = _get(src, entry, key, "url", str)
        if not url.strip():
            raise ConfigError(src, f"{key}.url", "must not be empty")
        imu = _get(src, entry, key, "imu", int)
        if not 0 <= imu < NUM_IMUS:
            raise ConfigError(src, f"{key}.imu", f"IMU index {imu} outside 0..{NUM_IMUS - 1}")
        baud = _get(src, entry, key, "baud", int, default=None)
        if baud is not None:
            _check_baud(src, f"{key}.baud", baud, rate_hz)
        if url in url_at:
            raise ConfigError(src, f"{key}.url", f"duplicate port {url!r} (already ports[{url_at[url]}])")
        if imu in imu_at:
            raise ConfigError(src, f"{key}.imu", f"duplicate IMU {imu} (already ports[{imu_at[imu]}])")
        url_at[url] = i
        imu_at[imu] = i
        ports.append(PortConfig(url=url, imu=imu, baud=baud))
    return tuple(ports)


def _check_baud(src: str, key: str, baud: int, rate_hz: int) -> None:
    if baud not in SUPPORTED_BAUDS:
        raise ConfigError(src, key, f"{baud} is not an HI229 baud; use one of {list(SUPPORTED_BAUDS)}")
    if line_load(rate_hz, baud) > MAX_LINE_LOAD:
        need = required_baud(rate_hz)
        hint = f"use baud {need} or more" if need else "no supported baud carries it"
        raise ConfigError(
            src,
            key,
            f"{rate_hz} Hz x {IMUSOL_FRAME_BYTES} B x {BITS_PER_BYTE} bit = {line_load(rate_hz, baud):.0%} "
            f"of {baud} baud (limit {MAX_LINE_LOAD:.0%}); {hint}",
        )


_MISSING = object()


def _table(src: str, data: dict[str, Any], key: str, required: bool) -> dict[str, Any]:
    value = data.get(key, _MISSING)
    if value is _MISSING:
        if required:
            raise ConfigError(src, key, f"missing [{key}] table")
        return {}
    if not isinstance(value, dict):
        raise ConfigError(src, key, f"must be a table ([{key}]), got {type(value).__name__}")
    return value


def _reject_unknown(src: str, prefix: str, table: dict[str, Any], known: set[str]) -> None:
    for name in table:
        if name not in known:
            key = f"{prefix}.{name}" if prefix else name
            raise ConfigError(src, key, f"unknown key; expected one of {sorted(known)}")


def _get(src: str, table: dict[str, Any], prefix: str, name: str, kind: type, default: Any = _MISSING) -> Any:
    key = f"{prefix}.{name}"
    value = table.get(name, _MISSING)
    if value is _MISSING:
        if default is _MISSING:
            raise ConfigError(src, key, "missing required key")
        return default
    # TOML booleans are Python ints; refuse them where a number is meant.
    if isinstance(value, bool) and kind is not bool:
        raise ConfigError(src, key, f"expected {kind.__name__}, got boolean {value!r}")
    if kind is float and isinstance(value, int):
        value = float(value)
    if not isinstance(value, kind):
        raise ConfigError(src, key, f"expected {kind.__name__}, got {type(value).__name__} {value!r}")
    if kind is float and not math.isfinite(value):
        raise ConfigError(src, key, f"must be a finite number, got {value!r}")
    return value


def _toml_str(text: str) -> str:
    # JSON string escapes are a subset of TOML basic-string escapes.
    return json.dumps(text, ensure_ascii=False)
