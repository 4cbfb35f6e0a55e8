"""Prototype prioritised SQP rule (``torchplan/priority_proto.py``) against the planner's rules.

The ported rule (``step="priority"``, ``torchplan/planner/rules/priority.py``) runs too, as
``"priority (ported rule)"``: the same algorithm in the planner's loop, with its own defaults
(``--port-set NAME=VALUE`` overrides them); ``--port-ablation N`` runs the ``PORT_ABLATION``
variants of the ported rule on the first N problems.

Paper case (both variants, dt = 2 s) and the first ``--n`` problems of the 1,000-problem
distribution (``SamplerConfig()``, seed 2026) for ``--variant`` at ``--dt`` (default 5 s),
priority mode.  Rules: the prototype, the fixed rule (``max_iter=1000``), the adaptive rule
with ``refine`` 0 and 30, and the adaptive single-task plan.  Per plan: status, evaluations,
energy, thrust drift, and the stationarity ``||Z^T g_W|| / ||g_W||`` measured afresh at the
plan (``Z`` a basis of the null space of ``J1`` over the rudder coefficients, thrust held).
IPOPT (``optimality_gap.ipopt_min_energy``) with the thrust fixed to the prototype plan's
thrust on the first ``--ipopt`` problems.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/priority_rule_proto.py --n 48 --ipopt 30
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from _common import setup, write_json
import torchplan as tp
from torchplan.jacobian import endpoint_jacobian
from torchplan.planner.rules.priority import PriorityStep
from _priority_proto import PriorityRule, solve
from torchplan.ship.problem import ShipProblem, paper_problem
from torchplan.studies.sampling import SamplerConfig, sample_problems

STAT_TOL = 1e-6


def stationarity(prob, lam, integ):
    """``||Z^T g_W|| / ||g_W||`` and ``||e1||`` at ``lam (B, d)`` (thrust held: ``W`` = weighted coefficients)."""
    Q = prob.basis.gram(prob.sigma, prob.T)
    Wi = torch.nonzero(Q.abs().sum(1) > 0).flatten()
    x0 = torch.as_tensor(prob.x0, dtype=torch.float64).expand(lam.shape[0], -1)
    ep = endpoint_jacobian(prob.system, prob.basis, x0, lam, prob.T, integrator=integ)
    e = ep.y - torch.as_tensor(prob.target, dtype=torch.float64)
    bad = ~torch.isfinite(ep.J).flatten(1).all(1) | ~torch.isfinite(lam).all(1)
    JW = torch.where(bad[:, None, None], torch.zeros_like(ep.J), ep.J)[:, :, Wi]
    Z = torch.linalg.svd(JW, full_matrices=True).Vh[:, JW.shape[1]:, :].transpose(-1, -2)
    g = (lam @ Q)[:, Wi]
    st = (Z.transpose(-1, -2) @ g.unsqueeze(-1)).squeeze(-1).norm(dim=1) / g.norm(dim=1)
    return torch.where(bad, torch.nan, st), torch.where(bad, torch.nan, e.norm(dim=1))


def run_rules(prob, integ, rule: PriorityRule, port: PriorityStep | None = None):
    """Every rule on ``prob`` (priority mode); dict label -> per-sample record arrays."""
    Q = prob.basis.gram(prob.sigma, prob.T)
    lam0 = prob.initial_lam()
    lam0 = lam0.expand(np.atleast_2d(np.asarray(prob.target)).shape[0], -1) if lam0.dim() == 1 else lam0
    out = {}

    def record(label, lam, primary_ok, evals, wall, extra=None):
        st, en = stationarity(prob, lam, integ)
        E = 0.5 * ((lam @ Q) * lam).sum(1)
        out[label] = dict(primary=primary_ok.tolist(), stationarity=st.tolist(), error_norm=en.tolist(),
                          both=(primary_ok & (st <= STAT_TOL)).tolist(), evaluations=evals.tolist(), energy=E.tolist(),
                          thrust=lam[:, 0].tolist(), thrust_drift=((lam[:, 0] - lam0[:, 0]) / lam0[:, 0]).tolist(),
                          lam=lam.tolist(), wall=wall, **(extra or {}))

    t = time.perf_counter()
    r = solve(prob.system, prob.basis, prob.tasks("priority"), prob.x0, prob.initial_lam(), prob.T, integ, rule)
    wall = time.perf_counter() - t
    record("proto", r["lam"], r["error_norm"] <= rule.tol, r["evaluations"], wall,
           dict(status=r["status"].tolist(), freed=r["freed"].tolist(), freed_at=r["freed_at"].tolist(),
                soc=r["soc"].tolist(), accepted=r["accepted"].tolist(), own_stationarity=r["stationarity"].tolist()))
    port = port if port is not None else PriorityStep()
    for label, kw, mode in [("priority (ported rule)", dict(step=port), "priority"),
                            ("fixed", dict(step="fixed", max_iter=1000), "priority"),
                            ("adaptive", dict(step="adaptive"), "priority"),
                            ("adaptive+refine30", dict(step="adaptive", refine=30), "priority"),
                            ("single", dict(step="adaptive"), "single")]:
        t = time.perf_counter()
        res = prob.solve(mode, integrator=integ, **kw)
        wall = time.perf_counter() - t
        extra = dict(status=[tp.Status(int(s)).name.lower() for s in res.status])
        if "freed" in (res.info or {}):
            extra.update(freed=res.info["freed"].tolist(), freed_at=res.info["freed_at"].tolist())
        record(label, res.lam, res.status == int(tp.Status.CONVERGED), res.evaluations, wall, extra)
    return out


def summarize(out, ref="fixed"):
    """Per rule: converged (primary / both levels), evaluations median & p90, energy ratio to ``ref`` and single."""
    rows = {}
    fx = out[ref]
    for label, o in out.items():
        prim, both = np.array(o["primary"]), np.array(o["both"])
        ev = np.array(o["evaluations"])[both] if both.any() else np.array([np.nan])
        E = np.array(o["energy"])
        m = prim & np.array(fx["primary"])
        ratio = E[m] / np.array(fx["energy"])[m]
        ms = prim & np.array(out["single"]["primary"])
        rs = E[ms] / np.array(out["single"]["energy"])[ms]
        drift = np.abs(np.array(o["thrust_drift"]))[prim]
        rows[label] = dict(n=len(prim), primary=int(prim.sum()), both=int(both.sum()),
                           freed=int(np.sum(o["freed"])) if "freed" in o else None,
                           evaluations_median=float(np.median(ev)), evaluations_p90=float(np.quantile(ev, 0.9)),
                           evaluations_max=float(ev.max()),
                           ratio_to_fixed_n=int(m.sum()), ratio_to_fixed_median=float(np.median(ratio)) if m.any() else None,
                           share_le_1p01_fixed=float((ratio <= 1.01).mean()) if m.any() else None,
                           ratio_to_single_median=float(np.median(rs)) if ms.any() else None,
                           share_le_single=float((rs <= 1.0 + 1e-9).mean()) if ms.any() else None,
                           thrust_drift_median=float(np.median(drift)) if drift.size else None,
                           thrust_drift_max=float(drift.max()) if drift.size else None, wall=o["wall"])
        if "freed" in o:  # the energy against the fixed rule's, held and freed plans apart
            fr = np.array(o["freed"], dtype=bool)
            for tag, sel in (("held", m & ~fr), ("freed", m & fr)):
                r_ = E[sel] / np.array(fx["energy"])[sel]
                rows[label][f"vs_fixed_{tag}_n"] = int(sel.sum())
                rows[label][f"vs_fixed_{tag}_share_le_1p01"] = float((r_ <= 1.01).mean()) if sel.any() else None
                rows[label][f"vs_fixed_{tag}_ratio_median"] = float(np.median(r_)) if sel.any() else None
    return rows


#: rule variants of the ablation (``--ablation``): label -> PriorityRule fields
ABLATION = {
    "default": {},
    "no BFGS (B = Q)": dict(quasi_newton=False),
    "no second-order correction": dict(second_order_correction=False),
    "merit test everywhere (no kappa)": dict(kappa=None),
    "kappa 0.5": dict(kappa=0.5),
    "kappa 0.7": dict(kappa=0.7),
    "tangent step follows alpha": dict(alpha_tangent=True),
    "free: continue, no restart": dict(restart_on_free=False),
    "free weight 0.3": dict(free_weight=0.3),
    "free weight 0.1": dict(free_weight=0.1),
    "never held (free from the start)": dict(hold=False),
    "held only (never freed)": dict(free_after=10**9, window=0, alpha_min=0.0),
    "secondary moves freed thrust, reg 1": dict(secondary_free=True, reg=1.0),
    "secondary moves freed thrust, reg 10": dict(secondary_free=True, reg=10.0),
}


#: variants of the ported rule (``--port-ablation``): label -> PriorityStep fields (the defaults: ``{}``)
PORT_ABLATION = {
    "default (window 11, free_after 60)": {},
    "former default (window 8, free_after 40)": dict(window=8, free_after=40),
    "window 10": dict(window=10),
    "window 12": dict(window=12),
    "window 16": dict(window=16),
    "kappa 0.7, window 10": dict(kappa=0.7, window=10),
    "free only on stalls (window 0, free_after 80)": dict(window=0, free_after=80),
    "free only on stalls (window 0, no free_after)": dict(window=0, free_after=10**9, max_evaluations=600),
    "held only (never freed)": dict(window=0, free_after=10**9, alpha_min=0.0, max_evaluations=600),
    "held only, merit test everywhere": dict(window=0, free_after=10**9, alpha_min=0.0, max_evaluations=600,
                                             kappa=None),
    "free: continue, no restart": dict(restart_on_free=False),
    "freed weight 0.01, x10 while slow (no restart)": dict(free_weight_start=0.01, restart_on_free=False),
    "freed weight 0.001, x4 while slow (no restart)": dict(free_weight_start=0.001, free_growth=4.0,
                                                         restart_on_free=False),
    "Levenberg damping of the normal step": dict(levenberg=True),
    "tangent trust region 0.05 ||lam_W||": dict(tangent_radius=0.05),
    "tangent trust region 0.2 ||lam_W||": dict(tangent_radius=0.2),
    "no tangent step far from the manifold": dict(tangent_far=False),
    "alpha <= 0.25 far from the manifold": dict(alpha_far=0.25),
    "flow phases 3 x 40 (gain 0.1, normal only)": dict(flow_steps=40, flow_max=3, flow_tangent=0.0),
    "flow phases 5 x 60 (gain 0.15, tangent 0.5)": dict(flow_steps=60, flow_max=5, flow_gain=0.15, flow_tangent=0.5,
                                                        max_evaluations=600),
    "secondary moves freed thrust, reg 0.01": dict(secondary_free=True, reg=0.01),
    "secondary always moves thrust, reg 0.1": dict(secondary_always=True, reg=0.1),
    "secondary always moves thrust, reg 1": dict(secondary_always=True, reg=1.0),
    "never held + secondary moves thrust, reg 0.01": dict(hold=False, secondary_free=True, reg=0.01),
}


def port_ablation(prob, integ, ref):
    """Every ``PORT_ABLATION`` variant of the ported rule on ``prob``, summarised against ``ref`` (fixed, single)."""
    rows = {}
    lam0 = prob.initial_lam()
    Q = prob.basis.gram(prob.sigma, prob.T)
    fx_ok, fx_E = np.array(ref["fixed"]["primary"]), np.array(ref["fixed"]["energy"])
    sg_ok, sg_E = np.array(ref["single"]["primary"]), np.array(ref["single"]["energy"])
    for label, kw in PORT_ABLATION.items():
        t = time.perf_counter()
        res = prob.solve("priority", integrator=integ, step=PriorityStep(**kw))
        wall = time.perf_counter() - t
        both = (res.status == int(tp.Status.CONVERGED)).numpy()
        ev = res.evaluations.numpy()[both]
        E = (0.5 * ((res.lam @ Q) * res.lam).sum(1)).numpy()
        m, ms = both & fx_ok, both & sg_ok
        drift = np.abs((res.lam[:, 0] / lam0[:, 0] - 1).numpy())[both]
        rows[label] = dict(rule=kw, n=len(both), both=int(both.sum()),
                           evaluations_median=float(np.median(ev)) if ev.size else None,
                           evaluations_p90=float(np.quantile(ev, 0.9)) if ev.size else None,
                           share_le_1p01_fixed=float((E[m] <= 1.01 * fx_E[m]).mean()) if m.any() else None,
                           n_vs_fixed=int(m.sum()),
                           share_le_single=float((E[ms] <= sg_E[ms] * (1 + 1e-9)).mean()) if ms.any() else None,
                           thrust_drift_median=float(np.median(drift)) if drift.size else None,
                           freed=int(res.info["freed"].sum()), wall=wall)
        print("port ablation", label, {k: v for k, v in rows[label].items() if k != "rule"}, flush=True)
    return rows


def basin_check(prob, integ, out, seed=0, noise=0.02):
    """Are the priority plans local minima, and is the fixed rule's plan one for the rule too?

    (a) the ported rule (held, never freed) restarted from its own plans with the rudder coefficients
    perturbed by ``noise`` times their largest magnitude; (b) restarted from the fixed rule's plans."""
    Q = prob.basis.gram(prob.sigma, prob.T)
    held = PriorityStep(window=0, free_after=10**9)
    E_own = np.array(out["priority (ported rule)"]["energy"])
    ok_own = np.array(out["priority (ported rule)"]["both"])
    fx_ok, fx_E = np.array(out["fixed"]["primary"]), np.array(out["fixed"]["energy"])

    def rerun(lam):
        p = ShipProblem(variant=prob.variant, T=prob.T, x0=prob.x0, target=prob.target, lam0=lam)
        res = p.solve("priority", integrator=integ, step=held)
        return (res.status == int(tp.Status.CONVERGED)).numpy(), (0.5 * ((res.lam @ Q) * res.lam).sum(1)).numpy()

    lam = torch.tensor(out["priority (ported rule)"]["lam"], dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    lam[:, 1:] += noise * lam[:, 1:].abs().amax(1, keepdim=True) * torch.randn(lam[:, 1:].shape, generator=g,
                                                                              dtype=torch.float64)
    ok_p, E_p = rerun(lam)
    m = ok_p & ok_own
    ok_f, E_f = rerun(torch.tensor(out["fixed"]["lam"], dtype=torch.float64))
    mf = ok_f & fx_ok
    row = dict(noise=noise, perturbed_n=int(m.sum()), perturbed_ratio_median=float(np.median(E_p[m] / E_own[m])),
               perturbed_share_lower_by_1pct=float((E_p[m] < 0.99 * E_own[m]).mean()),
               from_fixed_n=int(mf.sum()), from_fixed_of=int(fx_ok.sum()),
               from_fixed_ratio_median=float(np.median(E_f[mf] / fx_E[mf])),
               from_fixed_share_le_1p01=float((E_f[mf] <= 1.01 * fx_E[mf]).mean()))
    print("basin check", row, flush=True)
    return row


def ablation(prob, integ, ref):
    """Every ``ABLATION`` variant on ``prob``; per variant the summary against the reference rules ``ref``."""
    rows = {}
    lam0 = prob.initial_lam()
    fx_ok, fx_E = np.array(ref["fixed"]["primary"]), np.array(ref["fixed"]["energy"])
    sg_E = np.array(ref["single"]["energy"])
    for label, kw in ABLATION.items():
        rule = PriorityRule(**kw)
        t = time.perf_counter()
        r = solve(prob.system, prob.basis, prob.tasks("priority"), prob.x0, lam0, prob.T, integ, rule)
        wall = time.perf_counter() - t
        both = (r["status"] == 0).numpy()
        ev = r["evaluations"].numpy()[both]
        E = r["energy"].numpy()
        m = both & fx_ok
        drift = np.abs((r["lam"][:, 0] / lam0[:, 0] - 1).numpy())[both]
        rows[label] = dict(rule=kw, n=len(both), both=int(both.sum()),
                           evaluations_median=float(np.median(ev)) if ev.size else None,
                           evaluations_p90=float(np.quantile(ev, 0.9)) if ev.size else None,
                           share_le_1p01_fixed=float((E[m] <= 1.01 * fx_E[m]).mean()) if m.any() else None,
                           n_vs_fixed=int(m.sum()),
                           share_le_single=float((E[both] <= sg_E[both] * (1 + 1e-9)).mean()) if both.any() else None,
                           thrust_drift_median=float(np.median(drift)) if drift.size else None,
                           freed=int(r["freed"].sum()), wall=wall)
        print("ablation", label, {k: v for k, v in rows[label].items() if k != "rule"}, flush=True)
    return rows


def ipopt_reference(prob_list, out, dt, n):
    """IPOPT minimum energy with the thrust fixed to the prototype plan's, on the first ``n`` problems."""
    from optimality_gap import ipopt_min_energy

    rows = []
    for i, prob in enumerate(prob_list[:n]):
        Q = prob.basis.gram(prob.sigma, prob.T).numpy()
        scale = np.array([3e5, 0.1, 0.1, 0.1, 0.1])
        lam_p = np.array(out["proto"]["lam"][i])
        starts = [lam_p, np.asarray(prob.lam0, dtype=float)]
        if out["fixed"]["primary"][i]:
            starts.append(np.array(out["fixed"]["lam"][i]))
        t = time.perf_counter()
        ip = ipopt_min_energy(prob.system, prob.basis, list(prob.x0), prob.T, dt, list(prob.target), Q, starts, scale,
                              fix_thrust=float(lam_p[0]))
        E_ip = ip["best"]["energy"] if ip["best"] else float("nan")
        rows.append(dict(index=i, thrust=float(lam_p[0]), ipopt_energy=E_ip, proto_energy=out["proto"]["energy"][i],
                         proto_both=out["proto"]["both"][i], ratio=out["proto"]["energy"][i] / E_ip,
                         ipopt_wall=time.perf_counter() - t))
        print(f"ipopt {i}: proto {rows[-1]['proto_energy']:.6g} ipopt {E_ip:.6g} ratio {rows[-1]['ratio']:.6f}", flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=48)
    ap.add_argument("--variant", default="son-nomoto")
    ap.add_argument("--dt", type=float, default=5.0)
    ap.add_argument("--ipopt", type=int, default=30)
    ap.add_argument("--skip-paper", action="store_true")
    ap.add_argument("--set", nargs="*", default=[], help="PriorityRule fields NAME=VALUE")
    ap.add_argument("--name", default="priority_rule_proto")
    ap.add_argument("--ablation", type=int, default=0, help="run the ABLATION variants on the first N problems")
    ap.add_argument("--port-set", nargs="*", default=[], help="PriorityStep fields NAME=VALUE (the ported rule)")
    ap.add_argument("--basin", action="store_true", help="restart the ported rule from perturbed own / fixed plans")
    ap.add_argument("--port-ablation", type=int, default=0, help="run the PORT_ABLATION variants on the first N problems")
    args = ap.parse_args()
    setup()
    kw = {}
    for s in args.set:
        k, v = s.split("=")
        kw[k] = eval(v)
    rule = PriorityRule(**kw)
    port_kw = {}
    for s_ in args.port_set:
        k, v = s_.split("=")
        port_kw[k] = eval(v)
    port = PriorityStep(**port_kw)
    result = dict(rule=rule.__dict__, port_rule=port.spec(), stationarity_tol=STAT_TOL)
    if not args.skip_paper:
        integ = tp.Integrator(step_size=2.0, compile=True)
        paper = {}
        for variant in ("son-nomoto", "paper"):
            prob = paper_problem(variant)
            prob.target = [list(prob.target)]
            o = run_rules(prob, integ, rule, port)
            paper[variant] = {k: {kk: (vv[0] if isinstance(vv, list) else vv) for kk, vv in v.items()} for k, v in o.items()}
            for k, v in paper[variant].items():
                print(f"paper case {variant} {k}: both {v['both']} evals {v['evaluations']} E {v['energy']:.6f} "
                      f"stat {v['stationarity']:.1e} thrust drift {v['thrust_drift']:.2e} wall {v['wall']:.2f}", flush=True)
        result["paper_case"] = paper
    ps = sample_problems(SamplerConfig(), 2026, np.arange(args.n))
    assert np.all(ps.T == ps.T[0])
    prob = ShipProblem(variant=args.variant, T=float(ps.T[0]), x0=torch.tensor(ps.x0), target=torch.tensor(ps.target),
                       lam0=torch.tensor(ps.lam0))
    integ = tp.Integrator(step_size=args.dt, compile=True)
    out = run_rules(prob, integ, rule, port)
    summ = summarize(out)
    for k, v in summ.items():
        print(k, v, flush=True)
    result.update(random=dict(variant=args.variant, dt=args.dt, n=args.n, seed=2026, rules=out, summary=summ))
    write_json(args.name, result)
    if args.ablation:
        sub = np.arange(args.ablation)
        ps_a = sample_problems(SamplerConfig(), 2026, sub)
        prob_a = ShipProblem(variant=args.variant, T=float(ps_a.T[0]), x0=torch.tensor(ps_a.x0),
                             target=torch.tensor(ps_a.target), lam0=torch.tensor(ps_a.lam0))
        ref = {k: {kk: (vv[:args.ablation] if isinstance(vv, list) else vv) for kk, vv in out[k].items()}
               for k in ("fixed", "single")}
        result["random"]["ablation"] = dict(n=args.ablation, rows=ablation(prob_a, integ, ref))
        write_json(args.name, result)
    if args.basin:
        result["random"]["basin_check"] = basin_check(prob, integ, out)
        write_json(args.name, result)
    if args.port_ablation:
        sub = np.arange(args.port_ablation)
        ps_a = sample_problems(SamplerConfig(), 2026, sub)
        prob_a = ShipProblem(variant=args.variant, T=float(ps_a.T[0]), x0=torch.tensor(ps_a.x0),
                             target=torch.tensor(ps_a.target), lam0=torch.tensor(ps_a.lam0))
        ref = {k: {kk: (vv[:args.port_ablation] if isinstance(vv, list) else vv) for kk, vv in out[k].items()}
               for k in ("fixed", "single")}
        result["random"]["port_ablation"] = dict(n=args.port_ablation, rows=port_ablation(prob_a, integ, ref))
        write_json(args.name, result)
    if args.ipopt:
        singles = [ShipProblem(variant=args.variant, T=float(ps.T[i]), x0=list(ps.x0[i]), target=list(ps.target[i]),
                               lam0=list(ps.lam0[i])) for i in range(args.n)]
        ip = ipopt_reference(singles, out, args.dt, args.ipopt)
        r = np.array([x["ratio"] for x in ip if x["proto_both"]])
        result["random"]["ipopt"] = dict(rows=ip, n_both=int(r.size), share_le_1p01=float((r <= 1.01).mean()) if r.size else None,
                                         ratio_median=float(np.median(r)) if r.size else None,
                                         ratio_max=float(r.max()) if r.size else None)
        print("ipopt", {k: v for k, v in result["random"]["ipopt"].items() if k != "rows"})
        write_json(args.name, result)


if __name__ == "__main__":
    main()
