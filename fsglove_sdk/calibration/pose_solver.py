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
cannot (DESIGN §6). Joint limits and weak priors (mounting near nominal, the
x- and y-rotations about roughly their nominal axes) keep the problem well posed.
Everything is solved as one robust (soft-L1) least-squares problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fsglove_sdk.datamodel import NUM_IMUS, HandSide
from fsglove_sdk.hand.anatomy import JOINT_LIMITS, SPREAD, TWIST, limit_excess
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


@dataclass(frozen=True)
class PoseSolverOptions:
    """Noise scales (rad) that weight each residual; smaller = trusted more."""

    hold_sigma: float = np.deg2rad(2.0)
    """Finger-pose imprecision in the reference holds."""
    hinge_sigma: float = np.deg2rad(2.5)
    """Twist/spread of a near-hinge joint during the functional motion."""
    mcp_twist_sigma: float = np.deg2rad(4.0)
    limit_sigma: float = np.deg2rad(2.0)
    mounting_sigma: float = np.deg2rad(15.0)
    """Prior on the installation error around the nominal mounting."""
    axis_sigma: float = np.deg2rad(10.0)
    """Prior on the x-/y-rotation axes being the model x/y axes."""
    rest_tilt_sigma: float = np.deg2rad(5.0)
    use_functional: bool = True
    use_priors: bool = True
    shared_heading: bool = False
    """One heading for all IMUs (a single shared ``A``, the original paper's model) instead of one per IMU."""
    max_functional_samples: int = 32


@dataclass(frozen=True)
class PoseCalibration:
    """Result of the pose calibration.

    Attributes:
        hand: Hand side.
        model_R_imuworld: ``(16, 3, 3)`` world alignment ``A_i`` per IMU.
        link_R_imu: ``(16, 3, 3)`` installation ``C_i`` per IMU.
        heading_rad: ``(16,)`` heading of each IMU world about the vertical, rad.
        model_R_hand_poses: ``(3, 3, 3)`` estimated hand orientation in the rest, x- and y-poses.
        hold_residual_rad: ``(3, 16)`` geodesic residual per pose and IMU, rad.
        hinge_residual_rad: ``(16,)`` RMS twist/spread residual of each joint over the functional motion, rad (NaN if unused).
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


class _Problem:
    """Parameter packing and residuals of the joint least-squares problem."""

    N_H = NUM_IMUS
    N_C = 3 * NUM_IMUS

    def __init__(self, holds_R, functional_R, frames, hand, options, C0, P0):
        self.holds_R = holds_R  # (3, 16, 3, 3)
        self.functional_R = functional_R  # (T, 16, 3, 3) or None
        self.frames = frames
        self.hand = hand
        self.opt = options
        self.C0 = C0  # (16, 3, 3) initial installation
        self.P0 = P0  # (3, 3, 3) initial pose rotations
        self.C_nominal = nominal_link_R_imu(hand)
        self.n_params = self.N_H + self.N_C + 2 + 3 + 3

    def headings(self, x) -> np.ndarray:
        """``(16,)`` heading per IMU; with a shared heading, the first parameter for all."""
        if self.opt.shared_heading:
            return np.full(NUM_IMUS, x[0])
        return x[: self.N_H]

    def unpack(self, x):
        h = self.headings(x)
        c = x[self.N_H : self.N_H + self.N_C].reshape(NUM_IMUS, 3)
        g = x[self.N_H + self.N_C : self.N_H + self.N_C + 2]
        w1 = x[-6:-3]
        w2 = x[-3:]
        A = model_R_imuworld(h)
        C = axis_angle_to_matrix(c) @ self.C0
        G = axis_angle_to_matrix(np.array([g[0], 0.0, g[1]])) @ self.P0[0]
        P = np.stack([G, axis_angle_to_matrix(w1) @ self.P0[1], axis_angle_to_matrix(w2) @ self.P0[2]])
        return A, C, P

    def hold_residuals(self, A, C, P) -> np.ndarray:
        """``(3, 16, 3)`` rotation-vector error of each hold, rad."""
        pred = np.swapaxes(A, -1, -2)[None] @ P[:, None] @ C[None]
        return matrix_to_axis_angle(np.swapaxes(pred, -1, -2) @ self.holds_R)

    def functional_terms(self, A, C):
        """Hinge twist/spread, MCP twist and limit excess over the functional motion."""
        model_R_link = A @ self.functional_R @ np.swapaxes(C, -1, -2)
        joints = np.arange(1, 16)
        twist, spread, bend = _local_twist_spread(model_R_link, self.frames, joints, self.hand)
        angles = np.stack([twist, spread, bend], axis=-1)
        hinge = angles[:, HINGE_JOINTS - 1, :2]
        mcp = twist[:, NO_TWIST_JOINTS - 1]
        excess = limit_excess(angles, JOINT_LIMITS[1:])
        return hinge, mcp, excess

    def residuals(self, x) -> np.ndarray:
        A, C, P = self.unpack(x)
        o = self.opt
        parts = [self.hold_residuals(A, C, P).ravel() / o.hold_sigma]
        if self.functional_R is not None:
            hinge, mcp, excess = self.functional_terms(A, C)
            parts += [hinge.ravel() / o.hinge_sigma, mcp.ravel() / o.mcp_twist_sigma, excess.ravel() / o.limit_sigma]
        if o.use_priors:
            mounting = matrix_to_axis_angle(C @ self.C_nominal.T)
            parts.append(mounting.ravel() / o.mounting_sigma)
            g = x[self.N_H + self.N_C : self.N_H + self.N_C + 2]
            parts.append(g / o.rest_tilt_sigma)
            rel = matrix_to_axis_angle(P[1:] @ P[0].T)
            axes = rel / np.maximum(np.linalg.norm(rel, axis=-1, keepdims=True), 1e-9)
            parts.append(np.array([axes[0, 1], axes[0, 2], axes[1, 0], axes[1, 2]]) / o.axis_sigma)
        return np.concatenate(parts)

    def sparsity(self, n_samples: int) -> np.ndarray:
        """Which parameters each residual depends on (lets the solver group Jacobian columns)."""
        cols_h = (lambda i: [0]) if self.opt.shared_heading else (lambda i: [i])  # noqa: E731
        cols_c = lambda i: list(range(self.N_H + 3 * i, self.N_H + 3 * i + 3))  # noqa: E731
        g_cols = [self.N_H + self.N_C, self.N_H + self.N_C + 1]
        pose_cols = [g_cols, g_cols + list(range(self.n_params - 6, self.n_params - 3)), g_cols + list(range(self.n_params - 3, self.n_params))]
        rows = []
        for k in range(3):
            for i in range(NUM_IMUS):
                rows += [cols_h(i) + cols_c(i) + pose_cols[k]] * 3
        if self.functional_R is not None:
            pair = lambda j: cols_h(j) + cols_c(j) + cols_h(JOINT_PARENTS[j]) + cols_c(JOINT_PARENTS[j])  # noqa: E731
            for _ in range(n_samples):
                for j in HINGE_JOINTS:
                    rows += [pair(j)] * 2
            for _ in range(n_samples):
                rows += [pair(j) for j in NO_TWIST_JOINTS]
            for _ in range(n_samples):
                for j in range(1, 16):
                    rows += [pair(j)] * 3
        if self.opt.use_priors:
            for i in range(NUM_IMUS):
                rows += [cols_c(i)] * 3
            rows += [[g_cols[0]], [g_cols[1]]]
            rows += [pose_cols[1] + pose_cols[0]] * 2 + [pose_cols[2] + pose_cols[0]] * 2
        S = np.zeros((len(rows), self.n_params), dtype=bool)
        for r, cols in enumerate(rows):
            S[r, cols] = True
        return S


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
    """Up to ``max_samples`` frames spread over the motion (the most informative: distinct poses)."""
    if len(functional_R) <= max_samples:
        return functional_R
    idx = np.linspace(0, len(functional_R) - 1, max_samples).round().astype(int)
    return functional_R[idx]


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
    from scipy.optimize import least_squares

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
    problem = _Problem(holds_R, func_R, frames, hand, options, C0, P0)
    x0 = np.zeros(problem.n_params)
    x0[: problem.N_H] = np.arctan2(np.sin(h0).mean(), np.cos(h0).mean()) if options.shared_heading else h0
    n_samples = 0 if func_R is None else len(func_R)
    result = least_squares(
        problem.residuals,
        x0,
        jac_sparsity=problem.sparsity(n_samples),
        loss="soft_l1",
        x_scale=1.0,
        method="trf",
        max_nfev=60,
        xtol=1e-6,
        ftol=1e-6,
    )
    A, C, P = problem.unpack(result.x)
    hold_res = np.linalg.norm(problem.hold_residuals(A, C, P), axis=-1)
    hinge_res = np.full(NUM_IMUS, np.nan)
    if func_R is not None:
        hinge, _, _ = problem.functional_terms(A, C)
        hinge_res[HINGE_JOINTS] = np.sqrt(np.mean(hinge**2, axis=(0, 2)))
    return PoseCalibration(
        hand=hand,
        model_R_imuworld=A,
        link_R_imu=C,
        heading_rad=np.angle(np.exp(1j * problem.headings(result.x))),
        model_R_hand_poses=P,
        hold_residual_rad=hold_res,
        hinge_residual_rad=hinge_res,
        cost=float(result.cost),
        iterations=int(result.nfev),
    )
