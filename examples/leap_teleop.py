"""Drive a LEAP hand in MuJoCo from the simulated glove: calibrate, track, retarget, simulate.

The simulated user calibrates, moves freely, then pinches thumb to index, middle and ring.
Their glove frames are calibrated into MANO hand frames, the ``mink`` retargeter (found
through the plugin registry) turns each into LEAP joint positions, and those drive the
position servos of a MuJoCo LEAP hand stepped at 500 Hz. During each held pinch it reports
the commanded thumb–finger pad gap (surface to surface, from FK of the commanded joints), the
pad gap in the simulation and whether the pads touch there.

Run: ``python examples/leap_teleop.py`` (needs the fsglove-retarget plugin).
"""

from __future__ import annotations

import mujoco
import numpy as np

from fsglove_sdk.calibration.calibrate import calibrate
from fsglove_sdk.calibration.session import CalibrationSession
from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand_stream import HandTracker
from fsglove_sdk.registry import load
from fsglove_sdk.sim.calibration_user import session_motion, subject_betas
from fsglove_sdk.sim.imu_model import draw_wearing, get_profile
from fsglove_sdk.sim.offline import glove_frames_from_motion

PINCHES = ("index", "middle", "ring")
SUBSTEPS = 5
"""MuJoCo steps (2 ms) per 100 Hz glove frame."""


def leap_simulation(retargeter) -> tuple[mujoco.MjModel, mujoco.MjData, np.ndarray]:
    """The retargeter's robot with a damped position servo (5 N·m/rad) on every joint; returns the model, data and each joint's actuator."""
    from fsglove_retarget.robot import build_spec

    spec, _ = build_spec(retargeter.config)
    spec.option.timestep = 0.002
    spec.option.gravity = [0.0, 0.0, 0.0]  # the hand is mounted; the servos hold it either way
    # Implicit damping and a little rotor inertia keep stiff servos on light links stable at 2 ms.
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for name in retargeter.joint_names():
        spec.joint(name).armature = 1e-3
        spec.add_actuator(name=f"servo_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gainprm=[5.0] + [0.0] * 9, biastype=mujoco.mjtBias.mjBIAS_AFFINE, biasprm=[0.0, -5.0, -0.05] + [0.0] * 7)  # fmt: skip
    # The generated primitive links overlap the palm box near their bases; fingers still touch each other.
    palm = retargeter.config.palm_link
    for body in spec.bodies:
        if body.name not in ("world", palm):
            spec.add_exclude(bodyname1=palm, bodyname2=body.name)
    model = spec.compile()
    actuator = np.array([model.actuator(f"servo_{n}").id for n in retargeter.joint_names()])
    return model, mujoco.MjData(model), actuator


def pad_contact_m(model: mujoco.MjModel, data: mujoco.MjData, site_a: int, site_b: int) -> float | None:
    """Deepest contact between the fingertips holding two tip sites (negative: pressing), m; ``None`` when apart.

    A fingertip is the site's body and its parent (the tip link is a fixed child of the distal link).
    """
    tips = [{int(model.site_bodyid[s]), int(model.body_parentid[model.site_bodyid[s]])} for s in (site_a, site_b)]
    dists = []
    for c in data.contact[: data.ncon]:
        a, b = int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])
        if (a in tips[0] and b in tips[1]) or (a in tips[1] and b in tips[0]):
            dists.append(float(c.dist))
    return min(dists) if dists else None


def main(seed: int = 3, free_s: float = 2.0) -> dict[str, dict[str, float]]:
    """Run the whole chain; returns finger → medians over its held pinch.

    Keys: ``commanded_m`` (thumb–finger pad gap of the retargeted joint positions, negative:
    interpenetrating), ``mujoco_m`` (the pad gap in the simulation) and ``contact`` (fraction of
    frames the two fingertip pads touch in MuJoCo).
    """
    from fsglove_retarget.metrics import commanded_kinematics

    model = load_hand_model("right")
    motion, spans, _ = session_motion(model, subject_betas(seed), seed, free_s)
    rng = np.random.default_rng(seed)
    frames, _ = glove_frames_from_motion(motion, draw_wearing(get_profile("hi229"), rng, "right"), "hi229", rng)
    print(f"simulated glove: {len(frames)} frames ({len(frames) / 100:.1f} s): calibration, {free_s:.0f} s free motion, pinches")

    session = CalibrationSession()
    start = next(i + 1 for i, frame in enumerate(frames) if (session.feed(frame), session.complete)[1])
    result = calibrate(session.capture, model)
    print(f"calibrated from {start} frames in {result.compute_ms:.0f} ms")

    retargeter = load("fsglove.retargeters", "mink")("leap_right", model)
    sim_model, data, actuator = leap_simulation(retargeter)
    tip_site = {f: sim_model.site(f"{f}_tip").id for f in ("thumb", *PINCHES)}
    pad = {f: sim_model.geom(f"{f}_pad").id for f in ("thumb", *PINCHES)}
    print(f"retargeter {retargeter.name!r} → MuJoCo LEAP ({sim_model.nu} position servos, {SUBSTEPS} steps a frame)")

    held = {f: spans[f"heldout_pinch_{f}"] for f in PINCHES}
    seen: dict[str, list[tuple[float, float, bool]]] = {f: [] for f in PINCHES}
    tracker = HandTracker(result.profile, model)
    for i, hand_frame in enumerate(tracker.stream(frames[start:]), start):
        q = retargeter.step(hand_frame).positions
        data.ctrl[actuator] = q
        for _ in range(SUBSTEPS):
            mujoco.mj_step(sim_model, data)
        for f, (a, b) in held.items():
            if a + 30 <= i < b:  # settled into the hold
                commanded = commanded_kinematics(retargeter.hand, q[None], PINCHES)["pad_gap"][0, PINCHES.index(f)]
                sim_gap = mujoco.mj_geomDistance(sim_model, data, pad["thumb"], pad[f], 0.1, None)
                touching = pad_contact_m(sim_model, data, tip_site["thumb"], tip_site[f]) is not None
                seen[f].append((float(commanded), float(sim_gap), touching))
    out = {}
    for f, rows in seen.items():
        commanded, sim, touching = (np.array(c) for c in zip(*rows))
        out[f] = {"commanded_m": float(np.median(commanded)), "mujoco_m": float(np.median(sim)), "contact": float(touching.mean())}
        print(f"pinch thumb–{f:6s}: commanded pad gap {1e3 * out[f]['commanded_m']:4.1f} mm; MuJoCo pad gap "
              f"{1e3 * out[f]['mujoco_m']:4.1f} mm, pads touching in {100 * out[f]['contact']:.0f} % of {len(rows)} frames")  # fmt: skip
    return out


if __name__ == "__main__":
    main()
