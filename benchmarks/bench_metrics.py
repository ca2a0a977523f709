"""Metric and MANO-loader cost on one core: ``python benchmarks/bench_metrics.py``.

Sizes are those of an evaluation: a ~700-vertex closed mesh (icosphere), a 5k-point scan,
batches of 48-DoF poses. The loader runs on a synthetic MANO-sized pickle.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fsglove_sdk import metrics
from fsglove_sdk.hand.mano_loader import load_mano

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from mano_synthetic import write_synthetic_mano  # noqa: E402

REPEATS = 5


def _best(fn, repeats: int = REPEATS) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    rng = np.random.default_rng(0)
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    scan = rng.normal(scale=0.05, size=(5000, 3))
    pose_a = rng.normal(size=(1024, 16, 3))
    pose_b = rng.normal(size=(1024, 16, 3))
    pads = rng.normal(size=(1024, 778, 3))
    group = np.arange(30)

    rows = [
        ("joint_angle_error, 1024 x 16 joints", _best(lambda: metrics.joint_angle_error(pose_a, pose_b)), 1024),
        ("pinch_distance, 1024 meshes, 30x30 pads", _best(lambda: metrics.pinch_distance(pads, group, group + 40)), 1024),
        (f"chamfer 5000 pts -> {len(vertices)} vertices", _best(lambda: metrics.chamfer_point_to_vertices(scan, vertices)), 1),
        (
            f"point_to_mesh 5000 pts, {len(faces)} faces",
            _best(lambda: metrics.point_to_mesh_distance(scan, vertices, faces), repeats=2),
            1,
        ),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        synthetic = write_synthetic_mano(Path(tmp) / "MANO_RIGHT.pkl", num_vertices=778)
        rows.append(("load_mano, 778-vertex pickle", _best(lambda: load_mano(synthetic.path)), 1))

    print(f"{'case':44s} {'total ms':>10s} {'per item us':>12s}")
    for name, seconds, items in rows:
        print(f"{name:44s} {seconds * 1e3:10.2f} {seconds / items * 1e6:12.1f}")


if __name__ == "__main__":
    main()
