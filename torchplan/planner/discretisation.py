"""A step that meets the tolerance: the planner's choice of method and step, and its per-sample refinement.

With ``Integrator(method="auto")`` (the default of :class:`~torchplan.planner.PlannerSettings`) the
planner, not the user, chooses the discretisation, for any :class:`~torchplan.systems.base.AffineSystem`:

1. **Method.** ``"dop853"`` (8th order, :mod:`torchplan.integrate.tableau`) for a smooth basis.  A
   piecewise-constant basis is not smooth at its breakpoints: there ``"rk4"`` runs, on steps that fall
   on the breakpoints (the number of steps a multiple of the pieces).
2. **Step, from the problem.**  The end point of every sample's ``lam0`` is integrated with
   ``N0 = AUTO_STEPS`` and ``2 N0`` steps (state only, two cheap rollouts); Richardson's estimate
   ``est`` of the ``N0``-grid's error (its :data:`PROBE_QUANTILE` over the batch) and the method's order
   ``p`` give the number of steps at which that error is ``SAFETY * tol``: ``N = N0 (est / (SAFETY tol))^(1/p)``, at least ``N0``
   (lam0 is seldom the hardest trajectory of a solve), at most :data:`MAX_STEPS`.
   With ``discretisation_tol=None`` the tolerance is split (:func:`split_tolerance`): the grid's end point
   within ``tol / 2``, the grid's error within ``tol / 2``: a converged plan is within ``tol`` of its
   target on the continuous system.
3. **Refinement, per sample.**  Every converged plan is checked at half its step
   (:mod:`~torchplan.planner.check`).  The samples whose estimate exceeds ``discretisation_tol`` go on
   as one batch at a finer step (chosen from their worst estimate the same way, between 1/8 and 1/2 of
   the step), warm-started from their own plans (typically one or two evaluations), and are checked
   again; the samples that pass leave the batch.  After :data:`MAX_REFINEMENTS` levels, or where the
   step would exceed :data:`MAX_STEPS`, a sample ends ``discretisation`` with a message that names the
   limit.

``result.info["method"]`` names the method and ``result.info["step_size"] (B,)`` holds the step each
plan was finally solved and checked at (``docs/reliability.md``).
"""
from __future__ import annotations

import math

import torch

from ..basis import PiecewiseConstantBasis
from ..integrate.settings import AUTO_METHOD, AUTO_STEPS, Integrator
from ..jacobian import endpoint_map
from ..result import Status
from .check import ORDERS, richardson, tolerance

__all__ = ["choose_integrator", "refine_discretisation", "split_tolerance", "tolerance", "SAFETY", "MAX_STEPS",
           "MAX_REFINEMENTS", "PROBE_QUANTILE"]

#: the chosen step aims at ``SAFETY * discretisation_tol``
SAFETY = 0.1
#: the finest grid the planner chooses: steps on the horizon
MAX_STEPS = 100_000
#: refinement levels before a plan ends ``discretisation``
MAX_REFINEMENTS = 4
#: the probe's estimate the step is chosen for: this quantile over the batch (the sample at or below it;
#: not the maximum: one wild ``lam0``, e.g. a poor warm start, would set a fine step for every sample;
#: the refinement serves it)
PROBE_QUANTILE = 0.9


def _pieces(basis) -> int:
    """Steps must be a multiple of this for the grid to hold the basis' breakpoints (1: a smooth basis)."""
    return int(basis.pieces) if isinstance(basis, PiecewiseConstantBasis) else 1


def _aligned(steps: float, basis) -> int:
    k = _pieces(basis)
    return int(k * math.ceil(max(float(steps), 1.0) / k))


def _steps_for(steps: int, worst: float, target: float, p: int) -> float:
    """Steps at which an error ``worst`` on ``steps`` steps becomes ``target`` for a method of order ``p``."""
    return steps * (worst / target) ** (1.0 / p)


def split_tolerance(settings):
    """``(shown, inner)``: the user's settings, and the ones the automatic discretisation solves with.

    With ``discretisation_tol=None`` the tolerance is split: the end point on the grid within ``tol / 2``
    and the grid's error within ``tol / 2``, so that a converged plan misses its target on the continuous
    system by at most ``tol`` (to the accuracy of the half-step estimate).  An explicit
    ``discretisation_tol`` is kept, with ``tol`` for the grid.
    """
    if settings.discretisation_tol is not None:
        return settings, settings
    return settings, settings.replace(tol=0.5 * settings.tol, discretisation_tol=0.5 * settings.tol)


def choose_integrator(system, basis, x0: torch.Tensor, lam0: torch.Tensor, T: float, integrator: Integrator,
                      tol: float) -> tuple[Integrator, dict]:
    """The method and step ``method="auto"`` resolves to for ``x0 (B, n)``, ``lam0 (B, d)`` (module docstring).

    Returns ``(integrator, info)``: ``integrator`` with ``method`` and ``step_size`` set, ``info`` with the
    probe's estimate ``probe_error (B,)`` of the ``AUTO_STEPS`` grid.
    """
    method = AUTO_METHOD if _pieces(basis) == 1 else "rk4"
    p = ORDERS[method]
    n0 = _aligned(AUTO_STEPS, basis)
    with torch.no_grad():
        y1 = endpoint_map(system, basis, x0, lam0, T, integrator=integrator.with_step(method, T / n0))
        y2 = endpoint_map(system, basis, x0, lam0, T, integrator=integrator.with_step(method, T / (2 * n0)))
    est = richardson(y1, y2, p)
    finite = est[torch.isfinite(est)]
    steps = n0
    if tol != float("inf") and finite.numel():
        worst = float(torch.quantile(finite, PROBE_QUANTILE, interpolation="lower"))
        steps = min(max(n0, _aligned(_steps_for(n0, worst, SAFETY * tol, p), basis)), _aligned(MAX_STEPS, basis))
    return integrator.with_step(method, T / steps), dict(probe_error=est)


def refine_discretisation(result, *, T: float, integrator: Integrator, tol: float, basis, resolve):
    """Refine the step of every sample of ``result`` that ended ``discretisation`` (module docstring), in place.

    ``integrator``: the chosen one (method and step); ``resolve(sel, lam0, integrator)`` solves the samples
    ``sel`` of the original problem from ``lam0`` with ``integrator`` and returns their
    :class:`~torchplan.result.PlanResult` (its converged plans checked at half that step).
    Sets ``result.info["method"]``, ``["step_size"] (B,)``, ``["discretisation_levels"] (B,)``.
    """
    B, dev = len(result), result.lam.device
    result.info["method"] = integrator.method
    result.info["step_size"] = torch.full((B,), float(integrator.step_size), dtype=result.lam.dtype, device=dev)
    result.info["discretisation_levels"] = torch.zeros(B, dtype=torch.int64, device=dev)
    p = ORDERS.get(integrator.method, 1)
    steps = round(T / float(integrator.step_size))
    limit = None
    for level in range(1, MAX_REFINEMENTS + 1):
        sel = torch.nonzero(result.status == int(Status.DISCRETISATION)).flatten()
        if sel.numel() == 0 or tol == float("inf"):
            return result
        est = result.info["discretisation_error"][sel]
        worst = float(est[torch.isfinite(est)].max()) if bool(torch.isfinite(est).any()) else float("inf")
        want = _steps_for(steps, worst, SAFETY * tol, p) if math.isfinite(worst) else 8 * steps
        new = _aligned(min(max(want, 2 * steps), 8 * steps), basis)
        if new > _aligned(MAX_STEPS, basis):
            limit = f"the finest step T / {steps} = {T / steps:.3g}; a finer one would exceed MAX_STEPS = {MAX_STEPS}"
            break
        steps = new
        finer = integrator.with_step(integrator.method, T / steps)
        part = resolve(sel, result.lam[sel], finer)
        part.info["step_size"] = torch.full((sel.numel(),), T / steps, dtype=result.lam.dtype, device=dev)
        part.info["discretisation_levels"] = torch.full((sel.numel(),), level, dtype=torch.int64, device=dev)
        result.merge(sel, part)
    else:
        limit = (f"{MAX_REFINEMENTS} refinements (MAX_REFINEMENTS), the last at the step T / {steps} = "
                 f"{T / steps:.3g}")
    if limit is not None and bool((result.status == int(Status.DISCRETISATION)).any()):
        result.info["discretisation_limit"] = limit
    return result
