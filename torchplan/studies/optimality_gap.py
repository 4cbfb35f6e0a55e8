"""How far is a task-priority plan from the minimum-energy plan?  CasADi + IPOPT on the planner's map.

:func:`ipopt_min_energy` solves::

    min_lam  1/2 lam^T Q lam   s.t.   h(x_N(lam)) = y_d      (optionally lam_1, the thrust, fixed)

where ``x_N`` is the *same* discretised end-point map as the planner uses (:func:`~torchplan.studies.oracle.casadi_endpoint`:
the torch basis at the four stage times of every step, the 3/8-rule RK4 of torchdiffeq's ``"rk4"``, the
same step).  The problem is non-convex, so IPOPT runs from several starts and the best converged,
feasible energy is kept.  The gap is ``(E_task_priority - E_ipopt) / E_ipopt``.

The cases (``docs/beyond_the_paper.md``, ``docs/step_rules.md``): the paper case (:func:`paper_cases`),
``n`` reachable problems near it whose targets are end points of random controls (:func:`random_problems`,
:func:`random_cases`), held-out problems of the Monte Carlo distribution (:func:`sampler_problems`), and
the planners of :data:`PLANNERS` on them (:func:`random_planner_cases`, :func:`summarize_planner_gaps`).
``casadi`` is an optional dependency, imported inside the functions.
"""
from __future__ import annotations

import time

import numpy as np
import torch

from ..basis import ShipBasis
from ..integrate import Integrator
from ..jacobian import endpoint_map
from ..planner import plan
from ..result import Status
from ..systems import ContainerShip
from ..tasks import ControlEnergyTask, EndpointTask
from ..ship.problem import PAPER, paper_problem

from .oracle import casadi_endpoint, check_discretisation
from .summary import quantiles

__all__ = ["ipopt_min_energy", "paper_cases", "random_problems", "sampler_problems", "random_cases",
           "random_planner_cases", "summarize_planner_gaps", "PLANNERS"]

#: planners of :func:`random_planner_cases`: label -> :func:`torchplan.plan` keyword arguments
PLANNERS = {
    "fixed": dict(gains=(0.08, 0.04), step="fixed"),
    "adaptive": dict(gains=(0.08, 0.04), step="adaptive"),
    "adaptive+refine": dict(gains=(0.08, 0.04), step="adaptive", refine=30),
    "priority": dict(gains=(0.08, 0.04), step="priority"),
}
SHIP_SCALE = np.array([3e5, 0.1, 0.1, 0.1, 0.1])  # IPOPT's variables: lam / scale (paper basis)


def ipopt_min_energy(system, basis, x0, T, dt, target, Q, starts, scale, *, max_iter=500, fix_thrust=None) -> dict:
    """Best of IPOPT runs from ``starts (S, d)`` on ``min 1/2 lam^T Q lam`` (``Q (d, d)``) s.t. the end point
    from ``x0 (n,)`` is ``target (r,)``; IPOPT's variables are ``lam / scale`` (``scale (d,)``).

    ``fix_thrust``: if given, ``lam_1`` (the constant thrust) is fixed to it (the Euclidean task-priority
    plans keep the thrust of ``lam0`` to ~1e-3 N, so this is the problem they actually solve).  Returns
    ``dict(runs=[per start: start, lam, energy, viol, success, status, iterations, wall_time], best=run or
    None)``, ``best`` the successful run with ``viol <= 1e-6`` of least energy.
    """
    import casadi as ca

    endpoint, _ = casadi_endpoint(system, basis, x0, T, dt)
    d = basis.d
    z = ca.MX.sym("z", d)
    lam = z * ca.DM(scale)
    f = 0.5 * ca.mtimes([lam.T, ca.DM(Q), lam])
    g = endpoint(lam) - ca.DM(np.asarray(target, dtype=float))
    solver = ca.nlpsol("S", "ipopt", {"x": z, "f": f, "g": g},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10,
                        "ipopt.constr_viol_tol": 1e-8, "ipopt.max_iter": max_iter, "ipopt.sb": "yes"})
    recs = []
    lbx, ubx = -np.inf * np.ones(d), np.inf * np.ones(d)
    if fix_thrust is not None:
        lbx[0] = ubx[0] = fix_thrust / scale[0]
    for s in starts:
        s = np.array(s, dtype=float)
        if fix_thrust is not None:
            s[0] = fix_thrust
        t0 = time.perf_counter()
        sol = solver(x0=s / scale, lbg=0.0, ubg=0.0, lbx=lbx, ubx=ubx)
        wt = time.perf_counter() - t0
        st = solver.stats()
        lam_opt = np.asarray(sol["x"]).flatten() * scale
        viol = float(np.abs(np.asarray(sol["g"])).max())
        recs.append(dict(start=list(map(float, s)), lam=lam_opt.tolist(), energy=float(sol["f"]), viol=viol,
                         success=bool(st["success"]), status=st["return_status"], iterations=int(st["iter_count"]),
                         wall_time=wt))
    ok = [r for r in recs if r["success"] and r["viol"] <= 1e-6]
    return dict(runs=recs, best=min(ok, key=lambda r: r["energy"]) if ok else None)


def paper_cases(*, variants=("son-nomoto", "paper"), dt=5.0, starts=4, fix_thrust=False, cached=None,
                solve_tp=False, log=None) -> list[dict]:
    """The paper case per variant: IPOPT from ``lam0``, the task-priority plans and ``starts`` random starts
    (seed 0); one row per plan of ``cached`` (``{(variant, "single" | "priority"): row of rudder_bound.json}``)
    or, with ``solve_tp``, of a batch solved here, with its gap; IPOPT only when there is no plan.
    ``fix_thrust``: the thrust fixed to the paper's 300 kN."""
    cached = cached or {}
    rows = []
    rng = np.random.default_rng(0)
    for variant in variants:
        prob = paper_problem(variant)
        ship, basis, T = prob.system, prob.basis, prob.T
        Q = basis.gram(prob.sigma, T).numpy()
        tp_rows = {}
        for mode in ("single", "priority"):
            if (variant, mode) in cached:
                c = cached[(variant, mode)]
                tp_rows[mode] = dict(lam=c["lam"], iterations=c["iterations"], wall_time=c["wall_time"], status=c["status"],
                                     source="rudder_bound.json")
        if len(tp_rows) < 2 and solve_tp:
            t0 = time.perf_counter()
            res = plan(ship, basis, prob.tasks("priority"), prob.x0, prob.lam0, T,
                          gains=torch.tensor([[0.08, 0.0], [0.08, 0.04]], dtype=torch.float64),
                          integrator=Integrator(step_size=dt), max_iter=1500)
            wt = time.perf_counter() - t0
            for b, mode in enumerate(("single", "priority")):
                tp_rows[mode] = dict(lam=res.lam[b].tolist(), iterations=int(res.iterations[b]), wall_time=wt,
                                     status=Status(int(res.status[b])).name.lower(), source="solved here (batch of 2)")
        lam0 = np.asarray(PAPER["lam0"], dtype=float)
        st = [lam0] + [np.asarray(r["lam"]) for r in tp_rows.values()]
        for _ in range(starts):
            st.append(lam0 + np.array([3e4 * rng.standard_normal(), *(0.2 * rng.standard_normal(4))]))
        disc = check_discretisation(ship, basis, list(PAPER["x0"]), T, dt, lam0.tolist())
        fix = PAPER["lam0"][0] if fix_thrust else None
        ip = ipopt_min_energy(ship, basis, list(PAPER["x0"]), T, dt, PAPER["target"], Q, st, SHIP_SCALE, fix_thrust=fix)
        common = dict(ipopt_best=ip["best"], ipopt_runs=ip["runs"], discretisation_check=disc)
        if not tp_rows:  # IPOPT only; the report takes the plans from rudder_bound.json
            rows.append(dict(case="paper", variant=variant, mode=None, fixed_thrust=fix,
                             ipopt_energy=ip["best"]["energy"] if ip["best"] else None, **common))
            if log:
                log(f"{variant} IPOPT best {rows[-1]['ipopt_energy']}")
        for mode, r in tp_rows.items():
            lam = np.asarray(r["lam"])
            E = float(0.5 * lam @ Q @ lam)
            Eopt = ip["best"]["energy"] if ip["best"] else float("nan")
            rows.append(dict(case="paper", variant=variant, mode=mode, fixed_thrust=fix, tp_energy=E, ipopt_energy=Eopt,
                             gap=(E - Eopt) / Eopt if ip["best"] else None, tp_iterations=r["iterations"],
                             tp_wall_time=r["wall_time"], tp_status=r["status"], tp_source=r["source"], **common))
            if log:
                log(f"{variant} {mode} E_tp={E:.5g} E_ipopt={Eopt:.5g} gap={rows[-1]['gap']}")
    return rows


def random_problems(*, n, T=600.0, dt=5.0, variant="son-nomoto"):
    """``(variant, T, dt, ship, basis, n, lam* (n, 5), x0 (6,), integrator, y (n, 3), lam0 (5,))``: ``n``
    reachable problems whose targets ``y`` are end points of random controls ``lam*`` (seed 7)."""
    ship = ContainerShip(variant)
    basis = ShipBasis.for_horizon(T)
    g = torch.Generator().manual_seed(7)
    lam_star = torch.tensor(PAPER["lam0"], dtype=torch.float64).repeat(n, 1)
    lam_star[:, 0] *= 1.0 + 0.1 * torch.randn(n, generator=g, dtype=torch.float64)
    lam_star[:, 1:] = 0.1 * torch.randn(n, 4, generator=g, dtype=torch.float64)
    x0 = torch.tensor(PAPER["x0"], dtype=torch.float64)
    integ = Integrator(step_size=dt)
    y = endpoint_map(ship, basis, x0.expand(n, -1), lam_star, T, integrator=integ)
    lam0 = torch.tensor(PAPER["lam0"], dtype=torch.float64)
    return variant, T, dt, ship, basis, n, lam_star, x0, integ, y, lam0


def sampler_problems(*, ids, dt=5.0, variant="son-nomoto"):
    """The problems ``ids`` (``"START:STOP"``) of the Monte Carlo distribution (``SamplerConfig()``, seed 2026;
    ``docs/montecarlo.md``), as :func:`random_problems` returns them (``x0 (n, 6)``; ``lam*`` is the
    distribution's ``lam0``: these targets are not end points of known controls)."""
    from .sampling import SamplerConfig, sample_problems

    lo, hi = (int(v) for v in ids.split(":"))
    ps = sample_problems(SamplerConfig(), 2026, np.arange(lo, hi))
    if not np.all(ps.T == ps.T[0]):
        raise ValueError("ids: the problems must share one horizon T")
    T = float(ps.T[0])
    ship = ContainerShip(variant)
    basis = ShipBasis.for_horizon(T)
    lam0 = torch.tensor(ps.lam0, dtype=torch.float64)
    return (variant, T, dt, ship, basis, hi - lo, lam0, torch.tensor(ps.x0, dtype=torch.float64),
            Integrator(step_size=dt), torch.tensor(ps.target, dtype=torch.float64), lam0)


def random_cases(*, n, T=600.0, dt=5.0, variant="son-nomoto", max_iter=1500, log=None):
    """The task-priority plans of :func:`random_problems` (fixed gains 0.08, 0.04) against IPOPT with the
    thrust free and fixed to the plan's; yields the rows so far every 10 problems and at the end."""
    variant, T, dt, ship, basis, N, lam_star, x0, integ, y, lam0 = random_problems(n=n, T=T, dt=dt, variant=variant)
    t0 = time.perf_counter()
    res = plan(ship, basis, [EndpointTask(y), ControlEnergyTask(PAPER["sigma"])], x0, lam0, T,
                  gains=(0.08, 0.04), integrator=integ, max_iter=max_iter)
    wt_tp = time.perf_counter() - t0
    if log:
        log(f"task priority: {N} problems in {wt_tp:.1f} s, converged {(res.status == 0).sum().item()}")
    Q = basis.gram(PAPER["sigma"], T).numpy()
    rows = []
    for i in range(N):
        lam_tp = res.lam[i].numpy()
        ok = int(res.status[i]) == 0
        starts = [lam0.numpy(), lam_star[i].numpy()] + ([lam_tp] if ok else [])
        ip = ipopt_min_energy(ship, basis, x0.tolist(), T, dt, y[i].tolist(), Q, starts, SHIP_SCALE)
        ipf = ipopt_min_energy(ship, basis, x0.tolist(), T, dt, y[i].tolist(), Q, starts, SHIP_SCALE,
                               fix_thrust=float(lam_tp[0]))
        E = float(0.5 * lam_tp @ Q @ lam_tp)
        Eopt = ip["best"]["energy"] if ip["best"] else float("nan")
        Efix = ipf["best"]["energy"] if ipf["best"] else float("nan")
        rows.append(dict(case="random", index=i, variant=variant, T=T, target=y[i].tolist(), lam_star=lam_star[i].tolist(),
                         tp_status=Status(int(res.status[i])).name.lower(), tp_iterations=int(res.iterations[i]),
                         tp_energy=E, ipopt_energy=Eopt, gap=(E - Eopt) / Eopt if ip["best"] and ok else None,
                         ipopt_best=ip["best"], ipopt_runs=ip["runs"], tp_wall_time_batch=wt_tp, lam_tp=lam_tp.tolist(),
                         ipopt_fixed_energy=Efix, ipopt_fixed_runs=ipf["runs"],
                         gap_fixed=(E - Efix) / Efix if ipf["best"] and ok else None))
        if log:
            log(f"{i} {rows[-1]['tp_status']} E_tp={E:.4g} E_ipopt={Eopt:.4g} E_ipopt_fixed={Efix:.4g} gap={rows[-1]['gap']}")
        if (i + 1) % 10 == 0 or i == N - 1:
            yield rows


def random_planner_cases(*, planners, n=100, T=600.0, dt=5.0, variant="son-nomoto", max_iter=1500, sampler_ids=None,
                         log=None):
    """The problems of :func:`random_problems` (or, with ``sampler_ids``, of :func:`sampler_problems`, no
    half-step check), solved by every planner of ``planners`` (:data:`PLANNERS` labels); IPOPT with the
    thrust fixed to each plan's thrust (the problem the plan solves), from ``lam*`` and the plan.  Yields
    the rows so far every 10 problems and at the end."""
    sampled = bool(sampler_ids)
    variant, T, dt, ship, basis, N, lam_star, x0, integ, y, lam0 = (
        sampler_problems(ids=sampler_ids, dt=dt, variant=variant) if sampled
        else random_problems(n=n, T=T, dt=dt, variant=variant))
    tasks = [EndpointTask(y), ControlEnergyTask(PAPER["sigma"])]
    plans = {}
    for label in planners:
        t0 = time.perf_counter()
        res = plan(ship, basis, tasks, x0, lam0, T, integrator=integ, max_iter=max_iter,
                      discretisation_tol=float("inf") if sampled else None, **PLANNERS[label])
        plans[label] = (res, time.perf_counter() - t0)
        if log:
            log(f"{label}: {N} problems in {plans[label][1]:.1f} s, converged {(res.status == 0).sum().item()}, "
                f"evaluations median {res.evaluations.double().median().item():.0f}")
    Q = basis.gram(PAPER["sigma"], T).numpy()
    rows = []
    for i in range(N):
        row = dict(case="sampler" if sampled else "random", index=i, variant=variant, T=T, target=y[i].tolist(),
                   lam_star=lam_star[i].tolist(), plans={})
        for label, (res, wt) in plans.items():
            lam_tp = res.lam[i].numpy()
            ok = int(res.status[i]) == 0
            x0_i = (x0[i] if x0.dim() == 2 else x0).tolist()
            ipf = ipopt_min_energy(ship, basis, x0_i, T, dt, y[i].tolist(), Q,
                                   [lam_star[i].numpy()] + ([lam_tp] if ok else []), SHIP_SCALE,
                                   fix_thrust=float(lam_tp[0]))
            E = float(0.5 * lam_tp @ Q @ lam_tp)
            Efix = ipf["best"]["energy"] if ipf["best"] else float("nan")
            stat = res.info.get("stationarity")
            row["plans"][label] = dict(
                status=Status(int(res.status[i])).name.lower(), iterations=int(res.iterations[i]),
                evaluations=int(res.evaluations[i]), energy=E, thrust=float(lam_tp[0]), lam=lam_tp.tolist(),
                stationarity=None if stat is None or not np.isfinite(float(stat[i])) else float(stat[i]),
                refine_steps=int(res.info["refine_steps"][i]) if "refine_steps" in res.info else None,
                freed=bool(res.info["freed"][i]) if "freed" in res.info else None, batch_wall_time=wt,
                ipopt_fixed_energy=Efix, ipopt_fixed_best=ipf["best"], ipopt_fixed_runs=ipf["runs"],
                gap_fixed=(E - Efix) / Efix if ipf["best"] and ok else None)
        rows.append(row)
        if log:
            log(f"{i} " + " ".join(f"{k}: {v['status']} gap {v['gap_fixed']}" for k, v in row["plans"].items()))
        if (i + 1) % 10 == 0 or i == N - 1:
            yield rows


def summarize_planner_gaps(rows) -> dict:
    """Per planner label of ``rows[*]["plans"]``: ``n``, ``converged``, ``with_gap``, the evaluations' median
    over the converged plans, the thrust-fixed gap's quantiles (0, 0.1, 0.5, 0.9, 0.95, 1) over them and
    the share with a gap <= 1 %."""
    out = {}
    for label in rows[0]["plans"]:
        p = [r["plans"][label] for r in rows]
        conv = [x for x in p if x["status"] == "converged"]
        gaps = np.array([x["gap_fixed"] for x in conv if x["gap_fixed"] is not None])
        out[label] = dict(n=len(p), converged=len(conv), with_gap=int(gaps.size),
                          evaluations_median=float(np.median([x["evaluations"] for x in conv])) if conv else None,
                          gap_quantiles=quantiles(gaps, (0.0, 0.1, 0.5, 0.9, 0.95, 1.0)),
                          share_gap_le_1pct=float((gaps <= 0.01).mean()) if gaps.size else None)
    return out
