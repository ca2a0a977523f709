"""``fsglove imu scan`` / ``fsglove imu setup``: find what answers on the ports, configure HI229s."""

from __future__ import annotations

import argparse

from fsglove_sdk.driver.at_commands import REPLY_TIMEOUT_S

DEFAULT_SCAN_BAUDS = (115200, 921600, 460800, 230400, 9600)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("imu", help="scan serial ports for HI229s, or configure them over AT commands")
    sub = p.add_subparsers(dest="imu_command", metavar="ACTION", required=True)

    scan = sub.add_parser("scan", help="table of ports and what answers on each (baud, ids, rate)")
    where = scan.add_mutually_exclusive_group(required=True)
    where.add_argument("--config", help="glove TOML: scan every port in it")
    where.add_argument("--port", action="append", metavar="URL", help="port URL (repeatable)")
    scan.add_argument("--bauds", type=int, nargs="+", default=list(DEFAULT_SCAN_BAUDS), help="candidate bauds, in order")
    scan.add_argument("--listen", type=float, default=0.5, help="seconds to listen at each baud")
    scan.set_defaults(func=run_scan)

    setup = sub.add_parser("setup", help="send the AT setup sequence (rate, baud, mode) and reset")
    target = setup.add_mutually_exclusive_group(required=True)
    target.add_argument("--config", help="glove TOML: set up its ports (rate/baud/mode default to it)")
    target.add_argument("--port", metavar="URL", help="one port URL")
    setup.add_argument("--imu", type=int, help="with --config: only the port of this IMU")
    setup.add_argument("--rate", type=int, help="output rate, Hz")
    setup.add_argument("--baud", type=int, help="new baud (applied at reset)")
    setup.add_argument("--mode", choices=("6axis", "9axis"), help="fusion mode")
    setup.add_argument("--current-baud", type=int, help="baud the module uses now (default: config's, else 115200)")
    setup.add_argument("--pause", type=float, default=0.1, help="pause after each command, s")
    setup.add_argument("--reply-timeout", type=float, default=REPLY_TIMEOUT_S,
                       help="longest wait for each command's OK, s (a busy host reads replies late)")  # fmt: skip
    setup.set_defaults(func=run_setup)


def _load(path: str):
    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.driver.config import ConfigError, load_config

    try:
        return load_config(path)
    except ConfigError as exc:
        raise CliError(str(exc)) from None


def run_scan(args: argparse.Namespace) -> int:
    from concurrent.futures import ThreadPoolExecutor

    from rich.console import Console
    from rich.table import Table

    from fsglove_sdk.driver.at_commands import scan_port

    if args.config:
        cfg = _load(args.config)
        targets = [(p.url, str(p.imu)) for p in cfg.ports]
    else:
        targets = [(url, "") for url in args.port]
    with ThreadPoolExecutor(max_workers=min(16, len(targets))) as pool:
        results = list(pool.map(lambda t: scan_port(t[0], args.bauds, args.listen), targets))

    table = Table(title="fsglove imu scan")
    for col in ("port", "IMU (config)", "answer", "baud", "frames", "ids", "rate Hz", "tags", "CRC err", "detail"):
        table.add_column(col, justify="right" if col in ("frames", "rate Hz", "CRC err") else "left")
    for (url, imu), r in zip(targets, results):
        colour = {"hi229": "green", "text": "yellow"}.get(r.answer, "red")
        detail = r.error or "; ".join(r.text) or (f"tried {r.tried}" if r.answer != "hi229" else "")
        table.add_row(
            url,
            imu,
            f"[{colour}]{r.answer}[/{colour}]",
            str(r.baud or "-"),
            str(r.frames),
            ",".join(map(str, r.ids)),
            f"{r.rate_hz:.1f}",
            ",".join(f"0x{t:02X}" for t in r.tags),
            str(r.crc_errors),
            detail,
        )
    Console().print(table)
    return 0 if all(r.answer == "hi229" for r in results) else 1


def run_setup(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.driver.at_commands import send_setup, setup_sequence

    if args.config:
        cfg = _load(args.config)
        ports = [p for p in cfg.ports if args.imu is None or p.imu == args.imu]
        if not ports:
            raise CliError(f"{args.config}: no port carries IMU {args.imu}")
        targets = [(p.url, str(p.imu), args.current_baud or cfg.port_baud(p)) for p in ports]
        rate = args.rate or cfg.rate_hz
        baud = args.baud or cfg.baud
        mode = args.mode or cfg.mode
    else:
        if args.imu is not None:
            raise CliError("--imu needs --config")
        missing = [name for name in ("rate", "baud", "mode") if getattr(args, name) is None]
        if missing:
            raise CliError(f"with --port, give {', '.join('--' + m for m in missing)}")
        targets = [(args.port, "", args.current_baud or 115200)]
        rate, baud, mode = args.rate, args.baud, args.mode
    try:
        setup_sequence(rate, baud, mode)
    except ValueError as exc:
        raise CliError(str(exc)) from None

    table = Table(title=f"fsglove imu setup: {rate} Hz, {baud} baud, {mode}")
    for col in ("port", "IMU (config)", "sent at", "result", "replies"):
        table.add_column(col)
    ok = True
    for url, imu, current in targets:
        try:
            result = send_setup(url, current, rate, baud, mode, pause_s=args.pause, reply_timeout_s=args.reply_timeout)
        except (OSError, ValueError) as exc:
            ok = False
            table.add_row(url, imu, str(current), "[red]error[/red]", str(exc))
            continue
        ok &= result.all_ok
        status = "[green]ok[/green]" if result.all_ok else "[yellow]no OK[/yellow]"
        replies = " | ".join(" ".join(r) or "-" for r in result.replies)
        table.add_row(url, imu, str(current), status, replies)
    Console().print(table)
    return 0 if ok else 1
