"""``fsglove monitor`` on a real source: the simulated glove on ptys through the serial driver."""

import re

from fsglove_sdk.cli.main import main


def test_monitor_shows_a_row_per_imu_with_rates(capsys):
    rc = main(["monitor", "--source", "sim:right,seed=4,duration=1.5", "--duration", "5", "--refresh", "0.2"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "IMU health" in out
    rows = [line for line in out.splitlines() if re.match(r"^[│|]\s+\d+\s+[│|]", line)]
    imus = {int(re.match(r"^[│|]\s+(\d+)", r).group(1)) for r in rows}
    assert imus == set(range(16))
    frames = int(re.findall(r"— (\d+) frames", out)[-1])
    # 1.5 s at 100 Hz; nothing after the glove stops (silence is a gap, not frames).
    assert 100 <= frames <= 150


def test_monitor_names_a_bad_source(capsys):
    rc = main(["monitor", "--source", "nosuchsource"])
    assert rc == 2
    assert "no plugin 'nosuchsource'" in capsys.readouterr().err


def test_monitor_duration_is_honoured_when_no_frame_arrives(capsys):
    import time

    start = time.monotonic()
    rc = main(["monitor", "--source", "grpc://127.0.0.1:1", "--duration", "2", "--refresh", "0.2"])
    took = time.monotonic() - start
    assert rc == 1 and "no glove frame received" in capsys.readouterr().err
    assert took < 10.0  # the 2 s asked for plus closing the client, never the source's own timeouts
