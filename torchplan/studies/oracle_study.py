"""The oracle's runs over the case sets of ``docs/constraints.md`` (``experiments/constraints.py`` writes them).

Each run is a generator that yields the result file's content, ``dict(meta=..., rows=[...])``, as it
grows (the script writes it every time, so a run cut short keeps its finished cases); every row is
``dict(case=..., ipopt=..., torchplan=...)`` (:func:`~torchplan.studies.oracle.ipopt_summary`; ``torchplan``
from the optional ``planner(case)``, else ``None``):

* :func:`table_study`: the paper case, variants x thrust x bases x bounds; IPOPT from ``lam0``, random
  starts and the best plans of the nested cases (a looser bound, fixed thrust, a smaller basis), which
  are feasible points of the case at hand when they are feasible there;
* :func:`minimax_study`: the smallest ``max |delta|`` that reaches the target per (variant, basis,
  thrust), added to the rows of the table as ``ipopt.minimax``;
* :func:`mc_study`: random targets; :func:`obstacle_study`: discs on the straight route (a disc that
  does not block the unconstrained minimum-energy route gets that plan, no IPOPT run).

:func:`check_model` compares the CasADi model with torchplan's rollouts.  ``log``: a function that
takes one line of progress (``print``), or ``None``.
"""
from __future__ import annotations

import time

import numpy as np
import torch

from ..integrate import Integrator, rollout
from ..jacobian import endpoint_map
from ..ship.problem import PAPER

from .constraint_cases import (BASES, BOUNDS, CLEAR_TOL, END_TOL, BOUND_TOL, FIXED_THRUST, GRID, SCALE_RUDDER,
                               SCALE_THRUST, THRUST_RANGE, THRUSTS, VARIANTS, convert_lam, fine_times, lam0_of,
                               make_case, mc_cases, obstacle_cases, problem_of, random_starts, table_cases, verify)
from .oracle import Oracle, casadi_route, hermite_matrices, ipopt_summary

__all__ = ["table_study", "minimax_study", "mc_study", "obstacle_study", "check_model", "study_meta", "mc_name",
           "obstacle_name"]


def _fmt(x, spec=".4g") -> str:
    return "–" if x is None else format(x, spec)


def _tag(b) -> str:
    return "paper basis" if b == "paper" else f"{b} harmonics"


def study_meta(oracles: dict, wall: float, *, dt, max_iter, starts, seed) -> dict:
    """The ``meta`` of a result file: settings, tolerances, the oracles' JIT and build times (``oracles``:
    ``{(variant, basis): Oracle}``), the wall time and CasADi's version."""
    import casadi

    return dict(dt=dt, grid=GRID, max_iter=max_iter, random_starts=starts, seed=seed,
                fixed_thrust=FIXED_THRUST, thrust_range=list(THRUST_RANGE), scale=[SCALE_THRUST, SCALE_RUDDER],
                tolerances=dict(endpoint=END_TOL, bound=BOUND_TOL, clearance=CLEAR_TOL),
                jit={f"{k[0]}/{k[1]}": o.compiled for k, o in oracles.items()},
                build_time={f"{k[0]}/{k[1]}": o.build_time for k, o in oracles.items()}, wall_time=wall,
                casadi=casadi.__version__)


def table_study(*, dt=5.0, starts=3, seed=0, max_iter=300, jit=True, variants=None, planner=None, log=None):
    """The paper-case table (``constraints_oracle.json``, without ``minimax``); yields the file's content
    after every case."""
    cases = table_cases(dt=dt)
    if variants:
        cases = [c for c in cases if c["variant"] in variants]
    oracles, best, rows = {}, {}, []
    t_all = time.perf_counter()
    try:
        for i, case in enumerate(cases):
            key = (case["variant"], case["basis"])
            if key not in oracles:
                oracles[key] = Oracle(case["variant"], case["basis"], "bound", dt=dt, max_iter=max_iter, jit=jit)
            orc = oracles[key]
            rng = np.random.default_rng([seed, i])
            st = [("lam0", lam0_of(case))] + random_starts(case, orc.d, rng, k=starts)
            v, th, b, bd = case["variant"], case["thrust"], case["basis"], case["bound"]
            looser = min((x for x in BOUNDS if x > bd), default=None)
            for origin, k in (("looser bound", (v, th, b, looser) if looser else None),
                              ("fixed thrust", (v, "fixed", b, bd) if th == "free" else None),
                              ("smaller basis", (v, th, BASES[BASES.index(b) - 1], bd) if b != "paper" else None)):
                if k is not None and k in best:
                    st.append((origin, convert_lam(best[k][0], best[k][1], b)))
            res = orc.solve(case, st)
            if res["best"]:
                best[(v, th, b, bd)] = (res["best"]["lam"], b)
            rows.append(dict(case=case, ipopt=ipopt_summary(res, case), torchplan=planner(case) if planner else None))
            ip = rows[-1]["ipopt"]
            if log:
                log(f"{v:10s} {_tag(b):12s} thrust {th:5s} bound {bd:5.3f}: {ip['verdict']:9s} "
                    f"{ip['starts_feasible']}/{ip['starts']} E={ip.get('energy', float('nan')):.5g} "
                    f"max|d|={ip.get('max_abs_delta', float('nan')):.4f} G={ip.get('thrust', float('nan')):.4g} "
                    f"{ip['wall_time']:.1f} s")
            yield dict(meta=study_meta(oracles, time.perf_counter() - t_all, dt=dt, max_iter=max_iter,
                                       starts=starts, seed=seed), rows=rows)
    finally:
        for o in oracles.values():
            o.close()


def minimax_study(data, *, dt=5.0, starts=2, seed=0, max_iter=300, jit=True, variants=None, thrusts=None, log=None):
    """Add ``ipopt.minimax`` to every row of the table ``data`` (IPOPT on ``min s`` s.t. the end point and
    ``|delta(t_k)| <= s``: a bound below it is infeasible at that local solution); yields ``data`` after
    every (variant, basis, thrust), last with ``meta.minimax_wall_time``."""
    rows, t0 = data["rows"], time.perf_counter()
    done = {}
    for v in variants or VARIANTS[::-1]:
        for b in BASES:
            group = [r for r in rows if r["case"]["variant"] == v and r["case"]["basis"] == b]
            if not group:
                continue
            orc = Oracle(v, b, "minimax", dt=dt, max_iter=max_iter, jit=jit)
            for th in thrusts or THRUSTS:
                case = dict(next(r["case"] for r in group if r["case"]["thrust"] == th), bound=None, kind="minimax")
                rng = np.random.default_rng([seed, 7, VARIANTS.index(v), BASES.index(b), THRUSTS.index(th)])
                st = [("lam0", lam0_of(case))] + random_starts(case, orc.d, rng, k=starts)
                st += [("bound case", np.asarray(r["ipopt"]["lam"])) for r in group
                       if r["case"]["thrust"] == th and r["ipopt"]["verdict"] == "feasible"]
                for origin, key in (("fixed thrust", (v, b, "fixed") if th == "free" else None),
                                    ("smaller basis", (v, BASES[BASES.index(b) - 1], th) if b != "paper" else None)):
                    if key in done and done[key]["best"]:
                        st.append((origin, convert_lam(done[key]["best"]["lam"], key[1], b)))
                res = orc.solve(case, st)
                done[(v, b, th)] = res
                bst = res["best"] or {}
                mm = dict(value=bst.get("max_abs_delta"), thrust=bst.get("thrust"), energy=bst.get("energy"),
                          lam=bst.get("lam"), status=bst.get("status"), starts=len(res["runs"]),
                          starts_succeeded=sum(r["feasible"] for r in res["runs"]),
                          wall_time=sum(r["wall_time"] for r in res["runs"]),
                          runs=[{k: r[k] for k in ("origin", "status", "max_abs_delta", "thrust", "endpoint_error",
                                                   "wall_time")} for r in res["runs"]])
                for r in group:
                    if r["case"]["thrust"] == th:
                        r["ipopt"]["minimax"] = mm
                if log:
                    log(f"minimax {v:10s} {_tag(b):12s} thrust {th:5s}: smallest max|d| {_fmt(mm['value'], '.4f')} "
                        f"(thrust {_fmt(mm['thrust'])}, {mm['starts_succeeded']}/{mm['starts']} starts) "
                        f"{mm['wall_time']:.1f} s")
                yield data
            orc.close()
    data["meta"]["minimax_wall_time"] = time.perf_counter() - t0
    yield data


def mc_name(basis, thrust) -> str:
    """The result file of :func:`mc_study`: ``constraints_oracle_mc[_h<K>][_fixed]``."""
    return "constraints_oracle_mc" + ("" if basis == "paper" else f"_h{basis}") + ("" if thrust == "free" else "_fixed")


def mc_study(*, n=200, basis="paper", seed=0, bound=0.1, dt=5.0, thrust="free", starts=1, more_starts=2,
             max_iter=300, jit=True, planner=None, log=None):
    """``n`` random targets (:func:`~torchplan.studies.constraint_cases.mc_cases`); IPOPT from ``lam0`` and
    ``starts`` random starts, ``more_starts`` more when none is feasible; yields the file's content every
    10 cases and at the end."""
    cases = mc_cases(n, basis=basis, seed=seed, bound=bound, dt=dt, thrust=thrust)
    orc = Oracle("son-nomoto", basis, "bound", dt=dt, max_iter=max_iter, jit=jit)
    rows, t_all = [], time.perf_counter()
    try:
        for case in cases:
            rng = np.random.default_rng([seed, 1000 + case["index"]])
            res = orc.solve(case, [("lam0", lam0_of(case))] + random_starts(case, orc.d, rng, k=starts))
            if res["best"] is None and more_starts:  # none feasible: more random starts before saying "not found"
                more = orc.solve(case, random_starts(case, orc.d, rng, k=more_starts))
                res = dict(runs=res["runs"] + more["runs"], best=more["best"], constraints=res["constraints"])
            rows.append(dict(case=case, ipopt=ipopt_summary(res, case), torchplan=planner(case) if planner else None))
            ip = rows[-1]["ipopt"]
            if log:
                log(f"{case['index']} {ip['verdict']} {ip['starts_feasible']}/{ip['starts']} "
                    f"E={ip.get('energy', float('nan')):.4g} {ip['wall_time']:.1f} s")
            if len(rows) % 10 == 0 or len(rows) == len(cases):
                meta = study_meta({("son-nomoto", basis): orc}, time.perf_counter() - t_all, dt=dt, max_iter=max_iter,
                                  starts=starts, seed=seed)
                yield dict(meta=dict(meta, sampler="SamplerConfig()", sampler_seed=seed, bound=bound,
                                     variant="son-nomoto", basis=basis, thrust=thrust), rows=rows)
    finally:
        orc.close()


def obstacle_name(basis, thrust, ids=None) -> str:
    """The result file of :func:`obstacle_study`: ``constraints_oracle_obstacles[_h<K>][_fixed][_partLO-HI]``."""
    name = "constraints_oracle_obstacles" + ("" if basis == "paper" else f"_h{basis}") + ("" if thrust == "free" else "_fixed")
    return name + (f"_part{ids[0]}-{ids[1]}" if ids else "")


def obstacle_study(*, n=200, basis="paper", thrust="free", seed=13, dt=5.0, starts=1, max_iter=300, jit=True, ids=None,
                   planner=None, log=None):
    """``n`` discs (:func:`~torchplan.studies.constraint_cases.obstacle_cases`; ``ids = (lo, hi)``: only
    placements lo..hi-1); yields the file's content after every placement."""
    cases = obstacle_cases(n, basis=basis, thrust=thrust, seed=seed, dt=dt)
    lo, hi = ids if ids else (0, n)
    cases = cases[lo:hi]
    orc = Oracle("son-nomoto", basis, "obstacle", dt=dt, max_iter=max_iter, jit=jit)
    try:
        # the unconstrained minimum-energy plan (a disc far off the route): a start, and the route the discs are tested against
        free_case = make_case("obstacle", variant="son-nomoto", basis=basis, thrust=thrust, dt=dt,
                              obstacle=dict(center=[-1e5, -1e5], radius=1.0, fraction=None))
        rng = np.random.default_rng([seed, 0])
        free = orc.solve(free_case, [("lam0", lam0_of(free_case))] + random_starts(free_case, orc.d, rng, k=3))
        free_lam = free["best"]["lam"] if free["best"] else None
        if log:
            log(f"unconstrained optimum: {free['best'] and {k: free['best'][k] for k in ('energy', 'thrust', 'max_abs_delta')}}")
        rows, t_all = [], time.perf_counter()
        for case in cases:
            rng = np.random.default_rng([seed, 1000 + case["index"]])
            res = None
            clear = verify(case, free_lam)["min_clearance"] if free_lam else None
            if clear is not None and clear >= CLEAR_TOL:
                # the disc does not block the unconstrained optimum: that plan is feasible, and no feasible plan has a
                # lower energy than the unconstrained minimum, so it is the answer (no IPOPT run: started there, IPOPT
                # can leave the optimum through the barrier and end at a worse point touching the disc)
                rec = dict({k: free["best"][k] for k in ("lam", "energy", "status", "success", "endpoint_error", "thrust",
                                                         "max_abs_delta", "iterations")},
                           origin="unconstrained optimum (not blocking)", start=list(free_lam), wall_time=0.0,
                           feasible=True, min_clearance=orc.clearance(case, free_lam))
                res = dict(runs=[rec], best=rec, constraints=len(orc.t))
            if res is None or res["best"] is None:
                st = [("lam0", lam0_of(case))] + ([("unconstrained optimum", free_lam)] if free_lam else [])
                res = orc.solve(case, st + random_starts(case, orc.d, rng, k=starts))
            row = dict(case=case, ipopt=ipopt_summary(res, case), torchplan=planner(case) if planner else None)
            row["ipopt"]["unconstrained_clearance"] = clear
            rows.append(row)
            ip = row["ipopt"]
            if log:
                log(f"{case['index']} r={case['obstacle']['radius']:.0f} f={case['obstacle']['fraction']:.2f} "
                    f"{ip['verdict']} {ip['starts_feasible']}/{ip['starts']} E={ip.get('energy', float('nan')):.4g} "
                    f"free route clearance {_fmt(clear, '.0f')} m {ip['wall_time']:.1f} s")
            meta = study_meta({("son-nomoto", basis): orc}, time.perf_counter() - t_all, dt=dt, max_iter=max_iter,
                              starts=starts, seed=seed)
            yield dict(meta=dict(meta, variant="son-nomoto", basis=basis, thrust=thrust, placement_seed=seed,
                                 fraction=[0.3, 0.7], radius=[50.0, 150.0],
                                 constraint="|p(t_k) - c| >= r on the 1 s grid, p between the 5 s RK4 nodes "
                                            "by cubic Hermite interpolation of the node states and x'",
                                 unconstrained=free["best"]), rows=rows)
    finally:
        orc.close()


#: the stated tolerances of :func:`check_model`
CHECK_TOL = dict(endpoint=1e-8, route_dt1=0.01, nodes=1e-8, rudder=1e-14)


def check_model(*, dt=5.0, variants=VARIANTS, bases=BASES, log=None) -> dict:
    """The CasADi model against torchplan (``constraints_oracle_checks.json``), at ``lam0`` and a random ``lam``
    per variant and basis: the end point of the CasADi route against torch's ``endpoint_map`` (same dt);
    the Hermite route on the 1 s grid against a torch rollout at dt = 1 s (both 4th-order accurate) and, at
    the nodes, against a rollout at ``dt``; the linear rudder rows ``Phi lam`` against ``basis.controls``.
    Returns ``dict(dt, worst, tolerances, passed, rows)`` (tolerances :data:`CHECK_TOL`)."""
    import casadi as ca

    rng = np.random.default_rng(0)
    out, worst = [], dict(endpoint=0.0, route_dt1=0.0, nodes=0.0, rudder=0.0)
    T, x0 = PAPER["T"], torch.tensor([PAPER["x0"]], dtype=torch.float64)
    for v in variants:
        for b in bases:
            case = make_case("obstacle", variant=v, basis=b, dt=dt)
            prob = problem_of(case)
            lam, X, Xdot = casadi_route(prob.system, prob.basis, PAPER["x0"], T, dt)
            fn = ca.Function("r", [lam], [X, Xdot])
            h = np.diff(np.r_[np.arange(0.0, T, dt), T])
            A, B, _ = hermite_matrices(h, int(round(dt / GRID)))
            t = fine_times(case)
            for name, L in (("lam0", lam0_of(case)), ("random", np.r_[3e5 * (1 + 0.2 * rng.standard_normal()),
                                                                      0.05 * rng.standard_normal(prob.basis.d - 1)])):
                Xn, Xd = (np.asarray(a) for a in fn(L))
                P = Xn[:2] @ A + Xd[:2] @ B
                Lt = torch.as_tensor(np.asarray(L, dtype=float)).view(1, -1)
                y = endpoint_map(prob.system, prob.basis, x0, Lt, T, integrator=Integrator(step_size=dt))[0].numpy()
                r1 = rollout(prob.system, prob.basis, x0, Lt, T, integrator=Integrator(step_size=GRID),
                                times=t).x[0].numpy()
                tn = torch.as_tensor(np.r_[0.0, np.cumsum(h)])
                r5 = rollout(prob.system, prob.basis, x0, Lt, T, integrator=Integrator(step_size=dt),
                                times=tn).x[0].numpy()
                Phi = prob.basis.psi(t)[:, 1, :].numpy()
                rec = dict(variant=v, basis=b, lam=name, endpoint=float(np.abs(Xn[:3, -1] - y).max()),
                           route_dt1=float(np.abs(P.T - r1[:, :2]).max()), nodes=float(np.abs(Xn.T - r5).max()),
                           rudder=float(np.abs(Phi @ L - prob.basis.controls(Lt, t)[0, :, 1].numpy()).max()))
                out.append(rec)
                for k in worst:
                    worst[k] = max(worst[k], rec[k])
                if log:
                    log(str(rec))
    ok = all(worst[k] <= CHECK_TOL[k] for k in CHECK_TOL)
    return dict(dt=dt, worst=worst, tolerances=dict(CHECK_TOL), passed=ok, rows=out)
