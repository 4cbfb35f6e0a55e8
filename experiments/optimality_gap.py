"""Issue 7.6: how far is the task-priority plan from the minimum-energy plan?

Solves, with CasADi + IPOPT (optional dependency, ``pip install casadi``)::

    min_lam  1/2 lam^T Q lam   s.t.   h(x_N(lam)) = y_d

where ``x_N`` is the *same* discretised end-point map as the planner uses:
same basis (controls evaluated at the four stage times of every step from
the torch basis), same 3/8-rule RK4 as torchdiffeq's ``"rk4"``, same step.
The problem is non-convex, so IPOPT runs from several starts and the best
converged, feasible energy is kept.  The gap is
``(E_task_priority - E_ipopt) / E_ipopt``.

Results: ``results/optimality_gap_paper.json`` (paper case) and
``results/optimality_gap.json`` (random problems), figure
``docs/figures/optimality_gap.png``.

Cases: the paper case (both variants; the task-priority plans are read from
``results/rudder_bound.json`` when it has the same ``dt``, else solved here)
and ``--random N`` reachable ship problems with horizon ``--random-T``.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/optimality_gap.py --random 50

Planner comparison on the random problems (thrust-fixed gap of each plan;
``results/optimality_gap_planners.json``; ``--sampler-ids 1000:1100`` takes held-out problems of
the Monte Carlo distribution instead, ``results/optimality_gap_heldout*.json``)::

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/optimality_gap.py --dt 10 --random 100 \
        --random-max-iter 600 --planners fixed adaptive adaptive+refine
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from _casadi import casadi_endpoint, check_discretisation
from _common import RESULTS, pyplot, save_figure, setup, write_json
import torchplan as tp
from torchplan.ship.problem import PAPER, paper_problem
from torchplan.studies.summary import quantiles


def ipopt_min_energy(ship, basis, x0, T, dt, target, Q, starts, scale, *, max_iter=500, fix_thrust=None):
    """Best of IPOPT runs from ``starts (S, d)``; returns dict with per-start records.

    ``fix_thrust``: if given, ``lam_1`` (the constant thrust) is fixed to it
    (the Euclidean task-priority plans keep the thrust of ``lam0`` to ~1e-3 N,
    so this is the problem they actually solve).
    """
    import casadi as ca

    endpoint, _ = casadi_endpoint(ship, basis, x0, T, dt)
    d = basis.d
    z = ca.MX.sym("z", d)
    lam = z * ca.DM(scale)
    f = 0.5 * ca.mtimes([lam.T, ca.DM(Q), lam])
    g = endpoint(lam) - ca.DM(np.asarray(target, dtype=float))
    solver = ca.nlpsol("S", "ipopt", {"x": z, "f": f, "g": g},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10,
                        "ipopt.constr_viol_tol": 1e-8, "ipopt.max_iter": max_iter})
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
    best = min(ok, key=lambda r: r["energy"]) if ok else None
    return dict(runs=recs, best=best)


def paper_cases(args, Qs):
    rows = []
    cached = {}
    for name in ["rudder_bound"] + [f"rudder_bound_{v}" for v in args.variants]:
        path = os.path.join(RESULTS, name + ".json")
        if os.path.exists(path):
            with open(path) as fh:
                rb = json.load(fh)
            if rb.get("dt", 5.0) == args.dt:  # rudder_bound.py default dt = 5 s
                for r in rb["rows"]:
                    cached[(r["variant"], r["stack"])] = r
    rng = np.random.default_rng(0)
    for variant in args.variants:
        prob = paper_problem(variant)
        ship, basis, T = prob.system, prob.basis, prob.T
        Q = basis.gram(prob.sigma, T).numpy()
        tp_rows = {}
        for mode in ("single", "priority"):
            if (variant, mode) in cached:
                c = cached[(variant, mode)]
                tp_rows[mode] = dict(lam=c["lam"], iterations=c["iterations"], wall_time=c["wall_time"], status=c["status"],
                                     source="rudder_bound.json")
        if len(tp_rows) < 2 and args.solve_tp:
            t0 = time.perf_counter()
            res = tp.plan(ship, basis, prob.tasks("priority"), prob.x0, prob.lam0, T,
                          gains=torch.tensor([[0.08, 0.0], [0.08, 0.04]], dtype=torch.float64),
                          integrator=tp.Integrator(step_size=args.dt), max_iter=1500)
            wt = time.perf_counter() - t0
            for b, mode in enumerate(("single", "priority")):
                tp_rows[mode] = dict(lam=res.lam[b].tolist(), iterations=int(res.iterations[b]), wall_time=wt,
                                     status=tp.Status(int(res.status[b])).name.lower(), source="solved here (batch of 2)")
        lam0 = np.asarray(PAPER["lam0"], dtype=float)
        starts = [lam0] + [np.asarray(r["lam"]) for r in tp_rows.values()]
        for _ in range(args.starts):
            starts.append(lam0 + np.array([3e4 * rng.standard_normal(), *(0.2 * rng.standard_normal(4))]))
        scale = np.array([3e5, 0.1, 0.1, 0.1, 0.1])
        disc = check_discretisation(ship, basis, list(PAPER["x0"]), T, args.dt, lam0.tolist())
        fix = PAPER["lam0"][0] if args.fix_thrust else None
        ip = ipopt_min_energy(ship, basis, list(PAPER["x0"]), T, args.dt, PAPER["target"], Q, starts, scale, fix_thrust=fix)
        if not tp_rows:  # IPOPT only; beyond_report.py takes the plans from rudder_bound.json
            rows.append(dict(case="paper", variant=variant, mode=None, fixed_thrust=fix, ipopt_energy=ip["best"]["energy"] if ip["best"] else None,
                             ipopt_best=ip["best"], ipopt_runs=ip["runs"], discretisation_check=disc))
            print(variant, "IPOPT best", rows[-1]["ipopt_energy"], flush=True)
        for mode, r in tp_rows.items():
            if mode not in ("single", "priority"):
                continue
            lam = np.asarray(r["lam"])
            E = float(0.5 * lam @ Q @ lam)
            Eopt = ip["best"]["energy"] if ip["best"] else float("nan")
            rows.append(dict(case="paper", variant=variant, mode=mode, fixed_thrust=fix, tp_energy=E, ipopt_energy=Eopt,
                             gap=(E - Eopt) / Eopt if ip["best"] else None, tp_iterations=r["iterations"],
                             tp_wall_time=r["wall_time"], tp_status=r["status"], tp_source=r["source"],
                             ipopt_best=ip["best"], ipopt_runs=ip["runs"], discretisation_check=disc))
            print(variant, mode, f"E_tp={E:.5g} E_ipopt={Eopt:.5g} gap={rows[-1]['gap']}", flush=True)
    return rows


def random_problems(args):
    """``(variant, T, dt, ship, basis, N, lam*, x0, integrator, y, lam0)``: ``N`` reachable problems whose
    targets ``y`` are end points of random controls ``lam*`` (seed 7)."""
    variant = args.random_variant
    T, dt = args.random_T, args.dt
    ship = tp.ContainerShip(variant)
    basis = tp.ShipBasis.for_horizon(T)
    g = torch.Generator().manual_seed(7)
    N = args.random
    lam_star = torch.tensor(PAPER["lam0"], dtype=torch.float64).repeat(N, 1)
    lam_star[:, 0] *= 1.0 + 0.1 * torch.randn(N, generator=g, dtype=torch.float64)
    lam_star[:, 1:] = 0.1 * torch.randn(N, 4, generator=g, dtype=torch.float64)
    x0 = torch.tensor(PAPER["x0"], dtype=torch.float64)
    integ = tp.Integrator(step_size=dt)
    y = tp.endpoint_map(ship, basis, x0.expand(N, -1), lam_star, T, integrator=integ)
    lam0 = torch.tensor(PAPER["lam0"], dtype=torch.float64)
    return variant, T, dt, ship, basis, N, lam_star, x0, integ, y, lam0


def random_cases(args):
    """``N`` reachable ship problems: targets are end points of random controls ``lam*``."""
    variant, T, dt, ship, basis, N, lam_star, x0, integ, y, lam0 = random_problems(args)
    t0 = time.perf_counter()
    res = tp.plan(ship, basis, [tp.EndpointTask(y), tp.ControlEnergyTask(PAPER["sigma"])], x0, lam0, T,
                  gains=(0.08, 0.04), integrator=integ, max_iter=args.random_max_iter)
    wt_tp = time.perf_counter() - t0
    print(f"task priority: {N} problems in {wt_tp:.1f} s, converged {(res.status == 0).sum().item()}", flush=True)
    Q = basis.gram(PAPER["sigma"], T).numpy()
    scale = np.array([3e5, 0.1, 0.1, 0.1, 0.1])
    rows = []
    for i in range(N):
        lam_tp = res.lam[i].numpy()
        starts = [lam0.numpy(), lam_star[i].numpy()] + ([lam_tp] if int(res.status[i]) == 0 else [])
        ip = ipopt_min_energy(ship, basis, x0.tolist(), T, dt, y[i].tolist(), Q, starts, scale)
        ipf = ipopt_min_energy(ship, basis, x0.tolist(), T, dt, y[i].tolist(), Q, starts, scale, fix_thrust=float(lam_tp[0]))
        E = float(0.5 * lam_tp @ Q @ lam_tp)
        Eopt = ip["best"]["energy"] if ip["best"] else float("nan")
        Efix = ipf["best"]["energy"] if ipf["best"] else float("nan")
        rows.append(dict(case="random", index=i, variant=variant, T=T, target=y[i].tolist(), lam_star=lam_star[i].tolist(),
                         tp_status=tp.Status(int(res.status[i])).name.lower(), tp_iterations=int(res.iterations[i]),
                         tp_energy=E, ipopt_energy=Eopt, gap=(E - Eopt) / Eopt if ip["best"] and int(res.status[i]) == 0 else None,
                         ipopt_best=ip["best"], ipopt_runs=ip["runs"], tp_wall_time_batch=wt_tp, lam_tp=lam_tp.tolist(),
                         ipopt_fixed_energy=Efix, ipopt_fixed_runs=ipf["runs"],
                         gap_fixed=(E - Efix) / Efix if ipf["best"] and int(res.status[i]) == 0 else None))
        print(i, rows[-1]["tp_status"], f"E_tp={E:.4g} E_ipopt={Eopt:.4g} E_ipopt_fixed={Efix:.4g} gap={rows[-1]['gap']}", flush=True)
        if (i + 1) % 10 == 0 or i == N - 1:
            yield rows


#: planners of ``--planners`` (``random_planner_cases``): label -> plan() keyword arguments
PLANNERS = {
    "fixed": dict(gains=(0.08, 0.04), step="fixed"),
    "adaptive": dict(gains=(0.08, 0.04), step="adaptive"),
    "adaptive+refine": dict(gains=(0.08, 0.04), step="adaptive", refine=30),
    "priority": dict(gains=(0.08, 0.04), step="priority"),
}


def sampler_problems(args):
    """The problems ``args.sampler_ids`` (``"START:STOP"``) of the Monte Carlo distribution
    (``SamplerConfig()``, seed 2026; ``docs/montecarlo.md``), as :func:`random_problems` returns them
    (``lam*`` is the distribution's ``lam0``: these targets are not end points of known controls)."""
    from torchplan.studies.sampling import SamplerConfig, sample_problems

    lo, hi = (int(v) for v in args.sampler_ids.split(":"))
    ps = sample_problems(SamplerConfig(), 2026, np.arange(lo, hi))
    if not np.all(ps.T == ps.T[0]):
        raise ValueError("--sampler-ids: the problems must share one horizon T")
    variant, T, dt = args.random_variant, float(ps.T[0]), args.dt
    ship = tp.ContainerShip(variant)
    basis = tp.ShipBasis.for_horizon(T)
    lam0 = torch.tensor(ps.lam0, dtype=torch.float64)
    return (variant, T, dt, ship, basis, hi - lo, lam0, torch.tensor(ps.x0, dtype=torch.float64),
            tp.Integrator(step_size=dt), torch.tensor(ps.target, dtype=torch.float64), lam0)


def random_planner_cases(args):
    """The problems of :func:`random_cases` (or, with ``--sampler-ids``, of :func:`sampler_problems`), solved by
    every planner of ``args.planners``; IPOPT with the thrust fixed to each plan's thrust (the problem the plan
    solves), from ``lam*`` and the plan."""
    sampled = bool(getattr(args, "sampler_ids", None))
    variant, T, dt, ship, basis, N, lam_star, x0, integ, y, lam0 = (sampler_problems if sampled else random_problems)(args)
    tasks = [tp.EndpointTask(y), tp.ControlEnergyTask(PAPER["sigma"])]
    plans = {}
    for label in args.planners:
        t0 = time.perf_counter()
        res = tp.plan(ship, basis, tasks, x0, lam0, T, integrator=integ, max_iter=args.random_max_iter,
                      discretisation_tol=float("inf") if sampled else None, **PLANNERS[label])
        wt = time.perf_counter() - t0
        plans[label] = (res, wt)
        print(f"{label}: {N} problems in {wt:.1f} s, converged {(res.status == 0).sum().item()}, evaluations median "
              f"{res.evaluations.double().median().item():.0f}", flush=True)
    Q = basis.gram(PAPER["sigma"], T).numpy()
    scale = np.array([3e5, 0.1, 0.1, 0.1, 0.1])
    rows = []
    for i in range(N):
        row = dict(case="sampler" if sampled else "random", index=i, variant=variant, T=T, target=y[i].tolist(),
                   lam_star=lam_star[i].tolist(), plans={})
        for label, (res, wt) in plans.items():
            lam_tp = res.lam[i].numpy()
            ok = int(res.status[i]) == 0
            starts = [lam_star[i].numpy()] + ([lam_tp] if ok else [])
            x0_i = (x0[i] if x0.dim() == 2 else x0).tolist()
            ipf = ipopt_min_energy(ship, basis, x0_i, T, dt, y[i].tolist(), Q, starts, scale,
                                   fix_thrust=float(lam_tp[0]))
            E = float(0.5 * lam_tp @ Q @ lam_tp)
            Efix = ipf["best"]["energy"] if ipf["best"] else float("nan")
            stat = res.info.get("stationarity")
            row["plans"][label] = dict(
                status=tp.Status(int(res.status[i])).name.lower(), iterations=int(res.iterations[i]),
                evaluations=int(res.evaluations[i]), energy=E, thrust=float(lam_tp[0]), lam=lam_tp.tolist(),
                stationarity=None if stat is None or not np.isfinite(float(stat[i])) else float(stat[i]),
                refine_steps=int(res.info["refine_steps"][i]) if "refine_steps" in res.info else None,
                freed=bool(res.info["freed"][i]) if "freed" in res.info else None, batch_wall_time=wt,
                ipopt_fixed_energy=Efix, ipopt_fixed_best=ipf["best"], ipopt_fixed_runs=ipf["runs"],
                gap_fixed=(E - Efix) / Efix if ipf["best"] and ok else None)
        rows.append(row)
        print(i, " ".join(f"{k}: {v['status']} gap {v['gap_fixed']}" for k, v in row["plans"].items()), flush=True)
        if (i + 1) % 10 == 0 or i == N - 1:
            yield rows


def summarize_planner_gaps(rows) -> dict:
    """Per planner: converged, evaluations median, and the thrust-fixed gap quantiles over the converged plans."""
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


def plot(rows_paper, rows_random):
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    gaps = np.array([r["gap"] for r in rows_random if r["gap"] is not None])
    gf = np.array([r["gap_fixed"] for r in rows_random if r.get("gap_fixed") is not None])
    ax = axes[0]
    if gaps.size:
        bins = np.linspace(-0.05, max(0.1, np.quantile(np.r_[gaps, gf], 0.98)), 30) * 100
        ax.hist(np.clip(gaps * 100, bins[0], bins[-1]), bins=bins, color="tab:blue", alpha=0.6, label="thrust free")
        ax.hist(np.clip(gf * 100, bins[0], bins[-1]), bins=bins, color="tab:orange", alpha=0.6, label="thrust fixed to the plan's")
        ax.legend(fontsize=8)
    ax.set_xlabel("energy gap (E_tp - E_ipopt) / E_ipopt [%]")
    ax.set_ylabel("problems")
    ax.set_title(f"random ship problems (N = {gaps.size} converged)")
    ax = axes[1]
    ip_t = [sum(x["wall_time"] for x in r["ipopt_runs"]) for r in rows_random]
    tp_t = [r["tp_wall_time_batch"] / max(1, len(rows_random)) for r in rows_random]
    ax.boxplot([tp_t, ip_t])
    ax.set_xticks([1, 2], ["task priority\n(batch wall / N)", "IPOPT\n(all starts)"])
    ax.set_yscale("log")
    ax.set_ylabel("wall time per problem [s]")
    fig.tight_layout()
    return fig


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    ap.add_argument("--dt", type=float, default=5.0)
    ap.add_argument("--starts", type=int, default=4, help="random IPOPT starts on the paper case (besides lam0 and the plans)")
    ap.add_argument("--random", type=int, default=50)
    ap.add_argument("--random-T", type=float, default=600.0)
    ap.add_argument("--random-variant", default="son-nomoto")
    ap.add_argument("--random-max-iter", type=int, default=1500)
    ap.add_argument("--planners", nargs="+", choices=sorted(PLANNERS),
                    help="random problems only: compare these planners (results/<--name>.json, no figure)")
    ap.add_argument("--name", default="optimality_gap_planners", help="result file of --planners")
    ap.add_argument("--sampler-ids", default=None, metavar="START:STOP",
                    help="with --planners: problems START..STOP-1 of the Monte Carlo distribution (SamplerConfig(), "
                         "seed 2026; the 1,000-problem studies use 0:1000, so 1000:1100 is held out) instead of the "
                         "seed-7 problems near the paper case; dt --dt, no half-step check")
    ap.add_argument("--skip-paper", action="store_true")
    ap.add_argument("--fix-thrust", action="store_true", help="paper case: fix lam_1 to the paper's 3e5 N "
                    "(results/optimality_gap_paper_fixed.json)")
    ap.add_argument("--solve-tp", action="store_true", help="paper case: solve the task-priority plans here when "
                    "results/rudder_bound.json lacks them (else IPOPT only)")
    args = ap.parse_args()
    setup()
    if args.planners:
        for rows in random_planner_cases(args):
            write_json(args.name, dict(dt=args.dt, random_T=args.random_T, variant=args.random_variant,
                                       sampler_ids=args.sampler_ids,
                                       max_iter=args.random_max_iter, planners={k: PLANNERS[k] for k in args.planners},
                                       summary=summarize_planner_gaps(rows), random=rows))
        print(json.dumps(summarize_planner_gaps(rows), indent=1))
        return
    rows_paper = [] if args.skip_paper else paper_cases(args, None)
    if rows_paper:
        write_json("optimality_gap_paper" + ("_fixed" if args.fix_thrust else ""), dict(dt=args.dt, paper=rows_paper))
    rows_random = []
    if args.random:
        for rows_random in random_cases(args):
            write_json("optimality_gap", dict(dt=args.dt, random_T=args.random_T, random=rows_random))
        save_figure(plot(rows_paper, rows_random), "optimality_gap")


if __name__ == "__main__":
    main()
