"""``fsglove serve``: the glove's serial ports (or any source) → the fsglove.v1 gRPC server.

Runs on the glove's SBC; nothing on this path imports torch or scipy. With ``--config``
the server can also set up the IMUs (``ImuSetup``): it releases the ports, sends the AT
sequence and reopens them at the new settings. Prints one
``serving <glove> on <host:port>`` line once it listens, and exits 0 on SIGTERM or
SIGINT after ending every client stream.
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
    p.add_argument("--queue", type=int, default=200, help="per-client queue, frames (slow clients drop beyond it)")
    p.add_argument("--max-clients", type=int, default=32, help="concurrent streaming clients")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.transport.server import GloveServer, read_token_file

    if (args.tls_cert is None) != (args.tls_key is None):
        raise CliError("--tls-cert and --tls-key go together")
    try:
        token = read_token_file(args.token_file) if args.token_file else args.token
        cert = _read(args.tls_cert) if args.tls_cert else None
        key = _read(args.tls_key) if args.tls_key else None
    except ValueError as exc:
        raise CliError(str(exc)) from None
    source = _open_source(args)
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
    except (ValueError, OSError, RuntimeError) as exc:
        source.close()
        raise CliError(str(exc)) from None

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


def _read(path: str) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror or exc}") from None
