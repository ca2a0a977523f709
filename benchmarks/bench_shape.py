"""Shape calibration on 10 simulated subjects (β ~ N(0, I), glove pose error σ = 2° per joint axis).

Prints mean / p95 of the held-out pinch gap and the rest-pose mesh error for
β = 0, pinches only and pinches + ruler, and the compute time per solve.
Numbers are simulated. Run: ``python benchmarks/bench_shape.py [--subjects N]``.
"""

from __future__ import annotations

import argparse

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
    rows: dict[str, dict[str, list]] = {k: {"gap": [], "mesh": [], "ms": []} for k in ("beta=0", "pinches", "pinches+ruler")}

    def rest(b: np.ndarray) -> np.ndarray:
        return layer(torch.zeros(1, 16, 3, dtype=torch.float64), torch.as_tensor(b)).vertices[0].numpy()

    for s in range(args.subjects):
        rng = np.random.default_rng(1000 + s)
        betas = rng.standard_normal(model.num_betas)
        meas = np.stack([measured(pinch_pose(model, betas, f, rng), rng, sigma) for f in FINGERS])
        held = np.stack([measured(pinch_pose(model, betas, f, rng), rng, sigma) for f in FINGERS])
        truth = measure_hand(model, betas)
        ruler = HandMeasurements(truth.length_m + rng.uniform(-2e-3, 2e-3), truth.breadth_m + rng.uniform(-2e-3, 2e-3))
        v_true = rest(betas)
        fits: dict[str, tuple[np.ndarray, float | None]] = {"beta=0": (zero, None)}
        fits = {"beta=0": (zero, None), "pinches": None, "pinches+ruler": None}
        for name, meas_arg in (("pinches", None), ("pinches+ruler", ruler)):
            r = solve_shape(model, meas, FINGERS, meas_arg)
            fits[name] = (r.betas, r.seconds * 1e3)
        for name, (b, ms) in fits.items():
            v = layer(torch.as_tensor(held), torch.as_tensor(b)).vertices.numpy()
            g = model.vertex_groups
            rows[name]["gap"] += [pinch_distance(v[i], g["pulp_thumb"], g[f"pulp_{f}"]) * 1e3 for i, f in enumerate(FINGERS)]
            rows[name]["mesh"].append(np.linalg.norm(rest(b) - v_true, axis=1).mean() * 1e3)
            if ms is not None:
                rows[name]["ms"].append(ms)
    print(f"shape calibration, {args.subjects} simulated subjects, pose error {args.sigma_deg:g} deg/axis (simulated)")
    print(f"{'method':<15} {'gap mean':>9} {'gap p95':>8} {'mesh mean':>10} {'mesh p95':>9} {'ms/solve':>9}")
    for name, r in rows.items():
        ms = f"{np.mean(r['ms']):9.0f}" if r["ms"] else f"{'-':>9}"
        print(f"{name:<15} {np.mean(r['gap']):9.2f} {np.percentile(r['gap'], 95):8.2f} "
              f"{np.mean(r['mesh']):10.2f} {np.percentile(r['mesh'], 95):9.2f} {ms}")  # fmt: skip


if __name__ == "__main__":
    main()
