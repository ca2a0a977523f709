"""Retargeting fidelity over many sequences: the mink retargeter's robot-side metrics per seed and their mean.

One sequence's fidelity is chaotic (docs/retargeting.md): where a thumb meets another link
decides a whole pinch, so a change of 10⁻¹² in the first frame gives a different trajectory
after a few hundred frames. A change to the retargeter shows only over many sequences. Each seed
here is one simulated subject (β ~ N(0, I)) with ``bench_retarget``'s sequence (8 s of free
motion, then six slow pinch sweeps; LEAP right), scored by ``fsglove_retarget.metrics.robot_metrics``
from the commanded joints against the true human pulp gaps and the documented tip reference.

Each variant is a name and ``RetargetOptions`` overrides (JSON; ``null`` for None), run in the
live order (``step(frame, refine=False)`` then ``refine()``, as ``fsglove teleop``) or, with
``--inline``, with the reseed inside the step. Sequences run in ``--workers`` processes; a
variant's figures do not depend on timing.

Run: ``python benchmarks/bench_retarget_fidelity.py --variant default '{}' --variant both
'{"command_iterations": null}' [--seeds 5,11-14,31-34,40-51] [--json PATH]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from multiprocessing import Pool  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from bench_retarget import PINCH_FINGERS, score, sequence  # noqa: E402

from fsglove_sdk.hand import load_hand_model  # noqa: E402

from fsglove_retarget.retargeter import MinkRetargeter, RetargetOptions  # noqa: E402
from fsglove_retarget.simulated import hand_frames, true_pulp_gaps  # noqa: E402

DEFAULT_SEEDS = "5,11-14,31-34,40-51"
METRICS = ("tip_err_mm", "pinch_success", "false_close", "aperture_err_mm", "penetration_mm")


def parse_seeds(text: str) -> list[int]:
    """``"5,11-14"`` → ``[5, 11, 12, 13, 14]``."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        seeds.extend(range(int(lo), int(hi or lo) + 1))
    return seeds


def run_one(job: tuple[str, dict, int, bool]) -> tuple[str, int, dict[str, float]]:
    """One variant on one seed's sequence: its robot-side metrics."""
    name, overrides, seed, inline = job
    model = load_hand_model("right")
    rng = np.random.default_rng(seed)
    betas = rng.normal(0.0, 1.0, 10)
    poses, wrist = sequence(model, betas, rng)
    frames = hand_frames(model, betas, poses, wrist)
    gaps = true_pulp_gaps(model, betas, poses, PINCH_FINGERS)
    ref = MinkRetargeter("leap_right", model)
    tips = list(ref.hand.tip_sites)
    targets = np.array([[r[n] for n in tips] for r in (ref.reference_targets(f) for f in frames)])
    rt = MinkRetargeter("leap_right", model, RetargetOptions(**overrides))
    rt.prepare()
    positions = []
    for frame in frames:
        positions.append(rt.step(frame, refine=inline).positions)
        if not inline:
            rt.refine()
    metrics = score(ref, np.array(positions), gaps, targets)
    return name, seed, {k: float(metrics[k]) for k in METRICS}


def summarize(per_seed: dict[int, dict[str, float]]) -> dict[str, float]:
    """Means over the seeds; penetration also as the deepest of any."""
    table = {k: np.array([m[k] for m in per_seed.values()]) for k in METRICS}
    out = {k: float(np.nanmean(v)) for k, v in table.items()}
    out["penetration_deepest_mm"] = float(np.nanmax(table["penetration_mm"]))
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", nargs=2, action="append", metavar=("NAME", "OPTIONS_JSON"),
                        help="a name and RetargetOptions overrides as JSON (repeatable; default: the defaults)")  # fmt: skip
    parser.add_argument("--seeds", default=DEFAULT_SEEDS, help=f"seeds and ranges (default {DEFAULT_SEEDS})")
    parser.add_argument("--inline", action="store_true", help="the reseed inside the step (default: the live order)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--json", help="write per-variant means and per-seed figures to this file")
    args = parser.parse_args(argv)
    variants = []
    for name, text in args.variant or [("default", "{}")]:
        try:
            overrides = json.loads(text)
            RetargetOptions(**overrides)
        except (TypeError, ValueError) as exc:  # json.JSONDecodeError is a ValueError
            parser.error(f"--variant {name}: {exc}")
        variants.append((name, overrides))
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError:
        parser.error(f"--seeds: expected seeds and ranges such as 5,11-14, got {args.seeds!r}")
    jobs = [(name, overrides, seed, args.inline) for name, overrides in variants for seed in seeds]
    results: dict[str, dict[int, dict[str, float]]] = {name: {} for name, _ in variants}
    with Pool(max(1, args.workers)) as pool:
        for name, seed, metrics in pool.imap_unordered(run_one, jobs):
            results[name][seed] = metrics
    order = "inline (reseed inside the step)" if args.inline else "live order (refine after each step)"
    print(f"LEAP right, {len(seeds)} sequences ({args.seeds}), {order}; means over the sequences")
    print(f"{'variant':28s} {'tip mm':>7s} {'pinch':>7s} {'false':>7s} {'apert':>7s} {'pen mean':>9s} {'deepest':>8s}")
    out = {"seeds": seeds, "inline": args.inline, "variants": {}}
    for name, overrides in variants:
        s = summarize(results[name])
        print(f"{name:28s} {s['tip_err_mm']:7.2f} {100 * s['pinch_success']:6.1f}% {100 * s['false_close']:6.2f}% "
              f"{s['aperture_err_mm']:7.2f} {s['penetration_mm']:9.2f} {s['penetration_deepest_mm']:8.2f}")  # fmt: skip
        out["variants"][name] = {"options": overrides, **s, "per_seed": {str(k): results[name][k] for k in seeds}}
    for name, _ in variants:
        print(f"{name}: pinch success per seed " + " ".join(f"{k}:{100 * results[name][k]['pinch_success']:.0f}" for k in seeds))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
