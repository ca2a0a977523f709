"""The one live pipeline every live command uses (DESIGN §12).

::

    source frames ─▶ stages (in order, in the caller's thread) ─▶ sinks (each in its own thread)
                     [tracker align] → HandTracker → [retargeter]   exporters, scoring, status, viewers
                     → [robot output]

A stage is any object with ``name`` and ``step(item) -> item | None`` (``None``
drops the item for the stages after it); it fills in a ``LiveFrame``. A stage with
``after_frame(item)`` has it called once the frame is done (its latency stamped, the
sinks fed) and before the next is taken: work that must not delay the frame's output,
e.g. the retargeter's refinement. A sink is any
object with ``write(item)`` and ``close()``; it gets its own thread behind a
bounded drop-oldest queue, so a slow sink never holds back the stages or the other
sinks, and what it missed is counted. The pipeline owns those threads and their
shutdown: on the end of the stream, a ``stop`` condition, its deadline, an error or
Ctrl-C, every sink is drained and closed (files are finalised), then the cause is
returned or re-raised.

Time on the way: the input's frame times must increase (reversals are counted),
``seq`` jumps are counted as gap frames, and each frame's latency from serial
arrival (its earliest fresh sample's host time) to the end of the stages is kept.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from fsglove_sdk.datamodel import GloveFrame, RigidBodyPose
from fsglove_sdk.frame_queue import FrameQueue, SourceIdleError

DEFAULT_SINK_QUEUE = 512
"""Items a sink may fall behind before its oldest are dropped (5 s at 100 Hz)."""

SINK_CLOSE_S = 10.0
"""How long closing waits for a sink to drain and finalise its file."""

LIVE_MAX_AGE_S = 0.1
"""The live commands' default ``max_age_s``: a frame already this old when taken is skipped
and counted (a robot or a viewer follows the newest pose, not a backlog)."""


@dataclass
class LiveFrame:
    """One glove frame on its way through the pipeline; stages fill in the rest.

    Attributes:
        glove: The synchronized glove frame.
        arrival_ns: Serial arrival of its earliest fresh sample, local ``time.monotonic_ns`` clock.
        tracker_pose: Dorsal tracker pose at the frame's time, when a tracker stage ran.
        tracker_samples: Raw tracker samples received since the previous frame, when a tracker
            stage records them (``TrackerStage(record=True)``): what a recorder keeps.
        hand: The calibrated hand frame, when a hand stage ran.
        robot: The retargeting result, when a retarget stage ran.
        robot_command: The goal the robot output wrote for this frame (``RobotCommand``), when a robot stage ran
            and its output tells; it is the previous frame's when this frame wrote none (torque off).
        robot_telemetry: The robot output's latest measurement (``RobotTelemetry``) after this frame's command.
        taken_ns: When the pipeline took the frame from the source, ``time.monotonic_ns``.
        hand_ns: When the hand stage finished (the calibrated frame existed), ``time.monotonic_ns``.
        done_ns: When the last stage finished, ``time.monotonic_ns``.
    """

    glove: GloveFrame
    arrival_ns: int
    tracker_pose: RigidBodyPose | None = None
    tracker_samples: list[RigidBodyPose] = field(default_factory=list)
    hand: Any = None
    robot: Any = None
    robot_command: Any = None
    robot_telemetry: Any = None
    taken_ns: int = 0
    hand_ns: int = 0
    done_ns: int = 0

    @property
    def latency_ns(self) -> int:
        """Serial arrival → end of the stages, ns."""
        return self.done_ns - self.arrival_ns


class Stage(Protocol):
    name: str

    def step(self, item: LiveFrame) -> LiveFrame | None: ...


class Sink(Protocol):
    def write(self, item: LiveFrame) -> None: ...

    def close(self) -> None: ...


def arrival_time_ns(frame: GloveFrame) -> int:
    """Host receive time of the frame's earliest fresh sample (its frame time when none is fresh), ns."""
    times = [s.host_time_ns for k, s in enumerate(frame.samples) if s is not None and frame.fresh[k]]
    return min(times) if times else frame.frame_time_ns


TRACKER_HOLD_S = 0.02
"""A glove frame up to this much newer than the newest tracker pose gets that pose, s (the tracker lags
a few ms): the live default, and what ``fsglove export`` applies at the end of a recorded tracker stream."""


class TrackerStage:
    """Looks up the dorsal tracker's pose at the frame's time (a ``PoseAligner``).

    Live, it does not wait for a tracker that lags the glove: a frame up to ``hold_s`` newer
    than the newest pose gets that pose. ``wait_s`` > 0 waits for the exact pose instead.

    With ``record``, each frame also carries the raw samples the aligner received since the
    previous frame (``tracker_samples``), so a recorder writes the tracker stream beside the
    glove frames as ``fsglove record`` does; the first frame carries the samples of the
    ``RECORD_LEAD_S`` before it, so a replay can interpolate its pose too.
    """

    name = "tracker"

    RECORD_LEAD_S = 0.5
    """Tracker samples older than the first frame by up to this much are recorded with it, s."""

    def __init__(self, aligner: Any, wait_s: float = 0.0, hold_s: float = TRACKER_HOLD_S, record: bool = False) -> None:
        self.aligner = aligner
        self.wait_s = wait_s
        self.hold_s = hold_s
        self.record = record
        self._recorded: int | None = None  # samples of ``aligner.received`` already handed on

    def step(self, item: LiveFrame) -> LiveFrame:
        item.tracker_pose = self.aligner.pose_at(item.glove.frame_time_ns, timeout_s=self.wait_s, hold_s=self.hold_s)
        if self.record:
            received = self.aligner.received  # appended by the aligner's reader thread only
            end = len(received)
            if self._recorded is None:
                since = item.glove.frame_time_ns - int(self.RECORD_LEAD_S * 1e9)
                self._recorded = next((k for k in range(end) if received[k].host_time_ns >= since), end)
            item.tracker_samples = received[self._recorded : end]
            self._recorded = end
        return item


class HandStage:
    """Calibrates the glove frame into a ``HandFrame`` with a ``HandTracker``."""

    name = "hand"

    def __init__(self, tracker: Any) -> None:
        self.tracker = tracker

    def step(self, item: LiveFrame) -> LiveFrame:
        item.hand = self.tracker.process(item.glove, item.tracker_pose)
        item.hand_ns = time.monotonic_ns()
        return item


class RetargetStage:
    """Retargets the hand frame onto a robot hand.

    A retargeter with ``step`` (the mink one) gives its full result (positions and
    diagnostics); any other ``Retargeter`` gives its joint mapping (``retarget``).

    With ``refine_within_s`` set, a retargeter that has ``refine`` (the mink one) leaves its
    refinement (``step(hand, refine=False)``) until the frame is done (``after_frame``), up to
    that long after the frame's serial arrival, so the next frame is not held up: the robot
    gets each frame's own solve as soon as it is found, and the refinement is the next
    frame's warm start. Such a retargeter's ``prepare`` (if any) runs here, before the first
    frame.
    """

    name = "retarget"

    def __init__(self, retargeter: Any, refine_within_s: float | None = None) -> None:
        if refine_within_s is not None and not refine_within_s > 0:
            raise ValueError(f"RetargetStage: refine_within_s must be > 0, got {refine_within_s}")
        self.retargeter = retargeter
        self._refine = getattr(retargeter, "refine", None) if refine_within_s is not None else None
        self._refine_ns = int((refine_within_s or 0) * 1e9)
        if self._refine is not None and hasattr(retargeter, "prepare"):
            retargeter.prepare()
        step = getattr(retargeter, "step", None)
        if self._refine is not None:
            self._retarget = lambda hand: step(hand, refine=False)
        else:
            self._retarget = step or retargeter.retarget

    def step(self, item: LiveFrame) -> LiveFrame:
        item.robot = self._retarget(item.hand)
        return item

    def after_frame(self, item: LiveFrame) -> None:
        if self._refine is not None:
            self._refine(item.arrival_ns + self._refine_ns)


class RobotStage:
    """Sends the retargeted joint positions to a robot output (``RobotOutput.command``).

    The command is in the stage path, not a sink: the robot gets each pose as soon as it is
    retargeted, and the pipeline's latency ends when the goal was written. The goal written and
    the latest measurement go on with the frame (``robot_command``, ``robot_telemetry``) for
    the sinks that record them.
    """

    name = "robot"

    def __init__(self, output: Any) -> None:
        self.output = output
        # A ``RobotOutput`` has both; a plain object with ``command`` only is driven all the same.
        self._last_command = getattr(output, "last_command", None)
        self._telemetry = getattr(output, "telemetry", None)

    def step(self, item: LiveFrame) -> LiveFrame:
        robot = item.robot
        self.output.command(robot.named() if hasattr(robot, "named") else robot, item.glove.frame_time_ns)
        if self._last_command is not None:
            item.robot_command = self._last_command()
        if self._telemetry is not None:
            item.robot_telemetry = self._telemetry()
        return item


class ExporterSink:
    """Feeds an ``Exporter``: the hand frame, and first the glove frame and the recorded tracker
    samples for ``raw`` exporters (MCAP)."""

    def __init__(self, exporter: Any, raw: bool = False) -> None:
        self.exporter = exporter
        self.raw = raw

    def write(self, item: LiveFrame) -> None:
        if self.raw:
            self.exporter.write(item.glove)
            for sample in item.tracker_samples:
                self.exporter.write(sample)
        if item.hand is not None:
            self.exporter.write(item.hand)

    def close(self) -> None:
        self.exporter.close()


class ProcessSink:
    """Sinks that run in a process of their own, so their work never competes with the stages for the GIL.

    ``factory(*args)`` (a picklable, module-level callable) builds the sinks inside the child
    process; items cross a pipe pickled. Use it for heavy sinks (exporters): the live path pays
    one pickle per frame instead of the sinks' Python work.

    Args:
        factory: Builds the child's sinks, e.g. ``make_exporters(stem, profile_path)``.
        args: Its arguments (picklable).
        name: Shown in reports.
        close_s: How long closing waits for the child to drain its backlog and finalise, s.
    """

    def __init__(self, factory: Callable[..., Sequence[Sink]], args: tuple = (), name: str = "process",
                 close_s: float = SINK_CLOSE_S) -> None:  # fmt: skip
        import multiprocessing

        self.name = name
        self.close_s = close_s
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_sink_process, args=(child, factory, args), name=f"fsglove-sinks-{name}", daemon=True)
        self._proc.start()
        child.close()
        self.errors: dict[str, str] = {}
        self._ready = False

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until the child has built its sinks (imports done, files open), at most ``timeout_s``.

        False when it is not ready in time, or when building them failed (``errors`` says why).
        A live command calls it before anything time-critical starts, so the child's start-up
        work does not compete with it.
        """
        if self._ready or self.errors:
            return self._ready
        try:
            if not self._conn.poll(timeout_s):
                return False
            message = self._conn.recv()
        except (EOFError, OSError) as exc:
            self.errors = {self.name: f"sink process ended early: {exc}"}
            return False
        if message == _CHILD_READY:
            self._ready = True
        else:
            self.errors = message
        return self._ready

    def _report(self, timeout_s: float) -> dict[str, str] | None:
        """The child's closing report (skipping its ready notice), or ``None`` if none came in ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while self._conn.poll(max(0.0, deadline - time.monotonic())):
            message = self._conn.recv()
            if message != _CHILD_READY:
                return message
        return None

    def write(self, item: LiveFrame) -> None:
        try:
            self._conn.send(item)
        except OSError as exc:  # the child ended: its own report says why
            self.errors = self.errors or self._child_report() or {self.name: f"sink process ended early: {exc}"}
            raise RuntimeError("; ".join(f"{k}: {v}" for k, v in self.errors.items())) from None

    def _child_report(self) -> dict[str, str]:
        try:
            return self._report(1.0) or {}
        except (EOFError, OSError):
            return {}

    def close(self) -> None:
        """Let the child drain, close its sinks and report; raises if one of them failed."""
        try:
            if not self.errors:
                self._conn.send(None)
                self.errors = self._report(self.close_s) or {}
        except (EOFError, OSError) as exc:
            self.errors = self._child_report() or {self.name: f"sink process ended early: {exc}"}
        finally:
            self._proc.join(self.close_s)
            if self._proc.is_alive():
                self._proc.terminate()
                self.errors.setdefault(self.name, f"sink process still running after {self.close_s:g} s")
            self._conn.close()
        if self.errors:
            raise RuntimeError("; ".join(f"{k}: {v}" for k, v in self.errors.items()))


_CHILD_READY = "ready"
"""What a sink process sends once its sinks are built (``ProcessSink.wait_ready``)."""


def _sink_process(conn, factory: Callable[..., Sequence[Sink]], args: tuple) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop and tells us
    errors: dict[str, str] = {}
    sinks: list[Sink] = []
    try:
        sinks = list(factory(*args))
        conn.send(_CHILD_READY)
        while (item := conn.recv()) is not None:
            for sink in sinks:
                name = sink_name(sink)
                if name in errors:
                    continue
                try:
                    sink.write(item)
                except Exception as exc:  # reported at close; the other sinks carry on
                    errors[name] = f"{type(exc).__name__}: {exc}"
    except EOFError:
        errors["process"] = "the pipeline went away before closing its sinks"
    except Exception as exc:  # building the sinks, or an item that cannot be unpickled here
        errors["process"] = f"{type(exc).__name__}: {exc}"
    finally:
        for sink in sinks:
            try:
                sink.close()
            except Exception as exc:
                errors.setdefault(sink_name(sink), f"{type(exc).__name__}: {exc}")
        try:
            conn.send(errors)
        except OSError:
            pass


@dataclass
class StageStats:
    """CPU and wall time one stage spent, over the items it stepped (recent wall times kept per item)."""

    name: str
    items: int = 0
    cpu_ns: int = 0
    wall_ns: int = 0
    recent_wall_ns: deque[int] = field(default_factory=lambda: deque(maxlen=100_000))

    def wall_ms(self, q: float) -> float:
        """``q``-th percentile of the recent per-item wall time, ms."""
        return float(np.percentile(np.fromiter(self.recent_wall_ns, dtype=np.int64), q)) / 1e6 if self.recent_wall_ns else float("nan")

    def summary(self) -> dict[str, float]:
        n = max(self.items, 1)
        return {"items": self.items, "cpu_ms_per_item": self.cpu_ns / n / 1e6, "wall_ms_per_item": self.wall_ns / n / 1e6}


@dataclass
class PipelineReport:
    """What a run did. Times ns unless named otherwise.

    Attributes:
        frames_in: Glove frames taken from the source.
        frames_out: Frames that passed every stage.
        too_old: Frames skipped because they were already older than ``max_age_s`` when taken
            (after a pause of the consumer: the newest frame matters, not the backlog).
        gap_frames: Frames missing from the input's ``seq`` (stalls, drops upstream).
        time_reversals: Input frames whose time was not after the previous frame's.
        latency_ns: ``(frames_out,)`` serial arrival → end of the stages.
        hand_latency_ns: ``(frames_out,)`` serial arrival → calibrated hand frame (0 without a hand stage).
        input_latency_ns: ``(frames_out,)`` serial arrival → taken by the pipeline (transport and queueing).
        stages: Per stage CPU/wall time.
        sink_dropped: Sink name → items it missed because it fell behind.
        sink_errors: Sink name → the error that stopped it (the others carried on).
        ended_by: ``"end"`` (source ended), ``"stop"``, ``"deadline"``, ``"idle"`` (the source
            raised ``SourceIdleError``: silent past its idle limit).
        idle_error: The idle error's message, when ``ended_by == "idle"``.
        wall_s: Duration of the run, s.
    """

    frames_in: int = 0
    frames_out: int = 0
    too_old: int = 0
    gap_frames: int = 0
    time_reversals: int = 0
    latency_ns: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    hand_latency_ns: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    input_latency_ns: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    stages: list[StageStats] = field(default_factory=list)
    sink_dropped: dict[str, int] = field(default_factory=dict)
    sink_errors: dict[str, str] = field(default_factory=dict)
    ended_by: str = "end"
    idle_error: str = ""
    wall_s: float = 0.0

    def latency_ms(self, q: float, which: str = "latency_ns") -> float:
        """``q``-th percentile of a latency array (``latency_ns``, ``hand_latency_ns``, ``input_latency_ns``), ms."""
        values = getattr(self, which)
        return float(np.percentile(values, q)) / 1e6 if values.size else float("nan")


def sink_name(sink: Sink) -> str:
    """A sink's ``name``, else its (exporter's) class name."""
    return getattr(sink, "name", None) or type(getattr(sink, "exporter", sink)).__name__


def carry_tracker_samples(dropped: LiveFrame, successor: LiveFrame) -> LiveFrame:
    """The successor of a frame a sink's queue dropped, with the dropped frame's tracker samples first.

    A recorder that falls behind loses frames, not the tracker stream: the samples go on with
    the next frame it writes. The successor is copied (every sink's queue holds the same item).
    """
    if not dropped.tracker_samples:
        return successor
    return dataclasses.replace(successor, tracker_samples=dropped.tracker_samples + successor.tracker_samples)


class _SinkThread:
    def __init__(self, sink: Sink, name: str, maxlen: int) -> None:
        self.sink = sink
        self.name = name
        self.queue: FrameQueue[LiveFrame] = FrameQueue(maxlen, name=f"sink {self.name}", merge_dropped=carry_tracker_samples)
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name=f"fsglove-sink-{self.name}", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            for item in self.queue:
                self.sink.write(item)
        except BaseException as exc:  # reported in the run's report; the other sinks carry on
            self.error = exc
        finally:
            self.queue.close()


class Pipeline:
    """Stages and sinks run over a stream of glove frames.

    Args:
        stages: Applied in order to each frame, in the thread that calls ``run``.
        sinks: Each fed from its own thread through a drop-oldest queue of ``sink_queue`` items.
        stop: Called with each finished item; True ends the run (e.g. the session is over).
        max_frames: End the run (``ended_by="stop"``) after this many frames passed every stage.
        deadline_s: Longest run, s, measured from ``run``; the run then ends with ``ended_by="deadline"``.
        max_age_s: Frames older than this (since serial arrival) when taken are skipped and counted;
            ``None`` processes every frame (recording).
        sink_queue: Items a sink may fall behind before its oldest are dropped.
        arrival_ns: A frame's serial arrival on the ``time.monotonic_ns`` clock (default
            ``arrival_time_ns``; a benchmark that paces recorded frames gives its own).
        sink_close_s: How long the end of a run waits for the sinks to drain their backlog, s
            (a run that keeps every frame on a busy machine needs longer than a live one).
    """

    def __init__(
        self,
        stages: Sequence[Stage],
        sinks: Sequence[Sink] = (),
        *,
        stop: Callable[[LiveFrame], bool] | None = None,
        max_frames: int | None = None,
        deadline_s: float | None = None,
        max_age_s: float | None = None,
        sink_queue: int = DEFAULT_SINK_QUEUE,
        arrival_ns: Callable[[GloveFrame], int] = arrival_time_ns,
        sink_close_s: float = SINK_CLOSE_S,
    ) -> None:
        if deadline_s is not None and not deadline_s > 0:
            raise ValueError(f"Pipeline: deadline_s must be > 0, got {deadline_s}")
        self.stages = list(stages)
        self.sinks = list(sinks)
        self.stop = stop
        self.max_frames = max_frames
        self.deadline_s = deadline_s
        self.max_age_ns = None if max_age_s is None else int(max_age_s * 1e9)
        self.sink_queue = sink_queue
        self.arrival_ns = arrival_ns
        self.sink_close_s = sink_close_s

    def run(self, frames: Iterable[GloveFrame]) -> PipelineReport:
        """Run until the frames end, ``stop`` says so, the deadline passes or the source goes idle.

        Sinks are drained and closed in every case; any other error is re-raised after that.
        """
        report = PipelineReport(stages=[StageStats(s.name) for s in self.stages])
        names, seen = [], {}
        for sink in self.sinks:
            base = sink_name(sink)
            seen[base] = seen.get(base, 0) + 1
            names.append(base if seen[base] == 1 else f"{base}#{seen[base]}")
        threads = [_SinkThread(sink, name, self.sink_queue) for sink, name in zip(self.sinks, names)]
        after_frame = [s.after_frame for s in self.stages if hasattr(s, "after_frame")]
        latencies: list[tuple[int, int, int]] = []
        start = time.monotonic()
        end = None if self.deadline_s is None else start + self.deadline_s
        last: GloveFrame | None = None
        try:
            for frame in frames:
                report.frames_in += 1
                if last is not None:
                    if frame.frame_time_ns <= last.frame_time_ns:
                        report.time_reversals += 1
                    report.gap_frames += max(0, frame.seq - last.seq - 1)
                last = frame
                item: LiveFrame | None = LiveFrame(frame, self.arrival_ns(frame), taken_ns=time.monotonic_ns())
                if self.max_age_ns is not None and item.taken_ns - item.arrival_ns > self.max_age_ns:
                    report.too_old += 1
                    continue
                for stage, stats in zip(self.stages, report.stages):
                    w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
                    item = stage.step(item)
                    stats.cpu_ns += time.thread_time_ns() - c0
                    wall = time.perf_counter_ns() - w0
                    stats.wall_ns += wall
                    stats.recent_wall_ns.append(wall)
                    stats.items += 1
                    if item is None:
                        break
                if item is not None:
                    item.done_ns = time.monotonic_ns()
                    latencies.append((item.latency_ns, item.hand_ns - item.arrival_ns if item.hand_ns else 0,
                                      item.taken_ns - item.arrival_ns))  # fmt: skip
                    report.frames_out += 1
                    for t in threads:
                        t.queue.put(item)
                    if (self.stop is not None and self.stop(item)) or report.frames_out == self.max_frames:
                        report.ended_by = "stop"
                        break
                    for after in after_frame:
                        after(item)
                if end is not None and time.monotonic() > end:
                    report.ended_by = "deadline"
                    break
        except SourceIdleError as exc:
            report.ended_by = "idle"
            report.idle_error = str(exc)
        finally:
            self._close(threads, report)
            report.latency_ns, report.hand_latency_ns, report.input_latency_ns = np.array(latencies, dtype=np.int64).reshape(-1, 3).T
            report.wall_s = time.monotonic() - start
        return report

    def _close(self, threads: list[_SinkThread], report: PipelineReport) -> None:
        for t in threads:
            t.queue.close()
        deadline = time.monotonic() + self.sink_close_s
        for t in threads:
            t.thread.join(max(0.0, deadline - time.monotonic()))
            report.sink_dropped[t.name] = t.queue.dropped
            if t.thread.is_alive():
                report.sink_errors[t.name] = f"still writing after {self.sink_close_s:g} s; closed anyway"
            try:
                t.sink.close()
            except Exception as exc:
                t.error = t.error or exc
            if t.error is not None:
                report.sink_errors[t.name] = f"{type(t.error).__name__}: {t.error}"
