import os
import select
import time

import numpy as np
import pytest

from fsglove_sdk.datamodel import NUM_IMUS
from fsglove_sdk.driver.config import load_config
from fsglove_sdk.protocol.hi229 import SYNC, Hi229Decoder, encode_imusol
from fsglove_sdk.sim.glove import SimulatedGlove, corrupt_frame, encode_sync_free
from fsglove_sdk.sim.ground_truth import CORRUPTED, DROPPED, SENT, GroundTruth
from fsglove_sdk.sim.motion import static_pose


def _read_all(fds, decoders, records, until):
    while time.monotonic() < until:
        ready, _, _ = select.select(fds, [], [], 0.05)
        for fd in ready:
            k = fds.index(fd)
            records[k] += decoders[k].feed(os.read(fd, 65536))


def test_pty_frames_decode_to_ground_truth(tmp_path):
    glove = SimulatedGlove(seed=5, duration_s=1.5, rate_hz=100).open()
    fds = [os.open(p, os.O_RDONLY | os.O_NONBLOCK) for p in glove.port_paths]
    decoders = [Hi229Decoder() for _ in fds]
    records = [[] for _ in fds]
    try:
        glove.start()
        _read_all(fds, decoders, records, time.monotonic() + 1.5)
        assert glove.wait(2.0)
        _read_all(fds, decoders, records, time.monotonic() + 0.2)
    finally:
        for fd in fds:
            os.close(fd)
        glove.stop()
    gt = glove.ground_truth.arrays()
    assert len(gt["frame_index"]) == 150
    for port, imu in enumerate(glove.port_imus):
        sent = np.flatnonzero(gt["events"][:, imu] == SENT)
        recs = records[port]
        assert [r.imu_id for r in recs] == [imu] * len(sent)
        np.testing.assert_array_equal([r.timestamp_ms for r in recs], gt["device_time_ms"][sent, imu])
        np.testing.assert_allclose(np.stack([r.quat for r in recs]), gt["quat"][sent, imu], atol=1e-6)
        assert decoders[port].crc_errors == np.count_nonzero(gt["events"][:, imu] == CORRUPTED)
    # Ticks follow the real-time schedule (10 ms) on average.
    span = (gt["host_time_ns"][-1] - gt["host_time_ns"][0]) / 1e6
    assert 1480 < span < 1600
    truth = glove.ground_truth
    hit = truth.lookup(int(gt["host_time_ns"][40]) + 2_000_000, 5_000_000)
    assert hit is not None and hit.frame_index == 40
    assert truth.lookup(int(gt["host_time_ns"][-1]) + 50_000_000, 5_000_000) is None


def test_device_clocks_are_per_imu_with_bounded_jitter(tmp_path):
    glove = SimulatedGlove(seed=2, duration_s=3.0)
    gt = glove.render_to_files(tmp_path).arrays()
    ts = gt["device_time_ms"].astype(np.int64)
    nominal = np.arange(len(ts))[:, None] * 10 + glove.wearing.clock_offset_ms
    assert np.abs(ts - nominal).max() == 1
    assert len(set(ts[0].tolist())) > 8  # independent clocks


def test_render_to_files_and_ground_truth_round_trip(tmp_path):
    truth = SimulatedGlove(seed=9, duration_s=4.0).render_to_files(tmp_path / "a")
    again = SimulatedGlove(seed=9, duration_s=4.0).render_to_files(tmp_path / "b")
    for p in range(16):
        a = (tmp_path / "a" / f"port_{p:02d}.bin").read_bytes()
        assert a == (tmp_path / "b" / f"port_{p:02d}.bin").read_bytes()
        imu = truth.port_imus[p]
        events = truth.arrays()["events"][:, imu]
        dec = Hi229Decoder()
        recs = dec.feed(a)
        assert len(recs) == np.count_nonzero(events == SENT)
        assert dec.crc_errors == np.count_nonzero(events == CORRUPTED)
        assert len(a) == 82 * np.count_nonzero(events != DROPPED)
    other = SimulatedGlove(seed=10, duration_s=4.0).render_to_files(tmp_path / "c")
    assert not np.array_equal(other.arrays()["quat"], truth.arrays()["quat"])
    loaded = GroundTruth.load(tmp_path / "a" / "ground_truth.npz")
    for key, value in truth.arrays().items():
        np.testing.assert_array_equal(loaded.arrays()[key], value)
    np.testing.assert_array_equal(loaded.wearing.link_R_imu, truth.wearing.link_R_imu)
    np.testing.assert_array_equal(loaded.port_imus, truth.port_imus)
    assert again.event_counts() == truth.event_counts()


def test_ground_truth_load_names_bad_file(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="x.npz: not a simulator ground-truth file"):
        GroundTruth.load(tmp_path / "x.npz")


def test_corruption_breaks_crc_once_and_keeps_headers():
    rng = np.random.default_rng(0)
    q = np.array([0.5, 0.5, 0.5, 0.5])
    for k in range(300):
        frame, _ = encode_sync_free(k % 16, 1000 + k, q, np.zeros(3), np.full(3, k * 0.7), np.zeros(3), np.zeros(3))
        bad = corrupt_frame(frame, rng)
        assert bad[:6] == frame[:6] and bad != frame
        assert bad.find(SYNC, 1) < 0
        dec = Hi229Decoder()
        good_next = encode_imusol(1, 5, q)
        recs = dec.feed(bad + good_next)
        assert dec.crc_errors == 1 and len(recs) == 1 and recs[0].timestamp_ms == 5


def test_sync_free_encoding_nudges_only_when_needed():
    # A quaternion whose float32 bytes contain 5A A5 (0xA55A as the low half of a float).
    value = np.frombuffer(bytes([0x5A, 0xA5, 0x00, 0x3F]), "<f4")[0]
    q = np.array([value, 0.0, 0.0, 0.0], dtype=float)
    assert encode_imusol(0, 0, q).find(SYNC, 1) > 0
    frame, sent = encode_sync_free(0, 0, q, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    assert frame.find(SYNC, 1) < 0
    assert 0 < abs(sent[0] - q[0]) < 1e-5
    # A timestamp carrying the pattern is never altered, and such a frame is never corrupted.
    frame, sent = encode_sync_free(0, 0x4FA55A, q, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    assert frame.find(SYNC, 1) == 14 and sent is q  # 6-byte header + timestamp at +8
    assert corrupt_frame(frame, np.random.default_rng(0)) is None


def test_config_maps_ports_to_imus(tmp_path):
    glove = SimulatedGlove(seed=4, hand="left").open()
    try:
        path = glove.write_config(tmp_path / "glove.toml")
        cfg = load_config(path)
        assert cfg.hand.value == "left" and cfg.rate_hz == 100 and cfg.baud == 115200
        assert [p.url for p in cfg.ports] == glove.port_paths
        assert sorted(p.imu for p in cfg.ports) == list(range(16))
        assert [p.imu for p in cfg.ports] != list(range(16))
        assert all(os.path.exists(p) for p in glove.port_paths)
    finally:
        glove.stop()


def test_stopping_twice_never_closes_a_reused_descriptor():
    glove = SimulatedGlove(seed=1, duration_s=0.2).open()
    glove.stop()
    # The ports' numbers are free again: new files get them, and the second stop must leave them be.
    reused = [os.pipe() for _ in range(NUM_IMUS)]
    glove.stop()
    try:
        for pair in reused:
            for fd in pair:
                os.fstat(fd)
    finally:
        for pair in reused:
            for fd in pair:
                os.close(fd)


def test_played_motion_bounds_the_run(tmp_path):
    motion = static_pose(np.zeros((16, 3)), 0.5, 100.0)
    truth = SimulatedGlove(seed=1, motion=motion, profile="ideal").render_to_files(tmp_path)
    gt = truth.arrays()
    assert len(gt["frame_index"]) == 50
    np.testing.assert_allclose(gt["model_R_link"], np.broadcast_to(np.eye(3), gt["model_R_link"].shape))
    assert truth.event_counts()["sent"] == 50 * 16


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="rate_hz"):
        SimulatedGlove(rate_hz=0)
    with pytest.raises(ValueError, match="unknown noise profile"):
        SimulatedGlove(profile="nope")
    with pytest.raises(RuntimeError, match="open\\(\\) or start\\(\\)"):
        SimulatedGlove().config()


def test_cli_sim_writes_configs(tmp_path, capsys):
    from fsglove_sdk.cli.main import main

    assert main(["sim", "--hand", "both", "--duration", "0.3", "--seed", "3", "--config-out", str(tmp_path / "g.toml")]) == 0
    right, left = load_config(tmp_path / "g_right.toml"), load_config(tmp_path / "g_left.toml")
    assert (right.hand.value, left.hand.value) == ("right", "left")
    out = capsys.readouterr().out
    assert all(p.url in out for p in right.ports + left.ports)
    assert main(["sim", "--rate", "7"]) == 2
    assert "--rate 7: not an HI229 rate" in capsys.readouterr().err


def _stream_until(glove, ticks):
    """Wait (30 s at most) until the glove has written ``ticks`` ticks, release the wait, and run to the end."""
    try:
        deadline = time.monotonic() + 30.0
        while len(glove.ground_truth) < ticks and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(glove.ground_truth) >= ticks, "the glove streams while the user waits"
        glove.go_on()
        assert glove.wait(30.0)
    finally:
        glove.stop()


def test_a_waiting_user_holds_the_pose_and_goes_on_with_the_motion():
    """Up to ``wait_at`` the motion plays; then the previous pose is held, streamed, until ``go_on``."""
    from fsglove_sdk.sim.motion import join

    bent = np.zeros((16, 3))
    bent[2:4, 2] = 0.8
    motion = join([static_pose(np.zeros((16, 3)), 0.3, 100.0), static_pose(bent, 0.3, 100.0)], 100.0)
    glove = SimulatedGlove(seed=3, motion=motion, profile="ideal", wait_at=[30]).start()
    _stream_until(glove, 60)
    gt = glove.ground_truth.arrays()
    ticks = len(gt["frame_index"])
    assert glove.waited_ticks >= 30 and ticks == len(motion) + glove.waited_ticks
    played = [glove.motion_index(t) for t in range(ticks)]
    assert played[:30] == list(range(30)) and played[-30:] == list(range(30, 60))
    assert set(played[30:30 + glove.waited_ticks]) == {29}
    np.testing.assert_allclose(gt["pose"], motion.pose[played])


def test_wait_needs_a_motion_that_long():
    with pytest.raises(ValueError, match=r"wait_at=\[5\]"):
        SimulatedGlove(wait_at=[5])
    with pytest.raises(ValueError, match=r"wait_at=\[10, 99\]"):
        SimulatedGlove(motion=static_pose(np.zeros((16, 3)), 0.5, 100.0), wait_at=[99, 10])


def test_a_wait_released_before_it_is_reached_is_not_waited_at():
    motion = static_pose(np.zeros((16, 3)), 0.6, 100.0)
    glove = SimulatedGlove(seed=3, motion=motion, profile="ideal", wait_at=[20, 40])
    glove.go_on()  # the app captured the first hold before the user got to its end
    glove.start()
    _stream_until(glove, 70)  # waiting at the second
    played = [glove.motion_index(t) for t in range(len(glove.ground_truth))]
    assert played[:40] == list(range(40)) and set(played[40:40 + glove.waited_ticks]) == {39}
    assert played[40 + glove.waited_ticks:] == list(range(40, 60))


def test_a_user_told_to_keep_moving_plays_the_span_back_and_forth_until_released():
    """A moving wait replays its span continuously (end → start → end …), never a jump."""
    from fsglove_sdk.sim.motion import join

    bent = np.zeros((16, 3))
    bent[2:4, 2] = 0.8
    motion = join([static_pose(a * bent, 0.01, 100.0) for a in np.linspace(0.0, 1.0, 50)], 100.0)
    glove = SimulatedGlove(seed=3, motion=motion, profile="ideal", wait_at=[30], moving_waits={30: 10}).start()
    _stream_until(glove, 120)
    gt = glove.ground_truth.arrays()
    played = [glove.motion_index(t) for t in range(len(gt["frame_index"]))]
    waited = played[30:30 + glove.waited_ticks]
    assert len(motion) == 50 and glove.waited_ticks >= 60 and played[:30] == list(range(30))
    assert waited[:38] == list(range(29, 10, -1)) + list(range(10, 29))  # back to the span's start, and on
    assert set(np.abs(np.diff(played))) <= {0, 1}  # continuous, into the rest of the motion too
    assert played[30 + glove.waited_ticks:] == list(range(30, 50))
    np.testing.assert_allclose(gt["pose"], motion.pose[played])
    with pytest.raises(ValueError, match="moving_waits"):
        SimulatedGlove(motion=motion, wait_at=[30], moving_waits={20: 10})
