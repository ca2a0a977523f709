"""The glove server stays off the network by default, owns its port, names TLS problems; clients notice a glove change."""

import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from transport_fixtures import TickingSource

from fsglove_sdk.calibration.profile import CalibrationProfile
from fsglove_sdk.cli.main import main
from fsglove_sdk.datamodel import HandSide
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand_stream import HandTracker, WrongHandError
from fsglove_sdk.transport.client_source import GrpcGloveSource, TransportError
from fsglove_sdk.transport.server import GloveServer, check_tls_pair, parse_bind


def _wait(predicate, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def test_a_second_server_on_the_port_fails_clearly():
    first = GloveServer(TickingSource(), "127.0.0.1:0").start()
    try:
        with pytest.raises(OSError, match=rf"127.0.0.1:{first.port}: the port is in use"):
            GloveServer(TickingSource(), f"127.0.0.1:{first.port}").start()
        with GrpcGloveSource(f"127.0.0.1:{first.port}") as src:
            assert next(iter(src.frames())).glove_id == "test-glove"
    finally:
        first.stop(0)


@pytest.mark.parametrize("bind, message", [("127.0.0.1:99999", "port 99999 is outside 0..65535"),
                                           ("127.0.0.1:http", "port 'http' is not a number"),
                                           ("50051", "expected host:port")])  # fmt: skip
def test_bind_addresses_are_validated(bind, message, capsys):
    with pytest.raises(ValueError, match=message):
        parse_bind(bind)
    assert main(["serve", "--source", "sim", "--bind", bind]) == 2
    assert message in capsys.readouterr().err


def test_public_bind_needs_a_token_or_insecure_public(capsys):
    assert main(["serve", "--source", "sim", "--bind", "0.0.0.0:0"]) == 2
    assert "without a token" in capsys.readouterr().err
    cmd = [sys.executable, "-m", "fsglove_sdk.cli.main", "serve", "--source", "sim", "--bind", "0.0.0.0:0", "--insecure-public"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("serving ") and "(insecure)" in line
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0 and "warning: serving on 0.0.0.0:0 with no token" in err


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    if shutil.which("openssl") is None:
        pytest.skip("needs the openssl command to make certificates")
    folder = tmp_path_factory.mktemp("tls")
    for name in ("a", "b"):
        subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=localhost",
                        "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1", "-keyout", str(folder / f"{name}.key"),
                        "-out", str(folder / f"{name}.pem")], check=True, capture_output=True)  # fmt: skip
    return folder


def test_tls_configuration_errors_are_named(certs, capsys):
    cert, key, other_key = (certs / "a.pem").read_bytes(), (certs / "a.key").read_bytes(), (certs / "b.key").read_bytes()
    check_tls_pair(cert, key)
    with pytest.raises(ValueError, match="TLS key does not match the certificate"):
        GloveServer(TickingSource(), "127.0.0.1:0", tls_cert=cert, tls_key=other_key).start()
    with pytest.raises(ValueError, match="not a PEM certificate"):
        check_tls_pair(key, key)
    with pytest.raises(ValueError, match="not a PEM private key"):
        check_tls_pair(cert, cert)
    argv = ["serve", "--source", "sim", "--tls-cert", str(certs / "a.pem"), "--tls-key", str(certs / "b.key")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "TLS key does not match the certificate" in err and "Failed to bind" not in err


def test_client_names_a_tls_plaintext_mismatch(certs):
    cert, key = (certs / "a.pem").read_bytes(), (certs / "a.key").read_bytes()
    tls_server = GloveServer(TickingSource(), "127.0.0.1:0", tls_cert=cert, tls_key=key).start()
    try:
        plain = GrpcGloveSource(f"127.0.0.1:{tls_server.port}", reconnect_max_s=0.1)
        try:
            assert _wait(lambda: "if the server uses TLS" in plain.counters.last_error)
        finally:
            plain.close()
    finally:
        tls_server.stop(0)
    plain_server = GloveServer(TickingSource(), "127.0.0.1:0").start()
    try:
        tls = GrpcGloveSource(f"localhost:{plain_server.port}", tls=True, root_certs=cert, reconnect_max_s=0.1)
        try:
            assert _wait(lambda: "the server does not speak TLS" in tls.counters.last_error)
        finally:
            tls.close()
    finally:
        plain_server.stop(0)


def test_a_different_glove_behind_the_address_is_an_error():
    right = GloveServer(TickingSource(glove_id="glove-r", hand=HandSide.RIGHT), "127.0.0.1:0").start()
    port = right.port
    src = GrpcGloveSource(f"127.0.0.1:{port}", reconnect_min_s=0.05, reconnect_max_s=0.1)
    left = None
    try:
        it = iter(src.frames())
        assert next(it).hand is HandSide.RIGHT
        right.stop(0)
        left = GloveServer(TickingSource(glove_id="glove-l", hand=HandSide.LEFT), f"127.0.0.1:{port}").start()
        with pytest.raises(TransportError, match="a different glove answers at this address .*glove-r.*glove-l"):
            for frame in it:
                assert frame.hand is HandSide.RIGHT  # not one frame of the other glove gets through
    finally:
        src.close()
        if left is not None:
            left.stop(0)


def test_hand_tracker_refuses_frames_of_the_other_hand():
    from transport_fixtures import make_frame

    profile = CalibrationProfile(hand=HandSide.LEFT, model_R_imuworld=np.tile(np.eye(3), (16, 1, 1)),
                                 link_R_imu=np.tile(np.eye(3), (16, 1, 1)), betas=np.zeros(10))  # fmt: skip
    tracker = HandTracker(profile, load_hand_model("left"))
    assert tracker.process(make_frame(0, 0, hand=HandSide.LEFT)).hand is HandSide.LEFT
    with pytest.raises(WrongHandError, match="streams the right hand but the calibration profile is for the left"):
        tracker.process(make_frame(1, 10, hand=HandSide.RIGHT))


def test_serve_refuses_serial_ports_that_cannot_open(tmp_path, capsys):
    config = tmp_path / "glove.toml"
    config.write_text('[glove]\nid = "g"\nhand = "right"\nrate_hz = 100\nbaud = 115200\n\n'
                      '[[ports]]\nurl = "/dev/no-such-port-0"\nimu = 0\n')  # fmt: skip
    assert main(["serve", "--config", str(config), "--bind", "127.0.0.1:0"]) == 1
    err = capsys.readouterr().err
    assert "1 of 1 serial ports" in err and "/dev/no-such-port-0" in err
