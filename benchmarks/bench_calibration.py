"""Calibration accuracy on simulated subjects (numbers are simulated, not measured on hardware).

Per subject (β ~ N(0, I), ``hi229`` noise): the calibration session at finger imprecision
σ, then free motion, then four held-out pinches. For every method — ours (pose, shape and
ruler measurements), the paper's single shared A, per-IMU three-pose only, β = 0 and the
oracle, and the best constant alignment fitted to the free motion's ground truth (a floor) — prints
joint-angle error (joints 1..15), wrist-relative fingertip error, held-out
pinch distance, tracked-mesh error, shape error (estimated shape in the true pose) and
calibration compute time; then joint-angle error at σ = 0 and 4°; then a glove stretching
during the free motion, with and without online refinement.

Two cohorts (``--cohort ideal|mismatch|both``, default both): ``ideal`` simulates exactly the
model the solvers assume; ``mismatch`` gives every subject its own departures from it
(``fsglove_sdk.sim.mismatch``: hinge axes, coupling, posture, soft tissue, heading drift,
magnetic deviation, contacts — all at their default magnitudes, or one family with
``--only FAMILY``). The shape table splits the evidence (pinches only, ruler only, both) with
the β error per component, the pinches as 3-D closest-pair offsets (default) or as signed gaps along
the pad normal. The glove-stretch table runs on the ideal cohort.

``--json PATH`` writes, per cohort and method, ``joint_mean_deg``, ``joint_p95_deg``,
``fingertip_mean_mm``, ``mesh_mean_mm`` and ``failures`` (exceptions at σ = 0, 2 and 4°), plus
the σ sweep, compute times and the shape-evidence rows.

Run: ``python benchmarks/bench_calibration.py [--subjects 20] [--seconds 60] [--eval-every 5]``
(quick: ``--subjects 3 --seconds 20``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from functools import partial

import numpy as np
import torch

from fsglove_sdk.calibration.online import OnlineRefiner, OnlineRefinerOptions
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.anatomy import model_joint_frames
from fsglove_sdk.rotations import quat_to_matrix
from fsglove_sdk.calibration.shape import ShapeOptions, solve_shape
from fsglove_sdk.calibration.calibrate import CalibrationLimits
from fsglove_sdk.hand.fast import FastHand
from fsglove_sdk.hand.model_data import FINGER_JOINTS
from fsglove_sdk.sim.calibration_study import METHODS, calibrate_method, evaluate, simulate_subject, with_stretch
from fsglove_sdk.sim.mismatch import FAMILIES, MismatchSpec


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


_NO_LIMITS = CalibrationLimits(hold_residual_deg=np.inf, hinge_residual_deg=np.inf, mounting_deg=180.0)


def _shape_evidence(subject, model, result, eval_every: int) -> dict:
    """Mesh error (estimated shape in the true pose) and β error per component for each evidence split."""
    poses = result.pinch_poses
    fingers = list(poses)
    truth = subject.free.pose[::eval_every]
    true_hand = FastHand(model, subject.betas)
    v_true, j_true, _ = true_hand.forward(truth)
    v_true = v_true - j_true[:, :1]
    splits = {"beta = 0": None, "pinches only": (True, False, "offset"), "ruler only": (False, True, "offset"),
              "pinches + ruler": (True, True, "offset"), "pinches only, signed gap": (True, False, "normal_gap"),
              "pinches + ruler, signed gap": (True, True, "normal_gap")}  # fmt: skip
    out = {}
    for name, use in splits.items():
        betas = np.zeros(model.num_betas)
        if use is not None:
            pinch, ruler, contact = use
            stacked = np.stack([poses[f] for f in fingers]) if pinch else np.zeros((0, 16, 3))
            options = ShapeOptions(contact_residual=contact)
            betas = solve_shape(model, stacked, fingers if pinch else [], subject.ruler if ruler else None, options=options).betas
        v, j, _ = FastHand(model, betas).forward(truth)
        mesh = np.linalg.norm(v - j[:, :1] - v_true, axis=-1).mean() * 1e3
        out[name] = {"mesh_mm": float(mesh), "beta_error": (betas - subject.betas).tolist()}
    return out


def _calibrate_counted(subject, model, method, failures: dict, **kwargs):
    """``calibrate_method``, counting an exception as a failure of ``method`` instead of ending the run."""
    try:
        return calibrate_method(subject, model, method, **kwargs)
    except Exception as exc:  # noqa: BLE001 - the benchmark counts every failure and goes on
        failures[method] = failures.get(method, 0) + 1
        print(f"subject {subject.seed}, {method}: {type(exc).__name__}: {exc}", flush=True)
        return None


def run_subject(seed: int, seconds: float, eval_every: int, stretch: float, mismatch: MismatchSpec | None = None,
                methods: tuple[str, ...] = METHODS, full: bool = True) -> dict:
    """Every table's numbers for one subject (``mismatch``: a mismatch-cohort subject, no stretch table).

    ``full=False``: only the main accuracy of ``methods`` (no shape split, σ sweep or aligned headings).
    """
    torch.set_num_threads(1)
    model = load_hand_model("right")
    subject = simulate_subject(model, seed, 2.0, seconds, mismatch=mismatch)
    out: dict = {"main": {}, "refused": {}, "sigma": {0.0: {}, 4.0: {}}, "stretch": {}, "refine_us": [], "failures": {}}
    ours = None
    for method in methods:
        result = _calibrate_counted(subject, model, method, out["failures"])
        if result is None:
            continue
        out["refused"][method] = result.refused
        out["main"][method] = dict(evaluate(subject, model, result.profile, eval_every), ms=result.compute_ms)
        if method == "ours":
            ours = result.profile
    if not full:
        return out
    if ours is not None:
        from fsglove_sdk.calibration.calibrate import calibrate

        full = calibrate(subject.capture, model, solve_shape=False, limits=_NO_LIMITS)
        out["shape"] = _shape_evidence(subject, model, full, eval_every)
        finger_error = np.array([out["main"]["ours"]["joint_deg"][:, np.array(j) - 1].mean() for j in FINGER_JOINTS.values()])
        out["diagnosis"] = {"finger_error_deg": finger_error.tolist(), "flagged": sorted(full.warnings)}
    for sigma in out["sigma"]:
        other = simulate_subject(model, seed, sigma, seconds, held_out_pinches=False, mismatch=mismatch)
        for method in METHODS:
            if method != "beta = 0":
                result = _calibrate_counted(other, model, method, out["failures"], solve_shape=False)
                if result is not None:
                    out["sigma"][sigma][method] = evaluate(other, model, result.profile, shape_metrics=False)["joint_deg"]
    # The shared-A baseline's figure rests on the simulated per-IMU heading offsets: the same subject with aligned headings.
    aligned = simulate_subject(model, seed, 2.0, seconds, held_out_pinches=False, mismatch=mismatch, aligned_headings=True)
    result = _calibrate_counted(aligned, model, "shared A (paper)", out["failures"], solve_shape=False)
    if result is not None:
        out["aligned"] = evaluate(aligned, model, result.profile, shape_metrics=False)["joint_deg"]
    if mismatch is not None or ours is None:
        return out
    stretched = with_stretch(subject, model, stretch)
    for name, subj, refine in (("calibrated", stretched, False), ("calibrated + online", stretched, True),
                               ("no stretch", subject, False), ("no stretch + online", subject, True)):  # fmt: skip
        out["stretch"][name] = evaluate(subj, model, ours, shape_metrics=False, refine=refine)["joint_deg"]
    out["refine_us"] = _time_refiner(stretched, model, ours)
    return out


def _accuracy(joint_deg: list, tip_mm: list, mesh_mm: list) -> dict[str, float]:
    """The JSON accuracy keys over subjects' per-frame errors."""
    return {"joint_mean_deg": _mean(joint_deg), "joint_p95_deg": _p95(joint_deg),
            "fingertip_mean_mm": _mean(tip_mm), "mesh_mean_mm": _mean(mesh_mm)}  # fmt: skip


def _cohort_tables(name: str, results: list[dict], args) -> dict:
    """Print one cohort's tables; return its JSON summary."""
    n = len(results)
    failures = {m: sum(r["failures"].get(m, 0) for r in results) for m in METHODS}
    main_rows = {m: {k: [r["main"][m][k] for r in results if m in r["main"]] for k in ("joint_deg", "tip_mm", "pinch_mm", "mesh_mm", "shape_mm", "ms")} for m in METHODS}
    refused = {m: sum(r["refused"].get(m, False) for r in results) for m in METHODS}
    summary: dict = {}
    print()
    print(f"## {name} cohort: calibration accuracy, {n} simulated subjects, hi229 noise, σ = 2°, {args.seconds:g} s free motion (simulated)")
    print()
    print("| method | joint mean (deg) | joint p95 (deg) | fingertip mean (mm) | pinch mean (mm) | pinch p95 (mm) "
          "| mesh tracked (mm) | mesh same pose (mm) | compute median (ms) | refused | failures |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for m, r in main_rows.items():
        if not r["joint_deg"]:
            print(f"| {m} | - | - | - | - | - | - | - | - | - | {failures[m]} |")
            summary[m] = {"failures": failures[m]}
            continue
        ms = f"{np.median(r['ms']):.0f}" if m not in ("oracle", "best constant") else "-"
        print(f"| {m} | {_mean(r['joint_deg']):.2f} | {_p95(r['joint_deg']):.2f} | {_mean(r['tip_mm']):.2f} | "
              f"{_mean(r['pinch_mm']):.2f} | {_p95(r['pinch_mm']):.2f} | {_mean(r['mesh_mm']):.2f} | "
              f"{_mean(r['shape_mm']):.2f} | {ms} | {refused[m]}/{n} | {failures[m]} |")  # fmt: skip
        summary[m] = {
            **_accuracy(r["joint_deg"], r["tip_mm"], r["mesh_mm"]),
            "pinch_mean_mm": _mean(r["pinch_mm"]), "compute_median_ms": float(np.median(r["ms"])), "failures": failures[m],
        }  # fmt: skip
    print()
    print("## Joint-angle error (deg, mean / p95) against finger imprecision σ in the reference holds (simulated)")
    print()
    print("| method | σ = 0 | σ = 2° | σ = 4° |")
    print("|---|---|---|---|")
    for m in METHODS:
        if m == "beta = 0" or not main_rows[m]["joint_deg"]:
            continue
        cells = [[r["sigma"][0.0][m] for r in results if m in r["sigma"][0.0]], main_rows[m]["joint_deg"],
                 [r["sigma"][4.0][m] for r in results if m in r["sigma"][4.0]]]  # fmt: skip
        print(f"| {m} | " + " | ".join(f"{_mean(c):.2f} / {_p95(c):.2f}" if c else "-" for c in cells) + " |")
        summary[m]["sigma"] = {f"{s:g}": [_mean(c), _p95(c)] for s, c in zip((0, 2, 4), cells) if c}
    aligned = [r["aligned"] for r in results if "aligned" in r]
    if aligned and "shared A (paper)" in summary:
        summary["shared A (paper)"]["aligned_headings"] = [_mean(aligned), _p95(aligned)]
        print()
        print(f"shared A (paper) with every IMU's heading offset zero (same subjects, σ = 2°): {_mean(aligned):.2f} / {_p95(aligned):.2f} deg")
    shape = [r["shape"] for r in results if "shape" in r]
    if shape:
        print()
        print("## Shape evidence, ours' pose (mesh: estimated shape in the true pose, wrist-relative; β error RMS per component)")
        print()
        print("| evidence | mesh mean (mm) | " + " | ".join(f"β{k}" for k in range(len(shape[0]["beta = 0"]["beta_error"]))) + " |")
        print("|---|---|" + "---|" * len(shape[0]["beta = 0"]["beta_error"]))
        summary["shape_evidence"] = {}
        for split in shape[0]:
            mesh = float(np.mean([s[split]["mesh_mm"] for s in shape]))
            rms = np.sqrt(np.mean(np.square([s[split]["beta_error"] for s in shape]), axis=0))
            print(f"| {split} | {mesh:.2f} | " + " | ".join(f"{v:.2f}" for v in rms) + " |")
            summary["shape_evidence"][split] = {"mesh_mean_mm": mesh, "beta_rms_error": rms.tolist()}
    diag = [r["diagnosis"] for r in results if "diagnosis" in r]
    if diag:
        err = np.array([d["finger_error_deg"] for d in diag])
        flagged = np.array([[f in d["flagged"] for f in FINGER_JOINTS] for d in diag])
        bad, good = err > 5.0, err < 3.0
        subject_err = np.array([r["main"]["ours"]["joint_deg"].mean() for r in results if "diagnosis" in r])
        any_flag = flagged.any(axis=1)
        rates = {
            "fingers_bad": int(bad.sum()), "fingers_bad_flagged": float(flagged[bad].mean()) if bad.any() else None,
            "fingers_good": int(good.sum()), "fingers_good_flagged": float(flagged[good].mean()) if good.any() else None,
            "subjects_bad": int((subject_err > 5).sum()),
            "subjects_bad_flagged": float(any_flag[subject_err > 5].mean()) if (subject_err > 5).any() else None,
            "subjects_good": int((subject_err < 3).sum()),
            "subjects_good_flagged": float(any_flag[subject_err < 3].mean()) if (subject_err < 3).any() else None,
        }  # fmt: skip
        summary["diagnosis"] = rates
        print()
        print("self-diagnosis (ours): " + ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in rates.items()))
    return summary


FAMILY_METHODS = ("ours", "three-pose only", "oracle")


def _family_tables(by_family: dict[str, list[dict]]) -> dict:
    """One row per departure family alone: joint mean / p95, fingertip and tracked mesh per method."""
    print()
    print("## One departure family at a time (mismatch cohort; joint mean / p95 deg, fingertip mm, mesh mm; simulated)")
    print()
    print("| family | " + " | ".join(FAMILY_METHODS) + " | ours better on joints / tip / mesh |")
    print("|---|" + "---|" * (len(FAMILY_METHODS) + 1))
    summary: dict = {}
    for family, results in by_family.items():
        row = {}
        for m in FAMILY_METHODS:
            rows = [r["main"][m] for r in results if m in r["main"]]
            failures = sum(r["failures"].get(m, 0) for r in results)
            if not rows:
                row[m] = {"failures": failures}
                continue
            row[m] = {**_accuracy(*([r[k] for r in rows] for k in ("joint_deg", "tip_mm", "mesh_mm"))),
                      "failures": failures, "subjects": len(rows)}  # fmt: skip
        summary[family] = row
        ours, base = row["ours"], row["three-pose only"]
        keys = ("joint_mean_deg", "fingertip_mean_mm", "mesh_mean_mm")
        better = " / ".join("yes" if k in ours and k in base and ours[k] < base[k] else "no" for k in keys)
        cells = [f"{c['joint_mean_deg']:.2f} / {c['joint_p95_deg']:.2f}, {c['fingertip_mean_mm']:.1f}, {c['mesh_mean_mm']:.2f}"
                 if "joint_mean_deg" in c else f"failed ({c['failures']})" for c in row.values()]  # fmt: skip
        print(f"| {family} | " + " | ".join(cells) + f" | {better} |")
    return summary


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--subjects", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=0, help="subjects are seeds first-seed .. first-seed + subjects − 1")
    parser.add_argument("--seconds", type=float, default=60.0, help="free motion after calibration, s")
    parser.add_argument("--eval-every", type=int, default=5, help="mesh metrics on every n-th frame")
    parser.add_argument("--stretch", type=float, default=3.0, help="glove stretch of the stretched run, deg/min")
    parser.add_argument("--jobs", type=int, default=2, help="subjects simulated in parallel")
    parser.add_argument("--cohort", choices=("ideal", "mismatch", "both"), default="both")
    parser.add_argument("--only", choices=FAMILIES, default=None, help="mismatch cohort with this departure family alone")
    parser.add_argument("--families", action="store_true",
                        help="each departure family alone, " + ", ".join(FAMILY_METHODS) + " only (no sweeps)")
    parser.add_argument("--json", type=str, default=None, help="write the summary here")
    args = parser.parse_args()
    start = time.perf_counter()
    seeds = range(args.first_seed, args.first_seed + args.subjects)
    if args.families:
        by_family: dict[str, list[dict]] = {}
        for family in FAMILIES:
            work = partial(run_subject, seconds=args.seconds, eval_every=args.eval_every, stretch=args.stretch,
                           mismatch=MismatchSpec.only(family), methods=FAMILY_METHODS, full=False)  # fmt: skip
            with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
                by_family[family] = list(pool.imap(work, seeds))
            print(f"{family}: {args.subjects} subjects done, {time.perf_counter() - start:.0f} s", flush=True)
        summary = {"subjects": args.subjects, "first_seed": args.first_seed, "seconds": args.seconds,
                   "families": _family_tables(by_family)}  # fmt: skip
        print(f"\nTotal run {time.perf_counter() - start:.0f} s, {args.jobs} jobs.")
        if args.json:
            with open(args.json, "w") as f:
                json.dump(summary, f, indent=1)
        return
    cohorts = {"ideal": None, "mismatch": MismatchSpec.only(args.only) if args.only else MismatchSpec()}
    names = list(cohorts) if args.cohort == "both" else [args.cohort]
    summary: dict = {"subjects": args.subjects, "first_seed": args.first_seed, "seconds": args.seconds, "only": args.only, "cohorts": {}}
    stretch_results = []
    for name in names:
        work = partial(run_subject, seconds=args.seconds, eval_every=args.eval_every, stretch=args.stretch, mismatch=cohorts[name])
        results = []
        with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
            for r in pool.imap(work, seeds):
                results.append(r)
                print(f"{name}: subject {len(results)}/{args.subjects} done, {time.perf_counter() - start:.0f} s", flush=True)
        label = name if name == "ideal" or not args.only else f"mismatch ({args.only} only)"
        summary["cohorts"][label] = _cohort_tables(label, results, args)
        if name == "ideal":
            stretch_results = [r for r in results if r["stretch"]]
    if stretch_results:
        stretch_rows = {k: [r["stretch"][k] for r in stretch_results] for k in stretch_results[0]["stretch"]}
        refine_us = np.array([r["refine_us"] for r in stretch_results])
        print()
        print(f"## Glove stretching {args.stretch:g} deg/min during the free motion, ours, σ = 2°, ideal cohort (simulated)")
        print()
        print("| stream | joint mean (deg) | joint p95 (deg) | last third mean (deg) |")
        print("|---|---|---|---|")
        for name, errs in stretch_rows.items():
            third = [e[-len(e) // 3 :] for e in errs]
            print(f"| {name} | {_mean(errs):.2f} | {_p95(errs):.2f} | {_mean(third):.2f} |")
        print()
        options = OnlineRefinerOptions()
        print(f"online refinement: {refine_us[:, 0].mean():.0f} µs/frame on average (OnlineRefiner.observe); "
              f"an update every {options.window * options.stride} frames takes up to {refine_us[:, 1].max():.0f} ms.")  # fmt: skip
    print()
    print("mesh tracked: estimated pose and shape vs the true mesh, wrist-relative, mean over vertices; "
          "mesh same pose: estimated shape in the true pose (shape error alone); every "
          f"{args.eval_every}th frame. Pose baselines use the same shape solver (pinches + ruler). "
          "refused: rejected by the default refusal checks (baselines are kept anyway for the table); "
          "failures: exceptions (σ = 0, 2, 4°). oracle: the true A_i, C_i and β at t = 0 (not the IMUs' "
          "constant bias, nor a mismatch subject's drift). best constant: the constant A_i, C_i fitted to the free "
          f"motion's ground truth, true β (a floor for constant-alignment calibrations). Total run {time.perf_counter() - start:.0f} s, {args.jobs} jobs.")  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)


if __name__ == "__main__":
    main()
