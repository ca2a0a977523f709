"""MCAP exporter and reader: read back with the mcap library, Foxglove schemas, damage handling."""

import json
import jsonschema
import numpy as np
import pytest
from exp_helpers import assert_glove_frames_equal
from mcap.reader import NonSeekingReader, make_reader

from fsglove_sdk.datamodel import HandSide, RigidBodyPose
from fsglove_sdk.hand.model_data import FINGERS, JOINT_NAMES, KEYPOINT_FROM_JOINT, KP_TIPS
from fsglove_sdk.rotations import quat_to_matrix

from fsglove_exporters.foxglove import FRAME_TRANSFORMS_SCHEMA, SCENE_UPDATE_SCHEMA
from fsglove_exporters.mcap_reader import Recording, RecordingError
from fsglove_exporters.mcap_writer import McapExporter
from fsglove_exporters.replay import ReplaySource


def _poses(frames):
    rng = np.random.default_rng(0)
    out = []
    for f in frames[::4]:
        q = rng.normal(size=4)
        out.append(RigidBodyPose("dorsum", f.frame_time_ns - 7, f.frame_time_ns + 1, rng.normal(size=3), q / np.linalg.norm(q)))
    return out


@pytest.fixture(scope="module")
def full_file(tmp_path_factory, sim_right, frames_right, sim_left, frames_left):
    path = tmp_path_factory.mktemp("mcap") / "take.mcap"
    poses = _poses(sim_right.frames)
    with McapExporter(str(path), {"profiles": [sim_right.profile, sim_left.profile], "chunk_size": 64 * 1024,
                                  "mesh_rate_hz": 20}) as ex:  # fmt: skip
        for i in range(len(sim_right.frames)):
            ex.write(sim_right.frames[i])
            ex.write(frames_right[i])
            ex.write(sim_left.frames[i])
            ex.write(frames_left[i])
            if i % 4 == 0:
                ex.write(poses[i // 4])
    return path, poses


def test_mcap_reader_decodes_everything_with_foxglove_schema_names(full_file, sim_right, frames_right):
    path, poses = full_file
    counts, times, schemas = {}, {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages():
            json.loads(message.data)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            times.setdefault(channel.topic, []).append(message.log_time)
            schemas[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            if schema.name == "foxglove.FrameTransforms":
                jsonschema.validate(json.loads(message.data), FRAME_TRANSFORMS_SCHEMA)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    n = len(frames_right)
    for hand in ("right", "left"):
        assert schemas[f"/hand/{hand}/tf"] == ("foxglove.FrameTransforms", "jsonschema", "json")
        assert schemas[f"/hand/{hand}/scene"] == ("foxglove.SceneUpdate", "jsonschema", "json")
        assert schemas[f"/hand/{hand}/pose"][0] == "fsglove.HandPose"
        assert schemas[f"/glove/{hand}/imu"][0] == "fsglove.GloveFrame"
        for kind in ("tf", "scene", "pose"):
            assert counts[f"/hand/{hand}/{kind}"] == n
        assert counts[f"/glove/{hand}/imu"] == n
    assert counts["/tracker/dorsum"] == len(poses)
    assert times["/hand/right/pose"] == [f.frame_time_ns for f in frames_right]
    assert times["/tracker/dorsum"] == [p.host_time_ns for p in poses]
    assert all(c.compression == "zstd" for c in summary.chunk_indexes) and len(summary.chunk_indexes) > 1
    assert set(metadata) == {"fsglove.recording", "fsglove.profile.right", "fsglove.profile.left"}
    stored = json.loads(metadata["fsglove.profile.right"]["profile"])
    assert stored == json.loads(json.dumps(sim_right.profile.to_dict()))


def test_frame_transforms_compose_to_the_keypoints(full_file, frames_right):
    """World → wrist → joints → tips, with Foxglove's x,y,z,w quaternions, lands on the hand's keypoints."""
    path, _ = full_file
    with open(path, "rb") as f:
        messages = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/hand/right/tf"])]
    for msg, frame in zip(messages[::17], frames_right[::17]):
        pose = {}
        for tf in msg["transforms"]:
            r, t = tf["rotation"], tf["translation"]
            R = quat_to_matrix(np.array([r["w"], r["x"], r["y"], r["z"]]))
            p = np.array([t["x"], t["y"], t["z"]])
            if tf["parent_frame_id"] == "world":
                pose[tf["child_frame_id"]] = (R, p)
            else:
                Rp, pp = pose[tf["parent_frame_id"]]
                pose[tf["child_frame_id"]] = (Rp @ R, pp + Rp @ p)
        for kp, joint in enumerate(KEYPOINT_FROM_JOINT):
            if joint >= 0:
                np.testing.assert_allclose(pose[f"right_{JOINT_NAMES[joint]}"][1], frame.keypoints[kp], atol=1e-9)
        for finger, kp in zip(FINGERS, KP_TIPS):
            # FastHand skins the tip vertices in float32 (error below 1e-7 m).
            np.testing.assert_allclose(pose[f"right_{finger}_tip"][1], frame.keypoints[kp], atol=2e-7)


def test_scene_has_bones_every_frame_and_the_mesh_at_its_rate(full_file, frames_right):
    path, _ = full_file
    recording = Recording(path, strict=True)
    scenes = [m.value for m in recording.messages({"/hand/right/scene"})]
    meshes = 0
    for i, (msg, frame) in enumerate(zip(scenes, frames_right)):
        if i % 25 == 0:
            jsonschema.validate(msg, SCENE_UPDATE_SCHEMA)
        bones = next(e for e in msg["entities"] if e["id"] == "right_bones")
        pts = np.array([[p["x"], p["y"], p["z"]] for p in bones["lines"][0]["points"]])
        assert bones["lines"][0]["type"] == 2 and len(pts) == 40
        np.testing.assert_allclose(pts[-1], frame.keypoints[20], atol=1e-5)
        mesh = [e for e in msg["entities"] if e["id"] == "right_mesh"]
        if mesh:
            meshes += 1
            tri = mesh[0]["triangles"][0]
            assert len(tri["indices"]) % 3 == 0 and max(tri["indices"]) < len(tri["points"])
    assert meshes == 20  # 1 s at 20 Hz


def test_glove_frames_and_tracker_round_trip_exactly(full_file, sim_right, sim_left):
    path, poses = full_file
    recording = Recording(path, strict=True)
    assert_glove_frames_equal(list(recording.glove_frames("right")), sim_right.frames)
    assert_glove_frames_equal(list(recording.glove_frames("left")), sim_left.frames)
    back = list(recording.tracker_poses())
    assert len(back) == len(poses)
    for a, b in zip(back, poses):
        assert (a.body, a.tracker_time_ns, a.host_time_ns, a.valid) == (b.body, b.tracker_time_ns, b.host_time_ns, b.valid)
        assert np.array_equal(a.world_p_body, b.world_p_body) and np.array_equal(a.world_q_body, b.world_q_body)
    profile = recording.profiles()[sim_right.profile.hand]
    np.testing.assert_allclose(profile.link_R_imu, sim_right.profile.link_R_imu, atol=1e-12)
    np.testing.assert_allclose(profile.betas, sim_right.profile.betas, atol=0)


def test_truncated_file_reads_up_to_the_last_complete_chunk(full_file, tmp_path):
    path, _ = full_file
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    cut_chunk = chunks[len(chunks) // 2]
    cut = cut_chunk.chunk_start_offset + cut_chunk.chunk_length // 2
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(path.read_bytes()[:cut])
    # The mcap library's own linear reader: every message it gets before the cut chunk.
    expected = []
    with open(truncated, "rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                expected.append((channel.topic, message.sequence, message.log_time))
        except Exception:
            pass
    assert 0 < len(expected) and max(t for *_, t in expected) <= chunks[len(chunks) // 2 - 1].message_end_time
    with pytest.raises(RecordingError, match=r"cut.mcap: truncated.*without an MCAP footer"):
        Recording(truncated, strict=True)
    recording = Recording(truncated)
    assert recording.truncated and recording.glove_frame_count() is None
    got = [(m.topic, m.sequence, m.log_time_ns) for m in recording.messages()]
    assert got == expected
    assert set(recording.profiles()) == {HandSide.RIGHT, HandSide.LEFT}


def test_corrupt_and_foreign_files_get_clear_errors(full_file, tmp_path):
    path, _ = full_file
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length - 40] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"bad.mcap: corrupt record at byte %d" % chunk.chunk_start_offset):
        list(Recording(bad, strict=True).messages())
    # Without strict the damaged chunk is skipped, named, and everything else is read.
    damaged = Recording(bad)
    got = sum(1 for _ in damaged.messages())
    whole = sum(1 for _ in Recording(path).messages())
    assert 0 < got < whole
    assert [d.offset for d in damaged.damage] == [chunk.chunk_start_offset] and "corrupt" in damaged.damage[0].reason.lower()
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(RecordingError, match=r"notes.mcap: not an MCAP file"):
        Recording(text)
    with pytest.raises(RecordingError, match="no such recording"):
        Recording(tmp_path / "missing.mcap")


def test_replay_source_reproduces_the_frames_exactly(full_file, sim_left):
    path, _ = full_file
    with ReplaySource.from_spec(f"{path},hand=left,speed=max") as source:
        assert_glove_frames_equal(list(source.frames()), sim_left.frames)
        assert [h.frames for h in source.health()] == [len(sim_left.frames)] * 16


def test_replay_keeps_recorded_timing(tmp_path, sim_right):
    import time

    path = tmp_path / "short.mcap"
    with McapExporter(str(path)) as ex:
        for f in sim_right.frames[:40]:
            ex.write(f)
    source = ReplaySource.from_spec(f"{path},speed=2")
    t0 = time.monotonic()
    n = sum(1 for _ in source.frames())
    elapsed = time.monotonic() - t0
    assert n == 40
    assert 0.39 * 0.5 * 0.95 <= elapsed < 0.39 * 0.5 + 0.5  # 39 periods of 10 ms at twice real time


def test_replay_spec_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown option 'sped'"):
        ReplaySource.from_spec("x.mcap,sped=2")
    with pytest.raises(ValueError, match="speed='slow' is not a number"):
        ReplaySource.from_spec("x.mcap,speed=slow")
    with pytest.raises(RecordingError, match="no such recording"):
        ReplaySource.from_spec(str(tmp_path / "x.mcap"))


def test_replay_is_discovered_as_a_source(full_file):
    from fsglove_sdk.sources import open_source

    path, _ = full_file
    source = open_source(f"replay:{path},speed=max")
    try:
        assert type(source).__name__ == "ReplaySource" and source.hand.value == "right"
    finally:
        source.close()


def test_write_refuses_other_types(tmp_path):
    with McapExporter(str(tmp_path / "x.mcap")) as ex:
        with pytest.raises(TypeError, match="expected HandFrame, GloveFrame or RigidBodyPose, got str"):
            ex.write("frame")


JOINTS_SCHEMA = {"title": "test.Joints", "type": "object",
                 "properties": {"name": {"type": "array", "items": {"type": "string"}}, "position": {"type": "array", "items": {"type": "number"}}}}  # fmt: skip


def test_custom_channels_read_back_beside_the_glove_frames(tmp_path, sim_right):
    path = tmp_path / "custom.mcap"
    frames = sim_right.frames[:30]
    with McapExporter(str(path), {"profiles": sim_right.profile}) as ex:
        ex.add_channel("/robot/test/commanded", JOINTS_SCHEMA)
        ex.add_channel("/robot/test/measured", JOINTS_SCHEMA)  # a second channel on the same schema
        ex.add_channel("/robot/test/commanded", JOINTS_SCHEMA)  # declaring again is harmless
        for k, f in enumerate(frames):
            ex.write(f)
            ex.write_message("/robot/test/commanded", f.frame_time_ns + 1000, {"name": ["a", "b"], "position": [0.1 * k, -0.2]})
            if k % 3 == 0:
                ex.write_message("/robot/test/measured", f.frame_time_ns + 2000, {"name": ["a", "b"], "position": [0.1 * k - 0.01, -0.19]})
        assert ex.counts["/robot/test/commanded"] == 30 and ex.counts["/robot/test/measured"] == 10
    got: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        schemas = {s.name: json.loads(s.data) for s in reader.get_summary().schemas.values()}
        for schema, channel, message in reader.iter_messages():
            got.setdefault(channel.topic, []).append((schema.name, message.log_time, json.loads(message.data)))
    assert schemas["test.Joints"] == JOINTS_SCHEMA
    cmd, meas = got["/robot/test/commanded"], got["/robot/test/measured"]
    assert [t for _, t, _ in cmd] == [f.frame_time_ns + 1000 for f in frames]
    assert [m["position"][0] for _, _, m in cmd] == pytest.approx([0.1 * k for k in range(30)])
    assert len(meas) == 10 and all(s == "test.Joints" for s, _, _ in cmd + meas)
    for _, _, m in cmd + meas:
        jsonschema.validate(m, JOINTS_SCHEMA)
    assert len(got["/glove/right/imu"]) == 30
    # The lossless reader still reads the glove frames and hands the custom messages over as plain JSON.
    rec = Recording(str(path))
    assert [m.value["position"][1] for m in rec.messages({"/robot/test/measured"})] == [-0.19] * 10


def test_custom_channel_errors_name_the_topic(tmp_path):
    ex = McapExporter(str(tmp_path / "bad.mcap"))
    with pytest.raises(ValueError, match="no such channel"):
        ex.write_message("/robot/x", 0, {"a": 1})
    with pytest.raises(ValueError, match="non-empty 'title'"):
        ex.add_channel("/robot/x", {"type": "object"})
    with pytest.raises(ValueError, match="starting with '/'"):
        ex.add_channel("robot/x", JOINTS_SCHEMA)
    with pytest.raises(ValueError, match="exporter's own"):
        ex.add_channel("/glove/right/imu", JOINTS_SCHEMA)
    ex.add_channel("/robot/x", JOINTS_SCHEMA)
    with pytest.raises(ValueError, match="different body"):
        ex.add_channel("/robot/y", {**JOINTS_SCHEMA, "required": ["name"]})
    with pytest.raises(ValueError, match="already has schema 'test.Joints'"):
        ex.add_channel("/robot/x", {"title": "test.Other", "type": "object"})
    with pytest.raises(ValueError, match=r"/robot/x message at 5 ns holds NaN"):
        ex.write_message("/robot/x", 5, {"position": [float("nan")]})
    with pytest.raises(ValueError, match=r"/robot/x message at 6 ns is not JSON"):
        ex.write_message("/robot/x", 6, {"position": object()})
    ex.close()
    with pytest.raises(ValueError, match="closed"):
        ex.write_message("/robot/x", 7, {"a": 1})
