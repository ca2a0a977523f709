"""The work of one batch task, run in a worker process (Ray task or local process).

``plan_recording`` hashes a recording and lists the hands it can convert (those with a stored
calibration profile). ``convert_hand`` converts one hand of one recording: glove frames →
``HandTracker`` → exporters (``--to``) and retargeters (``--robot``), every output under a
temporary name renamed into place only when the whole task succeeded, plus its QA row.
Plugins are reached only through the registry (``replay`` source, exporters, ``mink`` retargeter).

Both functions take and return plain dicts (cheap to ship, JSON for the manifest) and never
raise for a bad recording: the error comes back as ``status = "failed"`` with its message.
"""

from __future__ import annotations

import os
import resource
import socket
import time
import traceback
from typing import Any

import numpy as np

RETARGETER_PLUGIN = "mink"
PINCH_FINGERS = ("index", "middle", "ring")
"""Robot fingers paired with the thumb in the robot metrics (``MinkRetargeter.evaluate``'s column order)."""

_models: dict[str, Any] = {}
_retargeters: dict[str, Any] = {}
"""Per-process caches: a worker converts many recordings, the hand model and robot load once."""


def worker_info() -> dict[str, Any]:
    """``pid``, ``host`` and this process's peak resident memory so far, MiB."""
    return {"pid": os.getpid(), "host": socket.gethostname(),
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}  # fmt: skip


def _replay(path: str, hand: str | None = None):
    from fsglove_sdk.sources import open_source

    return open_source(f"replay:{path},speed=max" + (f",hand={hand}" if hand else ""))


def plan_recording(item: dict[str, Any]) -> dict[str, Any]:
    """``sha256``, ``size`` and ``hands`` (with a stored profile) of one recording, or ``error``.

    ``item`` keys: ``url``, ``local_path`` (a staged copy or ``None``).
    """
    from fsglove_sdk.batch.inputs import LocalCopy

    url, local_path = item["url"], item.get("local_path")
    start = time.perf_counter()
    try:
        with LocalCopy(local_path or url) as copy:
            source = _replay(copy.path)
            try:
                hands = sorted(h.value for h in source.profiles())
            finally:
                source.close()
            return {"url": url, "sha256": copy.sha256, "size": os.path.getsize(copy.path), "hands": hands,
                    "seconds": time.perf_counter() - start, "error": ""}  # fmt: skip
    except Exception as exc:  # any failure to open is this recording's error, never the batch's
        return {"url": url, "sha256": "", "size": 0, "hands": [], "seconds": time.perf_counter() - start,
                "error": f"{type(exc).__name__}: {exc}"}  # fmt: skip


def _hand_model(hand):
    from fsglove_sdk.hand import load_hand_model

    if hand.value not in _models:
        _models[hand.value] = load_hand_model(hand)
    return _models[hand.value]


def _retargeter(robot: str):
    from fsglove_sdk.plugin_api import GROUP_RETARGETERS
    from fsglove_sdk.registry import load

    if robot not in _retargeters:
        _retargeters[robot] = load(GROUP_RETARGETERS, RETARGETER_PLUGIN)(robot)
    rt = _retargeters[robot]
    rt.reset()
    return rt


def robot_side(robot: str) -> str | None:
    """The hand side a robot is built for (``leap_right`` → ``right``), ``None`` when it does not say."""
    config = getattr(_retargeter(robot), "config", None)
    side = getattr(config, "hand", None)
    return str(side) if side in ("right", "left") else None


def output_path(out_dir: str, name: str, hand: str, kind: str, suffix: str) -> str:
    """Where one output goes: ``<out>/<name>/<name>_<hand>[_<kind>]<suffix>``."""
    stem = f"{name}_{hand}" + (f"_{kind}" if kind else "")
    return os.path.join(out_dir, name, stem + suffix)


def convert_hand(task: dict[str, Any]) -> dict[str, Any]:
    """Convert one hand of one recording.

    ``task`` keys: ``url``, ``local_path`` (a staged copy or ``None``), ``sha256`` (as planned),
    ``hand``, ``name``, ``out_dir``, ``formats`` (exporter names), ``robots`` (robot configs).

    Returns ``status`` (``done``/``failed``), ``error``, ``outputs`` (paths relative to
    ``out_dir``), ``qa`` (one flat row), ``seconds`` (wall time inside the task), ``cpu_seconds``
    (this process's CPU time in it), ``worker``.
    """
    start, cpu_start = time.perf_counter(), time.process_time()
    pending: list = []
    try:
        outputs, qa = _convert(task, pending)
        for p in pending:
            p.commit()
        status, error = "done", ""
    except Exception as exc:  # a bad recording fails its own task only
        for p in pending:
            p.discard()
        outputs, qa = [], {}
        status = "failed"
        error = f"{type(exc).__name__}: {exc}"
        if os.environ.get("FSGLOVE_BATCH_DEBUG"):
            error += "\n" + traceback.format_exc()
    return {"status": status, "error": error, "outputs": outputs, "qa": qa, "seconds": time.perf_counter() - start,
            "cpu_seconds": time.process_time() - cpu_start, "worker": worker_info()}  # fmt: skip


def _convert(task: dict[str, Any], pending: list) -> tuple[list[str], dict[str, Any]]:
    from fsglove_sdk.batch.inputs import LocalCopy
    from fsglove_sdk.batch.qa import calibration_qa, robot_qa, stream_qa
    from fsglove_sdk.cli.outputs import PendingOutput
    from fsglove_sdk.datamodel import HandSide
    from fsglove_sdk.hand_stream import HandTracker
    from fsglove_sdk.plugin_api import GROUP_EXPORTERS
    from fsglove_sdk.registry import load

    hand = HandSide.parse(task["hand"])
    out_dir, name = task["out_dir"], task["name"]
    os.makedirs(os.path.join(out_dir, name), exist_ok=True)
    with LocalCopy(task.get("local_path") or task["url"]) as copy:
        if task.get("sha256") and copy.sha256 != task["sha256"]:
            raise ValueError(f"{task['url']}: content changed since the batch was planned; run it again")
        source = _replay(copy.path, hand.value)
        try:
            profiles = source.profiles()
            if hand not in profiles:
                raise ValueError(f"{task['url']}: no calibration profile for the {hand.value} hand stored in the recording")
            profile = profiles[hand]
            tracker = HandTracker(profile, _hand_model(hand))
            exporters = []
            for fmt in task["formats"]:
                cls = load(GROUP_EXPORTERS, fmt)
                p = PendingOutput(output_path(out_dir, name, hand.value, "", cls.file_suffix))
                pending.append(p)
                options = {"profiles": [profile]} if fmt == "mcap" else {}
                exporters.append((fmt, cls(str(p.path), options)))
            # Each hand goes to the robots built for its side (a robot config that names no side takes both).
            robots = [(r, _retargeter(r)) for r in task["robots"] if robot_side(r) in (None, hand.value)]
            results: dict[str, list] = {r: [] for r, _ in robots}
            hand_frames = []
            times, stale, invalid = [], [], []
            try:
                for frame in source.frames():
                    hf = tracker.process(frame)
                    times.append(frame.frame_time_ns)
                    stale.append(~np.asarray(frame.fresh, dtype=bool))
                    invalid.append(~np.asarray(hf.joint_valid, dtype=bool))
                    for fmt, ex in exporters:
                        if fmt == "mcap":
                            ex.write(frame)
                        ex.write(hf)
                    for r, rt in robots:
                        results[r].append(rt.step(hf))
                    if robots:
                        hand_frames.append(hf)
            finally:
                for _, ex in exporters:
                    ex.close()
            damage = getattr(getattr(source, "recording", None), "damage", [])
            skipped = getattr(getattr(source, "recording", None), "skipped_messages", [])
            truncated = bool(getattr(getattr(source, "recording", None), "truncated", False))
        finally:
            source.close()
    if not times:
        raise ValueError(f"{task['url']}: no glove frames of the {hand.value} hand")
    qa: dict[str, Any] = {"recording": task["url"], "hand": hand.value}
    qa.update(stream_qa(np.array(times, dtype=np.int64), np.array(stale), np.array(invalid)))
    qa.update({"damaged_records": len(damage), "skipped_messages": len(skipped), "truncated": truncated})
    qa.update(calibration_qa(profile.residuals))
    for r, rt in robots:
        res = results[r]
        p = PendingOutput(output_path(out_dir, name, hand.value, r, ".npz"))
        pending.append(p)
        with open(p.path, "wb") as f:
            np.savez(f, times_ns=np.array([x.frame_time_ns for x in res], dtype=np.int64),
                     joint_names=np.array(list(res[0].joint_names)), positions=np.array([x.positions for x in res]),
                     hardware=np.array([x.hardware for x in res]),
                     valid=np.array([x.diagnostics.valid_input and x.diagnostics.solver_ok for x in res]))  # fmt: skip
        held = sum(not (x.diagnostics.valid_input and x.diagnostics.solver_ok) for x in res)
        metrics: dict[str, Any] = {}
        if hasattr(rt, "evaluate"):
            gaps = np.array([[x.diagnostics.pinch_distance_m.get(f, np.nan) for f in PINCH_FINGERS] for x in res], dtype=float)
            metrics = rt.evaluate(res, gaps, hand_frames)
        qa.update(robot_qa(r, metrics, held))
    outputs = [os.path.relpath(p.target, out_dir) for p in pending]
    return outputs, qa
