"""torchplan's side of the constraints study: the planner on the oracle's cases, batched (a helper
module of ``experiments/constraints.py``, not a script).

:func:`torchplan_cases` takes the JSON-safe cases of ``experiments/constraints.py``
(``kind`` "bound" / "mc" / "obstacle"; ``variant``, ``basis``, ``thrust``,
``bound``, ``obstacle``, ``target``, ``x0``, ``T``, ``dt``) and plans them all
from the paper's ``lam0`` (embedded in the case's basis, no warm start),
grouping cases that share a system and a basis into one planner batch.

How each constraint is imposed (``docs/constraints.md``):

* rudder bound ``b``: ``method="saturation"`` (default): the ship becomes
  :class:`~torchplan.systems.bounded.BoundedInputs` with ``|delta| < b`` by
  construction; ``method="constraint"``: a set-based
  :class:`~torchplan.constraints.ControlBound` row (the plan stays in the
  basis' span);
* thrust ``"free"``: saturated into ``thrust_range`` (or a ``ControlBound`` row);
  ``"fixed"``: saturated into ``300 kN +- 1 N`` (both methods: the planner has no
  other way to hold a coefficient);
* obstacle: an :class:`~torchplan.constraints.ObstacleAvoidance` row per
  sample (per-sample discs), clearance ``CLEARANCE`` m, checked on the 1 s grid.

Every plan is verified independently of the planner's own check: the applied
controls on a 0.1 s grid (max |delta|, thrust range), the end point by a fresh
rollout, and for obstacles the distance of the route (rollout at dt = 1 s) to
the disc on the 1 s grid, as ``experiments/constraints.py``'s ``verify`` does for
IPOPT's plans.  The energy is that of the applied rudder,
``1/2 int delta^2 dt`` (trapezoid on 0.1 s).

The study compares plans of the *discrete* problem (RK4 at dt = 5 s, the map IPOPT solves), so the
planner's a-posteriori half-step check is off (``discretisation_tol=inf``; it was added after the
committed runs and would turn every dt = 5 s plan into ``discretisation``).  ``step`` is a rule name
or a :class:`~torchplan.planner.rules.StepRule` object; a group whose rule refuses the problem
(``ValueError`` at the start, e.g. the priority rule's "no room in the primary's null space") gives
rows with status ``"refused"`` and the message under ``error``.
"""
from __future__ import annotations

import time
from collections import defaultdict

import numpy as np
import torch

import torchplan as tp
from torchplan.constraints import ControlBound, ObstacleAvoidance
from torchplan.ship.problem import PAPER, ShipProblem

CLEARANCE = 5.0  # [m] planning margin around a disc
OBSTACLE_WEIGHT = 1.0
CONSTRAINT_PHASE = None  # plan()'s constraint_phase (None: each constraint's default)
FIXED_BAND = 1.0  # [N] half width of the "fixed" thrust band
METHODS = ("saturation", "constraint")


def _thrust_range(case):
    if case["thrust"] == "fixed":
        v = float(case.get("thrust_value") or PAPER["lam0"][0])
        return (v - FIXED_BAND, v + FIXED_BAND)
    return tuple(float(v) for v in case["thrust_range"])


def _group_key(case, method):
    return (case["variant"], str(case["basis"]), case["thrust"], case.get("bound"), bool(case.get("obstacle")),
            float(case["T"]), float(case["dt"]), method)


def _problem(case, method, targets, lam0):
    """The :class:`ShipProblem` of a group (bounds by ``method``; the fixed thrust always saturated)."""
    rng = _thrust_range(case)
    bound = case.get("bound")
    # a fixed thrust is held by saturation in both methods; a free one follows the method
    sat_method = "saturation" if (method == "saturation" or case["thrust"] == "fixed") else "constraint"
    prob = ShipProblem(variant=case["variant"], T=float(case["T"]), x0=torch.tensor(case["x0"], dtype=torch.float64),
                       target=targets, lam0=lam0, harmonics=None if case["basis"] == "paper" else int(case["basis"]),
                       rudder_bound=bound if method == "saturation" else None,
                       thrust_range=rng, bound_method=sat_method)
    extra = []
    if method == "constraint" and bound is not None:
        extra.append(ControlBound("delta", -bound, bound, name="bound[delta]"))
    return prob, extra


def verify_plan(system, basis, x0, lam, T, target, dt, *, obstacle=None):
    """Independent checks of plans ``lam (B, d)`` (see the module docstring); a list of dicts."""
    t = torch.linspace(0.0, T, int(round(T / 0.1)) + 1, dtype=torch.float64)
    u = system.applied_controls(basis.controls(lam, t))  # (B, K, m)
    dens = 0.5 * u[..., 1] ** 2
    energy = 0.1 * (dens.sum(1) - 0.5 * (dens[:, 0] + dens[:, -1]))
    y = tp.endpoint_map(system, basis, x0, lam, T, integrator=tp.Integrator(step_size=dt))
    err = (y - target).abs().amax(dim=1)
    out = [dict(endpoint_error=float(err[b]), max_abs_delta=float(u[b, :, 1].abs().max()),
                thrust=float(u[b, :, 0].mean()), thrust_min=float(u[b, :, 0].min()), thrust_max=float(u[b, :, 0].max()),
                energy=float(energy[b])) for b in range(lam.shape[0])]
    if obstacle is not None:
        centers, radii = obstacle
        tt = torch.arange(0.0, T + 1e-9, 1.0, dtype=torch.float64)
        tr = tp.rollout(system, basis, x0, lam, T, integrator=tp.Integrator(step_size=1.0), times=tt)
        dist = torch.sqrt(((tr.x[:, :, :2] - centers[:, None, :]) ** 2).sum(-1)).amin(dim=1) - radii
        for b in range(lam.shape[0]):
            out[b]["min_clearance"] = float(dist[b])
    return out


RULE_INFO = ("stationarity", "freed", "freed_at", "held_drift")  # per-sample info of the priority rule, when present


def _step_name(step) -> str:
    return step if isinstance(step, str) else step.name


def torchplan_cases(cases, *, method="saturation", mode="priority", step="adaptive", max_iter=500, refine=0,
                    progress=None) -> list[dict]:
    """Plan every case (grouped into batches); one dict per case, in order.

    Keys: ``method``, ``mode``, ``step``, ``status``, ``iterations``, ``evaluations``,
    ``wall_time`` (of the case's batch, divided by its size), ``lam``, ``constraint_violation``
    (the planner's own check), the rule's per-sample info of :data:`RULE_INFO` where it gives them,
    and the independent checks of :func:`verify_plan`; a refused group: ``status="refused"`` and ``error``.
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
        prob, extra = _problem(first, method, targets, lam0)
        obstacle = None
        if first.get("obstacle"):
            centers = torch.tensor([cases[i]["obstacle"]["center"] for i in idx], dtype=torch.float64)
            radii = torch.tensor([cases[i]["obstacle"]["radius"] for i in idx], dtype=torch.float64)
            ob = ObstacleAvoidance(centers[:, None, :], radii[:, None], clearance=CLEARANCE)
            ob.weight = OBSTACLE_WEIGHT
            extra.append(ob)
            obstacle = (centers, radii)
        system, basis = prob.system, prob.basis
        tasks = prob.tasks(mode)
        x0 = prob.x0.repeat(B, 1)
        lam_init = prob.initial_lam()
        gains = tuple(PAPER["gains"][: len(tasks)])
        t0 = time.perf_counter()
        try:
            res = tp.plan(system, basis, tasks, x0, lam_init, prob.T, gains=gains, step=step, max_iter=max_iter,
                          refine=refine if len(tasks) > 1 else 0, discretisation_tol=float("inf"),
                          integrator=tp.Integrator(step_size=float(first["dt"])), constraints=prob.constraints() + extra,
                          constraint_phase=CONSTRAINT_PHASE)
        except ValueError as exc:  # the rule refuses this problem (e.g. no room in the primary's null space)
            for i in idx:
                out[i] = dict(method=method, mode=mode, step=_step_name(step), refine=refine, status="refused",
                              error=str(exc), batch_size=B)
            if progress is not None:
                progress(key, B, time.perf_counter() - t0, ["refused"] * B)
            continue
        wall = time.perf_counter() - t0
        checks = verify_plan(system, basis, x0, res.lam, prob.T, targets, float(first["dt"]), obstacle=obstacle)
        labels = res.status_labels()
        for k, i in enumerate(idx):
            viol = None if res.constraint_violation is None else res.constraint_violation[k].tolist()
            rule_info = {name: res.info[name][k].tolist() for name in RULE_INFO
                         if isinstance(res.info.get(name), torch.Tensor)}
            out[i] = dict(method=method, mode=mode, step=_step_name(step), refine=refine, status=labels[k],
                          iterations=int(res.iterations[k]), evaluations=int(res.evaluations[k]), wall_time=wall / B,
                          batch_size=B, backend=res.backend, lam=res.lam[k].tolist(), constraint_violation=viol,
                          **rule_info, **checks[k])
        if progress is not None:
            progress(key, B, wall, labels)
    return out


def respects(case, row, *, bound_tol=1e-9, clear_tol=0.0) -> bool:
    """Whether a torchplan row reached the target and respects the case's constraints (independent checks)."""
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


def figure():
    """``docs/figures/constraints_torchplan.png``: torchplan's plans of the oracle's cases (the first run):
    the applied rudder of the son-nomoto 0.06 rad cases with free thrust, and the routes around six
    blocking discs at 300 kN."""
    import json
    import os

    from _common import RESULTS, pyplot, save_figure

    def rows(name):
        with open(os.path.join(RESULTS, name + ".json")) as fh:
            return json.load(fh)["rows"]

    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.2))
    T = PAPER["T"]
    t = torch.linspace(0.0, T, 1501, dtype=torch.float64)
    for r in rows("constraints_oracle"):
        c = r["case"]
        if c["variant"] != "son-nomoto" or c["bound"] != 0.06 or not r.get("torchplan"):
            continue
        tpr = r["torchplan"]
        prob, _ = _problem(c, tpr["method"], torch.tensor([c["target"]], dtype=torch.float64),
                           torch.tensor([PAPER["lam0"]], dtype=torch.float64))
        u = prob.system.applied_controls(prob.basis.controls(torch.tensor([tpr["lam"]], dtype=torch.float64), t))[0]
        tag = "paper basis" if c["basis"] == "paper" else f"{c['basis']} harmonics"
        a1.plot(t.numpy(), u[:, 1].numpy(), "-" if c["thrust"] == "free" else "--",
                label=f"{tag}, thrust {'free' if c['thrust'] == 'free' else '300 kN'}: {tpr['status']}, "
                      f"{u[:, 0].mean() / 1e6:.2f} MN, energy {tpr['energy']:.4f}")
    for sgn in (1, -1):
        a1.axhline(sgn * 0.06, color="k", ls=":", lw=0.8)
    a1.set_xlabel("t [s]")
    a1.set_ylabel("applied delta [rad]")
    a1.set_title("torchplan, son-nomoto, |delta| <= 0.06 rad by saturation; solid: thrust in [0.1, 1.5] MN, "
                 "dashed: 300 kN", fontsize=9)
    a1.legend(fontsize=7)
    obs = [r for name in ("constraints_oracle_obstacles_fixed", "constraints_oracle_obstacles_fixed_part100-200")
           for r in rows(name) if (r["ipopt"].get("unconstrained_clearance") or 1) < 0 and r.get("torchplan")]
    obs = sorted(obs, key=lambda r: r["case"]["obstacle"]["radius"])
    pick = [obs[int(i)] for i in np.linspace(0, len(obs) - 1, min(6, len(obs)))] if obs else []
    tt = torch.arange(0.0, T + 1e-9, 1.0, dtype=torch.float64)
    for i, r in enumerate(pick):
        c, tpr = r["case"], r["torchplan"]
        prob, _ = _problem(c, tpr["method"], torch.tensor([c["target"]], dtype=torch.float64),
                           torch.tensor([PAPER["lam0"]], dtype=torch.float64))
        x = tp.rollout(prob.system, prob.basis, torch.tensor([c["x0"]], dtype=torch.float64),
                       torch.tensor([tpr["lam"]], dtype=torch.float64), T, integrator=tp.Integrator(step_size=1.0),
                       times=tt).x[0].numpy()
        (cn, ce), rad = c["obstacle"]["center"], c["obstacle"]["radius"]
        a2.add_patch(plt.Circle((ce, cn), rad, color=f"C{i}", alpha=0.25))
        a2.plot(x[:, 1], x[:, 0], color=f"C{i}", lw=1,
                label=f"r = {rad:.0f} m: {tpr['status']}, clearance {tpr['min_clearance']:.1f} m")
    tg = PAPER["target"]
    a2.plot([0, tg[1]], [0, tg[0]], "k--", lw=0.8)
    a2.plot(tg[1], tg[0], "k*", ms=10)
    a2.set_aspect("equal")
    a2.set_xlabel("east [m]")
    a2.set_ylabel("north [m]")
    a2.set_title("torchplan routes around blocking discs (son-nomoto, 300 kN, 5 m clearance)", fontsize=9)
    a2.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return save_figure(fig, "constraints_torchplan")

