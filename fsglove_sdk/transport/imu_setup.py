"""IMU setup for a running glove server: plan the new glove config, send the AT sequence to each port.

The server owns the order (pause the stream, close the driver, ``send_all``, reopen
at ``applied_config``); this module holds the decisions: which ports, which
settings, and what the config is once the modules have been set up.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

from fsglove_sdk.driver.at_commands import SetupResult, send_setup, setup_sequence
from fsglove_sdk.driver.config import GloveConfig


class SetupError(ValueError):
    """A setup request that cannot be carried out; the message names the field and the problem."""


@dataclass(frozen=True)
class SetupTarget:
    """One port to set up: its IMU, URL, the baud it talks now and the baud it gets."""

    imu: int
    url: str
    current_baud: int
    new_baud: int


@dataclass(frozen=True)
class SetupPlan:
    """What a request does: the ports to set up and the glove-wide rate (Hz) and mode."""

    targets: tuple[SetupTarget, ...]
    rate_hz: int
    mode: str
    baud: int
    """Requested baud, 0 = each port keeps its own."""


@dataclass(frozen=True)
class TargetOutcome:
    """What happened on one port: the AT exchange, or why the port could not be used."""

    target: SetupTarget
    result: SetupResult | None
    error: str = ""

    @property
    def ok(self) -> bool:
        return self.result is not None and self.result.all_ok

    @property
    def message(self) -> str:
        if self.result is None:
            return self.error
        if self.result.all_ok:
            return "ok"
        silent = [c.decode("ascii").strip() for c, r in zip(self.result.sent[:-1], self.result.replies) if "OK" not in r]
        return f"no OK after {', '.join(silent)}"


def plan_setup(config: GloveConfig, imus: Sequence[int], rate_hz: int = 0, baud: int = 0, mode: str = "") -> SetupPlan:
    """Validate a setup request against ``config`` (0 / "" = keep the configured value).

    Raises:
        SetupError: an IMU without a port, a rate or mode change for only some IMUs (both are
            glove-wide), settings an HI229 does not take, or a rate the sync settings cannot run at.
    """
    by_imu = {p.imu: p for p in config.ports}
    for i, k in enumerate(imus):
        if k not in by_imu:
            raise SetupError(f"imus[{i}]: no port carries IMU {k} in {config.source} (IMUs {sorted(by_imu)})")
    new_rate = rate_hz or config.rate_hz
    new_mode = mode or config.mode
    subset = bool(imus) and set(imus) != set(by_imu)
    if subset and (new_rate != config.rate_hz or new_mode != config.mode):
        raise SetupError(
            f"rate_hz and mode are glove-wide: to change them leave imus empty (set up every IMU), "
            f"not only {sorted(set(imus))}"
        )
    ports = [by_imu[k] for k in dict.fromkeys(imus)] if imus else list(config.ports)
    targets = []
    for port in ports:
        current = config.port_baud(port)
        target = SetupTarget(port.imu, port.url, current, baud or current)
        try:
            setup_sequence(new_rate, target.new_baud, new_mode)
        except ValueError as exc:
            raise SetupError(f"IMU {port.imu} on {port.url}: {exc}") from None
        targets.append(target)
    period_ms = 1000.0 / new_rate
    if config.sync.slop_ms > period_ms / 2 or config.sync.stale_limit_ms <= period_ms:
        raise SetupError(
            f"rate_hz: {new_rate} Hz needs sync.slop_ms <= {period_ms / 2:g} and sync.stale_limit_ms > {period_ms:g} "
            f"(the config has {config.sync.slop_ms:g} and {config.sync.stale_limit_ms:g}); change the config file"
        )
    return SetupPlan(tuple(targets), new_rate, new_mode, baud)


Sender = Callable[[str, int, int, int, str, float], SetupResult]


def send_all(plan: SetupPlan, pause_s: float, send: Sender = send_setup) -> list[TargetOutcome]:
    """Send the AT sequence to every target at once (one thread per port); outcomes in plan order.

    The ports must be free (the driver closed). A port that cannot be opened or written
    gives an outcome with ``error`` set; the others go ahead.
    """

    def one(t: SetupTarget) -> TargetOutcome:
        try:
            return TargetOutcome(t, send(t.url, t.current_baud, plan.rate_hz, t.new_baud, plan.mode, pause_s))
        except (OSError, ValueError) as exc:
            return TargetOutcome(t, None, f"{t.url}: {exc}")

    if not plan.targets:
        return []
    with ThreadPoolExecutor(max_workers=len(plan.targets), thread_name_prefix="fsglove-imu-setup") as pool:
        return list(pool.map(one, plan.targets))


def applied_config(config: GloveConfig, plan: SetupPlan, outcomes: Sequence[TargetOutcome]) -> GloveConfig:
    """``config`` after the setup: new rate and mode, and the new baud on every port that took the sequence.

    A port whose sequence could not be sent keeps the baud it had. When every port moves to
    one requested baud it becomes the glove's baud and the per-port overrides go.
    """
    sent = {o.target.imu: o.target.new_baud for o in outcomes if o.result is not None}
    if plan.baud and len(sent) == len(config.ports) and set(sent) == {p.imu for p in config.ports}:
        ports = tuple(replace(p, baud=None) for p in config.ports)
        return replace(config, rate_hz=plan.rate_hz, mode=plan.mode, baud=plan.baud, ports=ports)
    ports = tuple(
        replace(p, baud=sent[p.imu]) if p.imu in sent and sent[p.imu] != config.port_baud(p) else p for p in config.ports
    )
    return replace(config, rate_hz=plan.rate_hz, mode=plan.mode, ports=ports)
