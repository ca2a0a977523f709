"""Pose calibration: per-IMU world alignment ``A_i`` and installation error ``C_i``.

Measurement model (DESIGN §6)::

    model_R_link_i · C_i = A_i · imuworld_R_imu_i        C_i = link_R_imu,  A_i = model_R_imuworld_i

with ``A_i = A_nominal · Rz(heading_i)``: gravity fixes each IMU world's tilt,
so only its heading about the vertical is unknown. In the three reference poses
every link is (nominally) aligned with the hand, whose orientation in the model
world is ``P_0 = G`` (rest; a pure tilt, its heading defines the model world's),
``P_1`` (x-rotation) and ``P_2`` (y-rotation), all estimated from the data.

During the functional motion, PIP/DIP and the thumb's MCP/IP act as near-hinges
and the finger MCPs do not twist: the twist and spread of those joints, seen
through both neighbouring IMUs, pin down the parts of ``C_i`` the three poses
cannot (DESIGN §6). Each near-hinge's own axis may depart from the model's: it is
estimated too (a prior around the model's) and kept when a likelihood-ratio test
against the model's axes says the data ask for it. Joint limits and weak priors
(mounting near nominal, the x- and y-rotations about roughly their nominal axes)
keep the problem well posed.
Everything is solved as one robust (soft-L1) least-squares problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, HandSide
from fsglove_sdk.calibration.robust_lm import RobustLsqResult, robust_least_squares
from fsglove_sdk.hand.anatomy import JOINT_LIMITS
from fsglove_sdk.hand.model_data import JOINT_PARENTS
from fsglove_sdk.mounting import model_R_imuworld, nominal_link_R_imu
from fsglove_sdk.rotations import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    quat_to_matrix,
)

HINGE_JOINTS = np.array([2, 3, 5, 6, 8, 9, 11, 12, 14, 15])
"""Joints treated as near-hinges during the functional motion (PIP, DIP, thumb MCP and IP)."""
NO_TWIST_JOINTS = np.array([1, 4, 7, 10])
"""Finger MCPs: two degrees of freedom, no twist."""

NOMINAL_POSE_ROTATIONS = np.stack(
    [np.zeros(3), np.array([-np.pi / 2, 0.0, 0.0]), np.array([-np.pi / 2, 0.0, 0.0])]
)
"""Nominal axis-angle of the three reference poses (refined from data; the y-pose's angle is taken from data)."""


GAUGE_SIGMA = np.deg2rad(1.0)
"""Scale of the gauge rows (the mean installation correction), rad. The rows act only along
directions no other residual sees, so the value sets conditioning, not the solution."""


@dataclass(frozen=True)
class PoseSolverOptions:
    """Noise scales (rad) that weight each residual; smaller = trusted more."""

    hold_sigma: float = np.deg2rad(2.0)
    """Finger-pose imprecision in the reference holds."""
    hinge_sigma: float = np.deg2rad(2.5)
    """Twist/spread of a near-hinge joint during the functional motion. 3.5° (for a user's own hinge
    axes, coupling and soft tissue) with ``air_flexion_sigma`` 1.5° measured on development seeds
    100–105: ideal cohort 1.86° → 1.89°, mismatch cohort 4.80° → 4.70° (see ``air_flexion_sigma``)."""
    mcp_twist_sigma: float = np.deg2rad(2.5)
    limit_sigma: float = np.deg2rad(2.0)
    mounting_sigma: float = np.deg2rad(15.0)
    """Prior on the installation error around the nominal mounting."""
    axis_sigma: float = np.deg2rad(10.0)
    """Prior on the x-/y-rotation axes being the model x/y axes."""
    rest_tilt_sigma: float = np.deg2rad(5.0)
    dorsum_hold_sigma: float | None = None
    """Imprecision of the dorsum's own orientation in the holds (None: ``hold_sigma``). With the
    per-joint holds only the dorsum's rows tie the hand's common pitch to the rest hold, and the
    functional motion's priors can turn it when the user departs from the model. An experiment,
    off by default: with 0.5° and ``rest_tilt_sigma`` 1° on development seeds the mismatch cohort's
    dorsum error fell 3.59° → 2.95° (fingertip 9.05 → 8.54 mm), the ideal one's rose 1.71° → 1.84°
    (fingertip 5.12 → 5.66 mm); docs/calibration.md."""
    use_functional: bool = True
    use_priors: bool = True
    shared_heading: bool = False
    """One heading for all IMUs (a single shared ``A``, the original paper's model) instead of one per IMU."""
    max_functional_samples: int = 32
    """Functional-motion frames used, chosen to be far apart in joint space."""
    loss_scale: float = 1.0
    """Residual (in σ) where the soft-L1 loss turns from quadratic to linear."""
    joint_holds: bool | None = None
    """Hold residuals per joint (each IMU against its parent; the wrist IMU against the hand) rather than per
    link against the hand. The user's imprecision is per joint, so per-link residuals along a finger are
    correlated and grow distally; per joint they are independent. None: per joint when the functional
    motion and the priors are used (the three poses alone then leave the solution poorly pinned)."""
    hinge_axis_sigma: float | None = np.deg2rad(3.0)
    """Prior σ (rad, per axis) of each near-hinge joint's own flexion axis around the model's; the axis
    (two tilt angles of the joint frame) is then estimated with the installations from the functional
    motion, and kept when ``hinge_axis_min_gain`` says the data ask for it. None: the model's axes are
    taken as exact. 3° is the mismatch cohort's tilt (docs/calibration.md)."""
    hinge_axis_min_gain: float | None = 18.8
    """Least cost reduction for which the per-user hinge axes are kept over the model's (a likelihood-ratio
    test: were the model's axes right, twice the reduction would be χ² with 20 degrees of freedom, two
    tilts per hinge; 18.8 is half its 99th percentile). None: always keep them. The calibration then
    costs a second solve, warm started from the first."""
    posture_shared_fraction: float = 0.0
    """Fraction of the hold imprecision's variance shared by the three holds (a per-joint random effect:
    the user's own posture, repeated in every hold). 0: independent holds. Used with per-joint holds. An
    experiment, off by default: ρ 0.5 cost the ideal cohort 0.06° and did not help the mismatch one."""
    air_flexion_sigma: float | None = None
    """Prior σ (rad) of each joint's extra bend in the two holds in the air (x- and y-rotation:
    unsupported fingers relax into flexion; the rest hold lies on the table), estimated as one bend per
    joint shared by both holds. None (default): the air holds are taken as straight as the rest hold.
    Used with per-joint holds. Development seeds 100–109 (20 s of free motion, open-v1), 1.5° with
    ``hinge_sigma`` 3.5°: mismatch cohort 5.18° → 4.87°, ideal 1.82° → 1.86°. Off by default: on the
    open-v2 model it doubles the pose solve (calibration 348 / 381 ms median against the 300 ms
    budget) and the demo's left hand then closed the LEAP in 73 % of its held-out pinch frames
    (100 % without it)."""


@dataclass(frozen=True)
class PoseCalibration:
    """Result of the pose calibration.

    Attributes:
        hand: Hand side.
        model_R_imuworld: ``(16, 3, 3)`` world alignment ``A_i`` per IMU.
        link_R_imu: ``(16, 3, 3)`` installation ``C_i`` per IMU.
        heading_rad: ``(16,)`` heading of each IMU world about the vertical, rad.
        model_R_hand_poses: ``(3, 3, 3)`` estimated hand orientation in the rest, x- and y-poses.
        hold_residual_rad: ``(3, 16)`` geodesic residual per pose and IMU, rad: against its parent IMU with
            per-joint hold residuals, else against the hand (the wrist IMU always against the hand); always
            against straight fingers (the estimated air flexion is not taken off, so refusals see all of it).
        hinge_residual_rad: ``(16,)`` RMS twist/spread of each joint over the functional motion about the axes
            the solution used (the user's own where estimated), rad (NaN if unused): what the refusal limits read.
        hinge_model_residual_rad: ``(16,)`` the same about the model's axes, rad: how far the user's joints depart
            from the model's hinges, what the self-diagnosis reads (equal to ``hinge_residual_rad`` when the
            model's axes were used).
        air_flexion_rad: ``(16,)`` estimated extra bend of each joint in the two holds in the air, rad (0 if not estimated).
        hinge_axes_estimated: The near-hinges' own axes were estimated and kept (``hinge_axis_min_gain``).
        cost: Final least-squares cost.
        iterations: Function evaluations used.
    """

    hand: HandSide
    model_R_imuworld: np.ndarray
    link_R_imu: np.ndarray
    heading_rad: np.ndarray
    model_R_hand_poses: np.ndarray
    hold_residual_rad: np.ndarray
    hinge_residual_rad: np.ndarray = field(default_factory=lambda: np.full(NUM_IMUS, np.nan))
    hinge_model_residual_rad: np.ndarray = field(default_factory=lambda: np.full(NUM_IMUS, np.nan))
    air_flexion_rad: np.ndarray = field(default_factory=lambda: np.zeros(NUM_IMUS))
    hinge_axes_estimated: bool = False
    cost: float = 0.0
    iterations: int = 0

    def heading_spread_deg(self) -> float:
        """How far the IMU headings disagree (max − min around their circular mean), degrees."""
        h = self.heading_rad
        mean = np.arctan2(np.sin(h).mean(), np.cos(h).mean())
        d = np.angle(np.exp(1j * (h - mean)))
        return float(np.rad2deg(d.max() - d.min()))


def link_rotations_from_imus(imuworld_q_imu: np.ndarray, calibration: PoseCalibration) -> np.ndarray:
    """Model-frame link rotations ``model_R_link = A_i · imuworld_R_imu · C_iᵀ``.

    Args:
        imuworld_q_imu: ``(..., 16, 4)`` IMU readings, w,x,y,z.
        calibration: The pose calibration.

    Returns:
        ``(..., 16, 3, 3)`` rotation of each MANO link in the model world.
    """
    R = quat_to_matrix(imuworld_q_imu)
    return calibration.model_R_imuworld @ R @ np.swapaxes(calibration.link_R_imu, -1, -2)


def _yaw_of(R: np.ndarray) -> np.ndarray:
    """Angle of the rotation about z closest to ``R`` (``(..., 3, 3)``), rad."""
    return np.arctan2(R[..., 1, 0] - R[..., 0, 1], R[..., 0, 0] + R[..., 1, 1])


_MIRROR = np.diag([-1.0, 1.0, 1.0])


def _local_twist_spread(
    model_R_link: np.ndarray, frames: np.ndarray, joints: np.ndarray, hand: HandSide
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Twist, spread and bend ``(..., len(joints))`` of ``joints`` given link rotations ``(..., 16, 3, 3)``."""
    parent = model_R_link[..., JOINT_PARENTS[joints], :, :]
    child = model_R_link[..., joints, :, :]
    local = np.swapaxes(parent, -1, -2) @ child
    if hand is HandSide.LEFT:
        local = _MIRROR @ local @ _MIRROR
    F = frames[joints]
    L = np.swapaxes(F, -1, -2) @ local @ F
    spread = -np.arcsin(np.clip(L[..., 2, 0], -1.0, 1.0))
    twist = np.arctan2(L[..., 2, 1], L[..., 2, 2])
    bend = np.arctan2(L[..., 1, 0], L[..., 0, 0])
    return twist, spread, bend


_UP = np.array([0.0, 1.0, 0.0])
"""Every IMU world's vertical in the model world (``A_i e_z`` for any heading)."""


def _skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` cross-product matrices of ``(..., 3)`` vectors."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _exp(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``Exp(v)`` and its left Jacobian ``J_l(v)`` (``d Exp(v) = [J_l dv]^ Exp(v)``), ``(..., 3, 3)`` each."""
    theta2 = np.sum(v * v, axis=-1)[..., None, None]
    theta = np.sqrt(theta2)
    small = theta2 < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / safe**3)
    K = _skew(v)
    K2 = K @ K
    eye = np.eye(3)
    return eye + a * K + b * K2, eye + b * K + c * K2


def _log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` of ``(..., 3, 3)`` rotations (angle below π)."""
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sqrt(np.sum(v * v, axis=-1))
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    theta = np.arctan2(s, c)
    out = v * np.where(s > 1e-12, theta / np.maximum(s, 1e-300), 1.0)[..., None]
    near_pi = c < -0.99
    if near_pi.any():
        # The skew part vanishes near π; the quaternion route stays accurate there.
        out[near_pi] = matrix_to_axis_angle(R[near_pi])
    return out


def _inv_left_jacobian(r: np.ndarray) -> np.ndarray:
    """``J_l(r)⁻¹`` ``(..., 3, 3)``: how ``Log(Exp(ε) Exp(r))`` moves with ``ε``."""
    theta2 = np.sum(r * r, axis=-1)[..., None, None]
    theta = np.sqrt(theta2)
    small = theta2 < 1e-6
    safe = np.where(small, 1.0, theta)
    d = np.where(small, 1.0 / 12.0 + theta2 / 720.0, 1.0 / safe**2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)))
    K = _skew(r)
    return np.eye(3) - 0.5 * K + d * (K @ K)


def _euler_zyx_and_rate(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Twist/spread/bend ``(..., 3)`` of ``L = Rz(bend) Ry(spread) Rx(twist)`` and ``(..., 3, 3)`` their
    derivative with respect to a left perturbation ``Exp(ω) L`` (rows: twist, spread, bend)."""
    spread = -np.arcsin(np.clip(L[..., 2, 0], -1.0, 1.0))
    twist = np.arctan2(L[..., 2, 1], L[..., 2, 2])
    bend = np.arctan2(L[..., 1, 0], L[..., 0, 0])
    # ω = e_z·ḃend + Rz(bend) e_y·ṡpread + L e_x·ṫwist, inverted in closed form.
    cs2 = np.maximum(L[..., 0, 0] ** 2 + L[..., 1, 0] ** 2, 1e-12)
    cs = np.sqrt(cs2)
    cb, sb = L[..., 0, 0] / cs, L[..., 1, 0] / cs
    ss = -L[..., 2, 0]
    z = np.zeros_like(cs)
    D = np.stack(
        [
            np.stack([L[..., 0, 0] / cs2, L[..., 1, 0] / cs2, z], -1),
            np.stack([-sb, cb, z], -1),
            np.stack([ss * cb / cs, ss * sb / cs, z + 1.0], -1),
        ],
        -2,
    )
    return np.stack([twist, spread, bend], axis=-1), D


class _Problem:
    """Parameter packing, residuals and their analytic Jacobian for the joint least-squares problem.

    Parameters: 16 headings (or one shared), 16 × 3 installation corrections (axis-angle,
    left-multiplied on the initial ``C_i``), the rest pose's tilt (2), and the x- and y-poses'
    corrections (3 + 3). All derivatives follow from left perturbations ``R → Exp(δ) R``.
    """

    N_H = NUM_IMUS
    N_C = 3 * NUM_IMUS

    def __init__(self, holds_R, functional_R, frames, hand, options, C0, P0):
        self.holds_R = holds_R  # (3, 16, 3, 3)
        self.functional_R = functional_R  # (T, 16, 3, 3) or None
        self.hand = hand
        if options.joint_holds is None:
            options = replace(options, joint_holds=functional_R is not None and options.use_priors)
        self.opt = options
        self.C0 = C0  # (16, 3, 3) initial installation
        self.P0 = P0  # (3, 3, 3) initial pose rotations
        self.C_nominal = nominal_link_R_imu(hand)
        self.n_axis_params = 0 if functional_R is None or options.hinge_axis_sigma is None else 2 * len(HINGE_JOINTS)
        self.N_A0 = self.N_H + self.N_C + 2 + 3 + 3
        self.joints = np.arange(1, NUM_IMUS)
        self.parents = JOINT_PARENTS[self.joints]
        self.F = frames[self.joints]  # (15, 3, 3)
        # A left perturbation δ of a link maps to the left perturbation of its mirrored local rotation
        # ``M R M`` as ``-M δ`` (left hand) — the identity for the right hand.
        self.mu = -_MIRROR if hand is HandSide.LEFT else np.eye(3)
        self.n_air = len(self.joints) if options.air_flexion_sigma is not None and options.joint_holds else 0
        self.N_AIR0 = self.N_A0 + self.n_axis_params
        self.n_params = self.N_AIR0 + self.n_air
        # Each joint's bend axis in its parent link's frame (the model world's for a left hand: mirrored).
        self.bend_axis = self.F[:, :, 2] @ self.mu.T  # (15, 3)
        self.lo = JOINT_LIMITS[1:, :, 0]
        self.hi = JOINT_LIMITS[1:, :, 1]
        n_samples = 0 if functional_R is None else len(functional_R)
        self.n_rows = 3 * NUM_IMUS * 3
        if functional_R is not None:
            self.n_rows += n_samples * (2 * len(HINGE_JOINTS) + len(NO_TWIST_JOINTS) + 3 * len(self.joints))
        if options.use_priors:
            self.n_rows += self.N_C + 2 + 4
        self.n_rows += self.n_axis_params + self.n_air
        # 1/σ of each link's hold rows: the dorsum's own σ for row 0 when given.
        self.hold_weight = np.full(NUM_IMUS, 1.0 / options.hold_sigma)
        if options.dorsum_hold_sigma is not None:
            self.hold_weight[0] = 1.0 / options.dorsum_hold_sigma
        rho = float(np.clip(options.posture_shared_fraction, 0.0, 0.95)) if options.joint_holds else 0.0
        # Whitening of each joint's three hold residuals under a shared posture: their mean carries
        # variance (3ρ + 1 − ρ)σ², the two contrasts (1 − ρ)σ² (Q orthonormal, first row the mean).
        self.hold_mix = None
        if rho > 0:
            Q = np.linalg.qr(np.array([[1.0, 1.0, 1.0], [1.0, -1.0, 0.0], [1.0, 1.0, -2.0]]).T)[0].T
            Q[0] = np.abs(Q[0])
            self.hold_mix = np.diag(1.0 / np.sqrt([3 * rho + 1 - rho, 1 - rho, 1 - rho])) @ Q
        # Without the functional motion and the priors nothing sees a common rotation of every
        # C_i against the hand (with the rest pose's tilt and the mean heading): three exact null
        # directions. The gauge rows pin the mean installation correction to the closed-form start.
        self.gauge = functional_R is None and not options.use_priors
        if self.gauge:
            self.n_rows += 3
        self._cache_x = None

    def headings(self, x) -> np.ndarray:
        """``(16,)`` heading per IMU; with a shared heading, the first parameter for all."""
        if self.opt.shared_heading:
            return np.full(NUM_IMUS, x[0])
        return x[: self.N_H]

    def _state(self, x):
        """Rotations and their parameter Jacobians at ``x`` (cached: scipy asks for f and J at the same x)."""
        if self._cache_x is not None and np.array_equal(x, self._cache_x):
            return self._cache
        h = self.headings(x)
        c = x[self.N_H : self.N_H + self.N_C].reshape(NUM_IMUS, 3)
        g = x[self.N_H + self.N_C : self.N_H + self.N_C + 2]
        p_vec = np.stack([np.array([g[0], 0.0, g[1]]), x[self.N_A0 - 6 : self.N_A0 - 3], x[self.N_A0 - 3 : self.N_A0]])
        A = model_R_imuworld(h)
        E_c, J_c = _exp(c)
        C = E_c @ self.C0
        E_p, J_p = _exp(p_vec)
        P = E_p @ self.P0
        self._cache_x = np.array(x, copy=True)
        self._cache = (A, C, P, J_c, J_p, g, {})
        self._set_frames(x)
        return self._cache

    def _set_frames(self, x) -> None:
        """The joint frames at ``x``: the model's, with each hinge frame tilted by its axis parameters."""
        self.F_eff = self.F
        self.axis_Jr = None
        if self.n_axis_params:
            v = np.zeros((len(HINGE_JOINTS), 3))
            v[:, :2] = x[self.N_A0 : self.N_AIR0].reshape(-1, 2)
            E, J_l = _exp(v)
            self.F_eff = self.F.copy()
            self.F_eff[HINGE_JOINTS - 1] = self.F[HINGE_JOINTS - 1] @ E
            self.axis_Jr = np.swapaxes(J_l, -1, -2)  # right Jacobian J_r(v) = J_l(v)ᵀ

    def joint_frames(self, x) -> np.ndarray:
        """``(15, 3, 3)`` frames of joints 1..15 at ``x`` (the estimated hinge axes are their z)."""
        self._state(x)
        return self.F_eff

    def unpack(self, x):
        A, C, P, *_ = self._state(x)
        return A, C, P

    def hold_residuals(self, A, C, P) -> np.ndarray:
        """``(3, 16, 3)`` rotation-vector error of each hold, rad."""
        PC = P[:, None] @ C[None]  # (3, 16, 3, 3)
        E = np.swapaxes(PC, -1, -2) @ (A[None] @ self.holds_R)
        return _log(E), PC

    def functional_terms(self, A, C, frames=None):
        """Hinge twist/spread, MCP twist and limit excess over the functional motion, and what the Jacobian
        needs; about the joint frames ``frames`` ``(15, 3, 3)`` (default: the current estimate's)."""
        link = A @ self.functional_R @ np.swapaxes(C, -1, -2)  # (T, 16, 3, 3) model_R_link
        parent = link[:, self.parents]
        local = np.swapaxes(parent, -1, -2) @ link[:, self.joints]
        if self.hand is HandSide.LEFT:
            local = _MIRROR @ local @ _MIRROR
        F = self.F_eff if frames is None else frames
        L = np.swapaxes(F, -1, -2) @ local @ F
        angles, D = _euler_zyx_and_rate(L)
        hinge = angles[:, HINGE_JOINTS - 1, :2]
        mcp = angles[:, NO_TWIST_JOINTS - 1, 0]
        below = self.lo - angles
        above = angles - self.hi
        excess = np.maximum(below, 0.0) + np.maximum(above, 0.0)
        limit_sign = (above > 0).astype(float) - (below > 0)
        return hinge, mcp, excess, (parent, local, D, limit_sign, L)

    def residuals(self, x) -> np.ndarray:
        A, C, P, J_c, J_p, g, extra = self._state(x)
        o = self.opt
        hold, PC = self.hold_residuals(A, C, P)
        extra["hold"] = (hold, PC)
        if o.joint_holds:
            link = A[None] @ self.holds_R @ np.swapaxes(C, -1, -2)[None]  # (3, 16, 3, 3)
            parent = link[:, self.parents]
            # K: what each hold's joint rotation is compared with (the air holds' estimated bend undone).
            K = np.broadcast_to(np.eye(3), (3, len(self.joints), 3, 3))
            if self.n_air:
                K = np.concatenate([K[:1], np.broadcast_to(_exp(-x[self.N_AIR0 :, None] * self.bend_axis)[0], (2,) + K.shape[1:])])
            local = K @ np.swapaxes(parent, -1, -2) @ link[:, self.joints]
            hold = hold.copy()
            hold[:, 1:] = _log(local)
            extra["joint_hold"] = (hold[:, 1:], parent, local, K)
        extra["hold_rows"] = hold
        parts = [self._mix(hold * self.hold_weight[None, :, None]).ravel()]
        if self.functional_R is not None:
            hinge, mcp, excess, aux = self.functional_terms(A, C)
            extra["functional"] = aux
            parts += [hinge.ravel() / o.hinge_sigma, mcp.ravel() / o.mcp_twist_sigma, excess.ravel() / o.limit_sigma]
        if o.use_priors:
            mounting = _log(C @ self.C_nominal.T)
            rel = _log(P[1:] @ P[0].T)
            norm = np.maximum(np.linalg.norm(rel, axis=-1, keepdims=True), 1e-9)
            axes = rel / norm
            extra["priors"] = (mounting, rel, norm, axes)
            parts += [mounting.ravel() / o.mounting_sigma, g / o.rest_tilt_sigma]
            parts.append(np.array([axes[0, 1], axes[0, 2], axes[1, 0], axes[1, 2]]) / o.axis_sigma)
        if self.n_axis_params:
            parts.append(x[self.N_A0 : self.N_AIR0] / o.hinge_axis_sigma)
        if self.n_air:
            parts.append(x[self.N_AIR0 :] / o.air_flexion_sigma)
        if self.gauge:
            parts.append(x[self.N_H : self.N_H + self.N_C].reshape(NUM_IMUS, 3).mean(axis=0) / GAUGE_SIGMA)
        return np.concatenate(parts)

    def _mix(self, rows: np.ndarray) -> np.ndarray:
        """Hold rows ``(3, 16, 3, ...)`` with each joint's three holds whitened for the shared posture."""
        if self.hold_mix is None:
            return rows
        out = rows.copy()
        out[:, 1:] = np.einsum("ak,kj...->aj...", self.hold_mix, rows[:, 1:])
        return out

    def _h_col(self, i):
        return np.zeros_like(i) if self.opt.shared_heading else i

    def jacobian(self, x) -> np.ndarray:
        """``(rows, params)`` derivative of ``residuals`` at ``x``."""
        A, C, P, J_c, J_p, g, extra = self._state(x)
        if "hold" not in extra:
            self.residuals(x)
        o = self.opt
        J = np.zeros((self.n_rows, self.n_params))
        imus = np.arange(NUM_IMUS)
        c_cols = self.N_H + 3 * imus[:, None] + np.arange(3)  # (16, 3)
        g_cols = self.N_H + self.N_C + np.arange(2)
        pose_cols = [g_cols, self.N_A0 - 6 + np.arange(3), self.N_A0 - 3 + np.arange(3)]

        # Holds: Log(Cᵀ Pᵀ A Obs): C → Exp(δ)C gives Exp(−Cᵀδ)·; P → Exp(ε)P gives Exp(−(PC)ᵀε)·;
        # a heading step turns A about the vertical: Exp((PC)ᵀ up·dh)·.
        hold, PC = extra["hold"]
        Jinv = _inv_left_jacobian(hold) * self.hold_weight[None, :, None, None]  # (3, 16, 3, 3)
        PCt = np.swapaxes(PC, -1, -2)
        d_c = -Jinv @ np.swapaxes(C, -1, -2)[None] @ J_c[None]
        d_h = Jinv @ (PCt @ _UP)[..., None]
        d_p = -Jinv @ PCt @ J_p[:, None]
        d_p[0, ..., 1] = d_p[0, ..., 2]  # the rest pose's parameters are its x and z tilt
        rows = (np.arange(3)[:, None] * NUM_IMUS + imus) * 3  # (3, 16)
        r3 = rows[..., None] + np.arange(3)  # (3, 16, 3)
        J[r3[..., None], c_cols[None, :, None, :]] = d_c
        J[r3, self._h_col(imus)[None, :, None]] = d_h[..., 0]
        for k in range(3):
            n = len(pose_cols[k])
            J[r3[k][..., None], pose_cols[k]] = d_p[k, :, :, :n]
        if o.joint_holds:
            # Joint residual Log(parentᵀ child): child C → local·Exp(−δ), parent C → Exp(δ)·local,
            # child heading → Exp(parentᵀ up dh)·local, the parent's the opposite.
            # With the air holds' bend K = Exp(−f a) in front, a parent-side step ε becomes K ε and f moves it by −a.
            r_joint, parent, local, K = extra["joint_hold"]
            Jinv = _inv_left_jacobian(r_joint) / o.hold_sigma  # (3, 15, 3, 3)
            rj = r3[:, 1:]
            J[rj] = 0.0
            J[rj[..., None], c_cols[self.joints][None, :, None, :]] = -Jinv @ local @ J_c[self.joints]
            J[rj[..., None], c_cols[self.parents][None, :, None, :]] = Jinv @ K @ J_c[self.parents]
            if self.n_air:
                J[rj[1:], (self.N_AIR0 + np.arange(self.n_air))[None, :, None]] = -(Jinv[1:] @ self.bend_axis[..., None])[..., 0]
            if not o.shared_heading:
                d_hj = (Jinv @ K @ (np.swapaxes(parent, -1, -2) @ _UP)[..., None])[..., 0]
                J[rj, self.joints[None, :, None]] = d_hj
                J[rj, self.parents[None, :, None]] = -d_hj
        row = 3 * NUM_IMUS * 3
        J[:row] = self._mix(J[:row].reshape(3, NUM_IMUS, 3, -1)).reshape(row, -1)

        if self.functional_R is not None:
            parent, local, D, limit_sign, L = extra["functional"]
            T = len(self.functional_R)
            # dangles/dω for a left perturbation Exp(ω) of the mirrored local rotation.
            G = D @ np.swapaxes(self.F_eff, -1, -2) @ self.mu  # (T, 15, 3, 3), per link-frame perturbation
            Gl = D @ np.swapaxes(self.F_eff, -1, -2)
            d_axis = None
            if self.n_axis_params:
                # Frame F·Exp(v), v → v + δ: L → Exp(−ε) L Exp(ε), ε = J_r(v) δ, a left perturbation (L − I) ε.
                h = HINGE_JOINTS - 1
                d_axis = np.zeros((T, 15, 3, 2))
                d_axis[:, h] = (D[:, h] @ (L[:, h] - np.eye(3)) @ self.axis_Jr)[..., :2]
                axis_of = np.full(15, -1)
                axis_of[h] = np.arange(len(h))
            # Child C_j → Exp(δ)C_j: local → local·Exp(−δ); parent C_p: local → Exp(δ)·local
            # (``local`` is already mirrored for a left hand).
            d_cc = -(Gl @ local @ self.mu) @ J_c[self.joints]
            d_cp = G @ J_c[self.parents]
            # Heading of the child turns it about the vertical: local → Exp(parentᵀ·up·dh)·local; the parent's, the opposite.
            d_hc = G @ (np.swapaxes(parent, -1, -2) @ _UP)[..., None]  # (T, 15, 3, 1)
            blocks = []
            hinge_j = HINGE_JOINTS - 1
            mcp_j = NO_TWIST_JOINTS - 1
            blocks.append((hinge_j, slice(0, 2), 1.0 / o.hinge_sigma, None))
            blocks.append((mcp_j, slice(0, 1), 1.0 / o.mcp_twist_sigma, None))
            blocks.append((np.arange(15), slice(0, 3), 1.0 / o.limit_sigma, limit_sign))
            for jj, comps, scale, sign in blocks:
                dcc, dcp, dhc = d_cc[:, jj, comps] * scale, d_cp[:, jj, comps] * scale, d_hc[..., 0][:, jj, comps] * scale
                if sign is not None:
                    s = sign[:, jj, comps][..., None]
                    dcc, dcp, dhc = dcc * s, dcp * s, dhc * s[..., 0]
                n_c = dcc.shape[2]
                r = row + np.arange(T * len(jj) * n_c).reshape(T, len(jj), n_c)
                child, par = self.joints[jj], self.parents[jj]
                J[r[..., None], c_cols[child][None, :, None, :]] = dcc
                J[r[..., None], c_cols[par][None, :, None, :]] = dcp
                if not self.opt.shared_heading:
                    J[r, child[None, :, None]] = dhc
                    J[r, par[None, :, None]] = -dhc
                if d_axis is not None:
                    da = d_axis[:, jj, comps] * scale
                    if sign is not None:
                        da = da * sign[:, jj, comps][..., None]
                    has = axis_of[jj] >= 0
                    a_cols = self.N_A0 + 2 * axis_of[jj][has][:, None] + np.arange(2)  # (H, 2)
                    J[r[:, has][..., None], a_cols[None, :, None, :]] = da[:, has]
                row += r.size

        if o.use_priors:
            mounting, rel, norm, axes = extra["priors"]
            d_m = _inv_left_jacobian(mounting) @ J_c / o.mounting_sigma
            r3 = row + 3 * imus[:, None] + np.arange(3)
            J[r3[..., None], c_cols[:, None, :]] = d_m
            row += self.N_C
            J[row, g_cols[0]] = J[row + 1, g_cols[1]] = 1.0 / o.rest_tilt_sigma
            row += 2
            # rel_k = Log(P_k P_0ᵀ): P_k → Exp(ε)P_k moves it by J_l⁻¹ε, P_0 → Exp(ε)P_0 by −J_l⁻¹ Q ε.
            Q = P[1:] @ P[0].T
            Jinv = _inv_left_jacobian(rel)
            n = axes[..., None]
            proj = (np.eye(3) - n @ np.swapaxes(n, -1, -2)) / norm[..., None]
            d_k = proj @ Jinv @ J_p[1:]
            d_0 = -(proj @ Jinv @ Q @ J_p[0])[..., [0, 2]]
            for r_off, (k, comp) in enumerate(((0, 1), (0, 2), (1, 0), (1, 2))):
                J[row + r_off, pose_cols[k + 1]] = d_k[k, comp] / o.axis_sigma
                J[row + r_off, g_cols] = d_0[k, comp] / o.axis_sigma
            row += 4
        if self.n_axis_params:
            J[row + np.arange(self.n_axis_params), self.N_A0 + np.arange(self.n_axis_params)] = 1.0 / o.hinge_axis_sigma
            row += self.n_axis_params
        if self.n_air:
            J[row + np.arange(self.n_air), self.N_AIR0 + np.arange(self.n_air)] = 1.0 / o.air_flexion_sigma
            row += self.n_air
        if self.gauge:
            J[row + np.arange(3)[None, :], c_cols] = 1.0 / (NUM_IMUS * GAUGE_SIGMA)
        return J


def _initial_guess(holds_R: np.ndarray, hand: HandSide) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form start: headings from the rest hold, pose rotations and mountings from all three."""
    C_nom = nominal_link_R_imu(hand)
    # Rest: A_i R_i0 ≈ C_nom  =>  Rz(h_i) ≈ A_nomᵀ C_nom R_i0ᵀ.
    from fsglove_sdk.mounting import MODEL_R_IMUWORLD_NOMINAL as A_nom

    h = _yaw_of(A_nom.T @ C_nom @ np.swapaxes(holds_R[0], -1, -2))
    A = model_R_imuworld(h)
    # Each IMU sees the hand's rotation from rest to pose k: A_i R_ik R_i0ᵀ A_iᵀ (model world).
    rel = A[None] @ holds_R[1:] @ np.swapaxes(holds_R[0], -1, -2)[None] @ np.swapaxes(A, -1, -2)[None]
    rel_aa = np.median(matrix_to_axis_angle(rel), axis=1)
    P0 = np.stack([np.eye(3), axis_angle_to_matrix(rel_aa[0]), axis_angle_to_matrix(rel_aa[1])])
    C = A @ holds_R[0]
    return h, C, P0


def _select_functional(functional_R: np.ndarray, max_samples: int) -> np.ndarray:
    """Up to ``max_samples`` of the ``(T, 16, 3, 3)`` frames, far apart in joint space.

    Greedy farthest-point selection on the IMUs' parent-relative rotations (chordal distance):
    distinct poses carry the hinge information, while frames evenly spaced in time
    over-weight the slow, repeated parts of the motion.
    """
    if len(functional_R) <= max_samples:
        return functional_R
    relative = np.swapaxes(functional_R[:, JOINT_PARENTS[1:]], -1, -2) @ functional_R[:, 1:]
    feature = relative.reshape(len(relative), -1)
    chosen = [0]
    dist = np.sum((feature - feature[0]) ** 2, axis=1)
    for _ in range(max_samples - 1):
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.sum((feature - feature[k]) ** 2, axis=1))
    return functional_R[np.sort(chosen)]


def solve_pose_calibration(
    hold_quats: np.ndarray,
    frames: np.ndarray,
    hand: HandSide | str = HandSide.RIGHT,
    functional_quats: np.ndarray | None = None,
    options: PoseSolverOptions | None = None,
) -> PoseCalibration:
    """Estimate ``A_i``, ``C_i`` and the reference-pose rotations.

    Args:
        hold_quats: ``(3, 16, 4)`` mean IMU reading (imuworld_q_imu, w,x,y,z) in the rest,
            x-rotation and y-rotation holds.
        frames: ``(16, 3, 3)`` anatomical joint frames of the (right-hand) model.
        hand: Hand side.
        functional_quats: ``(T, 16, 4)`` IMU readings during the functional motion, or None.
        options: Residual weights and switches.

    Returns:
        The calibration with per-pose, per-IMU residuals.
    """
    hand = HandSide.parse(hand)
    options = options or PoseSolverOptions()
    hold_quats = np.asarray(hold_quats, dtype=float)
    if hold_quats.shape != (3, NUM_IMUS, 4):
        raise ValueError(f"hold_quats must have shape (3, 16, 4), got {hold_quats.shape}")
    holds_R = quat_to_matrix(hold_quats)
    h0, C0, P0 = _initial_guess(holds_R, hand)
    func_R = None
    if options.use_functional and functional_quats is not None and len(functional_quats):
        func_R = _select_functional(quat_to_matrix(np.asarray(functional_quats, dtype=float)), options.max_functional_samples)
    test_axes = func_R is not None and options.hinge_axis_sigma is not None and options.hinge_axis_min_gain is not None
    first = replace(options, hinge_axis_sigma=None) if test_axes else options
    problem = _Problem(holds_R, func_R, frames, hand, first, C0, P0)
    x0 = np.zeros(problem.n_params)
    x0[: problem.N_H] = np.arctan2(np.sin(h0).mean(), np.cos(h0).mean()) if options.shared_heading else h0
    result = _solve(problem, x0)
    evaluations = result.evaluations
    axes_estimated = problem.n_axis_params > 0
    if test_axes:
        # The same problem with each hinge's own axis, started where the model's axes ended.
        with_axes = _Problem(holds_R, func_R, frames, hand, options, C0, P0)
        x1 = np.concatenate([result.x[: problem.N_A0], np.zeros(with_axes.n_axis_params), result.x[problem.N_A0 :]])
        candidate = _solve(with_axes, x1)
        evaluations += candidate.evaluations
        if result.cost - candidate.cost > options.hinge_axis_min_gain:
            problem, result, axes_estimated = with_axes, candidate, True
    A, C, P = problem.unpack(result.x)
    air = np.zeros(NUM_IMUS)
    air[problem.joints[: problem.n_air]] = result.x[problem.N_AIR0 :]
    straight = result.x.copy()
    straight[problem.N_AIR0 :] = 0.0
    problem.residuals(straight)
    hold_res = np.linalg.norm(problem._state(straight)[-1]["hold_rows"], axis=-1)
    hinge_res = np.full(NUM_IMUS, np.nan)
    if func_R is not None:
        hinge_res[HINGE_JOINTS] = np.sqrt(np.mean(problem.functional_terms(A, C)[0] ** 2, axis=(0, 2)))
    hinge_model_res = hinge_res.copy()
    if axes_estimated:
        hinge_model_res[HINGE_JOINTS] = np.sqrt(np.mean(problem.functional_terms(A, C, problem.F)[0] ** 2, axis=(0, 2)))
    return PoseCalibration(
        hand=hand,
        model_R_imuworld=A,
        link_R_imu=C,
        heading_rad=np.angle(np.exp(1j * problem.headings(result.x))),
        model_R_hand_poses=P,
        hold_residual_rad=hold_res,
        hinge_residual_rad=hinge_res,
        hinge_model_residual_rad=hinge_model_res,
        air_flexion_rad=air,
        hinge_axes_estimated=axes_estimated,
        cost=float(result.cost),
        iterations=int(evaluations),
    )


def _solve(problem: _Problem, x0: np.ndarray) -> RobustLsqResult:
    return robust_least_squares(problem.residuals, problem.jacobian, x0, scale=problem.opt.loss_scale, max_iterations=40, ftol=1e-6, xtol=1e-6)
