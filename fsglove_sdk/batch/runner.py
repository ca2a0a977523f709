"""Batch conversion driver: plan every recording, skip what the manifest says is done, run the rest.

Flow: expand the inputs → (re)plan recordings whose fingerprint (size, modification time / ETag)
changed, as tasks → one conversion task per hand to be done → record each result in the manifest
as it arrives → write the QA table (``qa.csv`` and/or ``qa.parquet``) and ``summary.json``. At most ``engine.slots``
tasks are in flight, which bounds the driver's and the cluster's memory whatever the archive size.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fsglove_sdk import __version__
from fsglove_sdk.batch import tasks as task_fns
from fsglove_sdk.batch.inputs import DRIVER_ONLY_PROTOCOLS, LocalCopy, expand_inputs, protocol_of, url_fs
from fsglove_sdk.batch.manifest import Manifest, params_hash
from fsglove_sdk.batch.qa import QA_FORMATS, parquet_available, summary, table_csv, write_table_parquet

QA_TABLE = "qa.csv"
QA_PARQUET = "qa.parquet"
SUMMARY = "summary.json"
STAGING_DIR = ".staging"
LOCK_FILE = ".batch.lock"
POLL_S = 0.5


class BatchBusy(RuntimeError):
    """Another batch holds the output folder."""


@dataclass
class BatchReport:
    """What one run did.

    Attributes:
        done / failed / skipped: Task keys finished now, failed now, and left as they were.
        planned: Recordings (re)planned now.
        wall_s: Driver wall time, s.
        task_seconds: Compute time of each conversion task finished now (inside the worker), s.
        task_cpu_seconds: CPU time of the same tasks, s (below ``task_seconds`` when other work shares the cores).
        plan_seconds: Compute time of each planning task (hash, hands) run now, s.
        workers: Worker figures by ``host:pid`` (the last report of each: peak RSS MiB, tasks).
        summary: ``qa.summary`` of every task of these inputs.
    """

    done: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    planned: int = 0
    wall_s: float = 0.0
    task_seconds: list[float] = field(default_factory=list)
    task_cpu_seconds: list[float] = field(default_factory=list)
    plan_seconds: list[float] = field(default_factory=list)
    workers: dict[str, dict[str, Any]] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


def recording_names(urls: Sequence[str]) -> dict[str, str]:
    """Output folder name of each URL: its file stem, plus a short URL hash where stems collide."""
    stems: dict[str, list[str]] = {}
    for u in urls:
        stems.setdefault(Path(u.rstrip("/")).stem, []).append(u)
    out = {}
    for stem, group in stems.items():
        for u in group:
            out[u] = stem if len(group) == 1 else f"{stem}-{hashlib.sha1(u.encode()).hexdigest()[:8]}"
    return out


def _fingerprint(url: str) -> str:
    fs, path = url_fs(url)
    info = fs.info(path)
    # What each store reports of a change: local mtime, S3 LastModified/ETag, HTTP Last-Modified/ETag, GCS md5Hash.
    keys = ("size", "mtime", "LastModified", "Last-Modified", "ETag", "etag", "md5Hash", "created")
    return json.dumps({k: str(info[k]) for k in keys if k in info}, sort_keys=True)


def _finite(v: Any) -> Any:
    """NaN and inf → None, recursively: the manifest is strict JSON."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def _write_atomic(path: str, text: str) -> None:
    tmp = f"{path}.partial-{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)


def _remove_partials(out_dir: str) -> None:
    # Temporary outputs of tasks a killed run left behind: their tasks are redone.
    for folder, _, files in os.walk(out_dir):
        for f in files:
            if f.startswith(".") and ".partial-" in f:
                os.unlink(os.path.join(folder, f))


def run_batch(
    inputs: Sequence[str],
    out_dir: str | os.PathLike,
    formats: Sequence[str],
    robots: Sequence[str] = (),
    engine: Any = None,
    hands: Sequence[str] = ("right", "left"),
    retry_failed: bool = False,
    on_event: Callable[[str, dict[str, Any]], None] | None = None,
    qa_formats: Sequence[str] = ("csv",),
) -> BatchReport:
    """Convert every recording of ``inputs`` into ``out_dir`` on ``engine`` (see the module docstring).

    ``on_event(kind, info)`` is called with ``"total"`` (``{"tasks": n}`` as planning finds work)
    and ``"task"`` (the manifest entry of a task just finished), e.g. for a progress bar.
    ``qa_formats``: the QA table as ``csv`` (``qa.csv``) and/or ``parquet`` (``qa.parquet``, needs pyarrow).
    ``BatchBusy`` when another batch is writing ``out_dir``; ``ValueError`` for an unknown QA format,
    ``ImportError`` for Parquet without pyarrow (both before any work).
    """
    if bad := [f for f in qa_formats if f not in QA_FORMATS] or not qa_formats:
        raise ValueError(f"QA table format: expected {' and/or '.join(QA_FORMATS)}, got {bad or list(qa_formats)}")
    if "parquet" in qa_formats and not parquet_available():
        raise ImportError("the Parquet QA table needs pyarrow: pip install 'fsglove-sdk[batch]'")
    start = time.perf_counter()
    out = os.path.abspath(os.fspath(out_dir))
    os.makedirs(out, exist_ok=True)
    lock = open(os.path.join(out, LOCK_FILE), "w")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.close()
        raise BatchBusy(f"{out}: another batch is writing this folder") from None
    try:
        return _run(inputs, out, formats, robots, engine, hands, retry_failed, on_event or (lambda k, i: None), start,
                    qa_formats)  # fmt: skip
    finally:
        lock.close()


def _run(inputs, out, formats, robots, engine, hands, retry_failed, on_event, start, qa_formats) -> BatchReport:
    report = BatchReport()
    urls = expand_inputs(inputs)
    names = recording_names(urls)
    manifest = Manifest(out)
    _remove_partials(out)
    params = {"formats": list(formats), "robots": list(robots), "sdk": __version__}
    phash = params_hash(params)
    staged: dict[str, LocalCopy] = {}
    inflight: dict[Any, tuple[str, str, dict[str, Any]]] = {}
    queue: list[tuple[Callable, dict[str, Any], str, str]] = []
    total = 0

    def local_path(url: str) -> str | None:
        if protocol_of(url) in DRIVER_ONLY_PROTOCOLS:
            if url not in staged:
                os.makedirs(os.path.join(out, STAGING_DIR), exist_ok=True)
                staged[url] = LocalCopy(url, os.path.join(out, STAGING_DIR))
            return staged[url].path
        return None

    def schedule(url: str, plan: dict[str, Any]) -> None:
        nonlocal total
        name = names[url]
        if plan.get("error"):
            key = f"{name}/recording"
            manifest.tasks[key] = {"input": url, "hand": "", "sha256": "", "params": phash, "status": "failed",
                                   "error": plan["error"], "outputs": [], "qa": {}}  # fmt: skip
            manifest.save()
            report.failed.append(key)
            total += 1
            on_event("total", {"tasks": total})
            on_event("task", {"key": key, **manifest.tasks[key]})
            return
        for hand in plan["hands"]:
            if hand not in hands:
                continue
            key = f"{name}/{hand}"
            total += 1
            if manifest.is_done(key, plan["sha256"], phash, out) or (
                not retry_failed and manifest.failed_before(key, plan["sha256"], phash)
            ):
                report.skipped.append(key)
                on_event("total", {"tasks": total})
                on_event("task", {"key": key, "skipped": True, **manifest.tasks[key]})
                continue
            task = {"url": url, "local_path": local_path(url), "sha256": plan["sha256"], "hand": hand, "name": name,
                    "out_dir": out, "formats": list(formats), "robots": list(robots)}  # fmt: skip
            queue.append((task_fns.convert_hand, task, "convert", key))
            on_event("total", {"tasks": total})

    for url in urls:
        known = manifest.inputs.get(url)
        fingerprint = _fingerprint(url)
        if known and known.get("fingerprint") == fingerprint and known.get("error") and not retry_failed:
            report.skipped.append(f"{names[url]}/recording")
        elif known and known.get("fingerprint") == fingerprint and known.get("sha256"):
            schedule(url, known)
        else:
            queue.append((task_fns.plan_recording, {"url": url, "local_path": local_path(url)}, "plan", url))
    try:
        while queue or inflight:
            while queue and len(inflight) < engine.slots:
                fn, arg, kind, key = queue.pop(0)
                inflight[engine.submit(fn, arg)] = (kind, key, arg)
            for handle in engine.wait(list(inflight), POLL_S):
                kind, key, arg = inflight.pop(handle)
                try:
                    result = engine.result(handle)
                except Exception as exc:  # the worker died (killed, out of memory): this task's failure only
                    result = {"status": "failed", "error": f"worker lost: {type(exc).__name__}: {exc}", "outputs": [],
                              "qa": {}, "seconds": 0.0, "worker": {}, "sha256": "", "hands": []}  # fmt: skip
                    if kind == "plan":
                        result = {"error": result["error"], "sha256": "", "hands": []}
                if kind == "plan":
                    report.planned += 1
                    report.plan_seconds.append(float(result.get("seconds", 0.0)))
                    manifest.inputs[key] = {"sha256": result["sha256"], "hands": result["hands"], "size": result.get("size", 0),
                                            "fingerprint": _fingerprint(key), "error": result.get("error", "")}  # fmt: skip
                    manifest.save()
                    schedule(key, result)
                    continue
                entry = {"input": arg["url"], "hand": arg["hand"], "sha256": arg["sha256"], "params": phash,
                         "status": result["status"], "error": result["error"], "outputs": result["outputs"],
                         "qa": _finite(result["qa"]), "seconds": result["seconds"],
                         "cpu_seconds": result.get("cpu_seconds", 0.0), "worker": result["worker"],
                         "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}  # fmt: skip
                manifest.tasks[key] = entry
                manifest.save()
                (report.done if result["status"] == "done" else report.failed).append(key)
                report.task_seconds.append(float(result["seconds"]))
                report.task_cpu_seconds.append(float(result.get("cpu_seconds", 0.0)))
                w = result.get("worker") or {}
                if w:
                    wk = f"{w['host']}:{w['pid']}"
                    prev = report.workers.get(wk, {"tasks": 0})
                    report.workers[wk] = {"peak_rss_mib": w["peak_rss_mib"], "tasks": prev["tasks"] + 1}
                on_event("task", {"key": key, **entry})
    finally:
        for copy in staged.values():
            copy.close()
    rows = []
    for url in urls:
        name = names[url]
        for key, t in sorted(manifest.tasks.items()):
            if key.split("/", 1)[0] == name and t.get("input") == url:
                rows.append({"recording": url, "hand": t.get("hand", ""), "status": t["status"], "error": t.get("error", ""),
                             **{k: v for k, v in (t.get("qa") or {}).items() if k not in ("recording", "hand")},
                             "seconds": t.get("seconds")})  # fmt: skip
    report.summary = summary(rows)
    if "csv" in qa_formats:
        _write_atomic(os.path.join(out, QA_TABLE), table_csv(rows))
    if "parquet" in qa_formats:
        tmp = os.path.join(out, f".{QA_PARQUET}.partial-{os.getpid()}")
        write_table_parquet(rows, tmp)
        os.replace(tmp, os.path.join(out, QA_PARQUET))
    _write_atomic(os.path.join(out, SUMMARY), json.dumps(_finite(report.summary), indent=1) + "\n")
    report.wall_s = time.perf_counter() - start
    return report
