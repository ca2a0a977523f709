"""``fsglove record``: glove sources (and trackers) into an MCAP recording, losslessly.

Every field of every IMU sample of every glove frame, tracker samples and the
calibration profiles (as metadata) go to the file as they arrive. Ctrl-C or
SIGTERM finishes the file properly; a killed recorder loses at most the open
chunk (``--chunk-seconds``), and ``fsglove recover`` gives it a summary again.

The recording is written at its own name as it grows (so a killed recorder
leaves it there). An existing file is refused unless ``--force``, which writes
under a temporary name and replaces the old file when the recording ends; an
input of the command (a profile, a replayed recording) is never overwritten.
A recording that ends with nothing written is an error (exit 1).
"""

from __future__ import annotations

import argparse
import queue
import signal
import threading
import time
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "record",
        help="record glove sources and trackers to an MCAP file",
        description="Record raw glove frames (lossless), tracker samples and calibration profiles to MCAP until the "
        "sources end, --duration passes, or Ctrl-C. Needs the fsglove-exporters plugin.",
    )
    p.add_argument("output", type=Path, help="the .mcap file to write")
    p.add_argument("--source", action="append", required=True,
                   help="glove source, e.g. sim, sim:left, serial:glove.toml, grpc://host:50051 (repeat for two hands)")  # fmt: skip
    p.add_argument("--profile", action="append", default=[], type=Path, help="calibration profile to store (repeatable)")
    p.add_argument("--tracker", action="append", default=[], help="tracker plugin NAME[:SPEC] to record (repeatable)")
    p.add_argument("--duration", type=float, default=None, help="seconds to record (default: until the sources end or Ctrl-C)")
    p.add_argument("--chunk-seconds", type=float, default=1.0, help="longest a chunk stays open, s (what a crash can lose)")
    p.add_argument("--force", action="store_true", help="replace an existing output file (when the recording ends)")
    p.set_defaults(func=run)


def _pump(name: str, items, out: queue.Queue, stop: threading.Event) -> None:
    try:
        for item in items:
            out.put(item)
            if stop.is_set():
                break
    except Exception as exc:  # reported by the main loop, which owns the file
        out.put(RuntimeError(f"{name}: {type(exc).__name__}: {exc}"))
    finally:
        out.put(_Ended(name))


class _Ended:
    def __init__(self, name: str) -> None:
        self.name = name


def _open_tracker(spec: str):
    from fsglove_sdk.plugin_api import GROUP_TRACKERS
    from fsglove_sdk.registry import load

    name, _, rest = spec.partition(":")
    cls = load(GROUP_TRACKERS, name)
    from_spec = getattr(cls, "from_spec", None)
    return from_spec(rest) if callable(from_spec) else cls()


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from fsglove_sdk.calibration.profile import ProfileError, load_profile
    from fsglove_sdk.cli.main import CliError, CommandFailed
    from fsglove_sdk.cli.outputs import PendingOutput, check_output, input_paths
    from fsglove_sdk.plugin_api import GROUP_EXPORTERS
    from fsglove_sdk.registry import PluginError, load
    from fsglove_sdk.sources import open_source

    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration must be > 0, got {args.duration}")
    if not args.chunk_seconds > 0:
        raise CliError(f"--chunk-seconds must be > 0, got {args.chunk_seconds}")
    check_output(args.output, [*args.profile, *input_paths(args.source), *input_paths(args.tracker)], args.force)
    try:
        profiles = [load_profile(p) for p in args.profile]
        exporter_cls = load(GROUP_EXPORTERS, "mcap")
    except (ProfileError, PluginError) as exc:
        raise CliError(str(exc)) from None
    console = Console(stderr=True)
    opened = []
    stop = threading.Event()
    items: queue.Queue = queue.Queue(maxsize=10_000)
    # Ctrl-C and SIGTERM only set ``stop`` (the pumps' and the loop's): an exception raised inside
    # exporter.write could land between a chunk's bookkeeping and its bytes and lose the chunk.
    # An inherited ignored SIGINT (a background job) stays ignored.

    def request_stop(signum, frame) -> None:
        stop.set()

    previous_term = signal.signal(signal.SIGTERM, request_stop)
    previous_int = signal.getsignal(signal.SIGINT)
    if previous_int is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, request_stop)
    exporter = None
    pending = PendingOutput(args.output) if args.output.exists() else None
    frames = 0
    try:
        for spec in args.source:
            try:
                opened.append((spec, open_source(spec), "frames"))
            except (PluginError, ValueError, OSError, TimeoutError) as exc:
                raise CliError(f"--source {spec}: {exc}") from None
        for spec in args.tracker:
            try:
                opened.append((spec, _open_tracker(spec), "poses"))
            except (PluginError, ValueError, OSError) as exc:
                raise CliError(f"--tracker {spec}: {exc}") from None
        metadata = {"sources": " ".join(args.source), "trackers": " ".join(args.tracker),
                    "started_unix_ns": str(time.time_ns())}  # fmt: skip
        try:
            exporter = exporter_cls(str(pending.path if pending else args.output), {"profiles": profiles, "metadata": metadata, "chunk_seconds": args.chunk_seconds})
        except OSError as exc:
            raise CliError(f"{args.output}: cannot write: {exc.strerror or exc}") from None
        glove_specs = set(args.source)
        for spec, obj, method in opened:
            threading.Thread(target=_pump, args=(spec, getattr(obj, method)(), items, stop), daemon=True,
                             name=f"fsglove-record-{spec}").start()  # fmt: skip
        console.print(f"recording to {args.output}" + (f" for {args.duration:g} s" if args.duration else "; Ctrl-C to stop"))
        deadline = None if args.duration is None else time.monotonic() + args.duration
        live = set(glove_specs)
        while live and not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            try:
                item = items.get(timeout=0.1)
            except queue.Empty:
                continue
            if isinstance(item, _Ended):
                live.discard(item.name)
            elif isinstance(item, Exception):
                console.print(f"[red]{item}[/red]")
            else:
                exporter.write(item)
                frames += 1
        if stop.is_set():
            console.print("stopping")
        if not frames:
            raise CommandFailed(f"nothing was recorded: the source(s) {', '.join(args.source)} gave no frame"
                                + (f" in {args.duration:g} s" if args.duration else ""))  # fmt: skip
        console.print(f"{frames} messages written to {args.output}")
        return 0
    finally:
        stop.set()
        for _, obj, _ in opened:
            obj.close()
        if exporter is not None:
            exporter.close()
        # An existing file is replaced only by a recording that holds something.
        if pending is not None and frames:
            pending.commit()
        elif pending is not None:
            pending.discard()
        elif not frames and exporter is not None:
            args.output.unlink(missing_ok=True)
        signal.signal(signal.SIGTERM, previous_term)
        if previous_int is not signal.SIG_IGN:
            signal.signal(signal.SIGINT, previous_int)
