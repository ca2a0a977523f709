"""AT setup sequence and port scan, against a fake HI229 on the far side of a pty."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from fsglove_sdk.driver.at_commands import scan_port, send_setup, setup_sequence
from fsglove_sdk.protocol.hi229 import encode_imusol

sys.path.insert(0, str(Path(__file__).parent))
from ptys import PtyPair  # noqa: E402

EXPECTED_9AXIS_100HZ = [
    b"AT+EOUT=0\r\n",
    b"AT+MODE=1\r\n",
    b"AT+SETPTL=91\r\n",
    b"AT+ODR=100\r\n",
    b"AT+BAUD=115200\r\n",
    b"AT+EOUT=1\r\n",
    b"AT+RST\r\n",
]


def test_setup_sequence_bytes_are_exact():
    assert setup_sequence(100, 115200, "9axis") == EXPECTED_9AXIS_100HZ
    six = setup_sequence(400, 921600, "6axis")
    assert six[1] == b"AT+MODE=0\r\n" and six[3] == b"AT+ODR=400\r\n" and six[4] == b"AT+BAUD=921600\r\n"


@pytest.mark.parametrize(
    "args, word",
    [((123, 115200, "9axis"), "rate"), ((100, 12345, "9axis"), "baud"), ((100, 115200, "3axis"), "mode"), ((200, 115200, "9axis"), "230400")],
)
def test_setup_sequence_rejects_bad_settings(args, word):
    with pytest.raises(ValueError, match=word):
        setup_sequence(*args)


class FakeDevice(threading.Thread):
    """Records every byte the host sends and answers each CR LF line with OK."""

    def __init__(self, pty: PtyPair) -> None:
        super().__init__(daemon=True)
        self.pty = pty
        self.received = bytearray()
        self.running = True

    def run(self) -> None:
        pending = b""
        while self.running:
            data = self.pty.read(0.02)
            if not data:
                continue
            self.received += data
            pending += data
            while b"\r\n" in pending:
                line, pending = pending.split(b"\r\n", 1)
                if line != b"AT+RST":
                    self.pty.write(b"OK\r\n")


def test_send_setup_writes_the_exact_bytes_and_reads_the_replies():
    with PtyPair() as pty:
        device = FakeDevice(pty)
        device.start()
        result = send_setup(pty.path, 115200, rate_hz=100, baud=115200, mode="9axis", pause_s=0.05, reply_timeout_s=10.0)
        device.running = False
        device.join()
    assert bytes(device.received) == b"".join(EXPECTED_9AXIS_100HZ)
    assert result.sent == EXPECTED_9AXIS_100HZ
    assert [r for r in result.replies[:-1]] == [["OK"]] * 6 and result.all_ok


def test_scan_reports_rate_ids_and_tags_of_a_streaming_imu():
    with PtyPair() as pty:
        stop = threading.Event()
        written = [0]

        def stream() -> None:
            while not stop.is_set():
                pty.write(encode_imusol(7, 5000 + 20 * written[0], (1, 0, 0, 0)))
                written[0] += 1
                time.sleep(0.02)

        writer = threading.Thread(target=stream, daemon=True)
        writer.start()
        result = scan_port(pty.path, bauds=(115200,), listen_s=0.5)
        stop.set()
        writer.join()
    assert result.answer == "hi229" and result.baud == 115200
    assert result.ids == [7] and result.tags == [0x91]
    # What the scan counts is what it read in its window: a starved writer thread writes fewer
    # frames than 25, never the scan more than were written.
    assert 2 <= result.frames <= written[0]
    assert result.bytes_read >= result.frames * len(encode_imusol(7, 0, (1, 0, 0, 0)))
    assert result.rate_hz == pytest.approx(50.0, rel=1e-6)  # from device timestamps 20 ms apart


def test_scan_reports_text_and_silence_and_errors():
    with PtyPair() as pty:
        writer = threading.Timer(0.1, lambda: pty.write(b"HI229 V2.1\r\nOK\r\n"))
        writer.start()
        text = scan_port(pty.path, bauds=(9600,), listen_s=0.3)
        writer.join()
        silent = scan_port(pty.path, bauds=(115200, 921600), listen_s=0.1)
    assert text.answer == "text" and text.text == ["HI229 V2.1", "OK"] and text.baud == 9600
    assert silent.answer == "silent" and silent.baud is None and silent.tried == [115200, 921600]
    gone = scan_port("/dev/does-not-exist-fsglove", bauds=(115200,), listen_s=0.05)
    assert gone.answer == "error" and "does-not-exist" in gone.error


def test_scan_noise_is_not_frames():
    with PtyPair() as pty:
        noise = np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes()
        writer = threading.Timer(0.05, lambda: pty.write(noise))
        writer.start()
        result = scan_port(pty.path, bauds=(115200,), listen_s=0.3)
        writer.join()
    assert result.answer == "noise" and result.frames == 0 and result.bytes_read == 3000 and result.baud is None


def test_cli_setup_and_scan_over_a_pty(tmp_path, capsys):
    from fsglove_sdk.cli.main import main
    from fsglove_sdk.driver.config import GloveConfig, PortConfig, dump_config

    with PtyPair() as pty:
        config = tmp_path / "glove.toml"
        config.write_text(
            dump_config(GloveConfig("g", "right", 100, 115200, "9axis", ports=(PortConfig(pty.path, 4),)))
        )
        device = FakeDevice(pty)
        device.start()
        # The device is a thread of this process: on a busy machine its OK can come late.
        code = main(["imu", "setup", "--config", str(config), "--imu", "4", "--mode", "6axis", "--pause", "0.03",
                     "--reply-timeout", "10"])  # fmt: skip
        device.running = False
        device.join()
        assert code == 0
        assert bytes(device.received) == b"".join(setup_sequence(100, 115200, "6axis"))
        assert "ok" in capsys.readouterr().out

        stop = threading.Event()

        def stream() -> None:
            n = 0
            while not stop.is_set():
                pty.write(encode_imusol(4, 10 * n, (1, 0, 0, 0)))
                n += 1
                time.sleep(0.01)

        writer = threading.Thread(target=stream, daemon=True)
        writer.start()
        code = main(["imu", "scan", "--config", str(config), "--bauds", "115200", "--listen", "0.3"])
        stop.set()
        writer.join()
    out = capsys.readouterr().out
    assert code == 0 and "hi229" in out and "100.0" in out


def test_cli_setup_errors_are_one_line(capsys):
    from fsglove_sdk.cli.main import main

    assert main(["imu", "setup", "--port", "loop://", "--rate", "100"]) == 2
    assert "--baud, --mode" in capsys.readouterr().err
    assert main(["imu", "setup", "--port", "loop://", "--rate", "200", "--baud", "115200", "--mode", "9axis"]) == 2
    assert "230400" in capsys.readouterr().err
