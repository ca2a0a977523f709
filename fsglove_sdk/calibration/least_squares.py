"""Levenberg–Marquardt on a small torch residual vector (Jacobian by forward-mode autodiff).

For the calibration's few-dozen-parameter problems: the caller's Jacobian
(structured, from a few backward passes) or else ``torch.func.jacfwd`` gives
the residuals and their Jacobian together, the damped normal
equations are solved densely (an eigen-solve when they are singular, so a
solve never raises), and a step is kept only if it lowers the cost, so
the cost never rises and the iteration count is bounded. Deterministic.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

import torch


@contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one intra-op thread inside the block, then restore the setting.

    These problems are hundreds of tiny ops; with more threads, BLAS and OpenMP
    hand-off per op costs far more than the op (measured 20–30× slower with two
    threads on a busy two-core machine). The setting is process-wide, so torch
    work in other threads runs single-threaded meanwhile (slower, never wrong).
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@dataclass(frozen=True)
class LeastSquaresResult:
    """Attributes: x ``(N,)`` solution; cost Σ r² there; iterations (Jacobians taken); evaluations (residual calls)."""

    x: torch.Tensor
    cost: float
    iterations: int
    evaluations: int


def _damped_step(M: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """``−M⁻¹ g`` for the damped normal matrix ``M`` ``(N, N)``; never raises.

    A singular or non-finite ``M`` (a direction no residual sees) falls back to a
    symmetric eigen-solve with the tiny eigenvalues dropped, then to the zero step.
    """
    if bool(torch.isfinite(M).all()) and bool(torch.isfinite(g).all()):
        step, info = torch.linalg.solve_ex(M, -g)
        if int(info) == 0 and bool(torch.isfinite(step).all()):
            return step
    M = torch.nan_to_num(M, nan=0.0, posinf=0.0, neginf=0.0)
    g = torch.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0)
    w, V = torch.linalg.eigh(0.5 * (M + M.T))
    top = float(w.abs().max()) if w.numel() else 0.0
    if not math.isfinite(top) or top == 0.0:
        return torch.zeros_like(g)
    keep = w > 1e-12 * top
    return -(V[:, keep] @ ((V[:, keep].T @ g) / w[keep]))


def levenberg_marquardt(
    residuals: Callable[[torch.Tensor], torch.Tensor],
    x0: torch.Tensor,
    max_iterations: int = 20,
    relative_tolerance: float = 1e-10,
    damping: float = 1e-3,
    jacobian: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]] | None = None,
) -> LeastSquaresResult:
    """Minimise Σ residuals(x)² from ``x0`` ``(N,)``.

    Args:
        residuals: ``(N,) → (M,)``, written without in-place writes into its input (``jacfwd``).
        max_iterations: Jacobians taken at most; at most four trial steps per Jacobian.
        relative_tolerance: Stop once an accepted step lowers the cost by less than this fraction.
        damping: Initial λ of the damped normal equations ``(JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr``.
        jacobian: ``x → (J (M, N), r (M,))``; forward-mode autodiff of ``residuals`` if omitted.
    """
    if jacobian is None:
        from torch import func as torch_func

        def with_value(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            r = residuals(x)
            return r, r

        jacobian = torch_func.jacfwd(with_value, has_aux=True)
    x = x0.detach().clone()
    lam = damping
    cost = float("inf")
    iterations = evaluations = 0
    J = r = None
    # Rejected steps only raise λ; four trials per Jacobian bound the total work.
    for _ in range(4 * max_iterations):
        if J is None:
            if iterations == max_iterations:
                break
            J, r = jacobian(x)
            iterations += 1
            evaluations += 1
            cost = float(r @ r)
        JtJ = J.T @ J
        g = J.T @ r
        diag = JtJ.diagonal().clamp_min(1e-12)
        step = _damped_step(JtJ + lam * torch.diag(diag), g)
        trial = x + step
        with torch.no_grad():
            r_trial = residuals(trial)
        evaluations += 1
        cost_trial = float(r_trial @ r_trial)
        if not math.isfinite(cost_trial):
            cost_trial = math.inf
        if cost_trial < cost:
            decrease = (cost - cost_trial) / max(cost, 1e-300)
            x, cost, J = trial, cost_trial, None
            lam = max(lam / 3.0, 1e-9)
            if decrease < relative_tolerance:
                break
        else:
            lam *= 4.0
            if lam > 1e8:
                break
    if J is None and iterations == 0:
        with torch.no_grad():
            r = residuals(x)
        cost = float(r @ r)
        evaluations += 1
    return LeastSquaresResult(x, cost, iterations, evaluations)
