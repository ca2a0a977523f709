"""Online refinement of the installation errors ``C_i`` during normal use.

A glove stretches and shifts on the hand, so the installation the calibration
found drifts. While the user moves, the same anatomy that refines ``C_i`` during
the functional motion still holds (DESIGN §6): PIP, DIP and the thumb's MCP/IP
bend like hinges (twist and spread ≈ 0), the finger MCPs do not twist, and no
joint leaves its limits. The refiner collects chunks of IMU orientations and,
for each, takes a few Gauss-Newton steps on a small correction per IMU::

    link_R_imu_i = exp(δ_i) · C_i(calibrated)        δ_i: (3,) rad, link frame

as an information-form Kalman update: the prior ties δ to its current estimate
(starting at zero with the calibration's uncertainty, widened by the glove's
allowed drift since the last chunk), the chunk's residuals are the measurement.
The user's own twist and spread are not zero, only zero on average, so a chunk
counts as one observation per ``correlation_s`` of motion, not per sample.
The applied correction follows the estimate rate-limited and bounded. A hinge
axis is only observable while its joint bends, so a joint whose flexion range in
a chunk is small gives no evidence, and an IMU with too little evidence keeps
its correction unchanged.

What it cannot see: a mounting rotation about a link's own bend axis only moves
bend from one joint to the next, which no hinge prior notices (only a joint
pushed past a limit does), so that part of a stretch stays uncorrected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsglove_sdk.calibration.pose_solver import HINGE_JOINTS, NO_TWIST_JOINTS, PoseSolverOptions, _local_twist_spread
from fsglove_sdk.datamodel import NUM_IMUS, HandSide
from fsglove_sdk.hand.anatomy import JOINT_LIMITS, limit_excess
from fsglove_sdk.hand.model_data import JOINT_PARENTS
from fsglove_sdk.rotations import axis_angle_to_matrix, matrix_to_axis_angle

_JOINTS = np.arange(1, NUM_IMUS)
_FD_STEP = 1e-5


def _link_depths() -> np.ndarray:
    """``(16,)`` distance of each link from the dorsum along ``JOINT_PARENTS``."""
    depth = np.zeros(NUM_IMUS, dtype=int)
    for j in _JOINTS:
        depth[j] = depth[JOINT_PARENTS[j]] + 1
    return depth


_DEPTH = _link_depths()


@dataclass(frozen=True)
class OnlineRefinerOptions:
    """How fast, how far and on what evidence the refiner moves ``C_i``.

    Attributes:
        window: Samples per chunk of evidence; an update runs each time a chunk fills.
        stride: Keep every ``stride``-th frame.
        gn_steps: Gauss-Newton steps per update.
        hinge_sigma, mcp_twist_sigma, limit_sigma: Residual scales, rad (the hinge's 2.5° as the refiner was
            measured with; the pose solver's calibration-time hinge σ is wider, see ``PoseSolverOptions``).
        correlation_s: Time over which the user's own joint twist/spread stays correlated, s:
            a chunk counts as ``duration / correlation_s`` independent observations.
        initial_sigma: Uncertainty of the calibrated ``C_i`` per axis, rad.
        walk_sigma: How far the mounting may wander per axis (glove stretch), 1σ after one minute
            of a random walk, rad. 1.5°/min: half the cost of 2°/min on a glove that stays put,
            nearly the same gain on one that stretches 3°/min (docs/calibration.md).
        huber: Residuals beyond this many σ are down-weighted (Huber).
        max_correction: Largest correction per IMU from the calibrated ``C_i``, rad.
        max_rate: Largest rate of change of an applied correction, rad/s.
        min_flexion_range: A joint gives evidence only if its bend spans this much in the chunk, rad.
        min_evidence: An IMU is updated only when the chunk determines at least this many
            of its three correction axes (effective degrees of freedom, 0..3).
    """

    window: int = 160
    stride: int = 5
    gn_steps: int = 1
    hinge_sigma: float = np.deg2rad(2.5)
    mcp_twist_sigma: float = PoseSolverOptions.mcp_twist_sigma
    limit_sigma: float = PoseSolverOptions.limit_sigma
    correlation_s: float = 3.0
    initial_sigma: float = np.deg2rad(0.7)
    walk_sigma: float = np.deg2rad(1.5)
    huber: float = 2.0
    max_correction: float = np.deg2rad(15.0)
    max_rate: float = np.deg2rad(1.0)
    min_flexion_range: float = np.deg2rad(20.0)
    min_evidence: float = 0.3


def _residual_scales(options: OnlineRefinerOptions) -> np.ndarray:
    """``(15, 5)`` 1/σ of (twist, spread, 3 × limit excess) per joint; 0 where a term does not apply."""
    scale = np.zeros((len(_JOINTS), 5))
    scale[HINGE_JOINTS - 1, 0] = 1.0 / options.hinge_sigma
    scale[HINGE_JOINTS - 1, 1] = 1.0 / options.hinge_sigma
    scale[NO_TWIST_JOINTS - 1, 0] = 1.0 / options.mcp_twist_sigma
    scale[:, 2:] = 1.0 / options.limit_sigma
    return scale


def window_residuals(
    model_R_imu: np.ndarray, link_R_imu: np.ndarray, frames: np.ndarray, hand: HandSide, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Scaled prior residuals of a window and the joints' bend angles.

    Args:
        model_R_imu: ``(W, 16, 3, 3)`` IMU orientations in the model world (``A_i · imuworld_R_imu``).
        link_R_imu: ``(16, 3, 3)`` installations ``C_i``.
        frames: ``(16, 3, 3)`` anatomical joint frames.
        hand: Hand side.
        scale: ``(15, 5)`` residual weights (``_residual_scales``).

    Returns:
        ``(W, 15, 5)`` residuals (twist, spread, limit excess × 3) in σ units and ``(W, 15)`` bend, rad.
    """
    model_R_link = model_R_imu @ np.swapaxes(link_R_imu, -1, -2)
    twist, spread, bend = _local_twist_spread(model_R_link, frames, _JOINTS, hand)
    angles = np.stack([twist, spread, bend], axis=-1)
    excess = limit_excess(angles, JOINT_LIMITS[1:])
    r = np.concatenate([twist[..., None], spread[..., None], excess], axis=-1)
    return r * scale, bend


class OnlineRefiner:
    """Slowly re-estimates ``C_i`` from the hinge and limit priors while the glove is used.

    Feed every frame's IMU orientations with ``observe``; read the current
    installation from ``link_R_imu``. ``correction_deg``, ``evidence`` and
    ``uncertainty_deg`` say how far each IMU has moved from its calibration,
    how much the last chunk told about it and how well it is known.
    """

    def __init__(
        self,
        link_R_imu: np.ndarray,
        frames: np.ndarray,
        hand: HandSide | str = HandSide.RIGHT,
        options: OnlineRefinerOptions | None = None,
    ) -> None:
        """
        Args:
            link_R_imu: ``(16, 3, 3)`` calibrated installations ``C_i``.
            frames: ``(16, 3, 3)`` anatomical joint frames of the (right-hand) model.
            hand: Hand side.
            options: Chunk size, noise model, rates, bounds and evidence thresholds.
        """
        link_R_imu = np.asarray(link_R_imu, dtype=float)
        if link_R_imu.shape != (NUM_IMUS, 3, 3):
            raise ValueError(f"OnlineRefiner: link_R_imu must have shape (16, 3, 3), got {link_R_imu.shape}")
        frames = np.asarray(frames, dtype=float)
        if frames.shape != (NUM_IMUS, 3, 3):
            raise ValueError(f"OnlineRefiner: frames must have shape (16, 3, 3), got {frames.shape}")
        self.options = o = options or OnlineRefinerOptions()
        if o.window < 2 or o.stride < 1 or o.gn_steps < 1:
            raise ValueError(f"OnlineRefinerOptions: window ≥ 2, stride ≥ 1, gn_steps ≥ 1 needed, got {o}")
        self.hand = HandSide.parse(hand)
        self.frames = frames
        self.calibrated_link_R_imu = link_R_imu.copy()
        self._scale = _residual_scales(o)
        self._buffer = np.zeros((o.window, NUM_IMUS, 3, 3))
        self._valid = np.zeros((o.window, NUM_IMUS), dtype=bool)
        self._count = 0
        self._frames_seen = 0
        self._chunk_start_ns: int | None = None
        self._last_ns: int | None = None
        self._estimate = np.zeros((NUM_IMUS, 3))
        self._covariance = np.eye(NUM_IMUS * 3) * o.initial_sigma**2
        self._applied = np.zeros((NUM_IMUS, 3))
        self._C = link_R_imu.copy()
        self.evidence = np.zeros(NUM_IMUS)
        """``(16,)`` how many of its 3 correction axes the last chunk determined per IMU (0..3)."""
        self.updates = 0
        """Chunks that moved at least one IMU's estimate."""

    @property
    def link_R_imu(self) -> np.ndarray:
        """``(16, 3, 3)`` installations in use now, ``exp(δ_i) · C_i``."""
        return self._C

    @property
    def correction_rad(self) -> np.ndarray:
        """``(16, 3)`` applied correction δ_i (axis-angle, link frame), rad."""
        return self._applied.copy()

    @property
    def correction_deg(self) -> np.ndarray:
        """``(16,)`` angle of each IMU's applied correction, degrees."""
        return np.rad2deg(np.linalg.norm(self._applied, axis=-1))

    @property
    def uncertainty_deg(self) -> np.ndarray:
        """``(16,)`` 1σ of each IMU's correction estimate along its worst-known axis, degrees."""
        blocks = np.stack([self._covariance[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(NUM_IMUS)])
        return np.rad2deg(np.sqrt(np.linalg.eigvalsh(blocks)[:, -1]))

    def observe(self, time_ns: int, model_R_imu: np.ndarray, usable: np.ndarray | None = None) -> np.ndarray:
        """Add one frame; when a chunk has filled, update the estimate.

        Args:
            time_ns: Frame time, ns (sets the drift allowance and the rate limit).
            model_R_imu: ``(16, 3, 3)`` IMU orientations in the model world (``A_i · imuworld_R_imu``).
            usable: ``(16,)`` which IMUs gave a fresh reading (all if None).

        Returns:
            ``(16, 3, 3)`` the installations to use for this frame.
        """
        o = self.options
        time_ns = int(time_ns)
        if self._chunk_start_ns is None:
            self._chunk_start_ns = self._last_ns = time_ns
        if self._frames_seen % o.stride == 0:
            self._buffer[self._count] = model_R_imu
            self._valid[self._count] = True if usable is None else usable
            self._count += 1
            if self._count == o.window:
                self._update((time_ns - self._chunk_start_ns) * 1e-9)
                self._count = 0
                self._chunk_start_ns = time_ns
        self._frames_seen += 1
        self._approach((time_ns - self._last_ns) * 1e-9)
        self._last_ns = time_ns
        return self._C

    def _evidence_mask(self, bend: np.ndarray, joint_ok: np.ndarray) -> np.ndarray:
        """``(15,)`` joints whose bend spans ``min_flexion_range`` over their valid samples."""
        hi = np.where(joint_ok, bend, -np.inf).max(axis=0)
        lo = np.where(joint_ok, bend, np.inf).min(axis=0)
        return (hi - lo) >= self.options.min_flexion_range

    def _update(self, duration_s: float) -> None:
        """One information-form Kalman step: random-walk prediction, then the chunk's priors as measurements."""
        o = self.options
        R, valid = self._buffer, self._valid
        predicted = self._covariance + np.eye(NUM_IMUS * 3) * o.walk_sigma**2 * max(duration_s, 0.0) / 60.0
        prior_info = np.linalg.inv(predicted)
        joint_ok = valid[:, _JOINTS] & valid[:, JOINT_PARENTS[_JOINTS]]
        C0 = axis_angle_to_matrix(self._estimate) @ self.calibrated_link_R_imu
        _, bend = window_residuals(R, C0, self.frames, self.hand, self._scale)
        use = joint_ok & self._evidence_mask(bend, joint_ok)[None, :]
        if not use.any():
            self.evidence = np.zeros(NUM_IMUS)
            self._covariance = predicted
            return
        # Neighbouring samples of one movement are not independent evidence.
        independent = min(1.0, max(duration_s, 1e-3) / o.correlation_s / o.window)
        x = np.zeros((NUM_IMUS, 3))  # step from the current estimate, link frame
        for _ in range(o.gn_steps):
            Cx = axis_angle_to_matrix(x) @ C0
            r, _ = window_residuals(R, Cx, self.frames, self.hand, self._scale)
            J_child, J_parent = self._jacobians(R, Cx, r)
            weight = independent * use[..., None] * np.minimum(1.0, o.huber / np.maximum(np.abs(r), 1e-12))
            data_info, grad = self._normal_equations(J_child, J_parent, r, weight)
            x = x - np.linalg.solve(data_info + prior_info, grad + prior_info @ x.ravel()).reshape(NUM_IMUS, 3)
        self.evidence = self._evidence(data_info, prior_info)
        frozen = self.evidence < o.min_evidence
        target = matrix_to_axis_angle(axis_angle_to_matrix(x) @ C0 @ np.swapaxes(self.calibrated_link_R_imu, -1, -2))
        size = np.linalg.norm(target, axis=-1, keepdims=True)
        target = target * np.minimum(1.0, o.max_correction / np.maximum(size, 1e-12))
        posterior = np.linalg.inv(data_info + prior_info)
        keep = np.repeat(frozen, 3)
        posterior[keep, :] = predicted[keep, :]
        posterior[:, keep] = predicted[:, keep]
        self._covariance = posterior
        target[frozen] = self._estimate[frozen]
        if np.any(target != self._estimate):
            self.updates += 1
        self._estimate = target

    def _approach(self, dt_s: float) -> None:
        """Move the applied corrections toward the estimate at no more than ``max_rate``."""
        step = self._estimate - self._applied
        norm = np.linalg.norm(step, axis=-1, keepdims=True)
        if not norm.any():
            return
        step = step * np.minimum(1.0, self.options.max_rate * max(dt_s, 0.0) / np.maximum(norm, 1e-12))
        self._applied = self._applied + step
        self._C = axis_angle_to_matrix(self._applied) @ self.calibrated_link_R_imu

    def _jacobians(self, R: np.ndarray, C: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(W, 15, 5, 3)`` derivatives of each joint's residuals by its child's and parent's δ.

        Links of one depth share no joint, so perturbing all of them at once
        gives every joint's derivative by the one link it has at that depth:
        12 residual evaluations instead of 48.
        """
        J_child = np.zeros(r.shape + (3,))
        J_parent = np.zeros(r.shape + (3,))
        child_depth = _DEPTH[_JOINTS]
        for depth in range(_DEPTH.max() + 1):
            links = _DEPTH == depth
            for axis in range(3):
                step = np.zeros((NUM_IMUS, 3))
                step[links, axis] = _FD_STEP
                r_step, _ = window_residuals(R, axis_angle_to_matrix(step) @ C, self.frames, self.hand, self._scale)
                d = (r_step - r) / _FD_STEP
                J_child[..., axis][:, child_depth == depth] = d[:, child_depth == depth]
                J_parent[..., axis][:, child_depth == depth + 1] = d[:, child_depth == depth + 1]
        return J_child, J_parent

    @staticmethod
    def _normal_equations(J_child, J_parent, r, weight) -> tuple[np.ndarray, np.ndarray]:
        """``(48, 48)`` weighted Gauss-Newton information and ``(48,)`` gradient from per-joint blocks."""
        H = np.zeros((NUM_IMUS, 3, NUM_IMUS, 3))
        g = np.zeros((NUM_IMUS, 3))
        cc = np.einsum("wjka,wjk,wjkb->jab", J_child, weight, J_child)
        pp = np.einsum("wjka,wjk,wjkb->jab", J_parent, weight, J_parent)
        cp = np.einsum("wjka,wjk,wjkb->jab", J_child, weight, J_parent)
        gc = np.einsum("wjka,wjk,wjk->ja", J_child, weight, r)
        gp = np.einsum("wjka,wjk,wjk->ja", J_parent, weight, r)
        for n, j in enumerate(_JOINTS):
            p = JOINT_PARENTS[j]
            H[j, :, j] += cc[n]
            H[p, :, p] += pp[n]
            H[j, :, p] += cp[n]
            H[p, :, j] += cp[n].T
            g[j] += gc[n]
            g[p] += gp[n]
        return H.reshape(NUM_IMUS * 3, NUM_IMUS * 3), g.ravel()

    @staticmethod
    def _evidence(data_info: np.ndarray, prior_info: np.ndarray) -> np.ndarray:
        """Per IMU, how many of its 3 axes the chunk determines against the prior (0..3)."""
        i3 = [np.s_[3 * i : 3 * i + 3] for i in range(NUM_IMUS)]
        data = np.stack([data_info[s, s] for s in i3])
        prior = np.stack([prior_info[s, s] for s in i3])
        # Generalised eigenvalues of data vs prior information: each axis's share of the posterior.
        L = np.linalg.cholesky(prior)
        Linv = np.linalg.inv(L)
        lam = np.clip(np.linalg.eigvalsh(Linv @ data @ np.swapaxes(Linv, -1, -2)), 0.0, None)
        return (lam / (lam + 1.0)).sum(axis=-1)
