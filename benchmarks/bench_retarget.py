"""Retargeting benchmark on LEAP (right): time and robot-side fidelity, every system on the same frames.

Sequence (seed 5): one simulated subject, 8 s of free motion at 100 Hz, then a slow
pinch sweep (open → thumb–finger pulp contact → held → open, 1.4 s) for each of
index, middle and ring, twice each with different pinch postures.

Systems, side by side in this one process:

- ``mink``: this plugin (fingertip IK with aperture-preserving pinch);
- ``mink, reseed after the frame``: the same, as ``fsglove teleop`` runs it: the pinch reseed
  left for ``refine`` after the frame's result (the next frame's warm start; its time is in
  the row's, since both run per frame; the frame's own solve alone, what a live command waits
  for, is printed after the table and written as ``command_cpu_p50_ms`` / ``command_cpu_p99_ms``);
- ``joint-copy``: the original software's approach, human joint angles × gains;
- ``dex-retargeting vector`` / ``dexpilot``: dex-retargeting's optimisers on the same
  generated LEAP URDF and tip links, configured as its own ``leap_hand_right*.yml``
  (scaling 1.6, low-pass α 0.2), and again with per-user scaling (robot wrist→tip over
  this user's wrist→tip length). They see the keypoints in the robot base frame through
  the same palm alignment as mink. Installed by the optional extra
  ``fsglove-retarget[compare]``; when it cannot be imported its rows say why.

Time: wall and thread-CPU per frame (p50, p99) of the system's own per-frame call. The
systems run interleaved, frame by frame (each still sees its frames in order, from its own
state), so a shared machine's changing load falls on all of them alike and the ratios hold.
Fidelity: ``fsglove_retarget.metrics.robot_metrics`` on each system's commanded joints
(FK and MuJoCo contacts of the commanded configuration) against ground-truth human
pulp gaps (skinned pulp patches at the true pose) and the documented tip reference
(``MinkRetargeter.reference_targets``). A cohort that departs from the model (β drawn
with 2.5× the prior's spread) is scored for mink as an extra row, and so are four more
subjects (``MORE_SEEDS``, each its own free motion and pinch sweeps; the mean of each figure,
the deepest penetration): one sequence is one draw of where a pinch meets another link.
Each sequence's tip error floor (``metrics.tip_reach_floor``: how far the reference lies from
the nearest tips the robot's joint limits allow) is printed and written as ``_info.tip_floor_mm``:
the part of every system's tip error that is the robot's workspace, not the system.

With ``--callgrind`` it also counts, under valgrind callgrind (deterministic, independent of
load; ``apt-get install -y valgrind``, which ``make bench`` runs), the instructions of mink's
frame's own solve in the live order (``step(frame, refine=False)``, the reseed after it
uncounted) on every 8th frame of the bench subject's sequence, the others run uncounted in
between so each counted frame starts where the live loop would (``command_instructions_per_frame``
in the JSON). Callgrind collects only inside ``functools.partial`` calls
(``--toggle-collect=partial_vectorcall``) and the counted steps are the only such calls the
child makes.

Run: ``python benchmarks/bench_retarget.py [--json PATH] [--callgrind]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from fsglove_sdk.hand import load_hand_model  # noqa: E402
from fsglove_sdk.sim import MotionSpec, generate_motion  # noqa: E402
from fsglove_sdk.sim.pinch import pinch_pose  # noqa: E402

from fsglove_retarget.metrics import robot_metrics, tip_reach_floor  # noqa: E402
from fsglove_retarget.naive import JointCopyRetargeter  # noqa: E402
from fsglove_retarget.retargeter import MinkRetargeter  # noqa: E402
from fsglove_retarget.simulated import hand_frames, pinch_sweep, true_pulp_gaps  # noqa: E402
from fsglove_retarget.targets import wrist_frame_points  # noqa: E402

PINCH_FINGERS = ("index", "middle", "ring")
COMMAND_KEYS = ("command_cpu_p50_ms", "command_cpu_p99_ms")
"""The reseed-after-the-frame rows' CPU of the frame's own solve alone (what a live command waits for)."""
KEYS = ("p50_ms", "p99_ms", "cpu_p50_ms", "cpu_p99_ms", "tip_err_mm", "pinch_success", "false_close", "aperture_err_mm", "penetration_mm")
DEX_LEAP = {"scaling": 1.6, "low_pass_alpha": 0.2}
"""dex-retargeting's own LEAP configs (``configs/teleop/leap_hand_right.yml`` and ``..._dexpilot.yml``)."""
MORE_SEEDS = (31, 32, 33, 34)
"""Seeds of the extra subjects (free motion and pinch sweeps each), not used while tuning."""
LIVE = "mink, reseed after the frame"
MP_TIPS = (4, 8, 12, 16)
"""MediaPipe / OpenPose keypoints of the thumb, index, middle and ring tips (wrist is 0)."""


def sequence(model, betas: np.ndarray, rng: np.random.Generator, free_s: float = 8.0):
    """Poses ``(T, 16, 3)`` and wrist offsets ``(T, 3)``: free motion, then the pinch sweeps."""
    motion = generate_motion(MotionSpec(duration_s=free_s), rng)
    poses, wrist = [motion.pose], [motion.wrist_position]
    for _ in range(2):
        for finger in PINCH_FINGERS:
            pinch = pinch_pose(model, betas, finger, rng, max_iterations=40)
            sweep = pinch_sweep(pinch, np.zeros_like(pinch))
            poses.append(sweep)
            wrist.append(np.repeat(motion.wrist_position[-1:], len(sweep), 0))
    return np.concatenate(poses), np.concatenate(wrist)


def timed(steppers: dict[str, Callable[[object], np.ndarray]], frames: list) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """System → ``(positions (T, J), wall (T,), cpu (T,))``, seconds per frame, the systems interleaved.

    On each frame every system steps once, starting from a different one each frame, so no
    system always runs right after another's cache traffic.
    """
    names = list(steppers)
    out = {n: ([], [], []) for n in names}
    for k, f in enumerate(frames):
        for name in names[k % len(names):] + names[: k % len(names)]:
            q, wall, cpu = out[name]
            t0, c0 = time.perf_counter(), time.thread_time()
            q.append(steppers[name](f))
            cpu.append(time.thread_time() - c0)
            wall.append(time.perf_counter() - t0)
    return {n: tuple(np.array(v) for v in out[n]) for n in names}


def base_keypoints(rt: MinkRetargeter, frame) -> np.ndarray:
    """``(21, 3)`` keypoints in the robot base frame, wrist at the origin, through mink's palm alignment (m)."""
    mapping = rt._mapping(frame.hand, frame.betas)
    kp = wrist_frame_points(frame.keypoints, frame.world_q_wrist, frame.keypoints[0])
    return kp @ (rt._geo.world_R_palm @ mapping.palm_R_human).T


def dex_systems(rt: MinkRetargeter, frames: list) -> tuple[dict[str, Callable], str]:
    """dex-retargeting steppers (name → frame → positions in ``rt.hand.joint_names`` order), or ``({}, reason)``."""
    try:
        from dex_retargeting.retargeting_config import RetargetingConfig
    except Exception as exc:  # ImportError, or a broken native dependency (pinocchio, nlopt)
        return {}, f"dex-retargeting not importable ({type(exc).__name__}: {exc}); install fsglove-retarget[compare]"
    hand = rt.hand
    tips = [rt.config.finger(f).tip_link for f in ("thumb", *PINCH_FINGERS)]
    # Per-user scaling: the robot's wrist→tip distance over this user's, mean over the four fingers.
    kp0 = base_keypoints(rt, frames[0])
    from fsglove_retarget.robot import tip_positions

    robot_tips = tip_positions(hand, hand.neutral)
    robot_len = np.mean([np.linalg.norm(robot_tips[f]) for f in ("thumb", *PINCH_FINGERS)])
    rest = rt._mapping(frames[0].hand, frames[0].betas).skeleton.rest_keypoints
    user_scale = float(robot_len / np.mean(np.linalg.norm(rest[list(MP_TIPS)], axis=1)))
    index = {n: i for i, n in enumerate(hand.joint_names)}
    out = {}
    for kind in ("vector", "dexpilot"):
        for label, scale in (("default", DEX_LEAP["scaling"]), ("user", user_scale)):
            common = dict(urdf_path=str(hand.config.urdf), scaling_factor=scale, low_pass_alpha=DEX_LEAP["low_pass_alpha"])
            if kind == "vector":
                cfg = RetargetingConfig(type="vector", target_origin_link_names=["base"] * 4, target_task_link_names=tips,
                                        target_link_human_indices=np.array([[0, 0, 0, 0], list(MP_TIPS)]), **common)  # fmt: skip
            else:
                cfg = RetargetingConfig(type="DexPilot", wrist_link_name="base", finger_tip_link_names=tips, **common)
            seq = cfg.build()
            order = np.array([seq.joint_names.index(n) for n in hand.joint_names])
            origin, task = seq.optimizer.target_link_human_indices

            def step(frame, seq=seq, order=order, origin=origin, task=task) -> np.ndarray:
                kp = base_keypoints(rt, frame)
                return seq.retarget(kp[task] - kp[origin])[order]

            name = "dex-retargeting vector" if kind == "vector" else "dex-retargeting dexpilot"
            out[f"{name} ({'scale 1.6' if label == 'default' else f'user scale {user_scale:.2f}'})"] = step
    return out, ""


def score(rt_ref: MinkRetargeter, positions: np.ndarray, gaps: np.ndarray, targets: np.ndarray) -> dict:
    return robot_metrics(rt_ref.hand, positions, gaps, PINCH_FINGERS, targets, rt_ref.options.aperture_scale)


def run(model, betas: np.ndarray, rng: np.random.Generator, with_baselines: bool) -> tuple[dict[str, dict], dict]:
    poses, wrist = sequence(model, betas, rng)
    frames = hand_frames(model, betas, poses, wrist)
    gaps = true_pulp_gaps(model, betas, poses, PINCH_FINGERS)
    mink_rt = MinkRetargeter("leap_right", model)
    ref = MinkRetargeter("leap_right", model)
    names = list(ref.hand.tip_sites)
    targets = np.array([[r[n] for n in names] for r in (ref.reference_targets(f) for f in frames)])
    live_rt = MinkRetargeter("leap_right", model)

    command_cpu: list[float] = []

    def live(frame) -> np.ndarray:
        c0 = time.thread_time()
        result = live_rt.step(frame, refine=False)
        command_cpu.append(time.thread_time() - c0)
        live_rt.refine()
        return result.positions

    steppers: dict[str, Callable] = {"mink (this plugin)": lambda f: mink_rt.step(f).positions, LIVE: live}
    skipped = ""
    if with_baselines:
        naive = JointCopyRetargeter(mink_rt.hand, model)
        steppers["joint-copy baseline"] = naive.positions
        dex, skipped = dex_systems(mink_rt, frames)
        steppers.update(dex)
    rows = {}
    for name, (q, wall, cpu) in timed(steppers, frames).items():
        m = score(ref, q, gaps, targets)
        rows[name] = {
            "p50_ms": 1e3 * float(np.percentile(wall, 50)), "p99_ms": 1e3 * float(np.percentile(wall, 99)),
            "cpu_p50_ms": 1e3 * float(np.percentile(cpu, 50)), "cpu_p99_ms": 1e3 * float(np.percentile(cpu, 99)),
            **{k: m[k] for k in ("tip_err_mm", "pinch_success", "false_close", "aperture_err_mm", "penetration_mm")},
            "gap_curve": m["gap_curve"], "n_touch": m["n_touch"], "n_open": m["n_open"],
        }  # fmt: skip
    # The frame's own solve is what a live command waits for; the reseed runs after the command.
    rows[LIVE]["command_cpu_p50_ms"] = 1e3 * float(np.percentile(command_cpu, 50))
    rows[LIVE]["command_cpu_p99_ms"] = 1e3 * float(np.percentile(command_cpu, 99))
    info = {"frames": len(frames), "skipped": skipped, "touch_pair_frames": rows["mink (this plugin)"]["n_touch"],
            "open_pair_frames": rows["mink (this plugin)"]["n_open"],
            "tip_floor_mm": 1e3 * float(np.nanmean(tip_reach_floor(ref.hand, targets)))}  # fmt: skip
    return rows, info


CALLGRIND_STRIDE = 8
"""Every this many frames, one is counted under callgrind."""


def _callgrind_child() -> None:
    """The bench subject's sequence in the live order; every ``CALLGRIND_STRIDE``-th step through a partial."""
    model = load_hand_model("right")
    rng = np.random.default_rng(5)
    betas = rng.normal(0.0, 1.0, 10)
    poses, wrist = sequence(model, betas, rng)
    frames = hand_frames(model, betas, poses, wrist)
    rt = MinkRetargeter("leap_right", model)
    rt.prepare()
    counted = functools.partial(rt.step)
    n = 0
    for k, frame in enumerate(frames):
        if k % CALLGRIND_STRIDE == 0:
            counted(frame, refine=False)
            n += 1
        else:
            rt.step(frame, refine=False)
        rt.refine()
    print(f"BENCH {n}", file=sys.stderr)


def command_instructions() -> float | None:
    """Instructions per counted frame of mink's own solve (``_callgrind_child``), or ``None`` without valgrind."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        return None
    with tempfile.TemporaryDirectory() as folder:
        out = os.path.join(folder, "cg.out")
        cmd = [valgrind, "--tool=callgrind", "--collect-atstart=no", "--toggle-collect=partial_vectorcall",
               f"--callgrind-out-file={out}", sys.executable, __file__, "--_callgrind-child"]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"callgrind run failed ({proc.returncode}): {proc.stderr[-2000:]}")
        with open(out, encoding="utf-8", errors="replace") as fh:
            total = int(re.search(r"^(?:summary|totals):\s*(\d+)", fh.read(), re.M).group(1))
    frames = int(next(line.split()[1] for line in proc.stderr.splitlines() if line.startswith("BENCH ")))
    return total / frames


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="write the per-system results as JSON")
    parser.add_argument("--callgrind", action="store_true", help="also count the instructions of mink's own solve (valgrind)")
    parser.add_argument("--_callgrind-child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args._callgrind_child:
        _callgrind_child()
        return 0
    model = load_hand_model("right")
    rng = np.random.default_rng(5)
    rows, info = run(model, rng.normal(0.0, 1.0, 10), rng, with_baselines=True)
    cohort, cohort_info = run(model, 2.5 * rng.normal(0.0, 1.0, 10), rng, with_baselines=False)
    rows["mink, cohort β ~ N(0, 2.5²)"] = cohort["mink (this plugin)"]
    rows[f"{LIVE}, cohort"] = cohort[LIVE]
    # One sequence is one draw of where a pinch meets another link: four more subjects, never
    # used to tune the retargeter, give the spread (mean of each figure; penetration: the deepest).
    more_runs = [run(model, r.normal(0.0, 1.0, 10), r, with_baselines=False) for r in (np.random.default_rng(s) for s in MORE_SEEDS)]
    runs = [rows_ for rows_, _ in more_runs]
    info["tip_floor_mm"] = {"bench subject": info["tip_floor_mm"], "cohort": cohort_info["tip_floor_mm"],
                            f"{len(runs)} more subjects (mean)": float(np.mean([i["tip_floor_mm"] for _, i in more_runs]))}  # fmt: skip
    for name, label in (("mink (this plugin)", "mink"), (LIVE, LIVE)):
        more = [r[name] for r in runs]
        rows[f"{label}, {len(more)} more subjects (mean)"] = {
            **{k: float(np.mean([m[k] for m in more])) for k in KEYS if k != "penetration_mm"},
            "penetration_mm": max(m["penetration_mm"] for m in more),
            **{k: float(np.mean([m[k] for m in more])) for k in COMMAND_KEYS if k in more[0]},
            "gap_curve": [(lo, hi, float(np.mean([m["gap_curve"][i][2] for m in more])), sum(m["gap_curve"][i][3] for m in more))
                          for i, (lo, hi, _, _) in enumerate(more[0]["gap_curve"])],
        }  # fmt: skip
    print(f"LEAP right, {info['frames']} frames (8 s free motion + 6 pinch sweeps), one thread; "
          f"{info['touch_pair_frames']} touching and {info['open_pair_frames']} open (> 25 mm) thumb–finger pair-frames")  # fmt: skip
    head = f"{'system':42s} {'p50':>6s} {'p99':>6s} {'cpu50':>6s} {'cpu99':>6s} {'tip mm':>7s} {'pinch':>6s} {'false':>6s} {'apert':>6s} {'pen mm':>7s}"
    print(head)
    for name, r in rows.items():
        print(f"{name:42s} {r['p50_ms']:6.2f} {r['p99_ms']:6.2f} {r['cpu_p50_ms']:6.2f} {r['cpu_p99_ms']:6.2f} {r['tip_err_mm']:7.1f} "
              f"{100 * r['pinch_success']:5.0f}% {100 * r['false_close']:5.1f}% {r['aperture_err_mm']:6.1f} {r['penetration_mm']:7.1f}")  # fmt: skip
    if info["skipped"]:
        print(f"{'dex-retargeting':42s} skipped: {info['skipped']}")
    print("tip error floor, mm (the reference's distance from the nearest tips the joint limits allow; "
          "metrics.tip_reach_floor): " + ", ".join(f"{k} {v:.1f}" for k, v in info["tip_floor_mm"].items()))
    for name, r in rows.items():
        if "command_cpu_p50_ms" in r:
            print(f"{name}: the frame's own solve, before the reseed (what a live command waits for), CPU p50 / p99 "
                  f"{r['command_cpu_p50_ms']:.2f} / {r['command_cpu_p99_ms']:.2f} ms")  # fmt: skip
    mink_cpu = rows["mink (this plugin)"]["cpu_p50_ms"]
    for name, r in rows.items():
        if name.startswith("dex-retargeting"):
            print(f"CPU p50 ratio {name} / mink: {r['cpu_p50_ms'] / mink_cpu:.1f}×")
    print("pad gap (median, mm) by human pulp gap bin, mm:")
    bins = rows["mink (this plugin)"]["gap_curve"]
    print(f"{'system':42s} " + " ".join(f"{f'{lo:.0f}-{hi:.0f}':>6s}" for lo, hi, _, _ in bins))
    for name, r in rows.items():
        print(f"{name:42s} " + " ".join(f"{med:6.1f}" for _, _, med, _ in r["gap_curve"]))
    if args.callgrind:
        instructions = command_instructions()
        if instructions is None:
            print("valgrind not installed (apt-get install -y valgrind): instruction count skipped")
        else:
            info["command_instructions_per_frame"] = instructions
            print(f"mink's own solve, live order, under callgrind: {instructions / 1e6:.2f} M instructions per frame "
                  f"(every {CALLGRIND_STRIDE}th frame of the bench subject)")  # fmt: skip
    if args.json:
        out = {name: {k: r[k] for k in KEYS + COMMAND_KEYS if k in r} for name, r in rows.items()}
        out["_info"] = info
        if info["skipped"]:
            out["dex-retargeting"] = {"skipped": info["skipped"]}
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
