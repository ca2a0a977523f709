"""Robust (soft-L1) Levenberg–Marquardt for small dense problems with an explicit Jacobian.

The pose calibration has ~70 parameters and a few thousand residuals. A general
trust-region solver factorises the tall Jacobian every iteration (an SVD of
2400 × 72 costs more than the residuals and Jacobian together); here each
iteration forms the ``n × n`` normal equations once and solves them, so an
iteration costs one Jacobian, one ``JᵀWJ`` and a residual per trial step.

The loss is soft-L1 on each residual, ``ρ(s) = 2(√(1+s) − 1)`` with ``s = (f/scale)²``
and cost ``½ scale² Σ ρ`` (scipy's convention). Its curvature is taken by iteratively
reweighted least squares (weights ``ρ'(s) = 1/√(1+s)``), whose quadratic model
majorises the concave loss, so damped steps reliably lower the true cost. A step
is kept only if it lowers the cost. Deterministic; pure numpy.

The damped system is solved so that it cannot raise: a problem with exact null
directions (a gauge the residuals do not see) or non-finite values gets a
symmetric eigen-solve with the spectrum floored, and a trial point whose
residuals are not finite is rejected like any step that does not lower the cost.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class RobustLsqResult:
    """Attributes: x ``(n,)`` solution; cost there; iterations (Jacobians taken); evaluations (residual calls)."""

    x: np.ndarray
    cost: float
    iterations: int
    evaluations: int


def soft_l1_cost(f: np.ndarray, scale: float = 1.0) -> float:
    """``½ scale² Σ 2(√(1 + (f/scale)²) − 1)`` of residuals ``f`` ``(m,)``."""
    s = (f / scale) ** 2
    # 2(√(1+s) − 1) written without cancellation for small s.
    return float(scale**2 * np.sum(s / (np.sqrt(1.0 + s) + 1.0)))


def _weighted_gram(J: np.ndarray, f: np.ndarray, weight: np.ndarray, block: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """``JᵀWJ`` ``(n, n)`` and ``JᵀWf`` ``(n,)`` summed over blocks of ``block`` rows.

    Each block's product is below OpenBLAS's threading threshold, so it runs on the calling
    thread: one threaded ``JᵀJ`` on a busy two-core machine was measured ~10× slower.
    """
    root = np.sqrt(weight)[:, None]
    M = np.concatenate([J * root, f[:, None] * root], axis=1)
    pad = (-len(M)) % block
    if pad:
        M = np.concatenate([M, np.zeros((pad, M.shape[1]))])
    B = M.reshape(-1, block, M.shape[1])
    G = (np.swapaxes(B, 1, 2) @ B).sum(axis=0)
    return G[:-1, :-1], G[:-1, -1]


_EIG_FLOOR = 1e-12
"""Eigenvalues below this fraction of the largest are floored there in the fallback solve."""


def damped_solve(H: np.ndarray, g: np.ndarray, damping: float, diag: np.ndarray) -> np.ndarray:
    """Step ``δ`` ``(n,)`` solving ``(H + damping · diag(diag)) δ = −g``; never raises.

    Cholesky when the damped matrix is numerically positive definite; otherwise (a singular
    or indefinite matrix, or non-finite entries) a symmetric eigen-solve whose eigenvalues are
    floored at ``_EIG_FLOOR`` of the largest, which leaves null directions unmoved. A matrix
    with no finite information gives the zero step.
    """
    M = H + damping * np.diag(diag)
    if np.all(np.isfinite(M)) and np.all(np.isfinite(g)):
        try:
            L = np.linalg.cholesky(M)
            step = -np.linalg.solve(L.T, np.linalg.solve(L, g))
            if np.all(np.isfinite(step)):
                return step
        except np.linalg.LinAlgError:
            pass
    M = np.where(np.isfinite(M), M, 0.0)
    g = np.where(np.isfinite(g), g, 0.0)
    try:
        w, V = np.linalg.eigh(0.5 * (M + M.T))
    except np.linalg.LinAlgError:
        return np.zeros_like(g)
    top = float(np.max(np.abs(w), initial=0.0))
    if not np.isfinite(top) or top == 0.0:
        return np.zeros_like(g)
    keep = w > _EIG_FLOOR * top
    return -(V[:, keep] @ ((V[:, keep].T @ g) / w[keep]))


def robust_least_squares(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    scale: float = 1.0,
    max_iterations: int = 50,
    ftol: float = 1e-6,
    xtol: float = 1e-6,
    gtol: float = 1e-10,
) -> RobustLsqResult:
    """Minimise the soft-L1 cost of ``fun(x)`` from ``x0``.

    Args:
        fun: ``(n,) → (m,)`` residuals.
        jac: ``(n,) → (m, n)`` their Jacobian (called right after ``fun`` at the same point, so it may reuse work).
        x0: ``(n,)`` start.
        scale: Residual size where the loss turns from quadratic to linear.
        max_iterations: Jacobians taken at most.
        ftol: Stop once an accepted step lowers the cost by less than this fraction.
        xtol: Stop once a step is shorter than ``xtol · (xtol + |x|)``.
        gtol: Stop once the largest gradient entry is below this.
    """
    x = np.array(x0, dtype=float)
    f = fun(x)
    cost = soft_l1_cost(f, scale)
    evaluations = 1
    damping = 1e-3
    nu = 2.0
    iterations = 0
    while iterations < max_iterations:
        J = jac(x)
        iterations += 1
        weight = 1.0 / np.sqrt(1.0 + (f / scale) ** 2)
        H, g = _weighted_gram(J, f, weight)
        if not np.all(np.isfinite(H)) or not np.all(np.isfinite(g)) or np.max(np.abs(g)) < gtol:
            break
        diag = np.maximum(np.diag(H), 1e-12 * max(np.max(np.diag(H)), 1e-300))
        accepted = False
        for _ in range(12):
            step = damped_solve(H, g, damping, diag)
            x_new = x + step
            f_new = fun(x_new)
            evaluations += 1
            cost_new = soft_l1_cost(f_new, scale) if np.all(np.isfinite(f_new)) else np.inf
            predicted = 0.5 * step @ (damping * diag * step - g)
            if cost_new < cost:
                gain = (cost - cost_new) / max(predicted, 1e-300)
                damping *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
                nu = 2.0
                accepted = True
                break
            damping *= nu
            nu *= 2.0
        if not accepted:
            break  # no damped step lowers the cost: x is a minimum to working precision
        done = cost - cost_new < ftol * cost or np.linalg.norm(step) < xtol * (xtol + np.linalg.norm(x))
        x, f, cost = x_new, f_new, cost_new
        if done:
            break
    return RobustLsqResult(x, cost, iterations, evaluations)
