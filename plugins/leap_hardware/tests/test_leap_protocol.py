"""The project's Protocol 2.0 codec against the dynamixel-sdk implementation, and the control table against the SDK's."""

from pathlib import Path

import dynamixel_sdk as dxl
import dynamixel_sdk.protocol2_packet_handler as sdk2
from hypothesis import given, settings
from hypothesis import strategies as st

from fsglove_leap import control_table as ct
from fsglove_leap import protocol as p


def test_instruction_codes_match_sdk():
    assert (p.INST_PING, p.INST_READ, p.INST_WRITE, p.INST_SYNC_READ, p.INST_SYNC_WRITE, p.INST_STATUS) == (
        dxl.INST_PING, dxl.INST_READ, dxl.INST_WRITE, dxl.INST_SYNC_READ, dxl.INST_SYNC_WRITE, dxl.INST_STATUS)  # fmt: skip
    assert (p.INST_SYNC_READ, p.INST_SYNC_WRITE, p.INST_STATUS) == (0x82, 0x83, 0x55)
    assert p.BROADCAST_ID == dxl.BROADCAST_ID and p.ERR_ALERT == sdk2.ERRBIT_ALERT
    assert (p.ERR_CRC, p.ERR_ACCESS) == (sdk2.ERRNUM_CRC, sdk2.ERRNUM_ACCESS)


def test_crc_known_vector():
    # Protocol 2.0 ping of ID 1: FF FF FD 00 01 03 00 01 → CRC 0x4E19, sent as 19 4E.
    assert p.encode(1, p.INST_PING) == bytes.fromhex("FFFFFD000103000119 4E".replace(" ", ""))


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=300))
def test_crc_equals_sdk(data):
    assert p.crc16(data) == dxl.PacketHandler(2.0).updateCRC(0, list(data), len(data))


_HEADERISH = st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x55, 0x12]), min_size=1, max_size=40)


@settings(max_examples=300, deadline=None)
@given(_HEADERISH, st.integers(0, 252))
def test_stuffing_equals_sdk_and_round_trips(params, dxl_id):
    packet = p.encode(dxl_id, p.INST_WRITE, bytes(params))
    # The SDK stuffs a packet in place: header, id, length (unstuffed) then the body and a CRC slot.
    raw = [0xFF, 0xFF, 0xFD, 0x00, dxl_id, *(len(params) + 3).to_bytes(2, "little"), p.INST_WRITE, *params, 0, 0]
    handler = dxl.PacketHandler(2.0)
    sdk = handler.addStuffing(raw)
    total = int.from_bytes(bytes(sdk[5:7]), "little") + 7
    crc = handler.updateCRC(0, sdk, total - 2)
    assert packet == bytes(sdk[: total - 2]) + crc.to_bytes(2, "little")
    (decoded,) = p.PacketParser().feed(packet)
    assert decoded == p.Packet(dxl_id, p.INST_WRITE, bytes(params))


def test_parser_skips_noise_counts_bad_crc_and_reassembles_split_packets():
    good = p.encode_status(3, 0, b"\x01\x02")
    bad = bytearray(p.encode_status(4, 0, b"\x09"))
    bad[-1] ^= 0xFF
    stream = b"\x00\x13\xff" + bytes(bad) + good + good
    parser = p.PacketParser()
    out = [pk for i in range(len(stream)) for pk in parser.feed(stream[i : i + 1])]
    assert out == [p.Packet(3, p.INST_STATUS, b"\x00\x01\x02")] * 2
    assert parser.crc_errors == 1 and parser.skipped_bytes >= 3


def test_parser_rejects_impossible_length():
    parser = p.PacketParser()
    assert parser.feed(p.HEADER + b"\x01\xff\xff" + p.encode(2, p.INST_PING)) == [p.Packet(2, p.INST_PING, b"")]
    assert parser.length_errors == 1


def test_control_table_matches_sdk_xc330_file():
    table = Path(dxl.__file__).parent.parent / "dynamixel_easy_sdk" / "control_table" / "xc330_m288.model"
    rows = {}
    for line in table.read_text().split("[control table]")[1].splitlines()[2:]:
        parts = line.split("\t")
        if len(parts) == 3:
            rows.setdefault(parts[2], (int(parts[0]), int(parts[1])))
    for reg in ct.REGISTERS:
        assert rows[reg.name] == (reg.address, reg.size), reg.name
    models = (table.parent / "dynamixel.model").read_text()
    assert f"{ct.XC330_M288_MODEL}\txc330_m288.model" in models


def test_units_round_trip():
    import math

    import numpy as np

    assert ct.rad_to_ticks(np.array([math.pi]))[0] == 2048
    assert ct.to_signed(ct.to_unsigned(-5, 2), 2) == -5 and ct.to_unsigned(-1, 4) == 0xFFFFFFFF
