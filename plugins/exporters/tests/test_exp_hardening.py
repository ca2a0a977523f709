"""Writers never destroy their inputs; damaged or unfinished recordings still export; ``fsglove recover``."""

import os

import pytest
from mcap.reader import make_reader

from fsglove_sdk.calibration.profile import save_profile
from fsglove_sdk.cli.main import main

from fsglove_exporters.mcap_reader import Recording, RecordingError
from fsglove_exporters.mcap_writer import McapExporter


@pytest.fixture(scope="module")
def take(tmp_path_factory, sim_right):
    path = tmp_path_factory.mktemp("hard") / "take.mcap"
    with McapExporter(str(path), {"profiles": [sim_right.profile], "chunk_size": 32 * 1024}) as ex:
        for f in sim_right.frames:
            ex.write(f)
    return path


@pytest.fixture
def copy(take, tmp_path):
    out = tmp_path / "take.mcap"
    out.write_bytes(take.read_bytes())
    return out


def _leftovers(directory):
    return [p.name for p in directory.iterdir() if ".partial-" in p.name]


@pytest.mark.parametrize("fmt", ["mcap", "openvr"])
def test_export_refuses_to_write_onto_its_input(copy, fmt, capsys):
    before = copy.read_bytes()
    link = copy.with_name("link.mcap")
    os.link(copy, link)
    for out, extra in ((copy, []), (copy, ["--force"]), (link, ["--force"])):
        assert main(["export", str(copy), "--to", fmt, "-o", str(out), *extra]) == 2
        assert "is also an input" in capsys.readouterr().err
    assert copy.read_bytes() == before and not _leftovers(copy.parent)


def test_export_refuses_an_existing_output_without_force(copy, sim_right, capsys):
    out = copy.with_name("out.jsonl")
    out.write_text("keep me")
    assert main(["export", str(copy), "--to", "openvr", "-o", str(out)]) == 2
    assert "out.jsonl exists; pass --force" in capsys.readouterr().err
    assert out.read_text() == "keep me"
    assert main(["export", str(copy), "--to", "openvr", "-o", str(out), "--force"]) == 0
    assert len(out.read_text().splitlines()) == 1 + len(sim_right.frames)
    assert not _leftovers(copy.parent)


def test_export_onto_a_given_profile_is_refused(copy, sim_right, capsys):
    profile = save_profile(sim_right.profile, copy.with_name("p.json"))
    before = profile.read_text()
    assert main(["export", str(copy), "--to", "openvr", "--profile", str(profile), "-o", str(profile), "--force"]) == 2
    assert "is also an input" in capsys.readouterr().err and profile.read_text() == before


def test_export_skips_a_damaged_chunk_unless_strict(copy, sim_right, capsys):
    with open(copy, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    late = chunks[-2]
    data = bytearray(copy.read_bytes())
    data[late.chunk_start_offset + late.chunk_length - 30] ^= 0x55
    copy.write_bytes(bytes(data))
    out = copy.with_name("out.jsonl")
    assert main(["export", str(copy), "--to", "openvr", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"skipped a damaged record at byte {late.chunk_start_offset}" in err
    exported = len(out.read_text().splitlines()) - 1
    assert 0 < exported < len(sim_right.frames)
    assert main(["export", str(copy), "--to", "openvr", "-o", str(copy.with_name("strict.jsonl")), "--strict"]) == 2
    assert f"corrupt record at byte {late.chunk_start_offset}" in capsys.readouterr().err
    assert not copy.with_name("strict.jsonl").exists() and not _leftovers(copy.parent)


def test_replay_plays_around_a_bad_late_chunk(copy, sim_right):
    from fsglove_sdk.sources import open_source

    with open(copy, "rb") as f:
        late = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[-2]
    data = bytearray(copy.read_bytes())
    data[late.chunk_start_offset + 100] ^= 0xFF
    copy.write_bytes(bytes(data))
    with open_source(f"replay:{copy},speed=max") as source:
        frames = list(source.frames())
    assert 0 < len(frames) < len(sim_right.frames)
    assert frames[-1].seq == sim_right.frames[-1].seq  # the chunks after the bad one are played too


def test_export_of_a_file_cut_by_one_byte(copy, sim_right, capsys):
    copy.write_bytes(copy.read_bytes()[:-1])
    out = copy.with_name("cut.jsonl")
    assert main(["export", str(copy), "--to", "openvr", "-o", str(out)]) == 0
    assert "ends early" in capsys.readouterr().err
    # The cut lands in the footer's magic: every chunk is intact.
    assert len(out.read_text().splitlines()) == 1 + len(sim_right.frames)


def test_recover_makes_a_killed_file_readable_by_the_seeking_reader(copy, capsys):
    with open(copy, "rb") as f:
        summary = make_reader(f).get_summary()
        data_end = max(c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)
    killed = copy.with_name("killed.mcap")
    killed.write_bytes(copy.read_bytes()[:data_end])  # what a recorder killed after its last chunk leaves
    with open(killed, "rb") as f, pytest.raises(Exception):
        list(make_reader(f).iter_messages())
    streamed = [(m.topic, m.sequence, m.log_time_ns) for m in Recording(killed).messages()]
    assert main(["recover", str(killed)]) == 0
    assert "(unfinished)" in capsys.readouterr().out
    with open(killed, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        seeked = [(c.topic, m.sequence, m.log_time) for _, c, m in reader.iter_messages(log_time_order=False)]
        assert {m.name for m in reader.iter_metadata()} >= {"fsglove.recording", "fsglove.profile.right"}
    assert seeked == streamed and len(seeked) > 0
    assert Recording(killed, strict=True).glove_frame_count() == len(streamed)
    assert not _leftovers(copy.parent)


def test_recover_to_another_file_respects_force(copy, capsys):
    out = copy.with_name("fixed.mcap")
    out.write_bytes(b"old")
    assert main(["recover", str(copy), "-o", str(out)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err and out.read_bytes() == b"old"
    assert main(["recover", str(copy), "-o", str(out), "--force"]) == 0
    assert Recording(out, strict=True).glove_frame_count() == Recording(copy).glove_frame_count()
    assert main(["recover", str(copy), "-o", str(copy), "--force"]) == 2
    not_mcap = copy.with_name("notes.mcap")
    not_mcap.write_text("hello")
    assert main(["recover", str(not_mcap)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err and not_mcap.read_text() == "hello"


def test_strict_reader_still_refuses_damage(copy):
    data = bytearray(copy.read_bytes())
    with open(copy, "rb") as f:
        first = min(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    data[first + 60] ^= 0x01
    copy.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="corrupt record"):
        list(Recording(copy, strict=True).messages())


def test_record_refuses_an_existing_file_and_replaces_it_with_force(tmp_path, capsys):
    out = tmp_path / "rec.mcap"
    out.write_bytes(b"an earlier take")
    assert main(["record", "--source", "sim:right,duration=0.3", "--duration", "5", str(out)]) == 2
    assert "rec.mcap exists; pass --force" in capsys.readouterr().err and out.read_bytes() == b"an earlier take"
    assert main(["record", "--source", "sim:right,duration=0.3", "--duration", "5", "--force", str(out)]) == 0
    assert sum(1 for _ in Recording(out, strict=True).glove_frames()) > 10
    assert not _leftovers(tmp_path)


def test_record_never_overwrites_its_inputs(copy, sim_right, capsys):
    before = copy.read_bytes()
    assert main(["record", "--source", f"replay:{copy},speed=max", "--force", str(copy)]) == 2
    assert "is also an input" in capsys.readouterr().err and copy.read_bytes() == before
    profile = save_profile(sim_right.profile, copy.with_name("p.json"))
    assert main(["record", "--source", "sim:right,duration=0.3", "--profile", str(profile), "--force", str(profile)]) == 2
    assert "is also an input" in capsys.readouterr().err and profile.read_text().startswith("{")


def test_record_that_gets_nothing_fails_and_keeps_the_old_file(tmp_path, capsys):
    out = tmp_path / "rec.mcap"
    out.write_bytes(b"an earlier take")
    assert main(["record", "--source", "grpc://127.0.0.1:1", "--duration", "1", "--force", str(out)]) == 1
    assert "nothing was recorded" in capsys.readouterr().err
    assert out.read_bytes() == b"an earlier take" and not _leftovers(tmp_path)
    fresh = tmp_path / "fresh.mcap"
    assert main(["record", "--source", "grpc://127.0.0.1:1", "--duration", "1", str(fresh)]) == 1
    assert not fresh.exists()


def test_a_message_with_an_impossible_number_is_skipped_not_a_crash(tmp_path, sim_right):
    import json

    from mcap.writer import Writer

    from fsglove_exporters.codec import GLOVE_FRAME_SCHEMA, GLOVE_FRAME_SCHEMA_NAME, dumps, encode_glove_frame

    path = tmp_path / "odd.mcap"
    with open(path, "wb") as fh:
        writer = Writer(fh)
        writer.start()
        schema = writer.register_schema(GLOVE_FRAME_SCHEMA_NAME, "jsonschema", json.dumps(GLOVE_FRAME_SCHEMA).encode())
        channel = writer.register_channel("/glove/right/imu", "json", schema)
        for i, frame in enumerate(sim_right.frames[:3]):
            data = dumps(encode_glove_frame(frame))
            if i == 1:  # a 400-digit integer where a quaternion component goes, and JSON nested 100k deep
                obj = json.loads(data)
                obj["samples"][0]["quat"][0] = 10**400
                data = json.dumps(obj).encode()
            writer.add_message(channel, log_time=i, data=data, publish_time=i, sequence=i)
        writer.add_message(channel, log_time=3, data=b"[" * 100_000 + b"]" * 100_000, publish_time=3, sequence=3)
        writer.finish()
    recording = Recording(path)
    assert [f.seq for f in recording.glove_frames()] == [sim_right.frames[0].seq, sim_right.frames[2].seq]
    reasons = recording.skipped_messages
    assert len(reasons) == 2 and "too large for a float" in reasons[0] and "nested too deeply" in reasons[1]
    with pytest.raises(RecordingError, match="too large for a float"):
        list(Recording(path, strict=True).messages())


def test_one_hands_frames_leave_the_other_hands_messages_undecoded(tmp_path, sim_right, sim_left):
    import json

    from mcap.writer import Writer

    from fsglove_exporters.codec import GLOVE_FRAME_SCHEMA, GLOVE_FRAME_SCHEMA_NAME, dumps, encode_glove_frame
    from fsglove_exporters.mcap_writer import PROFILE_METADATA_PREFIX

    path = tmp_path / "two.mcap"
    with open(path, "wb") as fh:
        writer = Writer(fh, chunk_size=4096)
        writer.start()
        writer.add_metadata(PROFILE_METADATA_PREFIX + "right", {"profile": json.dumps(sim_right.profile.to_dict())})
        schema = writer.register_schema(GLOVE_FRAME_SCHEMA_NAME, "jsonschema", json.dumps(GLOVE_FRAME_SCHEMA).encode())
        right = writer.register_channel("/glove/right/imu", "json", schema)
        left = writer.register_channel("/glove/left/imu", "json", schema)
        for i, (fr, fl) in enumerate(zip(sim_right.frames[:20], sim_left.frames[:20])):
            writer.add_message(right, log_time=i, data=dumps(encode_glove_frame(fr)), publish_time=i, sequence=i)
            writer.add_message(left, log_time=i, data=b"{not json", publish_time=i, sequence=i)  # every left message is bad
        writer.add_metadata(PROFILE_METADATA_PREFIX + "left", {"profile": json.dumps(sim_left.profile.to_dict())})
        writer.finish()
    recording = Recording(path)
    assert set(recording.profiles()) == {sim_right.profile.hand, sim_left.profile.hand}  # metadata after the chunks too
    assert [f.seq for f in recording.glove_frames("right")] == [f.seq for f in sim_right.frames[:20]]
    assert recording.skipped_messages == []  # the left hand's messages were never decoded
    assert list(recording.glove_frames("left")) == [] and len(recording.skipped_messages) == 20
    assert len(list(Recording(path).glove_frames())) == 20  # all hands: the bad ones are skipped and counted
