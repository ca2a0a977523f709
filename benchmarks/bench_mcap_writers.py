"""MCAP writers on the same messages: the ``mcap`` package's writer (what the exporter uses) vs foxglove-sdk's.

The fsglove MCAP exporter writes a take of simulated frames (raw glove frames, pose, TF,
scene with the mesh at ``--mesh-hz``); its messages are read back and written again, byte
for byte with the same log times, by each writer, zstd chunks of 1 MiB for both:

- ``mcap_package``: ``mcap.writer.Writer`` on the exporter's unbuffered file (the exporter's path);
- ``foxglove_sdk``: ``foxglove.open_mcap`` with one ``foxglove.Channel`` per topic, ``Channel.log(bytes)``.

Figures: ``*_frames_per_s`` (glove frames' worth of messages per second of process CPU,
all threads: the SDK compresses on threads of its own), ``*_wall_frames_per_s``,
``*_file_bytes``; ``encode_frames_per_s``: the exporter itself (encoding and writing), the
part a writer swap would not touch. Both files are read back with the ``mcap`` reader and
must hold the same messages. The machine is shared: the load average is printed.

    .venv/bin/python benchmarks/bench_mcap_writers.py [--seconds 20] [--mesh-hz 2] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def take(seconds: float):
    """``(glove frames, hand frames)`` of ``seconds`` of simulated right-hand motion at 100 Hz."""
    from fsglove_sdk.hand import load_hand_model
    from fsglove_sdk.hand_stream import HandTracker

    from fsglove_exporters.simdata import simulate_glove_frames

    sim = simulate_glove_frames("right", duration_s=min(seconds, 5.0), seed=3)
    tracker = HandTracker(sim.profile, load_hand_model("right"))
    hands = [tracker.process(f) for f in sim.frames]
    n = round(seconds * 100)
    period = sim.frames[1].frame_time_ns - sim.frames[0].frame_time_ns
    t0 = sim.frames[0].frame_time_ns
    gloves, out = [], []
    for i in range(n):
        k = i % len(sim.frames)
        t = t0 + i * period
        gloves.append(replace(sim.frames[k], frame_time_ns=t, seq=i))
        out.append(replace(hands[k], frame_time_ns=t, seq=i))
    return sim.profile, gloves, out


def recorded_messages(path: Path):
    """``[(topic, schema name, schema encoding, schema bytes, message encoding, log_time, data)]`` in file order."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, s.name, s.encoding, bytes(s.data), c.message_encoding, m.log_time, bytes(m.data))
                for s, c, m in make_reader(f).iter_messages(log_time_order=False)]  # fmt: skip


def write_mcap_package(path: Path, messages) -> None:
    from mcap.writer import CompressionType, Writer

    from fsglove_exporters.mcap_writer import _DirectFile

    file = _DirectFile(str(path))
    writer = Writer(file, chunk_size=1 << 20, compression=CompressionType.ZSTD)
    writer.start(profile="fsglove", library="bench")
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    sequence: dict[str, int] = {}
    for topic, sname, sencoding, sdata, mencoding, log_time, data in messages:
        if topic not in channels:
            if sname not in schemas:
                schemas[sname] = writer.register_schema(sname, sencoding, sdata)
            channels[topic] = writer.register_channel(topic, mencoding, schemas[sname])
        seq = sequence[topic] = sequence.get(topic, -1) + 1
        writer.add_message(channels[topic], log_time=log_time, data=data, publish_time=log_time, sequence=seq)
    writer.finish()
    file.close()


def write_foxglove_sdk(path: Path, messages) -> None:
    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    context = foxglove.Context()
    writer = foxglove.open_mcap(str(path), allow_overwrite=True, context=context,
                                writer_options=MCAPWriteOptions(chunk_size=1 << 20, profile="fsglove"))  # fmt: skip
    channels = {}
    for topic, sname, sencoding, sdata, mencoding, log_time, data in messages:
        channel = channels.get(topic)
        if channel is None:
            schema = foxglove.Schema(name=sname, encoding=sencoding, data=sdata)
            channel = channels[topic] = foxglove.Channel(topic, schema=schema, message_encoding=mencoding, context=context)
        channel.log(data, log_time=log_time)
    writer.close()


def timed(fn, *args) -> tuple[float, float]:
    """``(process CPU s, wall s)`` of ``fn(*args)``."""
    c0, w0 = time.process_time(), time.perf_counter()
    fn(*args)
    return time.process_time() - c0, time.perf_counter() - w0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="take length at 100 Hz (default 20)")
    parser.add_argument("--mesh-hz", type=float, default=2.0, help="mesh messages per second (default 2, the demo's)")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each writer, best kept (default 3)")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()

    from fsglove_exporters.mcap_writer import McapExporter

    profile, gloves, hands = take(args.seconds)
    frames = len(gloves)
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / "exporter.mcap"

        def export() -> None:
            with McapExporter(str(source), {"profiles": [profile], "mesh_rate_hz": args.mesh_hz}) as ex:
                for g, h in zip(gloves, hands):
                    ex.write(g)
                    ex.write(h)

        encode_cpu, _ = timed(export)
        messages = recorded_messages(source)
        results = {}
        for name, fn in (("mcap_package", write_mcap_package), ("foxglove_sdk", write_foxglove_sdk)):
            path = Path(tmp) / f"{name}.mcap"
            runs = [timed(fn, path, messages) for _ in range(args.repeats)]
            cpu, wall = min(r[0] for r in runs), min(r[1] for r in runs)
            again = recorded_messages(path)
            # The same messages: topics, schemas, encodings, log times and bytes, in the same order.
            assert again == messages, f"{name}: the file read back differs from the messages written"
            results[name] = {"frames_per_s": frames / cpu, "wall_frames_per_s": frames / wall, "file_bytes": os.path.getsize(path)}
    load = os.getloadavg()
    figures = {
        "frames": frames, "messages": len(messages), "mesh_rate_hz": args.mesh_hz,
        "encode_frames_per_s": frames / encode_cpu,
        **{f"{w}_{k}": v for w, r in results.items() for k, v in r.items()},
        "load_average": list(load),
    }  # fmt: skip
    figures["foxglove_sdk_vs_mcap_package_cpu"] = results["foxglove_sdk"]["frames_per_s"] / results["mcap_package"]["frames_per_s"]
    figures["foxglove_sdk_vs_mcap_package_bytes"] = results["foxglove_sdk"]["file_bytes"] / results["mcap_package"]["file_bytes"]
    print(f"{frames} frames ({args.seconds:g} s at 100 Hz), {len(messages)} messages, mesh at {args.mesh_hz:g} Hz; "
          f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")  # fmt: skip
    print(f"{'writer':<16}{'frames/s (CPU)':>16}{'frames/s (wall)':>17}{'file bytes':>12}")
    for name, r in results.items():
        print(f"{name:<16}{r['frames_per_s']:>16.0f}{r['wall_frames_per_s']:>17.0f}{r['file_bytes']:>12}")
    print(f"exporter (encode + write): {figures['encode_frames_per_s']:.0f} frames/s CPU")
    print(f"foxglove-sdk / mcap package: CPU {figures['foxglove_sdk_vs_mcap_package_cpu']:.2f}x, "
          f"bytes {figures['foxglove_sdk_vs_mcap_package_bytes']:.3f}x")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
