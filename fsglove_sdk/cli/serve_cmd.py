"""``fsglove serve``: the glove's serial ports (or any source) → the fsglove.v1 gRPC server.

Runs on the glove's SBC; nothing on this path imports torch or scipy. With ``--config``
the server can also set up the IMUs (``ImuSetup``): it releases the ports, sends the AT
sequence and reopens them at the new settings. Prints one
``serving <glove> on <host:port>`` line once it listens, and exits 0 on SIGTERM or
SIGINT after ending every client stream.

Defaults keep the glove off the network: it listens on loopback, and a bind to any
other address needs a token (``--token-file``) or an explicit ``--insecure-public``
(which warns that anyone who can reach the port can stream, stop and reconfigure
the glove). The port is exclusive: a second server on it fails with a clear error.
With ``--config``, serial ports that cannot be opened are an error before serving.
See docs/security.md.
"""

from __future__ import annotations

import argparse
import signal
import threading


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("serve", help="serve a glove over gRPC (serial driver -> sync -> fsglove.v1)")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--config", help="glove TOML file: read its serial ports")
    what.add_argument("--source", help="any source spec instead, e.g. sim, sim:left, serial:glove.toml")
    p.add_argument("--bind", default="127.0.0.1:50051", help="host:port to listen on (0.0.0.0:50051 for the network)")
    auth = p.add_mutually_exclusive_group()
    auth.add_argument("--token", help="shared token clients must send (visible in ps; prefer --token-file)")
    auth.add_argument("--token-file", help="file holding the shared token")
    p.add_argument("--tls-cert", help="PEM server certificate chain (with --tls-key)")
    p.add_argument("--tls-key", help="PEM private key of the certificate")
    p.add_argument("--insecure-public", action="store_true",
                   help="allow a non-loopback --bind without a token (anyone on the network can control the glove)")  # fmt: skip
    p.add_argument("--queue", type=int, default=200, help="per-client queue, frames (slow clients drop beyond it)")
    p.add_argument("--max-clients", type=int, default=32, help="concurrent streaming clients")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from fsglove_sdk.cli.main import CliError, CommandFailed
    from fsglove_sdk.transport.server import GloveServer, check_tls_pair, is_loopback, parse_bind, read_token_file

    if (args.tls_cert is None) != (args.tls_key is None):
        raise CliError("--tls-cert and --tls-key go together")
    if args.queue < 1 or args.max_clients < 1:
        raise CliError("--queue and --max-clients must be >= 1")
    try:
        host, _ = parse_bind(args.bind)
        token = read_token_file(args.token_file) if args.token_file else args.token
        cert = _read(args.tls_cert) if args.tls_cert else None
        key = _read(args.tls_key) if args.tls_key else None
        if cert is not None and key is not None:
            check_tls_pair(cert, key)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if not is_loopback(host) and token is None:
        if not args.insecure_public:
            raise CliError(f"--bind {args.bind} reaches beyond this machine without a token: anyone who can reach it "
                           "could stream, stop and reconfigure the glove. Give --token-file (and --tls-cert/--tls-key), "
                           "or --insecure-public to accept that")  # fmt: skip
        print(f"fsglove serve: warning: serving on {args.bind} with no token: any host that can reach this port can "
              "stream, stop and reconfigure the glove", file=sys.stderr)  # fmt: skip
    source = _open_source(args)
    if args.config:
        try:
            _check_ports(source)
        except CommandFailed:
            source.close()
            raise
    factory = None
    if args.config:
        from fsglove_sdk.driver.source import SerialGloveSource

        # ImuSetup rebuilds the serial source from the config with the new settings.
        factory = SerialGloveSource
    try:
        server = GloveServer(
            source,
            args.bind,
            token=token,
            tls_cert=cert,
            tls_key=key,
            queue_frames=args.queue,
            max_batch=32,
            max_clients=args.max_clients,
            source_factory=factory,
        )
        server.start()
    except ValueError as exc:
        source.close()
        raise CliError(str(exc)) from None
    except (OSError, RuntimeError) as exc:
        source.close()
        raise CommandFailed(str(exc)) from None

    done = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        done.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    host = args.bind.rsplit(":", 1)[0]
    security = ", ".join(s for s in ("tls" if cert else "", "token" if token else "") if s) or "insecure"
    print(f"serving {server.info.glove_id or server.info.source} on {host}:{server.port} ({security})", flush=True)
    # Event.wait with a timeout keeps the main thread responsive to signals.
    while not done.wait(0.5):
        pass
    server.stop(grace_s=0.5)
    return 0


def _open_source(args: argparse.Namespace):
    from fsglove_sdk.cli.main import CliError

    if args.config:
        from fsglove_sdk.driver.config import ConfigError
        from fsglove_sdk.driver.source import SerialGloveSource

        try:
            return SerialGloveSource(args.config)
        except (ConfigError, OSError) as exc:
            raise CliError(str(exc)) from None
    from fsglove_sdk.registry import PluginError
    from fsglove_sdk.sources import open_source

    try:
        return open_source(args.source)
    except (PluginError, ValueError, OSError) as exc:
        raise CliError(str(exc)) from None


def _check_ports(source, timeout_s: float = 2.0) -> None:
    """``CommandFailed`` naming every configured serial port that cannot be opened."""
    import time

    from fsglove_sdk.cli.main import CommandFailed

    imus = {p.imu for p in source.config.ports}
    deadline = time.monotonic() + timeout_s
    while True:
        health = [h for h in source.health() if h.imu in imus]
        failed = [h for h in health if not h.connected and h.last_error.startswith("cannot open")]
        if failed or all(h.connected for h in health) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    if failed:
        detail = "; ".join(f"IMU {h.imu}: {h.last_error}" for h in failed[:4]) + (" ..." if len(failed) > 4 else "")
        raise CommandFailed(f"{len(failed)} of {len(imus)} serial ports of {source.config.source} cannot be opened: {detail}")


def _read(path: str) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror or exc}") from None
