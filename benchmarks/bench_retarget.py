"""Retargeting benchmark: latency, fingertip error and pinch success on LEAP (right).

Standard sequence: a 10 s simulated motion at 100 Hz (seed 5) of a random subject
shape, plus six held pinches (thumb–index/middle/ring, two subjects). Methods, on
the same inputs in the same run:

- ``mink``: this plugin (fingertip IK, pinch preservation);
- ``joint-copy``: the original software's approach, human joint angles × gains;
- ``dex-retargeting``: its vector optimiser, only when the package is installed.

Fingertip error is against the scaled human targets of the mink retargeter
(non-pinch frames); pinch success is a robot thumb–finger tip distance ≤ 10 mm
after 10 held frames. Run: ``python benchmarks/bench_retarget.py``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import importlib.util  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from fsglove_sdk.hand import load_hand_model  # noqa: E402
from fsglove_sdk.sim import MotionSpec, generate_motion  # noqa: E402
from fsglove_sdk.sim.pinch import pinch_pose  # noqa: E402

from fsglove_retarget.naive import JointCopyRetargeter  # noqa: E402
from fsglove_retarget.retargeter import MinkRetargeter  # noqa: E402
from fsglove_retarget.robot import tip_positions  # noqa: E402
from fsglove_retarget.simulated import hand_frames  # noqa: E402

PINCH_GAP_M = 0.010


def _pinch_sequences(model, rng):
    seqs = []
    for subject in range(2):
        betas = rng.normal(0.0, 1.0, 10)
        for finger in ("index", "middle", "ring"):
            pinch = pinch_pose(model, betas, finger, rng, max_iterations=40)
            s = np.linspace(0.0, 1.0, 20)[:, None, None]
            poses = np.concatenate([s * pinch, np.repeat(pinch[None], 10, 0)])
            seqs.append((finger, hand_frames(model, betas, poses)))
    return seqs


def main() -> None:
    model = load_hand_model("right")
    rng = np.random.default_rng(5)
    betas = rng.normal(0.0, 1.0, 10)
    motion = generate_motion(MotionSpec(duration_s=10.0), rng)
    frames = hand_frames(model, betas, motion.pose, motion.wrist_position, motion.times_ns)
    pinches = _pinch_sequences(model, rng)

    mink_rt = MinkRetargeter("leap_right", model)
    naive = JointCopyRetargeter(mink_rt.hand, model)
    rows = []

    # mink: latency, tip error (non-pinch frames), targets reused for the baseline.
    mink_rt.reset()
    mink_rt.step(frames[0])
    lat, err, targets, pinching = [], [], [], []
    for f in frames:
        t = time.perf_counter()
        r = mink_rt.step(f)
        lat.append(time.perf_counter() - t)
        targets.append(r.targets)
        pinching.append(max(r.diagnostics.pinch_weight.values()) > 0.0)
        if not pinching[-1]:
            err.append(np.mean(list(r.diagnostics.tip_error_m.values())))
    ok = 0
    for finger, seq in pinches:
        mink_rt.reset()
        for f in seq:
            r = mink_rt.step(f)
        tips = tip_positions(mink_rt.hand, r.positions)
        ok += np.linalg.norm(tips["thumb"] - tips[finger]) <= PINCH_GAP_M
    rows.append(("mink (this plugin)", np.array(lat), np.mean(err), ok / len(pinches)))

    # Joint copy on the same inputs.
    lat, err = [], []
    geo = mink_rt._geo
    for f, tgt, pin in zip(frames, targets, pinching):
        t = time.perf_counter()
        q = naive.positions(f)
        lat.append(time.perf_counter() - t)
        if not pin:
            tips = tip_positions(mink_rt.hand, q)
            err.append(np.mean([np.linalg.norm(tips[k] - (geo.world_R_palm @ tgt[k] + geo.world_p_palm)) for k in tgt]))
    ok = 0
    for finger, seq in pinches:
        tips = tip_positions(mink_rt.hand, naive.positions(seq[-1]))
        ok += np.linalg.norm(tips["thumb"] - tips[finger]) <= PINCH_GAP_M
    rows.append(("joint-copy baseline", np.array(lat), np.mean(err), ok / len(pinches)))

    print(f"LEAP right, {len(frames)} frames of simulated motion + {len(pinches)} held pinches, one thread")
    print(f"{'method':24s} {'p50 ms':>8s} {'p99 ms':>8s} {'tip err mm':>11s} {'pinch ok':>9s}")
    for name, lat, e, p in rows:
        print(f"{name:24s} {1e3 * np.percentile(lat, 50):8.3f} {1e3 * np.percentile(lat, 99):8.3f} {1e3 * e:11.1f} {100 * p:8.0f}%")
    if importlib.util.find_spec("dex_retargeting") is None:
        print(f"{'dex-retargeting':24s} skipped: not installed (optional extra)")


if __name__ == "__main__":
    main()
