"""From a finished loop to a :class:`~torchplan.result.PlanResult`: constraint verdicts, history, info."""
from __future__ import annotations

import time

import torch

from ..constraints import StackedPrimary
from ..result import PlanHistory, PlanResult, Status
from .check import discretisation_check
from .loop import RUNNING, LoopState
from .problem import Problem

__all__ = ["build_result", "verify", "constraint_names"]


def constraint_names(constraints, system, basis) -> list[str]:
    """One name per constraint row (``name[j]`` for a constraint of several rows)."""
    return [c.name if c.size(system, basis) == 1 else f"{c.name}[{j}]"
            for c in constraints for j in range(c.size(system, basis))]


def verify(problem: Problem, constraints, lam, status):
    """Check the hard constraints of the samples that met the tolerance on their fine grids.

    Returns ``(status, violation (B, c), names)``: converged samples that violate a constraint by
    more than its ``tolerance`` become ``constraint_violated``; ``violation`` is NaN for samples
    not checked.
    """
    system, basis = problem.system, problem.basis
    names = constraint_names(constraints, system, basis)
    violation = torch.full((lam.shape[0], len(names)), float("nan"), dtype=lam.dtype, device=lam.device)
    idx = torch.nonzero(status == int(Status.CONVERGED)).flatten()
    if idx.numel() == 0:
        return status, violation, names
    cols, bad = [], torch.zeros(idx.numel(), dtype=torch.bool, device=lam.device)
    for c in constraints:
        g = c.violation(system, basis, problem.x0[idx], lam[idx], problem.T, problem.settings.integrator, idx)
        cols.append(g)
        bad |= ~(g <= c.tolerance).all(dim=1)  # NaN counts as a violation
    violation[idx] = torch.cat(cols, dim=1)
    status = status.clone()
    status[idx[bad]] = int(Status.CONSTRAINT_VIOLATED)
    return status, violation, names


def build_result(problem: Problem, loop: LoopState, t_start: float, info: dict | None = None) -> PlanResult:
    """The :class:`PlanResult` of a finished loop (a sample still running ends ``max_iter``); ``info``:
    extra per-sample entries (e.g. the refinement's ``stationarity``)."""
    system, basis, settings = problem.system, problem.basis, problem.settings
    tasks, values, history = problem.tasks, list(loop.values), loop.history
    status = loop.status
    status[status == RUNNING] = int(Status.MAX_ITER)
    names, violation = [], None
    hist_values = None if history is None else history["values"]
    if isinstance(tasks[0], StackedPrimary):  # split the constraint residuals off; check converged samples
        stacked = tasks[0]
        r = stacked.primary.size(system, basis)
        values[0] = values[0][:, :r]
        if history is not None:
            hist_values = [[v[:, :r] for v in hist_values[0]]] + list(hist_values[1:])
        tasks = [stacked.primary] + list(tasks[1:])
        status, violation, names = verify(problem, stacked.constraints, loop.lam, status)
    status, estimate = discretisation_check(problem, loop.lam, loop.y_T, status)
    if history is not None:
        history = PlanHistory(error_norm=torch.stack(history["error"]),
                              task_values=[torch.stack(h) for h in hist_values],
                              lam=torch.stack(history["lam"]) if settings.history_lam else None)
    ran = loop.ran
    return PlanResult(lam=loop.lam, status=status, iterations=loop.iterations, error_norm=loop.error_norm,
                      task_values=values, task_names=[t.name for t in tasks], y_T=loop.y_T, x_T=loop.x_T,
                      wall_time=time.perf_counter() - t_start, history=history,
                      info=dict(T=problem.T, settings=settings, system=system, basis=basis,  # for trajectory/save
                                x0=problem.x0, target=getattr(tasks[0], "target", None),
                                discretisation_error=estimate, **(info or {}),
                                **({} if loop.J1 is None else {"jacobian": loop.J1})),
                      backend="+".join(dict.fromkeys(b for b, _, _ in ran)),
                      compiled=any(c for _, c, _ in ran),
                      fallback="; ".join(dict.fromkeys(f for _, _, f in ran if f)) or None,
                      evaluations=loop.evaluations, constraint_names=names, constraint_violation=violation)
