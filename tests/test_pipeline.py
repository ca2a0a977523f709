"""The live pipeline: stages in order, sinks behind drop-oldest queues, every ending closes the sinks."""

from __future__ import annotations

import threading
import time

import pytest

from fsglove_sdk.frame_queue import FrameQueue
from fsglove_sdk.pipeline import LiveFrame, Pipeline, RetargetStage, RobotStage, arrival_time_ns
from transport_fixtures import make_frame


def frames(n: int, start_seq: int = 0, t0: int | None = None, period: int = 10_000_000):
    t0 = time.monotonic_ns() if t0 is None else t0
    return [make_frame(start_seq + i, t0 + i * period) for i in range(n)]


class Tag:
    """A stage that records the order it saw frames in and tags them."""

    def __init__(self, name: str, log: list) -> None:
        self.name = name
        self.log = log

    def step(self, item: LiveFrame) -> LiveFrame:
        self.log.append((self.name, item.glove.seq))
        item.hand = (item.hand or ()) + (self.name,)
        return item


class ListSink:
    def __init__(self, delay_s: float = 0.0, gate: threading.Event | None = None, gate_s: float = 5.0) -> None:
        self.items: list[LiveFrame] = []
        self.closed = 0
        self.delay_s = delay_s
        self.gate = gate
        self.gate_s = gate_s

    def write(self, item: LiveFrame) -> None:
        if self.gate is not None:
            self.gate.wait(self.gate_s)
        time.sleep(self.delay_s)
        self.items.append(item)

    def close(self) -> None:
        self.closed += 1


def test_stages_run_in_order_and_every_sink_gets_every_frame():
    log: list = []
    a, b = ListSink(), ListSink()
    report = Pipeline([Tag("one", log), Tag("two", log)], [a, b]).run(frames(20))
    assert log[:2] == [("one", 0), ("two", 0)] and len(log) == 40
    for sink in (a, b):
        assert [i.glove.seq for i in sink.items] == list(range(20)) and sink.closed == 1
        assert all(i.hand == ("one", "two") for i in sink.items)
    assert report.frames_in == report.frames_out == 20 and report.ended_by == "end"
    assert [s.items for s in report.stages] == [20, 20] and report.latency_ns.size == 20


def test_a_stuck_sink_drops_its_oldest_without_holding_back_the_stages_or_the_other_sink():
    gate = threading.Event()
    stuck, fast = ListSink(gate=gate), ListSink()

    def release_at_the_last_frame(item: LiveFrame) -> bool:
        if item.glove.seq == 99:
            gate.set()  # every frame has passed the stages while the stuck sink held its first one
        return False

    report = Pipeline([], [stuck, fast], sink_queue=5, stop=release_at_the_last_frame).run(frames(100))
    assert report.frames_out == 100  # the stages never waited for the stuck sink
    assert set(report.sink_dropped) == {"ListSink", "ListSink#2"}
    # Each sink got or counted every frame; the stuck one kept the one in hand and the 5 newest.
    for sink, name in ((stuck, "ListSink"), (fast, "ListSink#2")):
        assert len(sink.items) + report.sink_dropped[name] == 100
    assert len(stuck.items) <= 6 and stuck.items[-1].glove.seq == 99


def test_a_failing_sink_is_reported_and_the_others_carry_on():
    class Broken(ListSink):
        name = "broken"

        def write(self, item):
            raise OSError("disk full")

    ok, broken = ListSink(), Broken()
    report = Pipeline([], [broken, ok]).run(frames(10))
    assert len(ok.items) == 10 and broken.closed == 1
    assert report.sink_errors == {"broken": "OSError: disk full"}


def test_a_failing_stage_closes_the_sinks_then_raises():
    class Boom:
        name = "boom"

        def step(self, item):
            if item.glove.seq == 3:
                raise ValueError("frame 3 is bad")
            return item

    sink = ListSink()
    with pytest.raises(ValueError, match="frame 3"):
        Pipeline([Boom()], [sink]).run(frames(10))
    assert sink.closed == 1 and [i.glove.seq for i in sink.items] == [0, 1, 2]


def test_ctrl_c_closes_the_sinks():
    def interrupted():
        yield from frames(5)
        raise KeyboardInterrupt

    sink = ListSink()
    with pytest.raises(KeyboardInterrupt):
        Pipeline([], [sink]).run(interrupted())
    assert sink.closed == 1 and len(sink.items) == 5


def test_endings_stop_max_frames_deadline_and_idle():
    assert Pipeline([], stop=lambda item: item.glove.seq == 4).run(frames(10)).frames_out == 5
    report = Pipeline([], max_frames=3).run(frames(10))
    assert (report.frames_out, report.ended_by) == (3, "stop")

    def endless():
        seq = 0
        while True:
            yield make_frame(seq, time.monotonic_ns())
            seq += 1
            time.sleep(0.001)

    report = Pipeline([], deadline_s=0.2).run(endless())
    assert report.ended_by == "deadline" and report.wall_s < 5.0

    silent: FrameQueue = FrameQueue(4, idle_timeout_s=0.1, name="grpc://pi:50051")
    silent.put(make_frame(0, time.monotonic_ns()))
    sink = ListSink()
    report = Pipeline([], [sink]).run(silent)
    assert report.ended_by == "idle" and "grpc://pi:50051" in report.idle_error
    assert report.frames_out == 1 and sink.closed == 1


def test_time_reversals_gaps_and_too_old_frames_are_counted():
    now = time.monotonic_ns()
    stream = frames(5, 0, now) + frames(5, 8, now + 80_000_000) + [make_frame(13, now + 60_000_000)]
    report = Pipeline([]).run(stream)
    assert report.gap_frames == 3  # seq 5, 6, 7
    assert report.time_reversals == 1  # seq 13 is stamped before seq 12

    old = frames(3, 0, now - 1_000_000_000)
    report = Pipeline([], max_age_s=0.1).run(old + frames(2, 3))
    assert report.too_old == 3 and report.frames_out == 2


def test_arrival_is_the_earliest_fresh_sample():
    frame = make_frame(0, 5_000_000_000)
    frame.samples[3].host_time_ns = 4_990_000_000
    assert arrival_time_ns(frame) == 4_990_000_000  # IMU 15 is older but stale: not an arrival


def test_sinks_in_their_own_process_get_every_frame_and_report_a_failure_at_close(tmp_path):
    from fsglove_sdk.pipeline import ProcessSink
    from pipeline_sinks import seq_sinks

    report = Pipeline([], [ProcessSink(seq_sinks, (str(tmp_path), 4), name="files")]).run(frames(10))
    assert (tmp_path / "ok.txt").read_text().split() == [*map(str, range(10)), "closed"]
    # The failing sink stopped at its bad frame, was still closed, and the failure is named.
    assert (tmp_path / "bad.txt").read_text().split() == ["0", "1", "2", "3", "closed"]
    assert "seqs:bad.txt: OSError: disk full" in report.sink_errors["files"]


def test_a_sink_process_that_could_not_start_says_why(tmp_path):
    from fsglove_sdk.pipeline import ProcessSink
    from pipeline_sinks import no_sinks

    report = Pipeline([], [ProcessSink(no_sinks, (str(tmp_path),), name="files")]).run(frames(200))
    assert report.frames_out == 200  # the stages carried on
    assert "process: FileNotFoundError" in report.sink_errors["files"] and "missing/ok.txt" in report.sink_errors["files"]


def test_a_sink_process_says_when_it_is_ready_or_why_not(tmp_path):
    from fsglove_sdk.pipeline import ProcessSink
    from pipeline_sinks import no_sinks, seq_sinks

    sink = ProcessSink(seq_sinks, (str(tmp_path),), name="files")
    assert sink.wait_ready(60.0) and (tmp_path / "ok.txt").exists()  # built: its files are open
    report = Pipeline([], [sink]).run(frames(3))
    assert (tmp_path / "ok.txt").read_text().split() == ["0", "1", "2", "closed"] and not report.sink_errors
    broken = ProcessSink(no_sinks, (str(tmp_path),), name="files")
    assert not broken.wait_ready(60.0) and "FileNotFoundError" in broken.errors["process"]
    report = Pipeline([], [broken]).run(frames(3))
    assert "process: FileNotFoundError" in report.sink_errors["files"]


class JointMapRetargeter:
    """A plugin-protocol retargeter: only ``retarget`` (joint name → position)."""

    def retarget(self, frame) -> dict[str, float]:
        return {"j0": float(len(frame))}


class CommandLog:
    def __init__(self) -> None:
        self.commands: list[tuple[dict, int]] = []

    def command(self, joints, time_ns: int) -> None:
        self.commands.append((dict(joints), time_ns))


def test_robot_stage_commands_each_retargeted_frame_with_its_time_and_latency_ends_there():
    out = CommandLog()
    given = frames(5)
    arrivals = {id(f): time.monotonic_ns() - 7_000_000 for f in given}  # "arrived" 7 ms before it was taken
    report = Pipeline([Tag("hand", []), RetargetStage(JointMapRetargeter()), RobotStage(out)],
                      arrival_ns=lambda f: arrivals[id(f)]).run(given)  # fmt: skip
    assert out.commands == [({"j0": 1.0}, f.frame_time_ns) for f in given]
    assert report.frames_out == 5 and (report.latency_ns >= 7_000_000).all()
    assert (report.input_latency_ns >= 7_000_000).all()


class _Refining:
    """A retargeter with a deferred refinement: logs each call with the monotonic time it was made."""

    def __init__(self, log: list) -> None:
        self.log = log
        self.prepared = 0

    def prepare(self) -> None:
        self.prepared += 1

    def step(self, hand, refine: bool = True):
        self.log.append(("step", refine, time.monotonic_ns()))
        return {"j0": 1.0}

    def refine(self, deadline_ns: int) -> None:
        self.log.append(("refine", deadline_ns, time.monotonic_ns()))


def test_a_deferred_refinement_runs_after_the_goal_is_written_and_before_the_next_frame():
    log: list = []
    rt = _Refining(log)
    out = CommandLog()
    given = frames(4)
    arrivals = {id(f): time.monotonic_ns() for f in given}
    taken: list = []

    def source():
        for f in given:
            taken.append(time.monotonic_ns())
            yield f

    stage = RetargetStage(rt, refine_within_s=0.006)
    assert rt.prepared == 1, "a stage that defers the refinement prepares the retargeter before the first frame"
    report = Pipeline([stage, RobotStage(out)], arrival_ns=lambda f: arrivals[id(f)]).run(source())
    assert [e[:2] for e in log[::2]] == [("step", False)] * 4 and [e[0] for e in log[1::2]] == ["refine"] * 4
    done = report.latency_ns + [arrivals[id(f)] for f in given]
    for k, f in enumerate(given):
        _, deadline, refined_at = log[2 * k + 1]
        assert deadline == arrivals[id(f)] + 6_000_000
        assert refined_at >= done[k], "the frame's latency ends before its refinement"
        if k + 1 < len(given):
            assert taken[k + 1] >= refined_at, "the next frame is taken after it"
    assert len(out.commands) == 4
    with pytest.raises(ValueError, match="refine_within_s"):
        RetargetStage(rt, refine_within_s=0.0)


def test_teleop_writes_each_goal_before_the_retargeter_refines():
    from fsglove_sdk.cli.teleop_cmd import REFINE_WITHIN_S, teleop_pipeline

    log: list = []

    class Tracker:
        def process(self, glove, tracker_pose=None):
            return glove.seq

    class Output:
        def command(self, joints, time_ns: int) -> None:
            log.append(("command", time_ns, time.monotonic_ns()))

    rt = _Refining(log)
    given = frames(3)
    report = teleop_pipeline(Tracker(), rt, Output()).run(given)
    assert report.frames_out == 3 and rt.prepared == 1
    assert [e[0] for e in log] == ["step", "command", "refine"] * 3
    for k, f in enumerate(given):
        step, command, refine = log[3 * k : 3 * k + 3]
        assert step[1] is False and command[1] == f.frame_time_ns
        assert refine[1] == arrival_time_ns(f) + round(REFINE_WITHIN_S * 1e9)


def test_without_a_deferral_the_retargeter_refines_inside_its_step():
    log: list = []
    rt = _Refining(log)
    Pipeline([RetargetStage(rt)]).run(frames(3))
    assert [e[:2] for e in log] == [("step", True)] * 3 and rt.prepared == 0


class _FedTracker:
    """A tracker whose poses are handed to it as the glove frames go by (the ``Tracker`` interface)."""

    def __init__(self):
        import queue

        self.queue = queue.Queue()

    def poses(self):
        while (pose := self.queue.get()) is not None:
            yield pose

    def close(self):
        self.queue.put(None)


def _tracked_run(n_frames: int, sink: ListSink, sink_queue: int, fed_all: threading.Event | None = None):
    """``n_frames`` glove frames at 100 Hz and a 240 Hz tracker from 1 s before them, through ``TrackerStage(record=True)``.

    Before each frame is taken, the tracker's samples up to its time have reached the aligner
    (as live, where samples arrive between frames), so the run is deterministic. ``fed_all``
    is set once the last frame was handed over.
    """
    import numpy as np

    from fsglove_sdk.datamodel import RigidBodyPose
    from fsglove_sdk.pipeline import TrackerStage
    from fsglove_sdk.tracking import PoseAligner

    glove = frames(n_frames, t0=10_000_000_000)
    t = range(glove[0].frame_time_ns - 1_000_000_000, glove[-1].frame_time_ns + 1, 4_166_667)
    poses = [RigidBodyPose("hand", ti, ti, np.array([ti * 1e-10, 0.0, 0.0]), np.array([1.0, 0, 0, 0])) for ti in t]
    tracker = _FedTracker()
    aligner = PoseAligner(tracker, body="hand")

    def fed():
        k = 0
        for frame in glove:
            while k < len(poses) and poses[k].host_time_ns <= frame.frame_time_ns:
                tracker.queue.put(poses[k])
                k += 1
            deadline = time.monotonic() + 5.0
            while len(aligner.received) < k and time.monotonic() < deadline:
                time.sleep(0.0005)
            yield frame
        if fed_all is not None:
            fed_all.set()

    try:
        report = Pipeline([TrackerStage(aligner, record=True)], [sink], sink_queue=sink_queue).run(fed())
    finally:
        aligner.close()
    return glove, poses, report


def test_recorded_tracker_samples_reach_a_recorder_once_each_in_order():
    sink = ListSink()
    glove, poses, report = _tracked_run(50, sink, sink_queue=512)
    got = [p for item in sink.items for p in item.tracker_samples]
    # From RECORD_LEAD_S (0.5 s) before the first frame; every later sample once, in order.
    first = next(k for k, p in enumerate(poses) if p.host_time_ns >= glove[0].frame_time_ns - 500_000_000)
    assert got == poses[first:] and report.sink_dropped["ListSink"] == 0
    assert all(item.tracker_pose is not None for item in sink.items)
    # Live, each frame carries what arrived since the frame before it (a 240 Hz tracker: 2 or 3 samples).
    assert {len(item.tracker_samples) for item in sink.items[1:]} <= {2, 3}


def test_a_recorder_that_falls_behind_loses_frames_but_not_tracker_samples():
    # The recorder writes nothing until every frame was handed over: it falls behind on any machine.
    fed_all = threading.Event()
    sink = ListSink(gate=fed_all, gate_s=60.0)
    glove, poses, report = _tracked_run(200, sink, sink_queue=3, fed_all=fed_all)
    assert report.sink_dropped["ListSink"] > 150  # most frames were dropped
    got = [p for item in sink.items for p in item.tracker_samples]
    first = next(k for k, p in enumerate(poses) if p.host_time_ns >= glove[0].frame_time_ns - 500_000_000)
    # The dropped frames' samples went on with the next frame it wrote: none lost, none twice, in order.
    assert got == poses[first:]
    assert len(sink.items) + report.sink_dropped["ListSink"] == 200
