"""``fsglove teleop``: glove → calibrated hand → retargeter → robot hand hardware, live.

``fsglove teleop --source sim --profile me.json --robot leap_right --port /dev/ttyUSB0 [--record take.mcap] [--dry-run]``

The robot output comes from the ``fsglove.robot_outputs`` plugin group (the ``leap`` output of
``fsglove-leap-hardware`` for LEAP hands) and owns all safety: joint limits, slew limit,
startup ramp, current limit and the watchdog that holds the pose when frames stop for 100 ms
and switches torque off after 1 s. Ctrl-C, SIGTERM and any error leave through the output's
``close``, which switches torque off. It runs on the live pipeline (``fsglove_sdk.pipeline``):
each glove frame is calibrated, retargeted and written to the bus in the main thread before
the next is taken; the status line is a sink in a thread of its own, ``--record`` one in a
process of its own (ready before the servos are configured) that writes the glove and hand
frames and the robot's commanded and measured joints (``fsglove_sdk.robot_record``) into one
MCAP file. The heap built at startup is frozen (``gc.freeze``) before the output starts.
"""

from __future__ import annotations

import argparse
import gc
import itertools
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from fsglove_sdk.cli.stream_cmd import add_sender_arguments, open_senders
from fsglove_sdk.pipeline import LIVE_MAX_AGE_S, HandStage, Pipeline, ProcessSink, RetargetStage, RobotStage, arrival_time_ns
from fsglove_sdk.robot_record import teleop_record_sinks


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("teleop", help="teleoperate a robot hand (LEAP) from the glove, with safety limits",
                              description="Drive a robot hand live from a glove source through the calibrated stream "
                              "and the retargeter. Needs a robot-output plugin (fsglove-leap-hardware for LEAP) and "
                              "the retarget plugin.")  # fmt: skip
    p.add_argument("--source", required=True, help="glove source, e.g. sim, serial:glove.toml, grpc://pi:50051")
    p.add_argument("--profile", required=True, help="calibration profile JSON")
    p.add_argument("--robot", default="leap_right", help="robot hand (default leap_right)")
    p.add_argument("--port", required=True, help="serial port of the robot's bus (e.g. /dev/ttyUSB0, or fsglove sim-leap's pty)")
    p.add_argument("--output", help="robot-output plugin name (default: the one that drives --robot)")
    p.add_argument("--retargeter", default="mink", help="retargeter plugin name (default mink)")
    p.add_argument("--record", help="also write the glove and hand frames and the robot's commanded and measured joints to this .mcap file")
    add_sender_arguments(p, ("foxglove",))
    p.add_argument("--dry-run", action="store_true", help="run everything but switch torque on")
    p.add_argument("--current-limit", type=int, help="servo current limit, mA (LEAP default 350; full motors ~550)")
    p.add_argument("--max-velocity", type=float, help="slew limit of every joint, rad/s (default 6)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="robot-output option (repeatable)")
    p.add_argument("--frames", type=int, default=0, help="stop after this many frames (0: until the source ends or Ctrl-C)")
    p.add_argument("--max-age", type=float, default=LIVE_MAX_AGE_S,
                   help=f"skip frames older than this since serial arrival, s (default {LIVE_MAX_AGE_S:g}: the robot "
                        "follows the newest pose; 0 keeps every frame, e.g. for a replayed recording)")  # fmt: skip
    p.set_defaults(func=run)


def robot_output_class(robot: str, name: str | None) -> Any:
    """The robot-output plugin class for ``robot`` (by ``name``, or the first that lists ``robot``)."""
    from fsglove_sdk.cli.main import CliError
    from fsglove_sdk.plugin_api import GROUP_ROBOT_OUTPUTS
    from fsglove_sdk.registry import PluginError, discover, load

    if name:
        try:
            return load(GROUP_ROBOT_OUTPUTS, name)
        except PluginError as exc:
            raise CliError(str(exc)) from None
    infos = discover(GROUP_ROBOT_OUTPUTS)
    for info in infos:
        if info.ok and robot in info.obj.robots:
            return info.obj
    known = ", ".join(f"{i.name} ({', '.join(i.obj.robots)})" for i in infos if i.ok) or "none installed"
    broken = "; ".join(f"{i.name}: {i.error}" for i in infos if not i.ok)
    raise CliError(f"no robot output drives {robot!r} (outputs: {known}{'; failed: ' + broken if broken else ''}); "
                   "install fsglove-leap-hardware for LEAP hands")  # fmt: skip


RECORD_READY_S = 60.0
"""How long ``--record``'s process may take to start (imports on a busy machine), s."""

REFINE_WITHIN_S = 0.006
"""How long after a frame's serial arrival the retargeter's refinement may run, s: it runs once
the frame's goal is written, and a 100 Hz glove's next frame arrives 10 ms after this one."""

STATUS_EVERY_S = 2.0
"""How often the status line is printed while teleoperating, s."""


class StatusSink:
    """Prints the status line every ``STATUS_EVERY_S``, latency over those seconds (a pipeline sink: never delays the robot)."""

    name = "status"

    def __init__(self, output: Any, stream: Any = None) -> None:
        self.output = output
        self.stream = stream if stream is not None else sys.stderr
        self.frames = 0
        self.latency_ns: deque[int] = deque(maxlen=10_000)
        self._next = time.monotonic() + STATUS_EVERY_S

    def write(self, item: Any) -> None:
        self.frames += 1
        self.latency_ns.append(item.latency_ns)
        if (now := time.monotonic()) >= self._next:
            self._next = now + STATUS_EVERY_S
            print(status_line(self.frames, np.asarray(self.latency_ns), self.output), file=self.stream, flush=True)
            self.latency_ns.clear()  # each line reports its own 2 s (and the percentile stays a short call)

    def close(self) -> None:
        pass


def status_line(frames: int, latency_ns: np.ndarray, output: Any) -> str:
    """Frames sent, serial arrival → goal written p50/p99 (ms) and the robot output's state, one line."""
    p50, p99 = np.percentile(latency_ns / 1e6, [50, 99]) if latency_ns.size else (float("nan"),) * 2
    s = output.stats()
    return (f"{frames} frames, frame→bus p50 {p50:.2f} ms p99 {p99:.2f} ms; watchdog {s.get('watchdog')}, "
            f"torque {s.get('torque')}; status packets corrupt {s.get('status_corrupt', 0)} missing "
            f"{s.get('status_missing', 0)}, telemetry reads dropped {s.get('reads_dropped', 0)}; "
            f"clamped joints {s.get('clamped_joints', 0)}")  # fmt: skip


def teleop_pipeline(tracker: Any, retargeter: Any, output: Any, sinks: Sequence[Any] = (), max_frames: int = 0,
                    max_age_s: float | None = None, arrival_ns: Callable[[Any], int] | None = None,
                    refine_within_s: float | None = REFINE_WITHIN_S) -> Pipeline:  # fmt: skip
    """The live pipeline of ``teleop``: ``HandTracker`` → retargeter → robot output, then ``sinks``.

    The robot command is a stage, so each frame is calibrated, retargeted and written to the
    bus before the next is taken; the retargeter's refinement (the mink pinch reseed) runs
    after the goal is written, within ``refine_within_s`` of the frame's arrival (``None``: in
    the retargeter's step, before the goal); recording and status are sinks in their own threads.
    Frames older than ``max_age_s`` when taken are skipped (``None``: every frame).
    """
    stages = [HandStage(tracker), RetargetStage(retargeter, refine_within_s=refine_within_s), RobotStage(output)]
    return Pipeline(stages, sinks, max_frames=max_frames or None, max_age_s=max_age_s, arrival_ns=arrival_ns or arrival_time_ns)


def freeze_startup_heap() -> None:
    """Put every object alive now (hand model, MuJoCo, the retargeter) out of the collector's reach.

    A full collection of the teleop process's heap (~10^5 objects) costs about 60 ms of CPU, a
    stall the watchdog would see; frozen, a collection in the live loop only looks at what the
    loop itself allocated (µs).
    """
    gc.collect()
    gc.freeze()


def _options(args: argparse.Namespace, CliError: type) -> dict[str, Any]:
    options: dict[str, Any] = {}
    for item in args.option:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise CliError(f"--option {item!r}: expected KEY=VALUE")
        options[key] = value
    if args.current_limit is not None:
        options["current_limit_ma"] = args.current_limit
    if args.max_velocity is not None:
        options["max_velocity"] = args.max_velocity
    if args.dry_run:
        options["dry_run"] = True
    return options


def run(args: argparse.Namespace) -> int:
    from fsglove_sdk.calibration.profile import ProfileError, load_profile
    from fsglove_sdk.cli.main import CliError, CommandFailed
    from fsglove_sdk.hand import load_hand_model
    from fsglove_sdk.hand_stream import HandTracker
    from fsglove_sdk.plugin_api import GROUP_EXPORTERS, GROUP_RETARGETERS
    from fsglove_sdk.registry import PluginError, load
    from fsglove_sdk.sources import open_source

    if args.frames < 0:
        raise CliError(f"--frames must be ≥ 0, got {args.frames}")
    if not args.max_age >= 0:
        raise CliError(f"--max-age must be ≥ 0, got {args.max_age}")
    options = _options(args, CliError)
    try:
        profile = load_profile(args.profile)
    except (ProfileError, OSError, ValueError) as exc:
        raise CliError(str(exc)) from None
    output_cls = robot_output_class(args.robot, args.output)
    model = load_hand_model(profile.hand)
    try:
        retargeter = load(GROUP_RETARGETERS, args.retargeter)(args.robot, model)
        exporter_cls = load(GROUP_EXPORTERS, "mcap") if args.record else None
    except PluginError as exc:
        raise CliError(str(exc)) from None
    except ValueError as exc:  # an unknown robot for the retargeter
        raise CliError(f"--robot {args.robot}: {exc}") from None
    try:
        output = output_cls.open(args.robot, args.port, options)
    except (ValueError, TypeError) as exc:
        raise CliError(f"--option: {exc}") from None
    tracker = HandTracker(profile, model)
    console_err = sys.stderr
    previous_term = signal.signal(signal.SIGTERM, signal.default_int_handler)
    status = StatusSink(output, console_err)
    report = None
    record = None
    try:
        with output:
            if exporter_cls is not None:
                try:
                    open(args.record, "wb").close()  # a path that cannot be written fails here, in one line
                except OSError as exc:
                    raise CliError(f"{args.record}: cannot write: {exc.strerror or exc}") from None
                # The recording works in a process of its own (see fsglove_sdk.robot_record).
                metadata = {"robot": args.robot, "port": args.port}
                record = ProcessSink(teleop_record_sinks, (args.record, args.profile, args.robot, metadata), name="record")
                # Its start-up (imports, the file) is done before the servos are touched, not during the ramp.
                if not record.wait_ready(RECORD_READY_S):
                    why = "; ".join(f"{k}: {v}" for k, v in record.errors.items()) or f"not ready after {RECORD_READY_S:g} s"
                    raise CommandFailed(f"--record {args.record}: the recording process did not start ({why})")
            sinks = [status] + ([record] if record is not None else [])
            try:
                sinks += open_senders(args, model, profile.hand, robot=True, command="teleop")
            except BaseException:
                if record is not None:
                    record.close()
                raise
            handed_over = False
            try:
                # Built before the source opens: the retargeter's preparation takes a while.
                pipeline = teleop_pipeline(tracker, retargeter, output, sinks, args.frames, args.max_age or None)
                with open_source(args.source) as source:
                    frames = iter(source.frames())
                    # The watchdog starts with the output: start it once frames flow, not while the source opens.
                    first = next(frames, None)
                    if first is None:
                        raise CommandFailed(f"--source {args.source}: ended before its first frame")
                    freeze_startup_heap()  # before the watchdog is armed: the collection takes a while
                    try:
                        try:
                            output.start()
                        except (RuntimeError, OSError) as exc:
                            raise CommandFailed(str(exc)) from None
                        mode = " (dry run: torque stays off)" if args.dry_run else ""
                        print(f"{args.robot} on {args.port}: started{mode}; Ctrl-C to stop", file=console_err, flush=True)
                        handed_over = True  # the pipeline closes its sinks from here on
                        report = pipeline.run(itertools.chain([first], frames))
                    finally:
                        gc.unfreeze()
            except (PluginError, ValueError, TimeoutError) as exc:
                raise CommandFailed(f"--source {args.source}: {exc}") from None
            except RuntimeError as exc:
                if not output.stats().get("error"):
                    raise
                # The robot output's bus failed (port lost, servo gone); close() still tries torque off.
                raise CommandFailed(f"{exc} (torque off attempted)") from None
            finally:
                if not handed_over:  # never handed to a pipeline: the file and the servers end here
                    for sink in sinks:
                        try:
                            sink.close()
                        except RuntimeError:
                            pass
    except KeyboardInterrupt:
        print("stopping: torque off", file=console_err, flush=True)
    finally:
        signal.signal(signal.SIGTERM, previous_term)
    if report is not None:
        print(status_line(report.frames_out, report.latency_ns, output), file=console_err, flush=True)
        if report.too_old:
            print(f"{report.too_old} frames skipped as older than {args.max_age:g} s when taken", file=console_err)
        if report.sink_errors:
            raise CommandFailed("; ".join(f"{k}: {v}" for k, v in report.sink_errors.items()))
        for name, dropped in report.sink_dropped.items():
            if dropped:
                print(f"{name}: {dropped} frames not written (it fell behind)", file=console_err)
    else:
        print(status_line(status.frames, np.asarray(status.latency_ns), output), file=console_err, flush=True)
    return 0
