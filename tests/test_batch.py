"""fsglove batch: inputs, QA figures, resumable manifest, failures kept to their own task.

Real recordings (simulated motion written by the real MCAP exporter), real worker processes,
a real local Ray cluster; the BVH is read back by the independent ``bvh`` parser.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from batch_sim import SIM_RESIDUALS, write_sim_recording
from bvh import Bvh

from fsglove_sdk.batch import MANIFEST_NAME, InputError, LocalEngine, expand_inputs, run_batch
from fsglove_sdk.batch.inputs import LocalCopy, content_hash, read_list_file
from fsglove_sdk.batch.qa import calibration_qa, stream_qa

ROOT = Path(__file__).resolve().parent.parent
FSGLOVE = [sys.executable, "-m", "fsglove_sdk.cli.main"]


@pytest.fixture(scope="module")
def archive(tmp_path_factory) -> Path:
    """Two 1-s two-hand recordings and one that is not an MCAP file."""
    d = tmp_path_factory.mktemp("archive")
    for i in range(2):
        write_sim_recording(d / f"take{i}.mcap", duration_s=1.0, seed=i)
    bad = d / "broken.mcap"
    bad.write_bytes(b"\x00" * 64 + (d / "take0.mcap").read_bytes()[64:2000])
    return d


@pytest.fixture(scope="module")
def local_engine():
    engine = LocalEngine(2)
    yield engine
    engine.close()


def _manifest(out: Path) -> dict:
    return json.loads((out / MANIFEST_NAME).read_text())


def test_stream_qa_counts_gaps_and_stale_share() -> None:
    t = np.arange(100, dtype=np.int64) * 10_000_000
    t[60:] += 250_000_000  # one 260-ms interval: a gap of 250 ms at 100 Hz
    stale = np.zeros((100, 16), dtype=bool)
    stale[:10, 3] = True
    qa = stream_qa(t, stale, np.zeros((100, 16), dtype=bool))
    assert qa["frames"] == 100 and qa["gaps"] == 1
    assert qa["gap_s"] == pytest.approx(0.25, abs=1e-9)
    assert qa["rate_hz"] == pytest.approx(100.0)
    assert qa["stale_share"] == pytest.approx(10 / 1600)


def test_calibration_qa_reads_the_profile_residuals() -> None:
    qa = calibration_qa(SIM_RESIDUALS)
    assert (qa["calib_heading_spread_deg"], qa["calib_hold_residual_max_deg"], qa["calib_hinge_residual_max_deg"]) == (2.5, 0.9, 3.2)
    assert qa["calib_warnings"] == 1 and np.isnan(qa["calib_pinch_gap_max_mm"])
    assert np.isnan(calibration_qa({})["calib_heading_spread_deg"])


def test_inputs_paths_globs_folders_file_and_memory_urls(archive: Path, tmp_path: Path) -> None:
    import fsspec

    takes = [str(archive / f"take{i}.mcap") for i in range(2)]
    assert expand_inputs([str(archive / "take*.mcap")]) == takes
    assert expand_inputs([f"file://{archive}/take1.mcap", takes[0], takes[0]]) == takes
    assert len(expand_inputs([str(archive)])) == 3
    listing = tmp_path / "inputs.txt"
    listing.write_text(f"# the archive\n{takes[1]}\n\n{archive}/take0.mcap  # first\n")
    assert read_list_file(str(listing)) == [takes[1], f"{archive}/take0.mcap"]
    with pytest.raises(InputError, match="nope.mcap: no such recording"):
        expand_inputs([str(archive / "nope.mcap")])
    fs = fsspec.filesystem("memory")
    fs.pipe("/arch/a.mcap", Path(takes[0]).read_bytes())
    assert expand_inputs(["memory://arch/*.mcap"]) == ["memory:///arch/a.mcap"]
    with LocalCopy("memory://arch/a.mcap", str(tmp_path)) as copy:
        assert Path(copy.path).read_bytes() == Path(takes[0]).read_bytes()
        assert copy.sha256 == content_hash(takes[0])
        staged = copy.path
    assert not os.path.exists(staged)


def test_batch_outputs_match_the_one_process_path_and_a_broken_file_fails_alone(archive: Path, tmp_path: Path, local_engine) -> None:
    from fsglove_sdk.hand import load_hand_model
    from fsglove_sdk.hand_stream import HandTracker
    from fsglove_sdk.plugin_api import GROUP_RETARGETERS
    from fsglove_sdk.registry import load
    from fsglove_sdk.sources import open_source

    out = tmp_path / "out"
    report = run_batch([str(archive)], out, ["bvh", "openvr"], ["leap_right"], local_engine)
    assert sorted(report.done) == ["take0/left", "take0/right", "take1/left", "take1/right"]
    assert report.failed == ["broken/recording"]
    m = _manifest(out)
    assert "not an MCAP file" in m["tasks"]["broken/recording"]["error"]
    right = m["tasks"]["take0/right"]
    assert right["sha256"] == content_hash(str(archive / "take0.mcap"))
    assert sorted(right["outputs"]) == ["take0/take0_right.bvh", "take0/take0_right.json", "take0/take0_right_leap_right.npz"]
    assert "take0/take0_left_leap_right.npz" not in m["tasks"]["take0/left"]["outputs"]  # a right robot takes the right hand only
    qa = right["qa"]
    assert qa["frames"] == 100 and qa["gaps"] == 0 and qa["stale_share"] == 0.0 and qa["calib_hinge_residual_max_deg"] == 3.2
    assert np.isfinite(qa["leap_right_tip_err_mm"]) and qa["leap_right_held_frames"] == 0
    with open(out / "take0" / "take0_right.bvh") as f:
        assert Bvh(f.read()).nframes == 100
    # The same hand, retargeted in this process, gives the same joint trajectory.
    source = open_source(f"replay:{archive / 'take0.mcap'},speed=max,hand=right")
    with source:
        tracker = HandTracker(source.profiles()[source.hand], load_hand_model(source.hand))
        retargeter = load(GROUP_RETARGETERS, "mink")("leap_right")
        expected = np.array([retargeter.step(tracker.process(f)).positions for f in source.frames()])
    with np.load(out / "take0" / "take0_right_leap_right.npz") as z:
        np.testing.assert_allclose(z["positions"], expected, atol=1e-9)
    table = (out / "qa.csv").read_text().splitlines()
    assert len(table) == 6 and table[0].startswith("recording,hand,status,error")
    assert json.loads((out / "summary.json").read_text())["status"] == {"done": 4, "failed": 1}


def test_qa_table_as_parquet_reads_back_like_the_csv(archive: Path, tmp_path: Path, local_engine) -> None:
    import csv

    pq = pytest.importorskip("pyarrow.parquet")
    d = tmp_path / "arch"
    d.mkdir()
    for name in ("take1.mcap", "broken.mcap"):
        (d / name).write_bytes((archive / name).read_bytes())
    out = tmp_path / "out"
    report = run_batch([str(d)], out, ["openvr"], ["leap_left"], local_engine, qa_formats=("csv", "parquet"))
    assert sorted(report.done) == ["take1/left", "take1/right"] and report.failed == ["broken/recording"]
    table = pq.read_table(out / "qa.parquet")
    with open(out / "qa.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert table.column_names == list(rows[0])
    assert table.num_rows == len(rows) == 3
    assert str(table.schema.field("frames").type) == "int64" and str(table.schema.field("truncated").type) == "bool"
    assert str(table.schema.field("leap_left_tip_err_mm").type) == "double"
    cols = table.to_pydict()
    for i, row in enumerate(rows):
        for name, text in row.items():
            value = cols[name][i]
            if text == "":
                assert value in (None, ""), (name, value)
            elif isinstance(value, float):
                assert value == pytest.approx(float(text), rel=1e-5), name
            else:
                assert str(value) == text, name
    broken = cols["recording"].index(str(d / "broken.mcap"))
    assert cols["status"][broken] == "failed" and "not an MCAP file" in cols["error"][broken] and cols["frames"][broken] is None
    with pytest.raises(ValueError, match="expected csv and/or parquet, got \\['xlsx'\\]"):
        run_batch([str(d)], out, ["openvr"], [], local_engine, qa_formats=("xlsx",))


def test_rerun_skips_done_redoes_changed_and_retries_failed_on_request(archive: Path, tmp_path: Path, local_engine) -> None:
    d = tmp_path / "arch"
    d.mkdir()
    for name in ("take0.mcap", "take1.mcap", "broken.mcap"):
        (d / name).write_bytes((archive / name).read_bytes())
    out = tmp_path / "out"
    first = run_batch([str(d)], out, ["bvh"], [], local_engine)
    assert len(first.done) == 4 and first.failed == ["broken/recording"]
    stamp = (out / "take1" / "take1_left.bvh").stat().st_mtime_ns
    again = run_batch([str(d)], out, ["bvh"], [], local_engine)
    assert again.done == [] and again.failed == [] and again.planned == 0 and len(again.skipped) == 5
    write_sim_recording(d / "take0.mcap", duration_s=0.5, seed=7)  # new content under the same name
    changed = run_batch([str(d)], out, ["bvh"], [], local_engine)
    assert sorted(changed.done) == ["take0/left", "take0/right"] and changed.planned == 1
    assert _manifest(out)["tasks"]["take0/right"]["qa"]["frames"] == 50
    assert (out / "take1" / "take1_left.bvh").stat().st_mtime_ns == stamp
    (d / "broken.mcap").write_bytes((archive / "take1.mcap").read_bytes())
    os.utime(d / "broken.mcap", ns=(1, 1))
    retried = run_batch([str(d)], out, ["bvh"], [], local_engine, retry_failed=True)
    assert sorted(retried.done) == ["broken/left", "broken/right"]
    more = run_batch([str(d)], out, ["bvh", "openvr"], [], local_engine)  # new parameters: everything again
    assert len(more.done) == 6


def test_memory_urls_are_staged_by_the_driver(archive: Path, tmp_path: Path, local_engine) -> None:
    import fsspec

    fsspec.filesystem("memory").pipe("/batchtest/m.mcap", (archive / "take1.mcap").read_bytes())
    out = tmp_path / "out"
    report = run_batch(["memory://batchtest/m.mcap"], out, ["openvr"], [], local_engine, hands=("left",))
    assert report.done == ["m/left"]
    assert json.loads((out / "m" / "m_left.json").read_text())
    assert not list((out / ".staging").iterdir())


@pytest.fixture
def http_archive(archive: Path, tmp_path: Path):
    """``(base URL, folder)``: two recordings served by a real ``http.server`` on loopback."""
    import functools
    import http.server
    import threading

    pytest.importorskip("aiohttp")  # fsspec's HTTP file system runs on it

    class Handler(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

    class Server(http.server.ThreadingHTTPServer):
        def handle_error(self, request, client_address) -> None:
            # fsspec reads a file's size from a GET's headers and hangs up: the body's broken pipe is expected.
            if not isinstance(sys.exc_info()[1], (BrokenPipeError, ConnectionResetError)):
                super().handle_error(request, client_address)

    d = tmp_path / "served"
    d.mkdir()
    for name in ("take0.mcap", "take1.mcap"):
        (d / name).write_bytes((archive / name).read_bytes())
    server = Server(("127.0.0.1", 0), functools.partial(Handler, directory=str(d)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", d
    finally:
        server.shutdown()
        server.server_close()
        thread.join(10)


def _convert_remote_archive(base: str, take1: Path, out: Path, engine) -> None:
    """A first batch over ``base``'s take0/take1 (``take1``: a local copy of its bytes): the glob,
    a missing name, and every task converted by the workers straight from the store."""
    urls = [f"{base}/take0.mcap", f"{base}/take1.mcap"]
    assert expand_inputs([f"{base}/*.mcap"]) == urls
    with pytest.raises(InputError, match="nope.mcap: no such recording"):
        expand_inputs([f"{base}/nope.mcap"])
    report = run_batch([f"{base}/*.mcap"], out, ["bvh"], [], engine)
    assert sorted(report.done) == ["take0/left", "take0/right", "take1/left", "take1/right"] and report.planned == 2
    m = _manifest(out)
    assert sorted(m["inputs"]) == urls
    assert m["tasks"]["take1/left"]["sha256"] == content_hash(str(take1))
    assert {t["worker"]["pid"] for t in m["tasks"].values()} - {os.getpid()}  # the workers fetched them, not this process
    with open(out / "take1" / "take1_left.bvh") as f:
        assert Bvh(f.read()).nframes == 100
    assert not (out / ".staging").exists()  # a remote store needs no staging by the driver


def test_an_http_archive_is_read_by_the_workers_and_its_changes_are_seen(http_archive, tmp_path: Path, local_engine) -> None:
    base, d = http_archive
    out = tmp_path / "out"
    _convert_remote_archive(base, d / "take1.mcap", out, local_engine)
    # A touched file (new Last-Modified, same bytes) is hashed again and found unchanged; new bytes are converted again.
    stat = (d / "take0.mcap").stat()
    os.utime(d / "take0.mcap", (stat.st_atime + 100, stat.st_mtime + 100))
    touched = run_batch([f"{base}/*.mcap"], out, ["bvh"], [], local_engine)
    assert touched.planned == 1 and touched.done == [] and len(touched.skipped) == 4
    write_sim_recording(d / "take1.mcap", duration_s=0.5, seed=8)
    changed = run_batch([f"{base}/*.mcap"], out, ["bvh"], [], local_engine)
    assert changed.planned == 1 and sorted(changed.done) == ["take1/left", "take1/right"]
    assert _manifest(out)["tasks"]["take1/right"]["qa"]["frames"] == 50


@pytest.fixture
def s3_archive(archive: Path, monkeypatch):
    """``(bucket URL, s3fs file system)``: two recordings in a bucket of a real S3 server (moto's) on loopback.

    The endpoint reaches s3fs the way a user's would, through fsspec's environment configuration
    (``FSSPEC_S3_ENDPOINT_URL``): this process reloads it, and the spawned workers read it at import.
    """
    pytest.importorskip("s3fs")
    moto_server = pytest.importorskip("moto.server")
    import fsspec.config

    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    try:
        host, port = server.get_host_and_port()
        env = {"FSSPEC_S3_ENDPOINT_URL": f"http://{host}:{port}", "AWS_ACCESS_KEY_ID": "testing",
               "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}  # fmt: skip
        for key, value in env.items():
            monkeypatch.setenv(key, value)
        monkeypatch.setattr(fsspec.config, "conf", {})
        fsspec.config.set_conf_env(fsspec.config.conf)
        fs = fsspec.filesystem("s3", skip_instance_cache=True)
        fs.mkdir("fsglove-archive")
        for name in ("take0.mcap", "take1.mcap"):
            fs.pipe(f"fsglove-archive/2026/{name}", (archive / name).read_bytes())
        yield "s3://fsglove-archive/2026", fs
    finally:
        server.stop()


def test_an_s3_archive_is_read_by_the_workers_and_its_changes_are_seen(s3_archive, archive: Path, tmp_path: Path) -> None:
    base, fs = s3_archive
    out = tmp_path / "out"
    engine = LocalEngine(2)  # spawned after the endpoint is in the environment
    try:
        _convert_remote_archive(base, archive / "take1.mcap", out, engine)
        again = run_batch([f"{base}/*.mcap"], out, ["bvh"], [], engine)
        assert again.planned == 0 and again.done == [] and len(again.skipped) == 4
        # New bytes under the same key: a new ETag, converted again.
        write_sim_recording(tmp_path / "new.mcap", duration_s=0.5, seed=8)
        fs.pipe(f"{base}/take1.mcap", (tmp_path / "new.mcap").read_bytes())
        changed = run_batch([f"{base}/*.mcap"], out, ["bvh"], [], engine)
        assert changed.planned == 1 and sorted(changed.done) == ["take1/left", "take1/right"]
        assert _manifest(out)["tasks"]["take1/right"]["qa"]["frames"] == 50
    finally:
        engine.close()


def _kill_mid_run(args: list[str], out: Path, timeout_s: float) -> set[str]:
    """Start ``fsglove batch``, kill its driver (and its process group) once a task is done; the done keys then."""
    proc = subprocess.Popen([*FSGLOVE, "batch", *args, "--out", str(out), "--quiet"], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            path = out / MANIFEST_NAME
            if path.exists() and any(t["status"] == "done" for t in json.loads(path.read_text())["tasks"].values()):
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the batch ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the workers (and a local Ray cluster) it started
        except ProcessLookupError:
            pass
    return {k for k, t in _manifest(out)["tasks"].items() if t["status"] == "done"}


def _assert_resumes(archive_dir: Path, out: Path, args: list[str], done_before: set[str], total: int) -> None:
    stamps = {}
    m = _manifest(out)
    for key in done_before:
        for o in m["tasks"][key]["outputs"]:
            st = (out / o).stat()
            stamps[o] = (st.st_ino, st.st_mtime_ns)
    assert 0 < len(done_before) < total
    run = subprocess.run([*FSGLOVE, "batch", *args, "--out", str(out), "--quiet"], cwd=ROOT, capture_output=True, text=True,
                         timeout=240, env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert f"{total - len(done_before)} done, 0 failed, {len(done_before)} skipped" in run.stdout
    for o, stamp in stamps.items():
        st = (out / o).stat()
        assert (st.st_ino, st.st_mtime_ns) == stamp, f"{o} was rewritten"
    tasks = _manifest(out)["tasks"]
    assert len(tasks) == total and all(t["status"] == "done" for t in tasks.values())
    assert not [p for p in out.rglob(".*partial-*")]


@pytest.fixture(scope="module")
def four_takes(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("four")
    for i in range(4):
        write_sim_recording(d / f"t{i}.mcap", duration_s=1.0, seed=20 + i)
    return d


def test_killed_local_driver_resumes_without_losing_or_redoing_done_work(four_takes: Path, tmp_path: Path) -> None:
    args = [str(four_takes), "--to", "bvh", "--robot", "leap_right", "--engine", "local", "--workers", "1"]
    out = tmp_path / "out"
    done_before = _kill_mid_run(args, out, 120)
    _assert_resumes(four_takes, out, args, done_before, 8)


def test_ray_cluster_runs_the_batch_and_a_broken_file_fails_alone(archive: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    from fsglove_sdk.batch import RayEngine

    omp_before = os.environ.get("OMP_NUM_THREADS")
    engine = RayEngine(2)
    try:
        report = run_batch([str(archive)], tmp_path / "out", ["bvh"], ["leap_left"], engine)
        pids = {t["worker"]["pid"] for t in _manifest(tmp_path / "out")["tasks"].values() if t["status"] == "done"}
        # The workers started with one BLAS/OpenMP thread (their start environment), the driver's is as it was.
        environs = [Path(f"/proc/{pid}/environ").read_bytes().split(b"\0") for pid in pids]
    finally:
        engine.close()
    assert environs and all(b"OMP_NUM_THREADS=1" in env for env in environs)
    assert os.environ.get("OMP_NUM_THREADS") == omp_before
    assert sorted(report.done) == ["take0/left", "take0/right", "take1/left", "take1/right"]
    assert report.failed == ["broken/recording"]
    m = _manifest(tmp_path / "out")
    assert "not an MCAP file" in m["tasks"]["broken/recording"]["error"]
    assert {t["worker"]["pid"] for k, t in m["tasks"].items() if t["status"] == "done"} - {os.getpid()}
    assert m["tasks"]["take1/left"]["qa"]["leap_left_held_frames"] == 0


@pytest.mark.slow  # ~30-40 s: two cluster starts
def test_killed_ray_driver_resumes_without_losing_or_redoing_done_work(four_takes: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    args = [str(four_takes), "--to", "bvh", "--robot", "leap_right", "--engine", "ray", "--workers", "1"]
    out = tmp_path / "out"
    done_before = _kill_mid_run(args, out, 180)
    _assert_resumes(four_takes, out, args, done_before, 8)


def test_cli_refuses_bad_options(tmp_path: Path) -> None:
    run = subprocess.run([*FSGLOVE, "batch", str(tmp_path / "none.mcap"), "--to", "bvh", "--out", str(tmp_path / "o")],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert run.returncode == 2 and "none.mcap: no such recording" in run.stderr
    run = subprocess.run([*FSGLOVE, "batch", str(tmp_path), "--to", "nosuchformat", "--out", str(tmp_path / "o")],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert run.returncode == 2 and "nosuchformat" in run.stderr
    run = subprocess.run([*FSGLOVE, "batch", str(tmp_path), "--out", str(tmp_path / "o")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "nothing to make" in run.stderr
    run = subprocess.run([*FSGLOVE, "batch", str(tmp_path), "--to", "bvh", "--qa-format", "csv,xlsx", "--out", str(tmp_path / "o")],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert run.returncode == 2 and "--qa-format: expected csv and/or parquet, got ['xlsx']" in run.stderr


def test_an_existing_cluster_by_address(archive: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    script = ("import ray, sys, time; ctx = ray.init(num_cpus=2, include_dashboard=False); "
              "print(ctx.address_info['gcs_address'], flush=True); time.sleep(120)")  # fmt: skip
    head = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            start_new_session=True)  # fmt: skip
    try:
        address = head.stdout.readline().strip()
        assert address, "the cluster process printed no address"
        out = tmp_path / "out"
        run = subprocess.run([*FSGLOVE, "batch", str(archive / "take1.mcap"), "--to", "bvh", "--out", str(out), "--quiet",
                              "--engine", "ray", "--address", address], cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
        assert run.returncode == 0, run.stderr
        assert "2 done, 0 failed" in run.stdout
        workers = {t["worker"]["pid"] for t in _manifest(out)["tasks"].values()}
        assert head.pid not in workers and os.getpid() not in workers
    finally:
        os.killpg(head.pid, signal.SIGKILL)
        head.wait(10)


def test_a_damaged_chunk_is_skipped_and_counted_in_the_qa(archive: Path, tmp_path: Path, local_engine) -> None:
    write_sim_recording(tmp_path / "small_chunks.mcap", duration_s=1.0, seed=3, chunk_size=32 << 10)
    data = bytearray((tmp_path / "small_chunks.mcap").read_bytes())
    middle = len(data) // 2
    data[middle : middle + 16] = bytes(16)  # inside a zstd chunk: its CRC no longer matches
    (tmp_path / "arch").mkdir()
    (tmp_path / "arch" / "hurt.mcap").write_bytes(bytes(data))
    report = run_batch([str(tmp_path / "arch")], tmp_path / "out", ["bvh"], [], local_engine)
    assert sorted(report.done) == ["hurt/left", "hurt/right"]
    qa = [t["qa"] for t in _manifest(tmp_path / "out")["tasks"].values()]
    assert all(q["damaged_records"] >= 1 for q in qa)
    assert sum(q["frames"] for q in qa) < 200  # the damaged chunk's frames are gone, the rest converted
    assert any(q["gaps"] >= 1 and q["gap_s"] > 0 for q in qa)  # and the hole they leave is a gap
