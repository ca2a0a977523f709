"""Export throughput per format on a simulated 60-s two-hand recording (100 Hz).

Prints frames/s (hand frames written per second of wall time, one core) for
MCAP (with and without the posed mesh), BVH and OpenVR JSON / JSON Lines, the
record path (raw glove frames to MCAP) and reading glove frames back.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand_stream import HandTracker

from fsglove_exporters.bvh import BvhExporter
from fsglove_exporters.mcap_reader import Recording
from fsglove_exporters.mcap_writer import McapExporter
from fsglove_exporters.openvr import OpenVrExporter
from fsglove_exporters.simdata import simulate_glove_frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the recording, s")
    args = parser.parse_args()
    sims = [simulate_glove_frames(h, args.seconds, seed=i) for i, h in enumerate(("right", "left"))]
    hand_frames = {}
    for sim in sims:
        tracker = HandTracker(sim.profile, load_hand_model(sim.profile.hand))
        hand_frames[sim.profile.hand] = [tracker.process(f) for f in sim.frames]
    both = [f for pair in zip(*hand_frames.values()) for f in pair]
    glove = [f for pair in zip(*(s.frames for s in sims)) for f in pair]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)

        def run(label: str, frames: list, make) -> None:
            t0 = time.perf_counter()
            exporter = make()
            exporter.write_all(frames)
            dt = time.perf_counter() - t0
            rows.append((label, len(frames), dt, len(frames) / dt, Path(exporter.path).stat().st_size / 1e6))

        run("record: glove frames → mcap", glove, lambda: McapExporter(str(out / "rec.mcap")))
        run("mcap (pose, tf, bones, mesh 10 Hz)", both, lambda: McapExporter(str(out / "a.mcap")))
        run("mcap (pose, tf, bones)", both, lambda: McapExporter(str(out / "b.mcap"), {"mesh_rate_hz": 0}))
        run("bvh (right hand)", hand_frames[sims[0].profile.hand], lambda: BvhExporter(str(out / "a.bvh")))
        run("openvr json", both, lambda: OpenVrExporter(str(out / "a.json")))
        run("openvr jsonl", both, lambda: OpenVrExporter(str(out / "a.jsonl")))
        t0 = time.perf_counter()
        n = sum(1 for _ in Recording(out / "rec.mcap").glove_frames())
        dt = time.perf_counter() - t0
        rows.append(("read: mcap → glove frames", n, dt, n / dt, (out / "rec.mcap").stat().st_size / 1e6))
    print(f"{'format':<38} {'frames':>8} {'seconds':>8} {'frames/s':>10} {'MB':>8}")
    for label, n, dt, rate, mb in rows:
        print(f"{label:<38} {n:>8d} {dt:>8.2f} {rate:>10.0f} {mb:>8.1f}")


if __name__ == "__main__":
    main()
