"""Read synchronized glove frames from any source and print per-IMU freshness.

    python examples/read_glove.py                   # simulated right glove on virtual serial ports
    python examples/read_glove.py serial:glove.toml # a real glove
"""

import sys

from fsglove_sdk.sources import open_source


def main(spec: str = "sim:right,duration=2", max_frames: int = 150) -> int:
    with open_source(spec) as source:
        n = 0
        for frame in source.frames():
            n += 1
            if n % 50 == 0:
                fresh = "".join("#" if f else "." for f in frame.fresh)
                w, x, y, z = frame.samples[0].quat
                print(f"frame {frame.seq:5d}  t={frame.frame_time_ns / 1e9:10.3f} s  fresh {fresh}  dorsum q=({w:+.3f},{x:+.3f},{y:+.3f},{z:+.3f})")
            if n >= max_frames:
                break
        print(f"{n} frames; CRC errors {sum(h.crc_errors for h in source.health())}")
    return n


if __name__ == "__main__":
    main(*(sys.argv[1:2] or []))
