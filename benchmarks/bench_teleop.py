"""Glove frame arrival → goal-position packet written, against the simulated LEAP bus.

The simulated bus runs in its own process (``fsglove sim-leap``), as a LEAP hand on a U2D2
would be another device. Glove frames of a simulated user (60 s at 100 Hz by default) are
handed to ``fsglove teleop``'s own pipeline at their 100 Hz times: HandTracker → mink retargeter →
the ``leap`` output's safety layer → one Sync Write on the pty, with the telemetry Sync Read
at 50 Hz on the same bus; the goal carries the retargeter's first IK iteration, and the second
and the pinch reseed run after each goal is written, as in ``fsglove teleop``
(``--command-iterations all``: both iterations before the goal). Latency runs from the moment
a frame is due (its 100 Hz time, whether or not the pipeline is ready for it) to the goal
packet's write having returned (the output's
``RobotCommand.time_ns``); "end of stages" runs on to the robot stage's return, which on every
other frame includes the telemetry request sent behind the goal. The per-stage columns come
from the same frames, so a busy machine shows up in every column at once.

With ``--record take.mcap`` the run has ``fsglove teleop``'s sinks too: the status line and the
recording (in its own process).

Run: ``python benchmarks/bench_teleop.py [--duration 60] [--record take.mcap] [--json out.json]``.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import time

import numpy as np

from fsglove_sdk.cli.teleop_cmd import REFINE_WITHIN_S, StatusSink, freeze_startup_heap, teleop_pipeline
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand_stream import HandTracker
from fsglove_sdk.plugin_api import GROUP_RETARGETERS, GROUP_ROBOT_OUTPUTS
from fsglove_sdk.registry import load


class _Timed:
    """Wraps ``obj.method`` and keeps each call's duration, ns; every other attribute is ``obj``'s."""

    def __init__(self, obj, method: str) -> None:
        self._obj = obj
        self._call = getattr(obj, method)
        self.ns: list[int] = []
        self.started: list[int] = []
        self.cpu_ns: list[int] = []
        setattr(self, method, self._timed)

    def __getattr__(self, name: str):
        return getattr(self._obj, name)

    def _timed(self, *args, **kwargs):
        t, c = time.monotonic_ns(), time.thread_time_ns()
        out = self._call(*args, **kwargs)
        self.ns.append(time.monotonic_ns() - t)
        self.cpu_ns.append(time.thread_time_ns() - c)
        self.started.append(t)
        return out


def _paced(frames, rate_hz: float, arrivals: dict[int, int]):
    period = 1e9 / rate_hz
    start = time.monotonic_ns()
    for k, frame in enumerate(frames):
        due = start + k * period
        while (now := time.monotonic_ns()) < due:
            time.sleep(min(0.002, (due - now) / 1e9))
        # The frame arrives when it is due, whether or not the pipeline is ready for it: a frame
        # that waits for the previous one's work counts that wait.
        arrivals[id(frame)] = int(due)
        yield frame


class _GcPauses:
    """Collector pauses in the benchmark's process (``gc.callbacks``), ns, by generation."""

    def __init__(self) -> None:
        self.ns: list[tuple[int, int]] = []
        self._t0 = 0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter_ns()
        else:
            self.ns.append((info["generation"], time.perf_counter_ns() - self._t0))

    def summary(self, generation: int) -> tuple[int, float]:
        """Count and longest pause (ms) of ``generation``'s collections."""
        ns = [d for g, d in self.ns if g == generation]
        return len(ns), max(ns, default=0) / 1e6


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of glove frames (default 60)")
    parser.add_argument("--rate", type=float, default=100.0, help="glove frame rate, Hz (default 100)")
    parser.add_argument("--json", help="write the results to this JSON file")
    parser.add_argument("--record", help="also run fsglove teleop's sinks: the status line and --record into this .mcap")
    parser.add_argument("--reseed", choices=("after", "inline"), default="after",
                        help="the pinch reseed after the goal is written (fsglove teleop, default) or inside the retargeter's step")
    parser.add_argument("--command-iterations", default="1", choices=("1", "all"),
                        help="IK iterations before the goal with the reseed after it: the first (default), the rest after the "
                             "goal; or all of them")  # fmt: skip
    args = parser.parse_args(argv)

    from fsglove_exporters.simdata import simulate_glove_frames

    rec = simulate_glove_frames("right", duration_s=args.duration, rate_hz=int(args.rate), seed=1)
    model = load_hand_model("right")
    tracker = _Timed(HandTracker(rec.profile, model), "process")
    from fsglove_retarget.retargeter import RetargetOptions

    options = RetargetOptions(command_iterations=1 if args.command_iterations == "1" else None)
    retargeter = _Timed(load(GROUP_RETARGETERS, "mink")("leap_right", model, options), "step")
    sim = subprocess.Popen([sys.executable, "-m", "fsglove_sdk.cli.main", "sim-leap", "--duration", str(args.duration + 60)],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)  # fmt: skip
    try:
        port = sim.stdout.readline().strip()
        output = load(GROUP_ROBOT_OUTPUTS, "leap").open("leap_right", port, {"telemetry_hz": 50})
        command = _Timed(output, "command")
        arrivals: dict[int, int] = {}
        write_ns: list[int] = []
        goal_ns: list[int] = []
        frame_cpu_ns: list[int] = []
        cpu_start = [0]

        class _Begin:
            """Marks the thread's CPU clock as a frame enters the stages."""

            name = "begin"

            def step(self, item):
                cpu_start[0] = time.thread_time_ns()
                return item

        class _AfterCommand:
            """From the command's start, and from the frame's arrival, to its goal packet written (none once torque is off)."""

            name = "write"

            def step(self, item):
                written = item.robot_command.time_ns if item.robot_command is not None else 0
                if written >= command.started[-1]:
                    write_ns.append(written - command.started[-1])
                    goal_ns.append(written - item.arrival_ns)
                frame_cpu_ns.append(time.thread_time_ns() - cpu_start[0])
                return item

        with output:
            sinks = []
            if args.record:  # as fsglove teleop does: the recording process ready before the servos start
                from fsglove_sdk.pipeline import ProcessSink
                from fsglove_sdk.robot_record import teleop_record_sinks

                profile_path = args.record + ".profile.json"
                with open(profile_path, "w") as f:
                    json.dump(rec.profile.to_dict(), f)
                record = ProcessSink(teleop_record_sinks, (args.record, profile_path, "leap_right", {"port": port}), name="record")
                if not record.wait_ready(60.0):
                    raise SystemExit(f"bench_teleop: the recording process did not start ({record.errors})")
                sinks = [StatusSink(output, open(os.devnull, "w")), record]
            pipeline = teleop_pipeline(tracker, retargeter, command, sinks, arrival_ns=lambda f: arrivals[id(f)],
                                       refine_within_s=REFINE_WITHIN_S if args.reseed == "after" else None)  # fmt: skip
            freeze_startup_heap()  # as fsglove teleop does, before the watchdog is armed
            output.start()
            pipeline.stages.insert(0, _Begin())
            pipeline.stages.append(_AfterCommand())
            gc_pauses = _GcPauses()
            gc.callbacks.append(gc_pauses)
            try:
                report = pipeline.run(_paced(rec.frames, args.rate, arrivals))
            finally:
                gc.callbacks.remove(gc_pauses)
            bus = output.stats()
    finally:
        sim.terminate()
        sim.wait(timeout=10)

    def pct(ns: list[int]) -> tuple[float, float, float]:
        a = np.asarray(ns) / 1e6
        return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())

    # Every frame passes every stage (no max age here), so the per-call lists line up with the frames.
    if len(goal_ns) != len(retargeter.ns):
        raise SystemExit(f"bench_teleop: {len(retargeter.ns) - len(goal_ns)} frames wrote no goal (watchdog: {bus['watchdog']}, torque {bus['torque']})")
    rest_wall = (np.asarray(goal_ns) - np.asarray(retargeter.ns)).tolist()
    rest_cpu = (np.asarray(frame_cpu_ns) - np.asarray(retargeter.cpu_ns)).tolist()
    cpu = {"tracker (HandTracker.process)": pct(tracker.cpu_ns), "retarget (mink)": pct(retargeter.cpu_ns),
           "safety + sync write + 50 Hz read": pct(command.cpu_ns), "everything but the retargeter": pct(rest_cpu),
           "frame arrival → end of stages": pct(frame_cpu_ns)}  # fmt: skip
    rows = {"tracker (HandTracker.process)": pct(tracker.ns), "retarget (mink)": pct(retargeter.ns),
            "safety + sync write": pct(write_ns), "safety + sync write + 50 Hz read": pct(command.ns),
            "everything but the retargeter": pct(rest_wall), "frame arrival → goal written": pct(goal_ns),
            "frame arrival → end of stages": pct(report.latency_ns.tolist())}  # fmt: skip
    loadavg = os.getloadavg()
    print(f"bench_teleop: {report.frames_out} frames at {args.rate:g} Hz over {args.duration:g} s, simulated LEAP bus in its own process, "
          f"load average {loadavg[0]:.1f} (1 min) / {loadavg[1]:.1f} (5 min) on {os.cpu_count()} CPUs")  # fmt: skip
    print("wall: elapsed time (includes waiting for a CPU); cpu: this thread's CPU time, which load does not stretch")
    print(f"{'stage':36s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s} {'cpu p50':>8s} {'cpu p99':>8s}")
    for name, (p50, p99, mx) in rows.items():
        c50, c99 = cpu[name][:2] if name in cpu else (float("nan"), float("nan"))
        print(f"{name:36s} {p50:8.3f} {p99:8.3f} {mx:8.3f} {c50:8.3f} {c99:8.3f}")
    print(f"bus: {bus['goal_writes']} goal writes, {bus['reads_ok']} telemetry reads, {bus['status_corrupt']} corrupt / "
          f"{bus['status_missing']} missing status packets, {bus['reads_dropped']} reads dropped for a goal; "
          f"watchdog {bus['watchdog']} (torque {bus['torque']})")  # fmt: skip
    where = f"after each goal, within {REFINE_WITHIN_S * 1e3:g} ms of the frame's arrival" if args.reseed == "after" else "inside the step"
    print(f"pinch reseeds ({where}): "
          f"{retargeter.reseed_tries} tried, {retargeter.reseeded} kept, {retargeter.refines_cut} cut by the deadline; "
          f"commands with all IK iterations before the goal (a pad too deep after the first): {retargeter.commands_finished}")  # fmt: skip
    if args.record:
        print(f"sinks: dropped {report.sink_dropped}, errors {report.sink_errors or 'none'}")
    gc_counts = {g: gc_pauses.summary(g) for g in range(3)}
    print("garbage collections during the run: " + ", ".join(f"gen {g} {n} (longest {mx:.2f} ms)" for g, (n, mx) in gc_counts.items()))
    total = rows["frame arrival → goal written"]
    stages = rows["frame arrival → end of stages"]
    rest = rows["everything but the retargeter"]
    result = {
        "frames": report.frames_out, "rate_hz": args.rate, "duration_s": args.duration, "record": bool(args.record),
        "reseed": args.reseed, "command_iterations": args.command_iterations, "commands_finished": retargeter.commands_finished,
        "frame_to_goal_p50_ms": total[0], "frame_to_goal_p99_ms": total[1], "frame_to_goal_max_ms": total[2],
        "frame_to_stages_end_p50_ms": stages[0], "frame_to_stages_end_p99_ms": stages[1],
        "tracker_p50_ms": rows["tracker (HandTracker.process)"][0], "retarget_p50_ms": rows["retarget (mink)"][0],
        "retarget_p99_ms": rows["retarget (mink)"][1], "retarget_cpu_p50_ms": cpu["retarget (mink)"][0],
        "retarget_cpu_p99_ms": cpu["retarget (mink)"][1],
        "rest_p50_ms": rest[0], "rest_p99_ms": rest[1],
        "rest_cpu_p50_ms": cpu["everything but the retargeter"][0], "rest_cpu_p99_ms": cpu["everything but the retargeter"][1],
        "write_p50_ms": rows["safety + sync write"][0], "write_p99_ms": rows["safety + sync write"][1],
        "command_p50_ms": rows["safety + sync write + 50 Hz read"][0], "command_p99_ms": rows["safety + sync write + 50 Hz read"][1],
        "command_cpu_p50_ms": cpu["safety + sync write + 50 Hz read"][0], "command_cpu_p99_ms": cpu["safety + sync write + 50 Hz read"][1],
        "stages_cpu_p50_ms": cpu["frame arrival → end of stages"][0],
        "stages_cpu_p99_ms": cpu["frame arrival → end of stages"][1],
        "telemetry_reads": bus["reads_ok"], "telemetry_reads_dropped": bus["reads_dropped"], "gc_collections": {str(g): n for g, (n, _) in gc_counts.items()},
        "gc_longest_ms": max(mx for _, mx in gc_counts.values()),
        "watchdog": bus["watchdog"], "goal_writes": bus["goal_writes"],
        "reseed_tries": retargeter.reseed_tries, "reseeded": retargeter.reseeded, "refines_cut": retargeter.refines_cut,
        "load_average": loadavg[0], "target_p99_ms": 5.0, "target_met": total[1] <= 5.0,
    }  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return result


if __name__ == "__main__":
    main()
