"""Tasks beyond the paper on its container ship (``docs/beyond_the_paper.md``), each on the paper case.

* :func:`rudder_bound_rows`: the rudder bound as a task, end point > ``|delta| <= bound`` > energy, against the
  single-task and end point > energy baselines (``rudder_bound_<variant>.json``);
* :func:`metric_rows`: the weighted metric ``W = basis.gram(R, T)``, ``R = diag(1 / Gamma_ref^2, 1 / delta_ref^2)``
  (both controls counted alike in ``<u1, u2> = int u1^T R u2 dt``), single-task and end point > energy
  (``metric_<variant>.json``);
* :func:`obstacle_study`: discs on the end point > energy route, end point > obstacle > energy (``obstacle.json``).

Every run uses the paper's rule (:data:`PAPER_RULE`: the fixed gains, ``(0.08, 0.04)``, the single task as
``gamma_2 = 0`` in the same batch; no half-step check: the committed results predate the other step rules and the
check) and RK4 at ``dt``; a row holds the status, iterations, end-point error and the control figures of
:meth:`torchplan.ship.problem.ShipProblem.metrics` (tensors where the result files keep histories).
"""
from __future__ import annotations

import time

import numpy as np
import torch

from ..integrate import Integrator, rollout
from ..planner import PlannerSettings, plan
from ..result import Status
from ..ship.problem import PAPER, paper_problem
from ..tasks import ControlBoundTask, ControlEnergyTask, EndpointTask, ObstacleTask

__all__ = ["ship_problem", "plan_rows", "rudder_bound_rows", "metric_rows", "route", "min_clearance",
           "obstacle_study", "GAMMA_REF", "DELTA_REF", "BOTH_MODES", "PAPER_RULE"]

F64 = torch.float64
#: the reference thrust [N] and rudder angle [rad] of the weighted metric
GAMMA_REF, DELTA_REF = 3e5, 0.175
#: per-sample gains of one batch of both modes: single task, end point > energy
BOTH_MODES = ((0.08, 0.0), (0.08, 0.04))
#: the planner options of every run: the paper's fixed-gain update, the discrete problem (no half-step check)
PAPER_RULE = dict(step="fixed", discretisation_tol=float("inf"))


def ship_problem(variant: str, dt: float):
    """The paper case of ``variant`` with RK4 at ``dt`` (:func:`torchplan.ship.problem.paper_problem`)."""
    return paper_problem(variant, settings=PlannerSettings(integrator=Integrator(step_size=dt)))


def _solve(prob, tasks, lam0, gains, **kw):
    return plan(prob.system, prob.basis, tasks, prob.x0, lam0, prob.T, settings=prob.settings, gains=gains,
                **PAPER_RULE, **kw)


def plan_rows(prob, res, modes, *, bound_task=None) -> list[dict]:
    """One row per sample of the plan ``res``: ``mode`` (``modes[b]``, or ``modes`` for all), status, iterations,
    ``||e_1||``, energy, max ``|delta|``, time outside the paper's bound, thrust, ``lam (d,)``; with ``bound_task``
    (a :class:`~torchplan.tasks.ControlBoundTask`) also its value ``bound_value``."""
    m = prob.metrics(res.lam)
    out = []
    for b in range(res.lam.shape[0]):
        row = dict(mode=modes[b] if isinstance(modes, list) else modes, status=Status(int(res.status[b])).name.lower(),
                   iterations=int(res.iterations[b]), error_norm=float(res.error_norm[b]),
                   energy=float(m.energy[b]), max_abs_rudder=float(m.max_abs_rudder[b]),
                   fraction_outside=float(m.fraction_outside[b]), thrust=float(m.thrust[b]), lam=res.lam[b])
        if bound_task is not None:
            row["bound_value"] = float(bound_task.value(prob.basis, res.lam[b:b + 1], prob.T)[0])
        out.append(row)
    return out


def rudder_bound_rows(variant: str, *, dt: float = 5.0, bound: float = PAPER["rudder_bound"], bound_gain: float = 0.1,
                      max_iter: int = 1500, extra: int = 300, samples: int = 3001):
    """Yields the rows of ``rudder_bound_<variant>.json`` as they finish: the single-task and end point > energy
    baselines (stacks ``single``, ``priority``; one batch), then end point > bound > energy (stack
    ``end>bound>energy (extra <extra>)``, gains ``(0.08, bound_gain, 0.04)``) with its ``bound_history (I+1,)``,
    ``error_history (I+1,)``, ``first_converged_iteration`` (the first ``||e_1|| <= 1e-6``, or ``None``) and the
    bound's value there.  The bound task samples ``|delta|`` at ``samples`` times; every row has ``variant``,
    ``stack``, ``wall_time`` (of its batch) and ``bound``."""
    prob = ship_problem(variant, dt)
    lam0 = prob.initial_lam()
    task = ControlBoundTask(1, -bound, bound, samples=samples)
    t0 = time.perf_counter()
    base = _solve(prob, prob.tasks("priority"), lam0, torch.tensor(BOTH_MODES, dtype=F64), max_iter=max_iter)
    wall = time.perf_counter() - t0
    for r in plan_rows(prob, base, ["single", "priority"], bound_task=task):
        yield dict(variant=variant, stack=r["mode"], wall_time=wall, bound=bound, **r)
    t0 = time.perf_counter()
    res = _solve(prob, [EndpointTask(prob.target), task, ControlEnergyTask(prob.sigma)], lam0, (0.08, bound_gain, 0.04),
                 max_iter=max_iter, extra_iterations=extra, history=True)
    wall = time.perf_counter() - t0
    r = plan_rows(prob, res, f"end>bound>energy (extra {extra})", bound_task=task)[0]
    values = res.history.task_values[1][:, 0, 0]
    met = (res.history.error_norm[:, 0] <= 1e-6).nonzero()
    r["bound_history"] = values
    r["first_converged_iteration"] = int(met[0]) if met.numel() else None
    r["bound_at_first_convergence"] = float(values[int(met[0])]) if met.numel() else None
    r["error_history"] = res.history.error_norm[:, 0]
    yield dict(variant=variant, stack=r["mode"], wall_time=wall, bound=bound, **r)


def metric_rows(variant: str, *, dt: float = 5.0, max_iter: int = 1500) -> list[dict]:
    """The rows of ``metric_<variant>.json``: single-task and end point > energy in one batch with the metric
    ``W = basis.gram(R, T)``, ``R = diag(1 / GAMMA_REF^2, 1 / DELTA_REF^2)``; each with ``lam (d,)`` and
    ``error_history (I+1,)``."""
    prob = ship_problem(variant, dt)
    W = prob.basis.gram([1.0 / GAMMA_REF**2, 1.0 / DELTA_REF**2], prob.T)
    t0 = time.perf_counter()
    res = _solve(prob, prob.tasks("priority"), prob.initial_lam(), torch.tensor(BOTH_MODES, dtype=F64),
                 max_iter=max_iter, metric=W, history=True)
    wall = time.perf_counter() - t0
    m = prob.metrics(res.lam)
    return [dict(variant=variant, mode=mode, metric="W=gram(R,T)", status=Status(int(res.status[b])).name.lower(),
                 iterations=int(res.iterations[b]), energy=float(m.energy[b]),
                 max_abs_rudder=float(m.max_abs_rudder[b]),
                 thrust=float(m.thrust[b]), fraction_outside=float(m.fraction_outside[b]), lam=res.lam[b],
                 wall_time=wall, error_history=res.history.error_norm[:, b])
            for b, mode in enumerate(("single", "priority"))]


def route(prob, lam, dt: float, *, samples: int = 601):
    """``(t (K,), x (K, 6))`` of the plan ``lam (d,)`` from the paper's start on ``samples`` equally spaced times
    (NumPy; RK4 at ``dt``)."""
    t = torch.linspace(0, prob.T, samples, dtype=F64)
    tr = rollout(prob.system, prob.basis, torch.tensor([PAPER["x0"]], dtype=F64),
                 torch.as_tensor(lam, dtype=F64).view(1, -1), prob.T, integrator=Integrator(step_size=dt), times=t)
    return tr.times.numpy(), tr.x[0].numpy()


def min_clearance(x, centers, radius: float) -> float:
    """The least distance of the route ``x (K, >= 2)`` (north, east first) to the edges of the discs of ``radius``
    around ``centers (m, 2)`` (negative: inside a disc)."""
    d = np.sqrt(((np.asarray(x)[:, None, :2] - np.asarray(centers)[None]) ** 2).sum(-1)) - radius
    return float(d.min())


def obstacle_study(variant: str = "son-nomoto", *, baseline: dict | None = None, dt: float = 5.0, radius: float = 80.0,
                   clearance: float = 20.0, at=(0.35, 0.7), straight: bool = False, gain: float = 0.1,
                   extra: int = 300, max_iter: int = 1500, warm: bool = False):
    """Discs of ``radius`` at the fractions ``at`` of ``T`` on the end point > energy route (``straight``: on the
    start-target segment instead), then end point > obstacle > energy (gains ``(0.08, gain, 0.04)``, ``extra``
    iterations after the end point is met) from ``lam0`` or (``warm``) from the baseline plan.  ``baseline``:
    ``dict(lam, iterations, source)`` of the end point > energy plan (solved here when ``None``).  Returns
    ``(result, routes)``: the dict of ``obstacle.json`` and ``{"baseline": (t, x), "obstacle": (t, x)}``
    (:func:`route`)."""
    prob = ship_problem(variant, dt)
    lam0 = prob.initial_lam()
    if baseline is None:
        res = _solve(prob, prob.tasks("priority"), lam0, (0.08, 0.04), max_iter=max_iter)
        baseline = dict(lam=res.lam[0].tolist(), iterations=int(res.iterations[0]), source="solved here")
    t_b, x_b = route(prob, baseline["lam"], dt)
    target = np.asarray(PAPER["target"])
    if straight:
        centers = [(f * target[0], f * target[1]) for f in at]
    else:
        centers = [tuple(float(v) for v in x_b[int(round(f * (len(t_b) - 1))), :2]) for f in at]
    times = torch.arange(0.0, prob.T + 1e-9, dt, dtype=F64)
    task = ObstacleTask(centers, [radius] * len(centers), clearance=clearance, times=times)
    start = torch.tensor([baseline["lam"]], dtype=F64) if warm else lam0
    t0 = time.perf_counter()
    res = _solve(prob, [EndpointTask(prob.target), task, ControlEnergyTask(prob.sigma)], start, (0.08, gain, 0.04),
                 max_iter=max_iter, extra_iterations=extra, history=True)
    wall = time.perf_counter() - t0
    t_o, x_o = route(prob, res.lam[0], dt)
    m_b, m_o = prob.metrics(torch.tensor([baseline["lam"]], dtype=F64)), prob.metrics(res.lam)
    out = dict(variant=variant, dt=dt, warm=warm, gain=gain, extra=extra, centers=centers, radius=radius,
               clearance=clearance,
               baseline=dict(**baseline, min_clearance=min_clearance(x_b, centers, radius), energy=float(m_b.energy[0]),
                             max_abs_rudder=float(m_b.max_abs_rudder[0]), thrust=float(m_b.thrust[0])),
               obstacle=dict(lam=res.lam[0], status=Status(int(res.status[0])).name.lower(),
                             iterations=int(res.iterations[0]), error_norm=float(res.error_norm[0]),
                             task_value=float(res.task_values[1][0, 0]),
                             min_clearance=min_clearance(x_o, centers, radius),
                             energy=float(m_o.energy[0]), max_abs_rudder=float(m_o.max_abs_rudder[0]),
                             thrust=float(m_o.thrust[0]), wall_time=wall,
                             obstacle_history=res.history.task_values[1][:, 0, 0],
                             error_history=res.history.error_norm[:, 0]))
    return out, dict(baseline=(t_b, x_b), obstacle=(t_o, x_o))
