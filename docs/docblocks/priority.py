"""docs/step_rules.md, "Priority rule" (first round) and "Priority rule on the 1,000 problems": the study of the
priority rule against the fixed and adaptive rules (``experiments/results/priority_rule_proto*.json``,
``priority_rule_1000*.json``, ``optimality_gap_heldout*.json``).  The first-round and 1,000-problem files were
made by the prototype study ``experiments/priority_rule_proto.py`` (removed; in the git history), the held-out
files by ``experiments/optimality_gap.py``."""
from __future__ import annotations

import numpy as np

from ._priority import FIRST, HEADER, PORT, _ev, _paper_case_line, _pct, _primary_evals, _res, _sci, _span, \
    _table_row, _vs_fixed
from ._results import load_result

DOC = "docs/step_rules.md"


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


THOUSAND = ("priority_rule_1000", "priority_rule_1000_paper")


def doc_priority_1000():
    """The priority rule on the whole 1,000-problem distribution (both variants, IPOPT not run), against the
    fixed, adaptive and single-task plans, with Wilson intervals on the share converged at both levels and on
    the energy targets."""
    from torchplan.studies.summary import wilson_interval

    res = [_res(n)["random"] for n in THOUSAND]
    r0 = res[0]
    print(f"All {r0['n']} problems of the distribution (`SamplerConfig()`, seed {r0['seed']}, dt = {r0['dt']:g} s, "
          "priority mode; `experiments/priority_rule_proto.py --n 1000 --ipopt 0 --skip-paper`, a script removed since "
          "(git history up to commit af1247f), "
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


BLOCKS = {"priority_files": doc_priority_files, "priority_paper_case": doc_priority_paper_case,
          "priority_table": doc_priority_table, "priority_ipopt": doc_priority_ipopt,
          "priority_shortfall": doc_priority_shortfall, "priority_1000": doc_priority_1000,
          "priority_heldout": doc_priority_heldout}
