"""A-posteriori check of the discretisation of every converged plan.

The planner meets ``||e_1|| <= tol`` for the *discrete* end-point map (the fixed-step grid of
``settings.integrator``).  Whether the continuous system lands there too is checked once per
converged sample, in one batched rollout: the end point is re-integrated at half the step and,
with ``p`` the method's order, Richardson's estimate of the grid's end-point error is

    est = ||y_h - y_{h/2}|| * 2^p / (2^p - 1)

(``result.info["discretisation_error"] (B,)``, NaN for samples not checked).  A converged sample
whose estimate exceeds ``settings.discretisation_tol`` ends ``discretisation``: a plan that the
continuous system would miss by more than that is never a silent ``converged``.
"""
from __future__ import annotations

import torch

from ..jacobian import endpoint_map
from ..result import Status

__all__ = ["discretisation_check", "richardson", "tolerance", "ORDERS"]

#: convergence order of the fixed-step methods (1: the safe guess for the multistep ones)
ORDERS = {"euler": 1, "midpoint": 2, "heun2": 2, "heun3": 3, "rk4": 4, "explicit_adams": 1, "implicit_adams": 1,
          "dop853": 8}


def richardson(y_h: torch.Tensor, y_half: torch.Tensor, p: int) -> torch.Tensor:
    """Richardson's estimate ``(B,)`` of the ``h``-grid's end-point error from ``y_h``, ``y_half (B, r)`` (at
    ``h`` and ``h / 2``) for a method of order ``p``."""
    return (y_h - y_half).norm(dim=1) * (2.0 ** p / (2.0 ** p - 1.0))


def tolerance(settings) -> float:
    """The discretisation tolerance of ``settings`` (``discretisation_tol``, ``None``: ``tol``)."""
    return settings.tol if settings.discretisation_tol is None else settings.discretisation_tol


def discretisation_check(problem, lam: torch.Tensor, y_T: torch.Tensor, status: torch.Tensor):
    """``(status, estimate (B,))`` after checking the converged samples of ``lam (B, d)`` (their end
    points on the planner's grid are ``y_T (B, r)``); adaptive methods (their error is controlled by
    ``rtol``/``atol``) and ``settings.discretisation_tol = inf`` are not checked."""
    s = problem.settings
    est = torch.full((lam.shape[0],), float("nan"), dtype=lam.dtype, device=lam.device)
    tol = tolerance(s)
    if not s.integrator.fixed_step or tol == float("inf"):
        return status, est
    idx = torch.nonzero(status == int(Status.CONVERGED)).flatten()
    if idx.numel() == 0:
        return status, est
    y2 = endpoint_map(problem.system, problem.basis, problem.x0[idx], lam[idx], problem.T,
                      integrator=s.integrator.halved())
    p = ORDERS.get(s.integrator.method, 1)
    est[idx] = richardson(y_T[idx], y2, p)
    bad = ~(est[idx] <= tol)  # NaN counts as a failed check
    if bad.any():
        status = status.clone()
        status[idx[bad]] = int(Status.DISCRETISATION)
    return status, est
