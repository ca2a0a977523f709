"""HI229 decode throughput on one core: ``python benchmarks/bench_decode.py``.

Budget (DESIGN §10): >= 200k frames/s for a 0x91 stream.
"""

from __future__ import annotations

import binascii
import time

import numpy as np

from fsglove_sdk.protocol.hi229 import IMUSOL_FRAME_SIZE, MAX_GWSOL_NODES, Hi229Decoder, encode_gwsol, encode_imusol

FRAMES = 60_000
REPEATS = 3


def _imusol_args(rng: np.random.Generator, count: int) -> list[dict]:
    quats = rng.normal(size=(count, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    return [
        dict(
            imu_id=i % 16,
            timestamp_ms=i,
            quat=quats[i],
            acc=rng.normal(size=3),
            gyro=rng.normal(size=3) * 100,
            mag=rng.normal(size=3) * 50,
            pressure=101325.0,
        )
        for i in range(count)
    ]


def _chunks(stream: bytes, size: int) -> list[bytes]:
    return [stream[i : i + size] for i in range(0, len(stream), size)]


def _decode_rate(chunks: list[bytes]) -> tuple[float, int]:
    """Best-of-``REPEATS`` (records per second, records) for feeding ``chunks`` to a fresh decoder."""
    best = float("inf")
    count = 0
    for _ in range(REPEATS):
        decoder = Hi229Decoder()
        feed = decoder.feed
        t0 = time.perf_counter()
        count = 0
        for chunk in chunks:
            count += len(feed(chunk))
        best = min(best, time.perf_counter() - t0)
    return count / best, count


def _corrupt(frames: list[bytes], fraction: float, rng: np.random.Generator) -> list[bytes]:
    """Flip one payload bit in ``fraction`` of the frames."""
    out = list(frames)
    for i in rng.choice(len(frames), size=int(len(frames) * fraction), replace=False):
        frame = bytearray(out[i])
        bit = int(rng.integers(8 * 6, 8 * len(frame)))
        frame[bit // 8] ^= 1 << (bit % 8)
        out[i] = bytes(frame)
    return out


def _crc_rate() -> float:
    data = bytes(range(80))
    calls = 500_000
    crc_hqx = binascii.crc_hqx
    t0 = time.perf_counter()
    for _ in range(calls):
        crc_hqx(data, 0)
    return calls / (time.perf_counter() - t0)


def main() -> None:
    rng = np.random.default_rng(0)
    args = _imusol_args(rng, FRAMES)
    frames = [encode_imusol(**a) for a in args]
    stream = b"".join(frames)
    gateway = b"".join(
        encode_gwsol(1, args[i : i + MAX_GWSOL_NODES]) for i in range(0, FRAMES, MAX_GWSOL_NODES)
    )
    corrupted = b"".join(_corrupt(frames, 0.01, rng))

    rows = []
    for label, data, chunk in (
        ("0x91 stream, 4 KiB chunks", stream, 4096),
        ("0x91 stream, 64 B chunks", stream, 64),
        (f"0x91 stream, {IMUSOL_FRAME_SIZE} B chunks (one frame)", stream, IMUSOL_FRAME_SIZE),
        ("0x91 stream, one 4.9 MB chunk", stream, len(stream)),
        (f"0x62 gateway ({MAX_GWSOL_NODES} nodes), 4 KiB chunks", gateway, 4096),
        ("0x91 stream, 1% corrupted, 4 KiB chunks", corrupted, 4096),
    ):
        rate, count = _decode_rate(_chunks(data, chunk))
        rows.append((label, f"{rate / 1e3:,.0f}k records/s", f"{1e6 / rate:.2f} µs/record", count))
    rows.append(("binascii.crc_hqx, 80-byte buffer", f"{_crc_rate() / 1e6:.2f}M calls/s", "", ""))

    widths = [max(len(str(r[c])) for r in rows) for c in range(4)]
    header = ("case", "throughput", "per record", "records")
    widths = [max(w, len(h)) for w, h in zip(widths, header)]
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)))
    print("  ".join("-" * w for w in widths))
    for row in rows:
        print("  ".join(str(v).ljust(w) for v, w in zip(row, widths)))


if __name__ == "__main__":
    main()
