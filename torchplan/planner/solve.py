"""The public :func:`plan`: checks, the single-batch solve, and the constraint phases."""
from __future__ import annotations

import dataclasses
import time
from typing import Callable, Sequence

import torch

from ..basis import ControlBasis
from ..constraints import Constraint, StackedPrimary
from ..result import PlanResult, Status
from ..result_join import join_results
from ..systems.base import AffineSystem
from ..tasks import ControlEnergyTask, Task
from .discretisation import choose_integrator, refine_discretisation, split_tolerance, tolerance
from .rules import resolve_step
from .loop import RUNNING, LoopState, run
from .outcome import build_result, constraint_names
from .problem import Problem, check_inputs
from . import layer, small
from .refine import RefinementStage
from .settings import CONSTRAINT_PHASES, IterationState, PlannerSettings

__all__ = ["plan", "solve"]


def solve(problem: Problem, *, progress: bool = False, callback=None) -> PlanResult:
    """One batch with one step rule, then (``settings.refine > 0``, a refinable rule, a second task)
    the manifold refinement of the converged samples.  ``step="auto"`` on a batch whose second gain is
    positive on some samples only (single and priority mode in one batch): each part with its own rule
    (:func:`solve_split`)."""
    two = len(problem.tasks) == 2
    positive = problem.gains[:, 1] > 0 if two else None
    secondary = two and bool(positive.any())
    if problem.settings.step == "auto" and secondary and not bool(positive.all()):
        return solve_split(problem, positive, progress=progress, callback=callback)
    t_start = time.perf_counter()
    rule = problem.settings.rule_for(len(problem.tasks), secondary=secondary)
    if small.eligible(problem, rule, progress):  # a few samples: the rule per sample (planner/small.py)
        loop = small.small_batch_loop(problem, rule, callback=callback)
    else:
        loop = LoopState.create(problem)
        run(rule, problem, loop, progress=progress, callback=callback)
    info = dict(rule.info(problem, loop))
    if problem.settings.refine > 0 and len(problem.tasks) > 1 and rule.refinable:
        loop.status[loop.status == RUNNING] = int(Status.MAX_ITER)
        stage = RefinementStage(problem.gains[:, 1] > 0)
        run(stage, problem, loop, progress=progress, callback=callback)
        info.update(stationarity=stage.stationarity, refine_steps=stage.steps)
    return build_result(problem, loop, t_start, info)


def _part(problem: Problem, sel: torch.Tensor, **settings) -> Problem:
    """The samples ``sel`` of ``problem`` as a problem of their own (``settings``: fields replaced)."""
    return Problem(system=problem.system, basis=problem.basis, tasks=[_Rows(t, sel) for t in problem.tasks],
                   x0=problem.x0[sel], lam0=problem.lam0[sel], T=problem.T, gains=problem.gains[sel],
                   settings=problem.settings.replace(**settings), hessian0=problem.rows(sel))


def solve_split(problem: Problem, positive: torch.Tensor, *, progress=False, callback=None) -> PlanResult:
    """``step="auto"`` on a mixed batch: the samples with a positive second gain (``positive (B,)``) with the
    rule ``auto`` gives two tasks, the others with the one it gives a single task, joined into one result
    in the batch's order (history rows aligned by iteration)."""
    t_start = time.perf_counter()
    parts = []
    for mask, secondary in ((positive, True), (~positive, False)):
        sel = torch.nonzero(mask).flatten()
        rule = resolve_step("auto", tasks=2, secondary=secondary, refine=problem.settings.refine,
                            metric=problem.settings.metric)
        res = solve(_part(problem, sel, step=rule), progress=progress,
                    callback=None if callback is None else _shifted(callback, sel))
        parts.append((sel, res))
    out = join_results(parts, problem.B)
    out.info["settings"] = problem.settings
    out.wall_time = time.perf_counter() - t_start
    return out


class _Rows(Task):
    """A bound task seen through a subset ``sel (B_s,)`` of its batch (phase 2 of the constraint phases)."""

    def __init__(self, task, sel):
        self.task, self.sel, self.name = task, sel, task.name

    def bind(self, system, basis, T, *, batch_size, dtype, device):
        return self

    def size(self, system, basis):
        return self.task.size(system, basis)

    def evaluate(self, ctx):
        return self.task.evaluate(dataclasses.replace(ctx, index=self.sel[ctx.index]))

    def quadratic_model(self, ev):
        return self.task.quadratic_model(ev)

    def weighted_coefficients(self, d, device=None):
        return self.task.weighted_coefficients(d, device)


class _ConstraintRows(Constraint):
    """A bound constraint seen through a subset ``sel`` of its batch."""

    def __init__(self, constraint, sel):
        self.constraint, self.sel = constraint, sel
        self.name, self.tolerance = constraint.name, constraint.tolerance

    def bind(self, system, basis, T, *, batch_size, dtype, device):
        return self

    def size(self, system, basis):
        return self.constraint.size(system, basis)

    def residual(self, ctx):
        return self.constraint.residual(dataclasses.replace(ctx, index=self.sel[ctx.index]))

    def violation(self, system, basis, x0, lam, T, integrator, index):
        return self.constraint.violation(system, basis, x0, lam, T, integrator, self.sel[index])


def _with_constraints(problem: Problem, constraints) -> Problem:
    if not constraints:
        return problem
    return dataclasses.replace(problem, tasks=[StackedPrimary(problem.tasks[0], constraints)] + problem.tasks[1:])


def _shifted(callback, sel):
    """A phase-2 callback that reports global sample indices."""
    def inner(state: IterationState):
        callback(IterationState(iteration=state.iteration, index=sel[state.index], lam=state.lam))
    return inner


def solve_in_phases(problem: Problem, constraints, later, *, progress=False, callback=None) -> PlanResult:
    """Phase ``"after"``: the tasks with the ``"always"`` constraints, then the converged samples with all rows
    (from the plan of phase 1); the two merged by :meth:`PlanResult.merge`."""
    t_start = time.perf_counter()
    system, basis = problem.system, problem.basis
    early = [c for c, lt in zip(constraints, later) if not lt]
    first = solve(_with_constraints(problem, early), progress=progress, callback=callback)
    names = constraint_names(constraints, system, basis)
    early_cols, k = [], 0
    for c, lt in zip(constraints, later):
        n = c.size(system, basis)
        if not lt:
            early_cols += list(range(k, k + n))
        k += n
    violation = torch.full((len(first), len(names)), float("nan"), dtype=first.lam.dtype, device=first.lam.device)
    if early_cols:
        violation[:, early_cols] = first.constraint_violation
    first.constraint_names, first.constraint_violation = names, violation
    sel = torch.nonzero(first.status == int(Status.CONVERGED)).flatten()
    if sel.numel() > 0:
        phase2 = Problem(system=system, basis=basis, tasks=[_Rows(t, sel) for t in problem.tasks],
                         x0=problem.x0[sel], lam0=first.lam[sel], T=problem.T, gains=problem.gains[sel],
                         settings=problem.settings, hessian0=problem.rows(sel))
        second = solve(_with_constraints(phase2, [_ConstraintRows(c, sel) for c in constraints]), progress=progress,
                       callback=None if callback is None else _shifted(callback, sel))
        first.merge(sel, second)
    first.wall_time = time.perf_counter() - t_start
    return first


def plan(
    system: AffineSystem,
    basis: ControlBasis,
    tasks: Sequence[Task],
    x0,
    lam0,
    T: float,
    *,
    settings: PlannerSettings | None = None,
    progress: bool = False,
    callback: Callable[[IterationState], None] | None = None,
    constraints: Sequence[Constraint] = (),
    constraint_phase: str | None = None,
    hessian0=None,
    **overrides,
) -> PlanResult:
    """Solve a batch of motion-planning problems by the task-priority method.

    Parameters
    ----------
    system, basis: the control system and the parametrisation ``Psi(t)``.
    tasks: ``[primary, secondary, ...]``; the first must be the end-point
        task (its error defines convergence).
    x0: ``(B, n)`` or ``(n,)``.  lam0: ``(B, d)`` or ``(d,)``.  T: horizon.
    settings: :class:`PlannerSettings`; keyword ``overrides`` replace fields
        (``plan(..., gains=(0.08,), tol=1e-8, step="fixed")``).  ``gains`` may
        also be ``(B, l)`` for per-sample gains.
    progress: show a tqdm bar over the passes.
    callback: called once per batched evaluation, before the active samples
        are evaluated, with an :class:`IterationState` (read-only copies).
    constraints: hard constraints (:mod:`torchplan.constraints`): their
        set-based residual rows are stacked with the primary task's error
        (convergence then needs ``||[e_1; rho]|| <= tol``), and every sample
        that meets ``tol`` is checked on the constraints' fine grids:
        ``converged`` only if all hold, else ``constraint_violated``.
    constraint_phase: when the rows of each constraint are stacked:
        ``"always"``: from the first iteration; ``"after"``: the samples
        first converge without them, then every converged sample continues
        from there with them (a sample whose plan already keeps the
        constraints stops after one evaluation; ``iterations`` and
        ``evaluations`` add up both phases, ``history`` holds phase 1 then
        phase 2).  ``None`` (default): each constraint's own ``phase``:
        ``"always"`` for :class:`~torchplan.constraints.ControlBound`,
        ``"after"`` for :class:`~torchplan.constraints.ObstacleAvoidance`
        (``docs/constraints.md`` measures both choices for both).
    hessian0: ``(B, d, d)`` or ``(d, d)``, priority rule only: the first quasi-Newton matrix of the
        Lagrangian, e.g. the :attr:`~torchplan.sensitivity.Sensitivity.hessian` of the nearby plan that
        ``lam0`` was predicted from (:func:`~torchplan.planner.replan`); samples whose rows are NaN start,
        as without it, from the secondary objective's Hessian.  Other rules ignore it.

    Returns
    -------
    PlanResult
        dtype and device follow the tensor inputs (float64 when given lists).  When ``x0`` or the
        primary task's ``target`` require grad, ``lam`` has a ``grad_fn``: its backward pass applies the
        plan's sensitivity (:mod:`torchplan.planner.layer`, ``docs/sensitivity.md``), not the iterations.
    """
    tasks = list(tasks)
    if not tasks or not all(isinstance(t, Task) for t in tasks):
        raise ValueError("tasks: expected a non-empty list of Task objects, the primary (end-point) task first")
    if layer.requires_grad(tasks, x0):  # a plan as a layer: solve on detached inputs, then attach the backward
        target = tasks[0].target
        plain_tasks, plain_x0 = layer.detached(tasks, x0)
        with torch.no_grad():
            res = plan(system, basis, plain_tasks, plain_x0, lam0, T, settings=settings, progress=progress,
                       callback=callback, constraints=constraints, constraint_phase=constraint_phase,
                       hessian0=hessian0, **overrides)
        return layer.attach(res, target, x0)
    settings = dataclasses.replace(settings or PlannerSettings(), **overrides)
    gains = settings.gains
    if not isinstance(gains, torch.Tensor) and len(gains) != len(tasks):
        raise ValueError(f"gains: expected one gain per task ({len(tasks)}), got {len(gains)}")
    x0, lam, T, gains, dtype, device, B = check_inputs(system, basis, tasks, x0, lam0, T, gains)
    if settings.metric is not None and tuple(torch.as_tensor(settings.metric).shape) != (basis.d, basis.d):
        raise ValueError(f"metric: expected shape ({basis.d}, {basis.d}) for a basis with d = {basis.d}, "
                         f"got {tuple(torch.as_tensor(settings.metric).shape)}")
    tasks = [t.bind(system, basis, T, batch_size=B, dtype=dtype, device=device) for t in tasks]
    constraints = list(constraints)
    if constraints and not all(isinstance(c, Constraint) for c in constraints):
        raise ValueError("constraints: expected a list of torchplan.constraints.Constraint objects "
                         "(ControlBound, ObstacleAvoidance)")
    if constraint_phase is not None and constraint_phase not in CONSTRAINT_PHASES:
        raise ValueError(f"constraint_phase: expected one of {CONSTRAINT_PHASES} or None, got {constraint_phase!r}")
    bound = [c.bind(system, basis, T, batch_size=B, dtype=dtype, device=device) for c in constraints]
    later = [(constraint_phase or c.phase) == "after" for c in constraints]
    automatic = settings.integrator.automatic
    if automatic:  # the planner chooses the method and the step (planner/discretisation.py), inputs checked
        shown, settings = split_tolerance(settings)
        chosen, _ = choose_integrator(system, basis, x0, lam, T, settings.integrator, tolerance(settings))
        shown, settings = shown.replace(integrator=chosen), settings.replace(integrator=chosen)
    else:
        settings = dataclasses.replace(settings, integrator=settings.integrator.resolved(T))  # the step made explicit
    hessian0 = _check_hessian0(hessian0, B, basis.d, dtype, device)
    problem = Problem(system=system, basis=basis, tasks=tasks, x0=x0, lam0=lam, T=T, gains=gains, settings=settings,
                      hessian0=hessian0)
    result = _solve_with(problem, bound, later, progress=progress, callback=callback)
    _record_objective(result, tasks, gains)
    if bound:  # per constraint row (the columns of constraint_violation): the sensitivity's activity test
        result.info["constraint_margins"] = [float(c.planning_margin) for c in bound
                                             for _ in range(c.size(system, basis))]
    if not automatic:
        return result

    def resolve(sel, lam_sel, integrator):  # the samples sel from their plans at a finer step: one batched solve
        part = Problem(system=system, basis=basis, tasks=[_Rows(t, sel) for t in tasks], x0=x0[sel], lam0=lam_sel,
                       T=T, gains=gains[sel], settings=settings.replace(integrator=integrator),
                       hessian0=None if hessian0 is None else hessian0[sel])
        return _solve_with(part, [_ConstraintRows(c, sel) for c in bound], later, progress=progress,
                           callback=None if callback is None else _shifted(callback, sel))

    t_start = time.perf_counter()
    result = refine_discretisation(result, T=T, integrator=settings.integrator, tol=tolerance(settings), basis=basis,
                                   resolve=resolve)
    result.wall_time += time.perf_counter() - t_start
    result.info["settings"] = shown  # the user's tolerances, the chosen integrator
    return result


def _check_hessian0(hessian0, B: int, d: int, dtype, device):
    """``hessian0`` as ``(B, d, d)`` of the batch's dtype and device (``None`` stays ``None``)."""
    if hessian0 is None:
        return None
    H = torch.as_tensor(hessian0, dtype=dtype, device=device)
    if H.dim() == 2 and tuple(H.shape) == (d, d):
        H = H.expand(B, d, d)
    if tuple(H.shape) != (B, d, d):
        raise ValueError(f"hessian0: expected shape ({B}, {d}, {d}) or ({d}, {d}), got {tuple(H.shape)}")
    bad = torch.nonzero(torch.isinf(H).flatten(1).any(dim=1)).flatten().tolist()
    if bad:
        raise ValueError(f"hessian0: infinite entries in samples {bad[:10]}; give NaN rows for samples without one")
    return H


def _record_objective(result: PlanResult, tasks, gains) -> None:
    """What :meth:`PlanResult.sensitivity` differentiates: ``info["secondary"] (B,)`` (the second gain is
    positive: priority mode) and, for a control-energy secondary, ``info["secondary_objective"]`` (its
    ``Q`` and the coefficients it weighs, as lists: saved with the result)."""
    two = len(tasks) == 2
    result.info["secondary"] = (gains[:, 1] > 0) if two else torch.zeros(len(result), dtype=torch.bool,
                                                                            device=gains.device)
    if two and isinstance(tasks[1], ControlEnergyTask):
        Q = tasks[1].hessian()
        result.info["secondary_objective"] = {"Q": Q.tolist(),
                                              "weighted": tasks[1].weighted_coefficients(Q.shape[0]).tolist(),
                                              "sigma": torch.as_tensor(tasks[1].sigma, device="cpu").tolist()}


def _solve_with(problem: Problem, bound, later, *, progress=False, callback=None) -> PlanResult:
    """:func:`solve` with the bound constraints ``bound`` stacked when their phase (``later``) says so."""
    if not bound:
        return solve(problem, progress=progress, callback=callback)
    if any(later):
        return solve_in_phases(problem, bound, later, progress=progress, callback=callback)
    return solve(_with_constraints(problem, bound), progress=progress, callback=callback)
