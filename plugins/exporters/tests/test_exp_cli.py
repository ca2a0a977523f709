"""``fsglove record`` and ``fsglove export``: real sim source in a subprocess, SIGKILL and SIGINT, offline export."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from bvh import Bvh
from exp_helpers import assert_glove_frames_equal

from fsglove_sdk.calibration.profile import save_profile
from fsglove_sdk.cli.main import main
from fsglove_sdk.sources import open_source

from fsglove_exporters.mcap_reader import Recording
from fsglove_exporters.mcap_writer import McapExporter


@pytest.fixture(scope="module")
def recording(tmp_path_factory, sim_right, sim_left):
    path = tmp_path_factory.mktemp("cli") / "take.mcap"
    with McapExporter(str(path), {"profiles": [sim_right.profile, sim_left.profile]}) as ex:
        for a, b in zip(sim_right.frames, sim_left.frames):
            ex.write(a)
            ex.write(b)
    return path


def test_export_to_each_format(recording, tmp_path, frames_right, capsys):
    assert main(["export", str(recording), "--to", "bvh", "-o", str(tmp_path / "hand.bvh")]) == 0
    for hand in ("right", "left"):
        assert Bvh((tmp_path / f"hand_{hand}.bvh").read_text()).nframes == len(frames_right)
    assert main(["export", str(recording), "--to", "openvr", "--hand", "left", "-o", str(tmp_path / "h.jsonl")]) == 0
    lines = (tmp_path / "h.jsonl").read_text().splitlines()
    assert len(lines) == 1 + len(frames_right) and json.loads(lines[1])["hand"] == "left"
    assert main(["export", str(recording), "--to", "mcap", "-o", str(tmp_path / "out.mcap")]) == 0
    out = Recording(tmp_path / "out.mcap", strict=True)
    counts = out.message_counts()
    assert counts["/hand/right/pose"] == counts["/glove/left/imu"] == len(frames_right)
    poses = [m.value for m in out.messages({"/hand/right/pose"})]
    for a, b in zip(poses, frames_right):
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-12)
    assert "wrote" in capsys.readouterr().out


def test_export_needs_a_profile_and_names_bad_input(tmp_path, sim_right, capsys):
    bare = tmp_path / "bare.mcap"
    with McapExporter(str(bare)) as ex:
        for f in sim_right.frames[:10]:
            ex.write(f)
    assert main(["export", str(bare), "--to", "bvh"]) == 2
    assert "no calibration profile for the right hand" in capsys.readouterr().err
    profile = save_profile(sim_right.profile, tmp_path / "p.json")
    assert main(["export", str(bare), "--to", "bvh", "--profile", str(profile), "-o", str(tmp_path / "x.bvh")]) == 0
    assert Bvh((tmp_path / "x.bvh").read_text()).nframes == 10  # one hand: the name as given
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 100)
    assert main(["export", str(junk), "--to", "bvh"]) == 2
    assert "junk.mcap: not an MCAP file" in capsys.readouterr().err
    assert main(["export", str(bare), "--to", "nope"]) == 2
    assert "no plugin 'nope'" in capsys.readouterr().err


def _start_recording(out, *extra):
    args = ["record", "--source", "sim:right,seed=2,duration=20", "--chunk-seconds", "0.2", *extra, str(out)]
    # SIGINT as a terminal delivers it: a runner that started the suite in the background (SIGINT
    # ignored, inherited) would otherwise hand the recorder an ignored Ctrl-C. Set in the child's
    # own interpreter, not by a preexec_fn: that forks this gRPC-using process for real, and gRPC's
    # fork handlers aborted such children ("Epoll1Poller ... Bad file descriptor", exit -6).
    start = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
             "sys.argv = ['fsglove', *sys.argv[1:]]; runpy.run_module('fsglove_sdk.cli.main', run_name='__main__')")  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-c", start, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 30
    while not (out.exists() and out.stat().st_size > 20_000):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "recorder wrote nothing"
        time.sleep(0.05)
    time.sleep(1.0)
    return proc


def test_killed_recorder_loses_at_most_the_open_chunk(tmp_path):
    out = tmp_path / "killed.mcap"
    proc = _start_recording(out)
    proc.send_signal(signal.SIGKILL)
    killed_ns = time.monotonic_ns()
    proc.wait(timeout=10)
    recording = Recording(out)
    assert recording.truncated
    frames = list(recording.glove_frames())
    assert len(frames) > 50
    # In order; a jump in seq is a stall the synchronizer reported as a gap, not a lost record.
    seqs = [f.seq for f in frames]
    assert all(b > a for a, b in zip(seqs, seqs[1:]))
    # Frame times are the host monotonic clock: what is missing is at most the open 0.2 s chunk (plus sync latency).
    assert (killed_ns - frames[-1].frame_time_ns) / 1e9 < 0.2 + 0.3


def test_ctrl_c_finishes_the_file(tmp_path, sim_right):
    out = tmp_path / "stopped.mcap"
    profile = save_profile(sim_right.profile, tmp_path / "p.json")
    proc = _start_recording(out, "--profile", str(profile))
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert b"stopping" in err, err
    recording = Recording(out, strict=True)
    frames = list(recording.glove_frames())
    assert recording.glove_frame_count() == len(frames) > 50
    # Stopped by the signal, not by the end of the 20-s source.
    assert (frames[-1].frame_time_ns - frames[0].frame_time_ns) / 1e9 < 10.0
    assert set(recording.profiles()) == {sim_right.profile.hand}
    assert "sim:right" in recording.metadata()["fsglove.recording"]["sources"]
    with open_source(f"replay:{out},speed=max") as source:
        assert_glove_frames_equal(list(source.frames()), frames)
