"""Calibration accuracy on simulated subjects (numbers are simulated, not measured on hardware).

Per subject (β ~ N(0, I), ``hi229`` noise): the calibration session at finger imprecision
σ, then free motion, then four held-out pinches. For every method — ours (pose, shape and
ruler measurements), the paper's single shared A, per-IMU three-pose only, β = 0 and the
oracle — prints joint-angle error (joints 1..15), wrist-relative fingertip error, held-out
pinch distance, tracked-mesh error, shape error (estimated shape in the true pose) and
calibration compute time; then joint-angle error at σ = 0 and 4°; then a glove stretching
during the free motion, with and without online refinement.

Run: ``python benchmarks/bench_calibration.py [--subjects 20] [--seconds 60] [--eval-every 5]``
(quick: ``--subjects 3 --seconds 20``).
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from functools import partial

import numpy as np
import torch

from fsglove_sdk.calibration.online import OnlineRefiner, OnlineRefinerOptions
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.anatomy import model_joint_frames
from fsglove_sdk.rotations import quat_to_matrix
from fsglove_sdk.sim.calibration_study import METHODS, calibrate_method, evaluate, simulate_subject, with_stretch


def _p95(values) -> float:
    return float(np.percentile(np.concatenate([np.ravel(v) for v in values]), 95))


def _mean(values) -> float:
    return float(np.mean(np.concatenate([np.ravel(v) for v in values])))


def _time_refiner(subject, model, profile) -> tuple[float, float]:
    """Mean ``observe`` cost per frame, µs, and the longest single call (an update), ms."""
    refiner = OnlineRefiner(profile.link_R_imu, model_joint_frames(model), model.hand)
    model_R_imu = profile.model_R_imuworld @ quat_to_matrix(subject.free_quats)
    calls = np.empty(len(model_R_imu))
    for i, (t_ns, R) in enumerate(zip(subject.free_times_ns, model_R_imu)):
        t = time.perf_counter()
        refiner.observe(int(t_ns), R)
        calls[i] = time.perf_counter() - t
    return float(calls.mean() * 1e6), float(calls.max() * 1e3)


def run_subject(seed: int, seconds: float, eval_every: int, stretch: float) -> dict:
    """Every table's numbers for one subject."""
    torch.set_num_threads(1)
    model = load_hand_model("right")
    subject = simulate_subject(model, seed, 2.0, seconds)
    out: dict = {"main": {}, "refused": {}, "sigma": {0.0: {}, 4.0: {}}, "stretch": {}, "refine_us": []}
    ours = None
    for method in METHODS:
        result = calibrate_method(subject, model, method)
        out["refused"][method] = result.refused
        out["main"][method] = dict(evaluate(subject, model, result.profile, eval_every), ms=result.compute_ms)
        if method == "ours":
            ours = result.profile
    stretched = with_stretch(subject, model, stretch)
    for name, subj, refine in (("calibrated", stretched, False), ("calibrated + online", stretched, True),
                               ("no stretch", subject, False), ("no stretch + online", subject, True)):  # fmt: skip
        out["stretch"][name] = evaluate(subj, model, ours, shape_metrics=False, refine=refine)["joint_deg"]
    out["refine_us"] = _time_refiner(stretched, model, ours)
    for sigma in out["sigma"]:
        other = simulate_subject(model, seed, sigma, seconds, held_out_pinches=False)
        for method in METHODS:
            if method != "beta = 0":
                result = calibrate_method(other, model, method, solve_shape=False)
                out["sigma"][sigma][method] = evaluate(other, model, result.profile, shape_metrics=False)["joint_deg"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--subjects", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=60.0, help="free motion after calibration, s")
    parser.add_argument("--eval-every", type=int, default=5, help="mesh metrics on every n-th frame")
    parser.add_argument("--stretch", type=float, default=3.0, help="glove stretch of the stretched run, deg/min")
    parser.add_argument("--jobs", type=int, default=2, help="subjects simulated in parallel")
    args = parser.parse_args()
    start = time.perf_counter()
    work = partial(run_subject, seconds=args.seconds, eval_every=args.eval_every, stretch=args.stretch)
    results = []
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        for r in pool.imap(work, range(args.subjects)):
            results.append(r)
            print(f"subject {len(results)}/{args.subjects} done, {time.perf_counter() - start:.0f} s", flush=True)
    main_rows = {m: {k: [r["main"][m][k] for r in results] for k in results[0]["main"][m]} for m in METHODS}
    refused = {m: sum(r["refused"][m] for r in results) for m in METHODS}
    sigma_rows = {s: {m: [r["sigma"][s][m] for r in results] for m in results[0]["sigma"][s]} for s in (0.0, 4.0)}
    stretch_rows = {k: [r["stretch"][k] for r in results] for k in results[0]["stretch"]}
    refine_us = np.array([r["refine_us"] for r in results])

    n = args.subjects
    print()
    print(f"## Calibration accuracy, {n} simulated subjects, hi229 noise, σ = 2°, {args.seconds:g} s free motion (simulated)")
    print()
    print("| method | joint mean (deg) | joint p95 (deg) | fingertip mean (mm) | pinch mean (mm) | pinch p95 (mm) "
          "| mesh tracked (mm) | mesh same pose (mm) | compute (ms) | refused |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for m, r in main_rows.items():
        ms = f"{np.mean(r['ms']):.0f}" if m != "oracle" else "-"
        print(f"| {m} | {_mean(r['joint_deg']):.2f} | {_p95(r['joint_deg']):.2f} | {_mean(r['tip_mm']):.2f} | "
              f"{_mean(r['pinch_mm']):.2f} | {_p95(r['pinch_mm']):.2f} | {_mean(r['mesh_mm']):.2f} | "
              f"{_mean(r['shape_mm']):.2f} | {ms} | {refused[m]}/{n} |")  # fmt: skip
    print()
    print("mesh tracked: estimated pose and shape vs the true mesh, wrist-relative, mean over vertices; "
          "mesh same pose: estimated shape in the true pose (shape error alone); every "
          f"{args.eval_every}th frame. Pose baselines use the same shape solver (pinches + ruler). "
          "refused: rejected by the default refusal checks (baselines are kept anyway for the table). "
          "oracle: the true A_i, C_i and β (the IMUs' constant bias is not in it).")  # fmt: skip
    print()
    print("## Joint-angle error (deg, mean / p95) against finger imprecision σ in the reference holds (simulated)")
    print()
    print("| method | σ = 0 | σ = 2° | σ = 4° |")
    print("|---|---|---|---|")
    for m in sigma_rows[0.0]:
        cells = [sigma_rows[0.0][m], main_rows[m]["joint_deg"], sigma_rows[4.0][m]]
        print(f"| {m} | " + " | ".join(f"{_mean(c):.2f} / {_p95(c):.2f}" for c in cells) + " |")
    print()
    print(f"## Glove stretching {args.stretch:g} deg/min during the free motion, ours, σ = 2° (simulated)")
    print()
    print("| stream | joint mean (deg) | joint p95 (deg) | last third mean (deg) |")
    print("|---|---|---|---|")
    for name, errs in stretch_rows.items():
        third = [e[-len(e) // 3 :] for e in errs]
        print(f"| {name} | {_mean(errs):.2f} | {_p95(errs):.2f} | {_mean(third):.2f} |")
    print()
    options = OnlineRefinerOptions()
    print(f"online refinement: {refine_us[:, 0].mean():.0f} µs/frame on average (OnlineRefiner.observe); "
          f"an update every {options.window * options.stride} frames takes up to {refine_us[:, 1].max():.0f} ms. "
          f"Total run {time.perf_counter() - start:.0f} s, {args.jobs} jobs.")


if __name__ == "__main__":
    main()
