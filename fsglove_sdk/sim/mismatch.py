"""A simulated subject who departs from the calibration's model: the mismatch cohort.

The ideal cohort generates data from exactly the model the solvers assume (the model's
anatomical joint frames, perfect hinges, no MCP twist, independent hold imprecision,
constant per-IMU headings, contacts at the model's pulp vertices). Here each subject draws
its own departures, one family at a time or all together (``MismatchSpec.only``):

- ``hinge_axes``: the subject's joint frames are the model's tilted per joint and axis
  (PIP/DIP/thumb MCP-IP by ``hinge_tilt_deg``, the other finger joints by ``frame_tilt_deg``),
  so the true flexion axes are not the model's;
- ``coupling``: twist and spread move with bend (``coupling_rad_per_rad`` per joint, the
  finger MCPs' twist included);
- ``posture``: the finger imprecision of the three reference holds is largely shared across
  them (``posture_shared_fraction`` of its variance) and the fingers relax into flexion in
  the two holds in the air (``air_flexion_deg``);
- ``soft_tissue``: the mountings tilt with flexion by ``soft_tissue_deg`` (ideal: 2°);
- ``heading_drift``: each IMU's heading drifts linearly over the whole session
  (gyro-bias residual), continuous from the calibration into use;
- ``magnetic``: 9-axis headings err with the IMU's own heading (one- and two-cycle compass
  deviation from hard and soft iron near the hand);
- ``six_axis``: 6-axis mode: arbitrary initial headings, faster drift, no magnetometer;
- ``contacts``: the pinches touch at points shifted from the model's pulp vertices and the
  ruler measurements err by up to ``ruler_error_mm`` (ideal: 2 mm);
- ``bone_lengths``: every finger link is longer or shorter than the model's shape space can
  say (``bone_length_sd``, a fraction per link): the subject's pinches, ruler and meshes come
  from its own skeleton, which no β reproduces.

Where the default magnitudes come from (each is a parameter):

- Hinge axes: finger IP flexion axes are oblique to the bones and differ between people by
  several degrees (Hess et al. 2013, "3D analysis of the proximal interphalangeal joint
  kinematics during flexion", Comput Math Methods Med, helical axes of PIP flexion;
  Hollister et al. 1995, Clin Orthop Relat Res 320, thumb IP/MCP axes). σ = 3° per axis
  is our reading of "several degrees"; the model's frames come from a mean skeleton.
- Coupling: the same PIP study reports axial rotation and ab/adduction accompanying
  flexion of a few degrees over the range; 0.04 rad/rad (≈ 4° over 100° of flexion, 1σ)
  is of that order. An assumption, not a fitted value.
- Posture: a person holding "fingers straight" three times in a row repeats their own
  habitual posture; shared fraction 0.7 and 3° extra flexion in the air (gravity and
  relaxed flexor tone, unsupported) are assumptions, chosen so the hold error keeps
  the ideal cohort's total σ.
- Soft tissue: skin and glove fabric slide over the dorsal phalanges with flexion; 6° at
  full flexion is three times the ideal cohort's 2° (an assumption of the magnitude of
  skin-marker artefact reported for the fingers; no bone-pin study of glove IMUs exists).
- Heading drift: a residual gyro bias of 0.02°/s after the filter's on-line estimate
  (consumer MEMS class) is 1.2°/min; σ = 1°/min per IMU, 3°/min in 6-axis mode.
- Magnetic: indoor heading errors of several degrees that depend on the sensor's
  orientation and position (de Vries et al. 2009, "Magnetic distortion in motion labs,
  implications for validating inertial magnetic sensors", Gait & Posture 29:535-541);
  amplitude σ = 1° per harmonic component (a few degrees peak over all headings).
- Contacts: a pulp pad is ~10 mm wide; pinch contact points shifted by σ = 3 mm and a
  self-measured hand length off by up to ±4 mm are assumptions.

- Bone lengths: phalanx length proportions vary between people by a few percent beyond what
  overall hand size explains (Buryanov & Kotiuk 2010, "Proportions of hand segments", Int J
  Morphol 28(3):755-758); a 10-component shape space captures the common part, so σ = 3 % per
  link of residual length is an assumption of that order.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from fsglove_sdk.hand.anatomy import BEND, anatomical_to_pose
from fsglove_sdk.hand.model_data import FINGER_JOINTS, FINGERS, HandModelData
from fsglove_sdk.rotations import axis_angle_to_matrix
from fsglove_sdk.sim.motion import Motion

HINGES = np.array([2, 3, 5, 6, 8, 9, 11, 12, 14, 15])
"""PIP, DIP, thumb MCP and IP: the joints the pose solver treats as near-hinges."""
FINGER_MCPS = np.array([1, 4, 7, 10])

FAMILIES = ("hinge_axes", "coupling", "posture", "soft_tissue", "heading_drift", "magnetic", "six_axis", "contacts",
            "bone_lengths")
"""The departure families of ``MismatchSpec`` (``six_axis`` replaces ``magnetic``)."""

_FAMILY_FIELDS = {
    "hinge_axes": ("hinge_tilt_deg", "frame_tilt_deg"),
    "coupling": ("coupling_rad_per_rad",),
    "posture": ("posture_shared_fraction", "air_flexion_deg"),
    "soft_tissue": ("soft_tissue_deg",),
    "heading_drift": ("heading_drift_deg_per_min",),
    "magnetic": ("magnetic_deviation_deg",),
    "six_axis": ("six_axis",),
    "contacts": ("pinch_shift_mm", "ruler_error_mm"),
    "bone_lengths": ("bone_length_sd",),
}


@dataclass(frozen=True)
class MismatchSpec:
    """Magnitudes of a subject's departures from the solvers' model (sources: module docstring).

    Attributes:
        hinge_tilt_deg: σ per axis of the tilt of each PIP/DIP/thumb MCP-IP joint frame, deg.
        frame_tilt_deg: σ per axis of the tilt of the other finger joint frames, deg.
        coupling_rad_per_rad: σ of the twist and of the spread per radian of bend, per joint.
        posture_shared_fraction: Fraction of the hold imprecision's variance shared by the three holds.
        air_flexion_deg: Mean extra bend of every finger joint in the x- and y-rotation holds, deg.
        soft_tissue_deg: Mounting tilt at full flexion, deg (the ideal cohort's 2° when off).
        heading_drift_deg_per_min: σ of each IMU's linear heading drift rate over the session, deg/min.
        magnetic_deviation_deg: σ of the one- and two-cycle compass deviation amplitudes, deg (9-axis).
        six_axis: 6-axis mode: headings uniform on the circle, drift ``six_axis_drift_deg_per_min``, no deviation.
        six_axis_drift_deg_per_min: σ of the drift rate in 6-axis mode, deg/min.
        pinch_shift_mm: σ per axis of the shift of each pinch's true contact patches, mm.
        ruler_error_mm: The ruler measurements err uniformly within ± this, mm (ideal: 2).
        bone_length_sd: σ of each finger link's length relative to the model's, a fraction.
    """

    hinge_tilt_deg: float = 3.0
    frame_tilt_deg: float = 2.0
    coupling_rad_per_rad: float = 0.04
    posture_shared_fraction: float = 0.7
    air_flexion_deg: float = 3.0
    soft_tissue_deg: float = 6.0
    heading_drift_deg_per_min: float = 1.0
    magnetic_deviation_deg: float = 1.0
    six_axis: bool = False
    six_axis_drift_deg_per_min: float = 3.0
    pinch_shift_mm: float = 3.0
    ruler_error_mm: float = 4.0
    bone_length_sd: float = 0.03

    @classmethod
    def off(cls) -> "MismatchSpec":
        """Every departure off: the ideal cohort's values."""
        return cls(
            hinge_tilt_deg=0.0, frame_tilt_deg=0.0, coupling_rad_per_rad=0.0, posture_shared_fraction=0.0, air_flexion_deg=0.0,
            soft_tissue_deg=2.0, heading_drift_deg_per_min=0.0, magnetic_deviation_deg=0.0, six_axis=False,
            six_axis_drift_deg_per_min=3.0, pinch_shift_mm=0.0, ruler_error_mm=2.0, bone_length_sd=0.0,
        )  # fmt: skip

    @classmethod
    def only(cls, family: str) -> "MismatchSpec":
        """The default magnitude of ``family`` alone (``FAMILIES``), everything else off."""
        if family not in _FAMILY_FIELDS:
            raise ValueError(f"unknown mismatch family {family!r}; known: {', '.join(FAMILIES)}")
        default, off = cls(), cls.off()
        if family == "six_axis":
            return replace(off, six_axis=True)
        return replace(off, **{name: getattr(default, name) for name in _FAMILY_FIELDS[family]})

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class SubjectMismatch:
    """One subject's draws under a ``MismatchSpec``.

    Attributes:
        spec: The magnitudes.
        frame_tilt: ``(16, 3, 3)`` rotation applied to each model joint frame (subject frame = tilt · model frame).
        coupling: ``(16, 2)`` twist and spread per radian of bend.
        drift_rad_per_s: ``(16,)`` linear heading drift rate, rad/s.
        deviation_rad: ``(16, 2, 2)`` compass deviation (sin, cos) amplitudes of the 1st and 2nd harmonic, rad.
        headings_rad: ``(16,)`` initial headings replacing the wearing's (6-axis), or None.
        pinch_shift_m: ``(2, 3)`` shift of the thumb's and the finger's contact patch, m.
        link_scale: ``(16,)`` length of each joint's link relative to the model's (1 for the palm).
    """

    spec: MismatchSpec
    frame_tilt: np.ndarray
    coupling: np.ndarray
    drift_rad_per_s: np.ndarray
    deviation_rad: np.ndarray
    headings_rad: np.ndarray | None
    pinch_shift_m: np.ndarray
    link_scale: np.ndarray


def draw_mismatch(spec: MismatchSpec, seed: int) -> SubjectMismatch:
    """Subject ``seed``'s departures (its own random stream: the ideal draws are unchanged)."""
    rng = np.random.default_rng([seed, 0x3157A7C])
    d = np.deg2rad
    tilt = np.zeros((16, 3))
    fingers = np.array([j for chain in FINGER_JOINTS.values() for j in chain])
    tilt[fingers] = rng.normal(0.0, d(spec.frame_tilt_deg), (len(fingers), 3))
    tilt[HINGES] = rng.normal(0.0, d(spec.hinge_tilt_deg), (len(HINGES), 3))
    coupling = np.zeros((16, 2))
    coupling[fingers] = rng.normal(0.0, spec.coupling_rad_per_rad, (len(fingers), 2))
    if spec.six_axis:
        drift = rng.normal(0.0, d(spec.six_axis_drift_deg_per_min) / 60.0, 16)
        deviation = np.zeros((16, 2, 2))
        headings = rng.uniform(-np.pi, np.pi, 16)
    else:
        drift = rng.normal(0.0, d(spec.heading_drift_deg_per_min) / 60.0, 16)
        deviation = rng.normal(0.0, d(spec.magnetic_deviation_deg), (16, 2, 2))
        headings = None
    shift = rng.normal(0.0, spec.pinch_shift_mm * 1e-3 / np.sqrt(3.0), (2, 3))
    link_scale = np.ones(16)
    # Drawn last: the earlier families' draws stay as they were.
    link_scale[1:] = np.clip(1.0 + rng.normal(0.0, spec.bone_length_sd, 15), 0.8, 1.2)
    return SubjectMismatch(spec, axis_angle_to_matrix(tilt), coupling, drift, deviation, headings, shift, link_scale)


def subject_frames(frames: np.ndarray, mismatch: SubjectMismatch) -> np.ndarray:
    """``(16, 3, 3)`` the subject's own anatomical joint frames (the model's, tilted)."""
    return mismatch.frame_tilt @ frames


def coupled_angles(angles: np.ndarray, mismatch: SubjectMismatch) -> np.ndarray:
    """``(..., 16, 3)`` intended anatomical angles with the subject's twist/spread-with-bend coupling added."""
    out = np.array(angles, dtype=float, copy=True)
    bend = out[..., 1:, BEND]
    out[..., 1:, 0] += mismatch.coupling[1:, 0] * bend
    out[..., 1:, 1] += mismatch.coupling[1:, 1] * bend
    return out


def apply_anatomy(motion: Motion, frames: np.ndarray, mismatch: SubjectMismatch) -> Motion:
    """``motion`` as the subject performs it: its intended angles through the subject's frames and coupling.

    Args:
        motion: Built with the model's ``frames`` (its ``angles`` are what the subject means to do).
        frames: ``(16, 3, 3)`` the model's anatomical frames.
        mismatch: The subject's draws.

    Returns:
        The same motion with ``pose`` replaced (angles, times, wrist unchanged).
    """
    pose = anatomical_to_pose(coupled_angles(motion.angles, mismatch), subject_frames(frames, mismatch), motion.hand)
    pose[:, 0] = motion.pose[:, 0]
    return replace(motion, pose=pose)


def heading_error(mismatch: SubjectMismatch):
    """``(t_s (T,), imuworld_R_imu (T, 16, 3, 3)) → (T, 16)`` extra heading of each IMU world, rad.

    Linear drift over session time plus compass deviation: a function of the IMU's own
    heading ψ (its forward axis projected on the horizontal), ``Σ_k a_k sin kψ + b_k cos kψ``.
    """

    def extra(t_s: np.ndarray, imuworld_R_imu: np.ndarray) -> np.ndarray:
        psi = np.arctan2(imuworld_R_imu[..., 1, 0], imuworld_R_imu[..., 0, 0])
        dev = mismatch.deviation_rad
        out = mismatch.drift_rad_per_s * np.asarray(t_s, dtype=float)[:, None]
        for k in (1, 2):
            out = out + dev[:, k - 1, 0] * np.sin(k * psi) + dev[:, k - 1, 1] * np.cos(k * psi)
        return out

    return extra


def shifted_contact_model(model: HandModelData, betas: np.ndarray, mismatch: SubjectMismatch) -> HandModelData:
    """``model`` whose pulp groups sit where this subject's pinches really touch.

    Each pulp group is replaced by as many vertices of the same distal link, nearest to the
    group's rest-shape centroid moved by the subject's shift (thumb pulp: the first shift,
    the fingers' pulps: the second).
    """
    if not np.any(mismatch.pinch_shift_m):
        return model
    verts = model.v_template + model.shapedirs[..., : len(betas)] @ np.asarray(betas, dtype=float)
    owner = np.argmax(model.weights, axis=1)
    groups = dict(model.vertex_groups)
    for name, idx in model.vertex_groups.items():
        if not name.startswith("pulp_"):
            continue
        idx = np.asarray(idx)
        shift = mismatch.pinch_shift_m[0 if name == "pulp_thumb" else 1]
        target = verts[idx].mean(axis=0) + shift
        link = np.bincount(owner[idx]).argmax()
        candidates = np.flatnonzero(owner == link)
        nearest = candidates[np.argsort(np.linalg.norm(verts[candidates] - target, axis=1))[: len(idx)]]
        groups[name] = np.sort(nearest)
    return replace(model, vertex_groups=groups)


def subject_model(model: HandModelData, mismatch: SubjectMismatch | None) -> HandModelData:
    """``model`` with the subject's own link lengths: its template stretched along each finger link.

    Joint ``j``'s link runs from joint ``j`` to its child (the distal links: to the fingertip
    vertex). The subject's rest joints are the model's with every link scaled by
    ``link_scale``; each vertex moves by its skinning-weighted blend of the links it belongs
    to — the link's joint displacement plus the stretch of its offset along the link axis —
    so the fingers get longer or shorter, never thicker.
    """
    if mismatch is None or np.allclose(mismatch.link_scale, 1.0):
        return model
    v = np.asarray(model.v_template, dtype=float)
    joints = model.J_regressor @ v
    parents = np.asarray(model.parents)
    children = {int(p): j for j, p in enumerate(parents) if p >= 0}
    tips = dict(zip((FINGER_JOINTS[f][-1] for f in FINGERS), v[model.tip_vertices()]))
    scale = mismatch.link_scale
    moved = joints.copy()
    for j in range(1, len(parents)):  # parents come first in MANO's order
        p = parents[j]
        moved[j] = moved[p] + (scale[p] if p > 0 else 1.0) * (joints[j] - joints[p])
    out = np.zeros_like(v)
    for j in range(len(parents)):
        end = joints[children[j]] if j in children else tips.get(j)
        offset = v - joints[j]
        if end is not None and j > 0:
            axis = (end - joints[j]) / np.linalg.norm(end - joints[j])
            offset = offset + (scale[j] - 1.0) * (offset @ axis)[:, None] * axis
        out += model.weights[:, j : j + 1] * (moved[j] + offset)
    return replace(model, v_template=out)
