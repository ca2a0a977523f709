import numpy as np

from fsglove_sdk.datamodel import GloveFrame, ImuSample, ImuStatus
from fsglove_sdk.sources import parse_source_spec
from fsglove_sdk.stream_stats import StreamStats


def _frame(t_ns, stale_imus=(), missing_imus=()):
    samples = []
    for k in range(16):
        if k in missing_imus:
            samples.append(None)
            continue
        status = ImuStatus.STALE if k in stale_imus else ImuStatus.OK
        samples.append(ImuSample(k, t_ns, t_ns, 0, np.array([1.0, 0, 0, 0]), status=status))
    fresh = np.array([k not in stale_imus and k not in missing_imus for k in range(16)])
    age = np.where(fresh, 0, 30_000_000).astype(np.int64)
    return GloveFrame(t_ns, samples, fresh, age)


def test_stream_stats_counts_stale_and_missing():
    stats = StreamStats()
    for i in range(101):
        stats.add(_frame(i * 10_000_000, stale_imus=(3,) if i % 10 == 0 else (), missing_imus=(7,) if i == 50 else ()))
    assert stats.frames == 101
    assert stats.stale[3] == 11 and stats.stale[7] == 1 and stats.stale.sum() == 12
    assert stats.missing[7] == 1 and stats.missing.sum() == 1
    assert abs(stats.frame_rate_hz - 100.0) < 1e-9
    assert stats.max_age_ns[3] == 30_000_000 and stats.max_age_ns[0] == 0
    np.testing.assert_allclose(stats.stale_percent()[3], 100 * 11 / 101)


def test_parse_source_spec():
    assert parse_source_spec("sim") == ("sim", "")
    assert parse_source_spec("serial:glove.toml") == ("serial", "glove.toml")
    assert parse_source_spec("grpc://h:1") == ("grpc", "//h:1")
