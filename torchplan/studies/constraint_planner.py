"""torchplan's side of the constraints study (``docs/constraints.md``): the planner on the oracle's cases.

:func:`torchplan_cases` takes cases of :mod:`torchplan.studies.constraint_cases` and plans them all from
the paper's ``lam0`` (embedded in the case's basis, no warm start), grouping the cases that share a
system and a basis into one planner batch.  How each constraint is imposed:

* rudder bound ``b``: ``method="saturation"`` (default): the ship becomes
  :class:`~torchplan.systems.bounded.BoundedInputs` with ``|delta| < b`` by construction;
  ``method="constraint"``: a set-based :class:`~torchplan.constraints.ControlBound` row (the plan stays
  in the basis' span);
* thrust ``"free"``: saturated into ``thrust_range`` (or a ``ControlBound`` row); ``"fixed"``: saturated
  into ``300 kN +- 1 N`` (both methods: the planner has no other way to hold a coefficient);
* obstacle: an :class:`~torchplan.constraints.ObstacleAvoidance` row per sample (per-sample discs),
  clearance :data:`CLEARANCE` m, checked on the 1 s grid.

Every plan is verified independently of the planner's own check (:func:`verify_plan`): the applied
controls on a 0.1 s grid (max |delta|, thrust range), the end point by a fresh rollout, and for
obstacles the distance of the route (rollout at dt = 1 s) to the disc on the 1 s grid; the energy is
that of the applied rudder, ``1/2 int delta^2 dt`` (trapezoid on 0.1 s).  :func:`respects` is the
study's verdict on a plan.

The study compares plans of the *discrete* problem (RK4 at dt = 5 s, the map IPOPT solves), so the
planner's a-posteriori half-step check is off (``discretisation_tol=inf``).  ``step`` is a rule name or
a :class:`~torchplan.planner.rules.StepRule` object; a group whose rule refuses the problem
(``ValueError`` at the start) gives rows with status ``"refused"`` and the message under ``error``.
"""
from __future__ import annotations

import time
from collections import defaultdict

import torch

from ..integrate import Integrator, rollout
from ..jacobian import endpoint_map
from ..planner import plan
from ..constraints import ControlBound, ObstacleAvoidance
from ..ship.problem import PAPER, ShipProblem

from .summary import percentile, wilson_interval

__all__ = ["torchplan_cases", "torchplan_rows", "verify_plan", "respects", "case_problem", "priority_rows",
           "choices_summary", "TORCHPLAN_RUNS", "PRIORITY_RUNS"]

CLEARANCE = 5.0  # [m] planning margin around a disc
OBSTACLE_WEIGHT = 1.0
FIXED_BAND = 1.0  # [N] half width of the "fixed" thrust band
METHODS = ("saturation", "constraint")
RULE_INFO = ("stationarity", "freed", "freed_at", "held_drift")  # per-sample info of the priority rule, when present

#: the planner runs of every case: (method, mode, refine); the first fills the tables' torchplan columns
TORCHPLAN_RUNS = (("saturation", "priority", 100), ("saturation", "single", 0), ("constraint", "priority", 100),
                  ("constraint", "single", 0))
#: the priority rule's runs (label, bound method, rule kind): ``"priority"`` the rule by name, ``"rows"`` the
#: rule with the active-rows change, ``"rows-free"`` that with ``secondary_free`` and ``reg`` 0.01 (the rule
#: objects are the script's: ``experiments/constraints.py``); no refinement
PRIORITY_RUNS = (("saturation/priority", "saturation", "priority"),
                 ("constraint/priority", "constraint", "priority"),
                 ("saturation/priority-rows", "saturation", "rows"),
                 ("constraint/priority-rows", "constraint", "rows"),
                 ("saturation/priority-rows-free", "saturation", "rows-free"))
#: the IPOPT fields copied into the priority rule's result files
IPOPT_KEYS = ("verdict", "energy", "thrust", "max_abs_delta", "status", "best_origin", "unconstrained_clearance")


def _thrust_range(case):
    if case["thrust"] == "fixed":
        v = float(case.get("thrust_value") or PAPER["lam0"][0])
        return (v - FIXED_BAND, v + FIXED_BAND)
    return tuple(float(v) for v in case["thrust_range"])


def _group_key(case, method):
    return (case["variant"], str(case["basis"]), case["thrust"], case.get("bound"), bool(case.get("obstacle")),
            float(case["T"]), float(case["dt"]), method)


def case_problem(case, method, targets, lam0):
    """The :class:`~torchplan.ship.problem.ShipProblem` of a group of cases like ``case`` (``targets (B, 3)``,
    ``lam0 (B, 5)``; bounds by ``method``, a fixed thrust always saturated) and the extra constraints
    (a ``ControlBound`` row for ``method="constraint"``)."""
    rng = _thrust_range(case)
    bound = case.get("bound")
    sat_method = "saturation" if (method == "saturation" or case["thrust"] == "fixed") else "constraint"
    prob = ShipProblem(variant=case["variant"], T=float(case["T"]), x0=torch.tensor(case["x0"], dtype=torch.float64),
                       target=targets, lam0=lam0, harmonics=None if case["basis"] == "paper" else int(case["basis"]),
                       rudder_bound=bound if method == "saturation" else None,
                       thrust_range=rng, bound_method=sat_method)
    extra = []
    if method == "constraint" and bound is not None:
        extra.append(ControlBound("delta", -bound, bound, name="bound[delta]"))
    return prob, extra


def verify_plan(system, basis, x0, lam, T, target, dt, *, obstacle=None) -> list[dict]:
    """Independent checks of plans ``lam (B, d)`` from ``x0 (B, n)`` to ``target (B, 3)`` (see the module
    docstring); ``obstacle``: ``(centers (B, 2), radii (B,))``.  One dict per plan: ``endpoint_error``,
    ``max_abs_delta``, ``thrust`` (mean), ``thrust_min``, ``thrust_max``, ``energy`` and ``min_clearance``."""
    t = torch.linspace(0.0, T, int(round(T / 0.1)) + 1, dtype=torch.float64)
    u = system.applied_controls(basis.controls(lam, t))  # (B, K, m)
    dens = 0.5 * u[..., 1] ** 2
    energy = 0.1 * (dens.sum(1) - 0.5 * (dens[:, 0] + dens[:, -1]))
    y = endpoint_map(system, basis, x0, lam, T, integrator=Integrator(step_size=dt))
    err = (y - target).abs().amax(dim=1)
    out = [dict(endpoint_error=float(err[b]), max_abs_delta=float(u[b, :, 1].abs().max()),
                thrust=float(u[b, :, 0].mean()), thrust_min=float(u[b, :, 0].min()), thrust_max=float(u[b, :, 0].max()),
                energy=float(energy[b])) for b in range(lam.shape[0])]
    if obstacle is not None:
        centers, radii = obstacle
        tt = torch.arange(0.0, T + 1e-9, 1.0, dtype=torch.float64)
        tr = rollout(system, basis, x0, lam, T, integrator=Integrator(step_size=1.0), times=tt)
        dist = torch.sqrt(((tr.x[:, :, :2] - centers[:, None, :]) ** 2).sum(-1)).amin(dim=1) - radii
        for b in range(lam.shape[0]):
            out[b]["min_clearance"] = float(dist[b])
    return out


def _step_name(step) -> str:
    return step if isinstance(step, str) else step.name


def torchplan_cases(cases, *, method="saturation", mode="priority", step="adaptive", max_iter=500, refine=0,
                    constraint_phase=None, progress=None) -> list[dict]:
    """Plan every case (grouped into batches); one dict per case, in order.

    Keys: ``method``, ``mode``, ``step``, ``status``, ``iterations``, ``evaluations``, ``wall_time`` (of the
    case's batch, divided by its size), ``lam``, ``constraint_violation`` (the planner's own check), the
    rule's per-sample info of ``RULE_INFO`` where it gives them, and the independent checks of
    :func:`verify_plan`; a refused group: ``status="refused"`` and ``error``.  ``constraint_phase``:
    :func:`torchplan.plan`'s (``None``: each constraint's default); ``progress(key, B, wall, labels)``
    after every batch.
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    groups = defaultdict(list)
    for i, c in enumerate(cases):
        groups[_group_key(c, method)].append(i)
    out: list = [None] * len(cases)
    for key, idx in groups.items():
        first = cases[idx[0]]
        targets = torch.tensor([cases[i]["target"] for i in idx], dtype=torch.float64)
        B = len(idx)
        lam0 = torch.tensor(PAPER["lam0"], dtype=torch.float64).repeat(B, 1)
        prob, extra = case_problem(first, method, targets, lam0)
        obstacle = None
        if first.get("obstacle"):
            centers = torch.tensor([cases[i]["obstacle"]["center"] for i in idx], dtype=torch.float64)
            radii = torch.tensor([cases[i]["obstacle"]["radius"] for i in idx], dtype=torch.float64)
            ob = ObstacleAvoidance(centers[:, None, :], radii[:, None], clearance=CLEARANCE)
            ob.weight = OBSTACLE_WEIGHT
            extra.append(ob)
            obstacle = (centers, radii)
        tasks = prob.tasks(mode)
        x0 = prob.x0.repeat(B, 1)
        base = dict(method=method, mode=mode, step=_step_name(step), refine=refine)
        t0 = time.perf_counter()
        try:
            res = plan(prob.system, prob.basis, tasks, x0, prob.initial_lam(), prob.T,
                          gains=tuple(PAPER["gains"][: len(tasks)]), step=step, max_iter=max_iter,
                          refine=refine if len(tasks) > 1 else 0, discretisation_tol=float("inf"),
                          integrator=Integrator(step_size=float(first["dt"])), constraints=prob.constraints() + extra,
                          constraint_phase=constraint_phase)
        except ValueError as exc:  # the rule refuses this problem (e.g. no room in the primary's null space)
            for i in idx:
                out[i] = dict(base, status="refused", error=str(exc), batch_size=B)
            if progress is not None:
                progress(key, B, time.perf_counter() - t0, ["refused"] * B)
            continue
        wall = time.perf_counter() - t0
        checks = verify_plan(prob.system, prob.basis, x0, res.lam, prob.T, targets, float(first["dt"]),
                             obstacle=obstacle)
        labels = res.status_labels()
        for k, i in enumerate(idx):
            viol = None if res.constraint_violation is None else res.constraint_violation[k].tolist()
            rule_info = {name: res.info[name][k].tolist() for name in RULE_INFO
                         if isinstance(res.info.get(name), torch.Tensor)}
            out[i] = dict(base, status=labels[k], iterations=int(res.iterations[k]),
                          evaluations=int(res.evaluations[k]), wall_time=wall / B, batch_size=B, backend=res.backend,
                          lam=res.lam[k].tolist(), constraint_violation=viol, **rule_info, **checks[k])
        if progress is not None:
            progress(key, B, wall, labels)
    return out


def respects(case, row, *, bound_tol=1e-9, clear_tol=0.0) -> bool:
    """Whether a torchplan row reached the target and respects the case's constraints (independent checks):
    ``converged``, end point to 1e-6, ``max |delta|`` within the bound, the thrust in its range (to 1e-6 N)
    and the clearance ``>= -clear_tol``."""
    if row["status"] != "converged":
        return False
    ok = row["endpoint_error"] <= 1e-6
    if case.get("bound") is not None:
        ok = ok and row["max_abs_delta"] <= case["bound"] + bound_tol
    if case["thrust"] == "free":
        lo, hi = case["thrust_range"]
        ok = ok and lo - 1e-6 <= row["thrust_min"] and row["thrust_max"] <= hi + 1e-6
    if case.get("obstacle"):
        ok = ok and row["min_clearance"] >= -clear_tol
    return bool(ok)


def torchplan_rows(cases, runs=TORCHPLAN_RUNS[:1]) -> list[dict]:
    """The planner runs ``runs`` (``(method, mode, refine)``, adaptive step) on ``cases``; one dict per case
    with the first run's fields at the top level and every run under ``runs["method/mode"]``."""
    per_run = {f"{method}/{mode}": torchplan_cases(cases, method=method, mode=mode, refine=refine)
               for method, mode, refine in runs}
    out = []
    for k in range(len(cases)):
        first = dict(per_run[f"{runs[0][0]}/{runs[0][1]}"][k])
        first["runs"] = {name: rows[k] for name, rows in per_run.items()}
        out.append(first)
    return out


def priority_rows(data, rules, *, log=None) -> tuple[list, dict]:
    """The priority rule's runs :data:`PRIORITY_RUNS` (``rules``: kind -> rule name or object) on the cases
    of a result group ``data`` (priority mode, no refinement).  Returns ``(rows, walls)``: per case
    ``dict(case, ipopt (the IPOPT_KEYS fields), adaptive (the committed run "saturation/priority" without
    lam), torchplan={label: row})`` and the wall time of each run."""
    cases = [row["case"] for row in data["rows"]]
    per_run, walls = {}, {}
    for label, method, kind in PRIORITY_RUNS:
        t1 = time.perf_counter()
        per_run[label] = torchplan_cases(cases, method=method, mode="priority", step=rules[kind], refine=0)
        walls[label] = time.perf_counter() - t1
        counts: dict = {}
        for r in per_run[label]:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        if log:
            log(f"{label}: {counts}, {walls[label]:.0f} s")
    rows = []
    for k, row in enumerate(data["rows"]):
        ip = {key: row["ipopt"].get(key) for key in IPOPT_KEYS if key in row["ipopt"]}
        adaptive = (row.get("torchplan") or {}).get("runs", {}).get("saturation/priority")
        if adaptive:  # the committed adaptive run (priority mode, refine 100) beside it
            adaptive = {key: v for key, v in adaptive.items() if key != "lam"}
        rows.append(dict(case=row["case"], ipopt=ip, adaptive=adaptive,
                         torchplan={label: rs[k] for label, rs in per_run.items()}))
    return rows, walls


def choices_summary(cases, rows, wall) -> dict:
    """One row of ``constraints_choices.json``: how many of the plans ``rows`` :func:`respects` its case
    (with the Wilson 95 % interval), the statuses, the evaluations (median, p90) and the wall time."""
    ok = [respects(c, r) for c, r in zip(cases, rows)]
    st: dict = {}
    for r in rows:
        st[r["status"]] = st.get(r["status"], 0) + 1
    lo, hi = wilson_interval(sum(ok), len(ok))
    return dict(n=len(ok), success=int(sum(ok)), wilson95=[lo, hi], statuses=st,
                evaluations_median=percentile([r["evaluations"] for r in rows], 50),
                evaluations_p90=percentile([r["evaluations"] for r in rows], 90), wall_time=wall)


def choices_run(cases, **kw) -> dict:
    """:func:`choices_summary` of the planner (single task, ``kw`` of :func:`torchplan_cases`) on ``cases``."""
    t0 = time.perf_counter()
    rows = torchplan_cases(cases, mode="single", **kw)
    return choices_summary(cases, rows, time.perf_counter() - t0)
