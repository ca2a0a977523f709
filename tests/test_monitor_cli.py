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
    # 1.5 s at 100 Hz, plus up to the 200-ms stale limit of all-stale frames after the glove stops.
    assert 140 <= frames <= 172


def test_monitor_names_a_bad_source(capsys):
    rc = main(["monitor", "--source", "nosuchsource"])
    assert rc == 2
    assert "no plugin 'nosuchsource'" in capsys.readouterr().err
