"""Shape calibration on 10 simulated subjects (β ~ N(0, I), glove pose error σ = 2° per joint axis).

Prints mean / p95 of the held-out pinch gap and the rest-pose mesh error for
β = 0, ruler only, pinches only and pinches + ruler, the compute time per solve
(wall and CPU, one torch thread; the first solve of the process, with its
warm-up, is reported on its own) and the Levenberg–Marquardt iterations.
Numbers are simulated. Run: ``python benchmarks/bench_shape.py [--subjects N]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from fsglove_sdk.calibration.shape import solve_shape
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.layer import HandLayer
from fsglove_sdk.hand.measurements import HandMeasurements, measure_hand
from fsglove_sdk.metrics import pinch_distance
from fsglove_sdk.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from fsglove_sdk.sim.pinch import pinch_pose

FINGERS = ("index", "middle", "ring", "little")


def measured(pose: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    err = axis_angle_to_matrix(rng.normal(0.0, sigma, pose.shape))
    err[0] = np.eye(3)
    return matrix_to_axis_angle(axis_angle_to_matrix(pose) @ err)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--subjects", type=int, default=10)
    parser.add_argument("--sigma-deg", type=float, default=2.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_hand_model("right")
    layer = HandLayer(model, torch.float64)
    sigma = np.deg2rad(args.sigma_deg)
    zero = np.zeros(model.num_betas)
    rows: dict[str, dict[str, list]] = {k: {"gap": [], "mesh": [], "ms": [], "cpu": [], "it": []} for k in ("beta=0", "ruler only", "pinches", "pinches+ruler")}

    def rest(b: np.ndarray) -> np.ndarray:
        return layer(torch.zeros(1, 16, 3, dtype=torch.float64), torch.as_tensor(b)).vertices[0].numpy()

    subjects = []
    for s in range(args.subjects):
        rng = np.random.default_rng(1000 + s)
        betas = rng.standard_normal(model.num_betas)
        meas = np.stack([measured(pinch_pose(model, betas, f, rng), rng, sigma) for f in FINGERS])
        held = np.stack([measured(pinch_pose(model, betas, f, rng), rng, sigma) for f in FINGERS])
        truth = measure_hand(model, betas)
        ruler = HandMeasurements(truth.length_m + rng.uniform(-2e-3, 2e-3), truth.breadth_m + rng.uniform(-2e-3, 2e-3))
        subjects.append((betas, meas, held, ruler))
    started = time.perf_counter()
    solve_shape(model, subjects[0][1], FINGERS, subjects[0][3])
    first_ms = (time.perf_counter() - started) * 1e3
    for betas, meas, held, ruler in subjects:
        v_true = rest(betas)
        fits: dict[str, tuple[np.ndarray, float | None]] = {"beta=0": (zero, None)}
        for name, poses, fingers, meas_arg in (
            ("ruler only", np.zeros((0, 16, 3)), (), ruler),
            ("pinches", meas, FINGERS, None),
            ("pinches+ruler", meas, FINGERS, ruler),
        ):
            started, cpu = time.perf_counter(), time.process_time()
            r = solve_shape(model, poses, fingers, meas_arg)
            fits[name] = (r.betas, (time.perf_counter() - started) * 1e3)
            rows[name]["it"].append(r.iterations)
            rows[name]["cpu"].append((time.process_time() - cpu) * 1e3)
        for name, (b, ms) in fits.items():
            v = layer(torch.as_tensor(held), torch.as_tensor(b)).vertices.numpy()
            g = model.vertex_groups
            rows[name]["gap"] += [pinch_distance(v[i], g["pulp_thumb"], g[f"pulp_{f}"]) * 1e3 for i, f in enumerate(FINGERS)]
            rows[name]["mesh"].append(np.linalg.norm(rest(b) - v_true, axis=1).mean() * 1e3)
            if ms is not None:
                rows[name]["ms"].append(ms)
    print(f"shape calibration, {args.subjects} simulated subjects, pose error {args.sigma_deg:g} deg/axis (simulated)")
    print(f"{'method':<15} {'gap mean':>9} {'gap p95':>8} {'mesh mean':>10} {'mesh p95':>9} {'ms/solve':>9} {'ms p95':>7} {'cpu ms':>7} {'iters':>6}")
    for name, r in rows.items():
        ms = f"{np.mean(r['ms']):9.1f} {np.percentile(r['ms'], 95):7.1f} {np.mean(r['cpu']):7.1f}" if r["ms"] else f"{'-':>9} {'-':>7} {'-':>7}"
        it = f"{np.mean(r['it']):6.1f}" if r["it"] else f"{'-':>6}"
        print(f"{name:<15} {np.mean(r['gap']):9.2f} {np.percentile(r['gap'], 95):8.2f} "
              f"{np.mean(r['mesh']):10.2f} {np.percentile(r['mesh'], 95):9.2f} {ms} {it}")  # fmt: skip
    zero_mesh = np.mean(rows["beta=0"]["mesh"])
    for name in ("ruler only", "pinches", "pinches+ruler"):
        print(f"mesh error vs beta=0, {name}: {1 - np.mean(rows[name]['mesh']) / zero_mesh:+.1%} lower")
    print(f"first solve of the process (warm-up included): {first_ms:.0f} ms")


if __name__ == "__main__":
    main()
