"""docs/step_rules.md, "Priority rule, second round": the ported rule's defaults, its variants and the basin
check (``experiments/results/priority_rule_proto_v2.json``, ``priority_rule_proto_paper_v2.json``; made by the
prototype study ``experiments/priority_rule_proto.py``, removed, in the git history)."""
from __future__ import annotations

import numpy as np

from ._priority import HEADER, PORT, SECOND, _ev, _pct, _primary_evals, _res, _span, _table_row, _vs_fixed, _paper_case_line

DOC = "docs/step_rules.md"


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
    print(f"`experiments/priority_rule_proto.py --ipopt 0 --port-ablation N --basin` (removed since, see above) →\n"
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


BLOCKS = {"priority_v2_intro": doc_priority_v2_intro, "priority_v2_table": doc_priority_v2_table,
          "priority_v2_targets": doc_priority_v2_targets, "priority_v2_why": doc_priority_v2_why,
          "priority_v2_variants": doc_priority_v2_variants, "priority_v2_summary": doc_priority_v2_summary}
