"""The retargeter's differential IK step: the QP ``mink.solve_ik`` poses, assembled in place and solved with DAQP.

``mink.solve_ik`` rebuilds every task's weighted Jacobian, turns the joint and
step limits into ``4·nv`` dense inequality rows and goes through qpsolvers'
generic checks on every call; at 16 joints that bookkeeping costs more than the
solve itself. ``DiffIK`` poses the same problem for the same mink ``Task``s and
limits::

    minimise    ½ Δqᵀ H Δq + cᵀ Δq,   H = Σ_t (w_t J_t)ᵀ (w_t J_t) + λ I,   c = Σ_t (w_t J_t)ᵀ (w_t e_t)
    subject to  max(g·(q_min − q), −Δ_max) ≤ Δq ≤ min(g·(q_max − q), Δ_max)     (simple bounds)
                G Δq ≤ h                                                         (e.g. pad contacts)
                J_k Δq = −e_k                                                    (equality tasks, e.g. mimic joints)

with each task's cost ``w_t`` (per row), error ``e_t``, Jacobian ``J_t`` (task gain
1, no Levenberg–Marquardt term), ``g`` the ``ConfigurationLimit`` gain and
``Δ_max`` the ``VelocityLimit`` bound × dt (dt = 1: Δq is the step). The bounds go
to DAQP as simple bounds. The hand must be a fixed-base chain of hinge/slide
joints (``nq == nv``: Δq adds to q). A test checks ``step`` against
``mink.solve_ik`` with ``ConfigurationLimit`` and ``VelocityLimit``.
"""

from __future__ import annotations

from collections.abc import Sequence

import daqp
import mink
import mujoco
import numpy as np

_INF = 1e30
"""DAQP's 'no bound'."""


class TipPositionTask(mink.Task):
    """Sites at world targets, position only: error ``(F·3,)`` = site position − target, m (world frame).

    Cheaper than one ``mink.FrameTask`` per site with zero orientation cost, and the plain
    position error: no SE(3) logarithm mixing rotation into the translation rows.

    Args:
        model: The MuJoCo model.
        sites: Site ids, row order (3 rows each).
    """

    def __init__(self, model: mujoco.MjModel, sites: Sequence[int]) -> None:
        super().__init__(cost=np.ones(3 * len(sites)), gain=1.0, lm_damping=0.0)
        self.model = model
        self.sites = np.asarray(sites, dtype=int)
        self.target = np.zeros((len(self.sites), 3))
        self._jacobian = np.zeros((3 * len(self.sites), model.nv))

    def set_costs(self, costs: np.ndarray) -> None:
        """Per-site position cost ``(F,)``, per metre of error."""
        self.cost = np.repeat(np.asarray(costs, dtype=float), 3)

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return (configuration.data.site_xpos[self.sites] - self.target).ravel()

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        data = configuration.data
        for k, site in enumerate(self.sites):
            mujoco.mj_jacSite(self.model, data, self._jacobian[3 * k : 3 * k + 3], None, int(site))
        return self._jacobian


class JointPostureTask(mink.Task):
    """Joints toward a posture: error ``q − target`` ``(nv,)`` (hinge/slide joints), Jacobian the identity.

    ``mink.PostureTask`` for ``nq == nv`` without its per-call identity matrix and tangent-space difference.
    """

    def __init__(self, model: mujoco.MjModel, cost: float) -> None:
        super().__init__(cost=np.full(model.nv, float(cost)), gain=1.0, lm_damping=0.0)
        self.target = model.qpos0.copy()
        self._identity = np.eye(model.nv)

    def set_target(self, q: np.ndarray) -> None:
        """The posture ``(nq,)``, MuJoCo qpos order."""
        self.target = np.array(q, dtype=float)

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return configuration.data.qpos - self.target

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return self._identity


class DiffIK:
    """One differential-IK step (module docstring) on a fixed-base hinge/slide hand.

    Args:
        model: The MuJoCo model (``nq == nv``; every joint limited, or treated as ±π).
        limit_gain: ``ConfigurationLimit`` gain in (0, 1].
        max_step: ``(nv,)`` largest |Δq| per step, rad (or m).
        damping: λ, the Levenberg–Marquardt damping on the diagonal of H.
    """

    def __init__(self, model: mujoco.MjModel, limit_gain: float, max_step: np.ndarray, damping: float) -> None:
        if model.nq != model.nv:
            raise ValueError(f"DiffIK needs hinge/slide joints only (nq == nv), got nq={model.nq}, nv={model.nv}")
        if not 0.0 < limit_gain <= 1.0:
            raise ValueError(f"DiffIK.limit_gain must be in (0, 1], got {limit_gain}")
        self.nv = model.nv
        dof_joint = model.dof_jntid
        limited = model.jnt_limited[dof_joint].astype(bool)
        self.lower = np.where(limited, model.jnt_range[dof_joint, 0], -np.pi)
        self.upper = np.where(limited, model.jnt_range[dof_joint, 1], np.pi)
        self.limit_gain = float(limit_gain)
        self.max_step = np.broadcast_to(np.asarray(max_step, dtype=float), (self.nv,)).copy()
        self.damping = float(damping)

    def step(self, configuration: mink.Configuration, tasks: Sequence[mink.Task], G: np.ndarray | None = None,
             h: np.ndarray | None = None, equalities: Sequence[mink.Task] = ()) -> np.ndarray:  # fmt: skip
        """The step ``Δq`` ``(nv,)`` at ``configuration`` for ``tasks``.

        Optional rows ``G (m, nv) Δq ≤ h (m,)``, and ``equalities`` held exactly (as ``mink.solve_ik``'s
        ``constraints``: ``J Δq = −gain · e``).

        Raises ``mink.NoSolutionFound`` when DAQP reports no solution (e.g. infeasible bounds).
        """
        H = np.zeros((self.nv, self.nv))
        c = np.zeros(self.nv)
        jacobians, errors = [], []
        for task in tasks:
            cost = np.asarray(task.cost, dtype=float)
            if isinstance(task, JointPostureTask):
                # An identity Jacobian adds cost² to H's diagonal: no rows to stack or multiply.
                H.flat[:: self.nv + 1] += cost * cost
                c += cost * cost * task.compute_error(configuration)
                continue
            jacobians.append(cost[:, None] * task.compute_jacobian(configuration) if cost.ndim else cost * task.compute_jacobian(configuration))
            errors.append(cost * task.compute_error(configuration))
        if jacobians:
            W = np.concatenate(jacobians)
            H += W.T @ W
            c += np.concatenate(errors) @ W
        H.flat[:: self.nv + 1] += self.damping
        q = configuration.data.qpos
        upper = np.minimum(self.limit_gain * (self.upper - q), self.max_step)
        lower = np.maximum(self.limit_gain * (self.lower - q), -self.max_step)
        rows, up, low = [], [upper], [lower]
        n_inequalities = self.nv
        if G is not None and len(G):
            rows.append(G)
            up.append(h)
            low.append(np.full(len(G), -_INF))
            n_inequalities += len(G)
        for task in equalities:
            J = task.compute_jacobian(configuration)
            b = -task.gain * task.compute_error(configuration)
            rows.append(J)
            up.append(b)
            low.append(b)
        A = np.ascontiguousarray(np.concatenate(rows), dtype=float) if rows else np.zeros((0, self.nv))
        up_all = np.concatenate(up)
        sense = np.zeros(len(up_all), dtype=np.int32)
        sense[n_inequalities:] = 5
        x, _, exitflag, _ = daqp.solve(H, c, A, up_all, np.concatenate(low), sense)
        if exitflag < 1:
            raise mink.NoSolutionFound(f"daqp (exit flag {exitflag})")
        return x
