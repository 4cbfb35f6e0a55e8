"""Prototype prioritised SQP rule (``experiments/_priority_proto.py``) against the planner's rules.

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

``--doc`` rewrites the generated blocks of ``docs/step_rules.md`` (the ``doc_priority_*`` functions: the
priority rule's two sections) from the committed result files and exits (no solving):

    PYTHONPATH=$PWD python experiments/priority_rule_proto.py --doc
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from _common import fill_docs, load_result, setup, write_json
import torchplan as tp
from torchplan.jacobian import endpoint_jacobian
from torchplan.planner.rules.priority import PriorityStep
from _priority_proto import PriorityRule, solve
from torchplan.ship.problem import ShipProblem, paper_problem
from torchplan.studies.sampling import SamplerConfig, sample_problems

#: the study measures the discrete problem at the Monte Carlo step (dt = 5 s): the planner's half-step
#: check of the continuous end point (torchplan/planner/check.py) is off, as it was when the results were made
DISCRETE = tp.PlannerSettings(integrator=tp.Integrator(step_size=2.0), discretisation_tol=float("inf"))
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
        met = (res.status == int(tp.Status.CONVERGED)) | (res.status == int(tp.Status.SECONDARY_UNMET))  # the end point
        record(label, res.lam, met, res.evaluations, wall, extra)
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
        p = ShipProblem(settings=DISCRETE, variant=prob.variant, T=prob.T, x0=prob.x0, target=prob.target, lam0=lam)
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


# ---------------------------------------------------------------------------------------------------
# Generated blocks of docs/step_rules.md (the priority rule's two sections).  Each ``doc_*`` function
# prints its block from the committed result files only (no solving); ``--doc`` rewrites them.

#: the result files: first round (with IPOPT and the prototype's ablation), second round (the ported
#: rule's variants and the basin check); son-nomoto (with the paper case) and paper
FIRST = ("priority_rule_proto", "priority_rule_proto_paper")
SECOND = ("priority_rule_proto_v2", "priority_rule_proto_paper_v2")
PORT = "priority (ported rule)"


def _res(name):
    data = load_result(name)
    assert data is not None, f"experiments/results/{name}.json missing"
    return data


def _pct(x, digits=1):
    return f"{100 * x:.{digits}f} %"


def _ev(x):
    """An evaluation count (median, quantile): 3 significant digits, whole numbers from 100 up."""
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def _sci(x):
    """``4e-8``: one significant digit, no zero-padded exponent."""
    m, e = f"{x:.0e}".split("e")
    return f"{m}e{int(e)}"


def _span(values, fmt="{:.0f}"):
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return lo if lo == hi else f"{lo}–{hi}"


def _primary_evals(o):
    """Median and p90 of the evaluations over the primary-converged plans of one rule."""
    ev = np.array(o["evaluations"], dtype=float)[np.array(o["primary"], dtype=bool)]
    return float(np.median(ev)), float(np.quantile(ev, 0.9))


def _vs_fixed(res, label):
    """Per plan of ``label`` converged (primary) with the fixed rule: ratio to the fixed rule's energy, freed flag,
    thrust, index."""
    o, fx = res["rules"][label], res["rules"]["fixed"]
    m = np.array(o["primary"], dtype=bool) & np.array(fx["primary"], dtype=bool)
    r = np.array(o["energy"]) / np.array(fx["energy"])
    freed = np.array(o.get("freed", [False] * len(m)), dtype=bool)
    return m, r, freed


def _table_row(res, label, name, extra=()):
    s, o = res["summary"][label], res["rules"][label]
    med, p90 = _primary_evals(o)
    drift = "0" if s["thrust_drift_max"] < 1e-6 else f"{_pct(s['thrust_drift_median'], 0)} / {_pct(s['thrust_drift_max'], 0)}"
    cells = [f"{res['variant']}, {res['n']}", name, str(s["primary"]), str(s["both"]), f"{_ev(med)} / {_ev(p90)}",
             f"{s['ratio_to_fixed_median']:.4f}, {_pct(s['share_le_1p01_fixed'])} ({s['ratio_to_fixed_n']})",
             _pct(s["share_le_single"]), drift, *extra]
    return "| " + " | ".join(cells) + " |"


def _paper_case_line(pc, label):
    return {v: pc[v][label] for v in ("son-nomoto", "paper")}


def doc_priority_files():
    """The first round's result files and what they hold."""
    s, p = (_res(n)["random"] for n in FIRST)
    print(f"Study files (first round): `experiments/results/{FIRST[0]}.json` (paper case, {s['n']} `{s['variant']}` "
          f"problems, IPOPT on {len(s['ipopt']['rows'])}, ablation on {s['ablation']['n']}) and "
          f"`experiments/results/{FIRST[1]}.json` ({p['n']} `{p['variant']}` problems, IPOPT on "
          f"{len(p['ipopt']['rows'])}).")


def doc_priority_paper_case():
    """The paper case of the first round, the ported rule against the fixed rule."""
    d = _res(FIRST[0])
    pc = d["paper_case"]
    pr, fx = _paper_case_line(pc, PORT), _paper_case_line(pc, "fixed")
    sn, pa = pr["son-nomoto"], pr["paper"]
    thrust = {round(x["thrust"] / 1e3, 6) for x in pr.values()}
    exact = all(x["thrust_drift"] == 0 for x in pr.values())
    th = f"thrust {_span(thrust)} kN" + (" exactly" if exact else "")
    print(f"Paper case, dt = 2 s: `son-nomoto` {sn['energy']:.6f} (the fixed rule's {fx['son-nomoto']['energy']:.6f}) "
          f"in {sn['evaluations']} evaluations,\n`paper` {pa['energy']:.6f} ({fx['paper']['energy']:.6f}) in "
          f"{pa['evaluations']}, stationarity {_sci(sn['stationarity'])} / {_sci(pa['stationarity'])}, {th} (the fixed\n"
          f"rule: {fx['son-nomoto']['evaluations']} / {fx['paper']['evaluations']} evaluations, stationarity "
          f"{_sci(fx['son-nomoto']['stationarity'])} / {_sci(fx['paper']['stationarity'])}).")


HEADER = ("| variant, n | rule | converged (primary) | both levels | evaluations median / p90 | "
          "E / E_fixed median, share <= 1.01 (n) | E / E_single share <= 1 | thrust drift median / max |")


THOUSAND = ("priority_rule_1000", "priority_rule_1000_paper")


def doc_priority_1000():
    """The priority rule on the whole 1,000-problem distribution (both variants, IPOPT not run), against the
    fixed, adaptive and single-task plans, with Wilson intervals on the share converged at both levels and on
    the energy targets."""
    from torchplan.studies.summary import wilson_interval

    res = [_res(n)["random"] for n in THOUSAND]
    r0 = res[0]
    print(f"All {r0['n']} problems of the distribution (`SamplerConfig()`, seed {r0['seed']}, dt = {r0['dt']:g} s, "
          "priority mode; `experiments/priority_rule_proto.py --n 1000 --ipopt 0 --skip-paper`, "
          "`experiments/results/priority_rule_1000.json` and `priority_rule_1000_paper.json`):\n")
    print(HEADER + " freed |")
    print("|" + "---|" * 9)
    for r in res:
        for label, name in ((PORT, "priority (the default, `auto`)"), ("fixed", "fixed (max_iter 1000)"),
                            ("adaptive", "adaptive"),
                            ("adaptive+refine30", "adaptive, refine 30"), ("single", "single task (adaptive)")):
            freed = r["rules"][label].get("freed")
            print(_table_row(r, label, name, [str(int(np.sum(freed))) if freed is not None else "—"]))
    print()
    for r in res:
        s = r["summary"][PORT]
        ci = lambda k, n: "[" + ", ".join(_pct(v) for v in wilson_interval(int(round(k)), int(n))) + "]"
        k_fx = s["share_le_1p01_fixed"] * s["ratio_to_fixed_n"]
        n_sg = s["primary"]
        print(f"- `{r['variant']}`: both levels {s['both']}/{s['n']} ({_pct(s['both'] / s['n'])}, 95 % Wilson "
              f"{ci(s['both'], s['n'])}; target >= 99 %), evaluations median {_ev(s['evaluations_median'])}, p90 "
              f"{_ev(s['evaluations_p90'])} (targets 40 / 80); energy <= 1.01 x the fixed rule's on "
              f"{_pct(s['share_le_1p01_fixed'])} of the {s['ratio_to_fixed_n']} problems the fixed rule solves "
              f"({ci(k_fx, s['ratio_to_fixed_n'])}; target 95 %), <= the single-task plan's on "
              f"{_pct(s['share_le_single'])} ({ci(s['share_le_single'] * n_sg, n_sg)}; target 95 %); wall "
              f"{s['wall']:.1f} s for the batch against the fixed rule's {r['summary']['fixed']['wall']:.1f} s.")


HELDOUT = ("optimality_gap_heldout", "optimality_gap_heldout_paper")


def doc_priority_heldout():
    """The held-out problems (ids 1000..1099 of the distribution) against IPOPT at each plan's own thrust
    (``experiments/optimality_gap.py --sampler-ids``), per variant and planner, with Wilson intervals."""
    from torchplan.studies.summary import wilson_interval

    names = {"priority": "priority (the default, `auto`)", "adaptive": "adaptive", "fixed": "fixed (max_iter 1000)"}
    ci = lambda k, n: "[" + ", ".join(_pct(v) for v in wilson_interval(int(k), int(n))) + "]"
    first = load_result(HELDOUT[0])
    lo, hi = (int(v) for v in first["sampler_ids"].split(":"))
    print(f"Held-out problems {lo}..{hi - 1} (ids after the 1,000 of the study; the same "
          f"distribution, dt = {first['dt']:g} s, priority mode; `experiments/optimality_gap.py --planners "
          + " | ".join(" ".join(load_result(n)["planners"]) for n in HELDOUT)
          + f" --sampler-ids {lo}:{hi} --random-variant son-nomoto | paper --dt 5 --random-max-iter 1000`, "
          "`experiments/results/optimality_gap_heldout.json` and `optimality_gap_heldout_paper.json`). IPOPT: the "
          "same discrete map, min energy s.t. the end point with the thrust fixed to the plan's own, started from "
          "the problem's `lam0` and the plan; ratio = plan energy / IPOPT's:\n")
    verdicts = []
    print("| variant | rule | converged | evaluations median | within 1 % of IPOPT (n) | 95 % Wilson | ratio median / max |")
    print("|---|---|---|---|---|---|---|")
    for name in HELDOUT:
        d = load_result(name)
        rows = d["random"]
        for label in rows[0]["plans"]:
            p_ = [r["plans"][label] for r in rows]
            conv = [x for x in p_ if x["status"] == "converged"]
            rat = np.array([x["energy"] / x["ipopt_fixed_energy"] for x in conv
                            if x["gap_fixed"] is not None and np.isfinite(x["ipopt_fixed_energy"])])
            k = int((rat <= 1.01).sum())
            ev = np.median([x["evaluations"] for x in conv]) if conv else float("nan")
            if label == "priority" and rat.size:
                verdicts.append(f"`{d['variant']}` {_pct(k / rat.size)} ({'met' if k / rat.size >= 0.95 else 'missed'})")
            print(f"| {d['variant']} | {names.get(label, label)} | {len(conv)}/{len(p_)} | {_ev(ev)} | "
                  f"{_pct(k / rat.size) if rat.size else '—'} ({rat.size}) | {ci(k, rat.size) if rat.size else '—'} | "
                  f"{np.median(rat):.4f} / {rat.max():.4g} |" if rat.size else
                  f"| {d['variant']} | {names.get(label, label)} | {len(conv)}/{len(p_)} | {_ev(ev)} | — | — | — |")


    print("\nAgainst the target (the default within 1 % of IPOPT's minimum at the plan's own thrust on >= 95 % of "
          "its converged plans): " + "; ".join(verdicts) + ".")


def doc_priority_table():
    """The first round on the random problems: the ported rule, the fixed and the adaptive rules."""
    res = [_res(n)["random"] for n in FIRST]
    r0 = res[0]
    print(f"Random problems (`SamplerConfig()`, seed {r0['seed']}, ids 0..n-1, dt = {r0['dt']:g} s, priority mode):\n")
    print(HEADER)
    print("|" + "---|" * 8)
    for r in res:
        for label, name in ((PORT, "priority"), ("fixed", "fixed (max_iter 1000)"), ("adaptive", "adaptive"),
                            ("adaptive+refine30", "adaptive, refine 30")):
            print(_table_row(r, label, name))


def doc_priority_ipopt():
    """IPOPT with the thrust fixed: how many priority plans are within 1 % of its minimum."""
    parts, others = [], []
    for name in FIRST:
        r = _res(name)["random"]
        rows = [x for x in r["ipopt"]["rows"] if x["proto_both"]]
        ratios = np.array([x["ratio"] for x in rows])
        parts.append(f"{int((ratios <= 1.01).sum())}/{len(rows)} `{r['variant']}`")
        others.append(" and ".join(f"{x:.2f}" for x in sorted(ratios[ratios > 1.01], reverse=True)))
    stat = _res(FIRST[0])["stationarity_tol"]
    print("(evaluations over the primary-converged plans; \"both levels\" with the stationarity measured afresh\n"
          f"at each plan, <= {_sci(stat)}.) IPOPT (`optimality_gap.ipopt_min_energy`, thrust fixed to the plan's own,\n"
          "started from the plan, `lam0` and the fixed rule's plan): the priority plan is within 1 % of\n"
          f"IPOPT's minimum on {parts[0]} and {parts[1]} problems; the others are stationary points\n"
          f"on another branch (ratios {'; '.join(others)}).")


def doc_priority_shortfall():
    """Where the first round falls short: held and freed plans against the fixed rule's energy."""
    res = [_res(n)["random"] for n in FIRST]
    held, lower, higher, shares = [], [], [], []
    for r in res:
        m, ratio, fr = _vs_fixed(r, "proto")
        held.append(f"{int((m & ~fr & (ratio <= 1.01)).sum())}/{int((m & ~fr).sum())}")
        lower.append(str(int((m & (ratio < 0.99)).sum())))
        higher.append(str(int((m & (ratio > 1.01)).sum())))
        shares.append(_pct(r["summary"][PORT]["share_le_1p01_fixed"], 0))
    s0, p1 = res[0], res[1]
    freed = f"{int(np.sum(s0['rules']['proto']['freed']))} of {s0['n']} freed"
    drift = _pct(s0["summary"][PORT]["thrust_drift_median"], 0)
    p90 = _primary_evals(p1["rules"][PORT])[1]
    ab = [r["ablation"]["rows"]["merit test everywhere (no kappa)"] for r in res]
    print("Where it falls short (the prototype's held and freed plans, `random.rules.proto`): the plans where the held\n"
          f"search is kept match the fixed rule's energy (`{s0['variant']}` {held[0]}, `{p1['variant']}` {held[1]}), "
          f"but a freed plan ends\nat another thrust (`{s0['variant']}`: {freed}, median thrust drift {drift}), so "
          f"\"<= 1.01 x the fixed rule's\nenergy\" holds on {shares[0]} / {shares[1]} only (target 95 %): lower by more "
          f"than 1 % on {lower[0]} / {lower[1]} problems, higher on\n{higher[0]} / {higher[1]}; the `{p1['variant']}` "
          f"p90 ({_ev(p90)} evaluations) is {'above' if p90 > 80 else 'within'} 80. The held search itself converges "
          "where the\nfixed rule does only after hundreds of fixed-rule iterations, and `kappa` matters for which "
          "branch a plan\nends on (the prototype's merit test everywhere, `kappa=None`, on the first "
          f"{res[0]['ablation']['n']} / {res[1]['ablation']['n']} problems:\n`{s0['variant']}` {_ev(ab[0]['evaluations_median'])} / "
          f"{_ev(ab[0]['evaluations_p90'])} evaluations and {_pct(ab[0]['share_le_1p01_fixed'], 0)} <= 1.01 x fixed, "
          f"but `{p1['variant']}` {ab[1]['both']}/{ab[1]['n']}\nconverged and {_pct(ab[1]['share_le_1p01_fixed'], 0)}). "
          "The ablation rows are in the result files (`random.ablation`).")


def doc_priority_v2_intro():
    """The second round's files, its one default change and the paper case."""
    s, p = (_res(n) for n in SECOND)
    rs, rp = s["random"], p["random"]
    rule, port = s["rule"], s["port_rule"]
    pc = _paper_case_line(s["paper_case"], PORT)
    fx = _paper_case_line(s["paper_case"], "fixed")
    same = all(abs(pc[v]["energy"] / fx[v]["energy"] - 1) < 1e-6 for v in pc)
    exact = all(x["thrust_drift"] == 0 for x in pc.values())
    th = f"thrust {_span({round(x['thrust'] / 1e3, 6) for x in pc.values()})} kN" + (" exactly" if exact else "")
    print(f"`experiments/priority_rule_proto.py --ipopt 0 --port-ablation N --basin` →\n"
          f"`experiments/results/{SECOND[0]}.json` (paper case, {rs['n']} `{rs['variant']}` problems, the\n"
          f"variants on all {rs['port_ablation']['n']}) and `experiments/results/{SECOND[1]}.json` ({rp['n']} "
          f"`{rp['variant']}` problems);\nsame problems and settings as above (seed {rs['seed']}, dt = {rs['dt']:g} s, "
          "priority mode); the first-round files\n(with IPOPT) are unchanged. The only default change: freeing is less "
          f"eager, `window` {rule['window']} → {port['window']} and\n`free_after` {rule['free_after']} → "
          f"{port['free_after']} (`PriorityStep()`; the prototype keeps {rule['window']} / {rule['free_after']}). "
          f"The paper case is unchanged\n({pc['son-nomoto']['evaluations']} / {pc['paper']['evaluations']} evaluations, "
          f"{'the fixed rule' + chr(39) + 's energies' if same else 'energies other than the fixed rule' + chr(39) + 's'}, "
          f"{th}).")


def doc_priority_v2_table():
    """The second round: the ported rule (new defaults) and the prototype (first round's) on the random problems."""
    print(HEADER + " freed |")
    print("|" + "---|" * 9)
    for name in SECOND:
        d = _res(name)
        r, rule, port = d["random"], d["rule"], d["port_rule"]
        print(_table_row(r, PORT, f"priority (window {port['window']}, free_after {port['free_after']})",
                         [str(int(np.sum(r["rules"][PORT]["freed"])))]))
        print(_table_row(r, "proto", f"priority, first round ({rule['window']}, {rule['free_after']})",
                         [str(int(np.sum(r["rules"]["proto"]["freed"])))]))


def doc_priority_v2_targets():
    """The second round against the targets, and how the evaluations move with ``window``."""
    res = [_res(n)["random"] for n in SECOND]
    s = [r["summary"][PORT] for r in res]
    ev = [_primary_evals(r["rules"][PORT]) for r in res]
    conv = [s_["both"] / s_["n"] for s_ in s]
    met = lambda ok: "met" if ok else "**missed**"
    default = _res(SECOND[0])["port_rule"]["window"]

    def win(r, w):
        rows = r["port_ablation"]["rows"]
        return rows[next(iter(rows))] if w == default else rows[f"window {w}"]

    ws = sorted({10, 12, 16, default})
    sn, pa = res
    p90s = " / ".join(_ev(win(pa, w)["evaluations_p90"]) for w in ws)
    meds = " / ".join(_ev(win(sn, w)["evaluations_median"]) for w in ws)
    e_ok = all(x["share_le_1p01_fixed"] >= 0.95 for x in s) and all(x["share_le_single"] >= 0.95 for x in s)
    print(f"Against the targets: converged (both levels) {_pct(conv[0], 0)} / {_pct(conv[1], 0)} (target >= 99 %) — "
          f"{met(min(conv) >= 0.99)}; evaluations\nmedian {_ev(ev[0][0])} / {_ev(ev[1][0])} (<= 40) and p90 "
          f"{_ev(ev[0][1])} / {_ev(ev[1][1])} (<= 80) — {met(max(e[0] for e in ev) <= 40 and max(e[1] for e in ev) <= 80)}, "
          f"but with little margin on\n`{sn['variant']}` and sensitive to `window` (`{pa['variant']}` p90 {p90s} for "
          f"`window` {' / '.join(map(str, ws))};\n`{sn['variant']}` median {meds}): the choice of {default} is "
          f"tuned on these problems.\nEnergy <= 1.01 x the fixed rule's {_pct(s[0]['share_le_1p01_fixed'])} / "
          f"{_pct(s[1]['share_le_1p01_fixed'])} (target 95 %) and <= the single-task plan's\n"
          f"{_pct(s[0]['share_le_single'])} / {_pct(s[1]['share_le_single'])} (target 95 %) — {met(e_ok)}.")


def doc_priority_v2_why():
    """Why the energy targets are missed: basin check, held and freed plans, the held search, the single-task plan."""
    res = [_res(n)["random"] for n in SECOND]
    sn, pa = res
    b = [r["basin_check"] for r in res]
    lower = ["none" if x["perturbed_share_lower_by_1pct"] == 0 else _pct(x["perturbed_share_lower_by_1pct"], 0)
             for x in b]
    lower = lower[0] if lower[0] == lower[1] else " / ".join(lower)
    within = [f"{round(x['from_fixed_share_le_1p01'] * x['from_fixed_n'])}/{x['from_fixed_of']}" for x in b]
    print("- The plans are local minima, and the fixed rule's plans are too: the ported rule (held, never\n"
          f"  freed) restarted from its own plans with the rudder coefficients perturbed by {_pct(b[0]['noise'], 0)} "
          "comes back to\n  the same energy (median ratio "
          f"{b[0]['perturbed_ratio_median']:.4f} / {b[1]['perturbed_ratio_median']:.4f}, {lower} "
          f"lower by 1 %, {b[0]['perturbed_n']} / {b[1]['perturbed_n']} plans), and\n  restarted from the fixed rule's "
          f"plans it stays there ({within[0]} and {within[1]} within 1 %, median "
          f"{b[0]['from_fixed_ratio_median']:.4f} / {b[1]['from_fixed_ratio_median']:.4f}). The\n  gap is which branch "
          "of the solution manifold a plan ends on, not the convergence of either level.")
    held, freed = [], []
    for r in res:
        m, ratio, fr = _vs_fixed(r, PORT)
        thrust = np.array(r["rules"][PORT]["thrust"])
        h, f = m & ~fr, m & fr
        hw, fw = h & (ratio <= 1.01), f & (ratio <= 1.01)
        ho = h & (ratio > 1.01)
        held.append(dict(w=int(hw.sum()), n=int(h.sum()), o=int(ho.sum()), r=ratio[ho], t=thrust[ho] / 1e3))
        freed.append(dict(w=int(fw.sum()), n=int(f.sum()), med=float(np.median(ratio[f])) if f.any() else float("nan"),
                          lo=int((f & (ratio < 0.99)).sum()), hi=int((f & (ratio > 1.01)).sum())))
    hs, hp = held
    other = (f"the other {hp['o']} at the same thrust, {_span(hp['t'])} kN, on a branch with "
             f"{_span(hp['r'], '{:.3g}')} x the energy" if hp["o"] else "none other")
    print(f"- Held plans: `{sn['variant']}` {hs['w']}/{hs['n']} within 1 % of the fixed rule's energy; `{pa['variant']}` "
          f"{hp['w']}/{hp['n']} ({_pct(hp['w'] / hp['n'], 0)};\n  {other}).\n  Freed plans: `{sn['variant']}` "
          f"{freed[0]['w']}/{freed[0]['n']} within 1 % (median ratio {freed[0]['med']:.2f}; {freed[0]['lo']} lower by "
          f"more than 1 %, {freed[0]['hi']} higher), `{pa['variant']}` {freed[1]['w']}/{freed[1]['n']}.")
    pr = sn["port_ablation"]["rows"]
    fx = sn["rules"]["fixed"]
    ev = [fx["evaluations"][i] for i in (1, 12)]
    print(f"- The held search itself cannot replace the freeing on `{sn['variant']}`: never freed, it converges on\n"
          f"  {pr['held only (never freed)']['both']}/{pr['held only (never freed)']['n']} "
          f"({pr['held only, merit test everywhere']['both']} with the merit test everywhere). Where the fixed rule "
          "converges and the held search\n  does not, a diagnosis run (not a committed result) found the held search "
          "ending away from the target\n  with a rank-deficient rudder Jacobian (`R J1[:, W]`), and the fixed rule "
          "passing those regions\n  non-monotonically (its `||e1||` rises before it falls, e.g. on "
          f"`{sn['variant']}` problems 1 and 12, which it\n  solves in {ev[0]} and {ev[1]} evaluations). A monotone "
          "globalization (the `kappa` test or the merit\n  test) cannot follow it.")
    o, sg = pa["rules"][PORT], pa["rules"]["single"]
    rs = np.array(o["energy"]) / np.array(sg["energy"])
    m, ratio, _ = _vs_fixed(pa, PORT)
    pick = np.nonzero(np.array(o["primary"], bool) & np.array(sg["primary"], bool) & m & (rs >= 5)
                      & (np.abs(ratio - 1) < 1e-6) & (np.abs(np.array(o["thrust_drift"])) < 1e-9))[0]
    t_o = np.array(o["thrust"])[pick]
    cut = 1 - np.array(sg["thrust"])[pick] / t_o
    print("- \"<= the single-task plan\" asks for the thrust to move: the single-task plan moves the thrust\n"
          f"  (column scaling; median {_pct(sn['summary']['single']['thrust_drift_median'], 0)} / "
          f"{_pct(pa['summary']['single']['thrust_drift_median'], 0)}) and on some problems reaches a much lower "
          f"rudder energy at\n  another thrust (`{pa['variant']}` problems {', '.join(map(str, pick))}: the priority plan "
          f"has the fixed rule's energy\n  exactly, at {_span(t_o / 1e3)} kN, and {_span(rs[pick])} x the single-task "
          f"plan's, whose thrust is {_span(100 * cut)} % lower). The fixed\n  rule itself is <= the single-task plan on "
          f"only {_pct(sn['summary']['fixed']['share_le_single'])} / {_pct(pa['summary']['fixed']['share_le_single'])}.")


#: rows of the variants table: the result file's label -> the label in the doc
V2_VARIANTS = {
    "default (window 11, free_after 60)": "default (window 11, free_after 60)",
    "free only on stalls (window 0, free_after 80)": "free only on stalls (window 0, free_after 80)",
    "free: continue, no restart": "free: continue, no restart",
    "freed weight 0.01, x10 while slow (no restart)": "freed weight 0.01, x10 while slow (no restart)",
    "Levenberg damping of the normal step": "Levenberg damping of the normal step",
    "tangent trust region 0.05 ||lam_W||": "tangent trust region 0.05 x `||lam_W||`",
    "tangent trust region 0.2 ||lam_W||": "tangent trust region 0.2 x `||lam_W||`",
    "no tangent step far from the manifold": "no tangent step far from the manifold",
    "alpha <= 0.25 far from the manifold": "alpha <= 0.25 far from the manifold",
    "flow phases 3 x 40 (gain 0.1, normal only)": "flow phases 3 x 40 (gain 0.1, normal step only)",
    "secondary moves freed thrust, reg 0.01": "secondary moves the freed thrust, reg 0.01",
    "secondary always moves thrust, reg 0.1": "secondary always moves the thrust, reg 0.1",
    "never held + secondary moves thrust, reg 0.01": "never held + secondary moves the thrust, reg 0.01",
}
#: the rows where the energy optimiser moves the thrust (the last three of the table)
V2_THRUST_ROWS = ("secondary moves freed thrust, reg 0.01", "secondary always moves thrust, reg 0.1",
                  "never held + secondary moves thrust, reg 0.01")


def _variant_cell(row):
    return (f"{row['both']}, {_ev(row['evaluations_median'])} / {_ev(row['evaluations_p90'])}, "
            f"{_pct(row['share_le_1p01_fixed'])}, {_pct(row['share_le_single'], 0)}, {_pct(row['thrust_drift_median'], 0)}")


def doc_priority_v2_variants():
    """The ported rule's variants (``random.port_ablation``) on both variants."""
    res = [_res(n)["random"] for n in SECOND]
    head = " | ".join(f"`{r['variant']}` {r['port_ablation']['n']}" for r in res)
    print("Variants measured (`random.port_ablation`, each on the default above; both levels converged,\n"
          "evaluations median / p90, share <= 1.01 x fixed, share <= single, thrust drift median;\n"
          f"{head}):\n")
    print("| variant | " + " | ".join(r["variant"] for r in res) + " |")
    print("|---|---|---|")
    for key, name in V2_VARIANTS.items():
        print(f"| {name} | " + " | ".join(_variant_cell(r["port_ablation"]["rows"][key]) for r in res) + " |")


def doc_priority_v2_summary():
    """What the variants show (``random.port_ablation``)."""
    res = [_res(n)["random"] for n in SECOND]
    sn, pa = (r["port_ablation"]["rows"] for r in res)
    dflt = next(iter(sn))
    slow = [k for k in sn if k.startswith(("freed weight",))]
    flow = sn["flow phases 3 x 40 (gain 0.1, normal only)"]
    moved = [sn[k]["thrust_drift_median"] for k in V2_THRUST_ROWS]
    always = V2_THRUST_ROWS[1:]
    print("So freeing less eagerly helps `paper` (p90 and branch) and a little `son-nomoto`; freeing\n"
          "only on real stalls costs evaluations and changes no energy share; a smaller or growing thrust\n"
          f"weight keeps the thrust closer to {_res(SECOND[0])['paper_case']['son-nomoto'][PORT]['thrust'] / 1e3:.0f} kN "
          f"({_span([100 * sn[k]['thrust_drift_median'] for k in slow])} % instead of "
          f"{_pct(sn[dflt]['thrust_drift_median'], 0)}) but lowers both energy\n"
          "shares; damping or trust regions on the rudder part and flow phases that follow the paper's\n"
          "fixed-gain steps (accepted whatever the end point does) do not bring the plans to the fixed rule's\n"
          f"branch either ({_pct(flow['share_le_1p01_fixed'])}, at {_ev(flow['evaluations_median'])} / "
          f"{_ev(flow['evaluations_p90'])} evaluations; these non-monotone rows can move by a few\n"
          "evaluations between reruns of the same command).\n"
          "Re-holding the thrust after a freed search converges was not added: the tangent steps\n"
          "never move the thrust already (`secondary_free=False`), so it would leave the plans as they are.\n"
          f"The energy shares reach the targets only when the energy optimiser moves the thrust (the last {len(V2_THRUST_ROWS)}\n"
          "rows): the rudder energy does not count the thrust, so it trades rudder energy for thrust (median\n"
          f"thrust drift {_span([100 * x for x in moved])} % on `son-nomoto`, up to "
          f"{_pct(max(pa[k]['thrust_drift_median'] for k in V2_THRUST_ROWS), 0)} on `paper`) — the opposite of\n"
          "\"the thrust moves only as far as the primary task needs\" — and `paper` then converges on "
          + " and ".join(f"{pa[k]['both']}/{pa[k]['n']}" for k in always) + "\n(p90 "
          + " / ".join(_ev(pa[k]["evaluations_p90"]) for k in always)
          + f") in the last {len(always)} rows. None of these is a default.")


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
    ap.add_argument("--doc", action="store_true", help="rewrite the generated blocks of the docs from the results and exit")
    args = ap.parse_args()
    if args.doc:
        print(", ".join(fill_docs("priority_rule_proto", globals())))
        return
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
            prob = paper_problem(variant, settings=DISCRETE)
            prob.target = [list(prob.target)]
            o = run_rules(prob, integ, rule, port)
            paper[variant] = {k: {kk: (vv[0] if isinstance(vv, list) else vv) for kk, vv in v.items()} for k, v in o.items()}
            for k, v in paper[variant].items():
                print(f"paper case {variant} {k}: both {v['both']} evals {v['evaluations']} E {v['energy']:.6f} "
                      f"stat {v['stationarity']:.1e} thrust drift {v['thrust_drift']:.2e} wall {v['wall']:.2f}", flush=True)
        result["paper_case"] = paper
    ps = sample_problems(SamplerConfig(), 2026, np.arange(args.n))
    assert np.all(ps.T == ps.T[0])
    prob = ShipProblem(settings=DISCRETE, variant=args.variant, T=float(ps.T[0]), x0=torch.tensor(ps.x0), target=torch.tensor(ps.target),
                       lam0=torch.tensor(ps.lam0))
    integ = tp.Integrator(step_size=args.dt, compile=True)
    out = run_rules(prob, integ, rule, port)
    summ = summarize(out)
    for k, v in summ.items():
        print(k, v, flush=True)
    result.update(random=dict(variant=args.variant, dt=args.dt, n=args.n, seed=2026, rules=out, summary=summ))
    write_json(args.name, result)
    def first(n):
        """The first ``n`` problems, and the fixed and single-task rows of ``out`` for them."""
        ps_a = sample_problems(SamplerConfig(), 2026, np.arange(n))
        prob_a = ShipProblem(settings=DISCRETE, variant=args.variant, T=float(ps_a.T[0]), x0=torch.tensor(ps_a.x0),
                             target=torch.tensor(ps_a.target), lam0=torch.tensor(ps_a.lam0))
        ref = {k: {kk: (vv[:n] if isinstance(vv, list) else vv) for kk, vv in out[k].items()} for k in ("fixed", "single")}
        return prob_a, ref

    if args.ablation:
        prob_a, ref = first(args.ablation)
        result["random"]["ablation"] = dict(n=args.ablation, rows=ablation(prob_a, integ, ref))
        write_json(args.name, result)
    if args.basin:
        result["random"]["basin_check"] = basin_check(prob, integ, out)
        write_json(args.name, result)
    if args.port_ablation:
        prob_a, ref = first(args.port_ablation)
        result["random"]["port_ablation"] = dict(n=args.port_ablation, rows=port_ablation(prob_a, integ, ref))
        write_json(args.name, result)
    if args.ipopt:
        singles = [ShipProblem(settings=DISCRETE, variant=args.variant, T=float(ps.T[i]), x0=list(ps.x0[i]), target=list(ps.target[i]),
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
