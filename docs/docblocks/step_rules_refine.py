"""docs/step_rules.md, the second version of the adaptive rule and the manifold refinement: the paper case
(``experiments/results/step_rules_paper_case.log``, ``adaptive_paper_case.log``), the refinement's convergence,
the IPOPT gap (``optimality_gap_planners.json``) and the second targets table (``adaptive_tuning.json``)."""
from __future__ import annotations

import os

import numpy as np

from ._results import RESULTS, load_result
from ._step_rules import TARGET_ENERGY, TARGET_EVALS_PRIORITY, TARGET_EVALS_SINGLE, TARGET_PRIORITY, TARGET_SINGLE, \
    _fmt_e, _num, _runs, _tuned

DOC = "docs/step_rules.md"


def targets_second(tuning, first, gaps) -> str:
    """"Against the targets (second version)": ``adaptive_tuning.json`` (runs ``final``, ``final+refine30``),
    the first version's medians from ``step_rules.json`` and the IPOPT gaps of ``optimality_gap_planners.json``."""
    fin, ref = _tuned(tuning, "final"), _tuned(tuning, "final+refine30")
    old = _runs(first)
    cols = [v for v in ("son-nomoto", "paper") if v in fin]
    S = {v: fin[v]["summary"] for v in cols}
    R = {v: ref[v]["summary"] for v in cols}

    def conv(x, target):
        return f"{x['converged']}/{x['n']} — " + ("met" if x["converged"] >= np.ceil(target * x["n"] - 1e-9) else "missed")

    def evals(v, m, target):
        e = S[v][m]["evaluations_median"]
        if e <= target:
            return f"{_num(e)} — met"
        if e - target <= 1:
            return f"{_num(e)} — missed by {_num(e - target)}"
        return f"{_num(e)} — missed (the first version: {_num(old[v]['summary'][m]['evaluations_median'])})"

    def energy(v):
        a, b = S[v]["energy_ratio_priority_single"]["fraction_le_1"], R[v]["energy_ratio_priority_single"]["fraction_le_1"]
        if v == "son-nomoto":
            verdict = "met" if a >= TARGET_ENERGY else ("met with it" if b >= TARGET_ENERGY else "missed")
            return f"{100 * a:.1f} % without refinement, {100 * b:.1f} % with `refine=30` — {verdict}"
        verdict = "met" if a >= TARGET_ENERGY else ("met with `refine=30`" if b >= TARGET_ENERGY else "missed")
        return f"{100 * a:.1f} %, {100 * b:.1f} % with `refine=30` — {verdict}"

    g = gaps["summary"]["adaptive+refine"]
    gap = {v: (f"{100 * g['share_gap_le_1pct']:.0f} % (N = {g['with_gap']}, T = {_num(gaps['random_T'])} s, "
               f"dt = {_num(gaps['dt'])} s) — " + ("met" if g["share_gap_le_1pct"] >= 0.95 else "missed"))
           if v == gaps["variant"] else "not measured" for v in cols}
    rows = [("single task >= 99.5 % converged", lambda v: conv(S[v]["single"], TARGET_SINGLE)),
            ("single task median <= 15 evaluations", lambda v: evals(v, "single", TARGET_EVALS_SINGLE)),
            ("priority >= 99 % converged within 500 iterations", lambda v: conv(S[v]["priority"], TARGET_PRIORITY)),
            ("priority median <= 40 evaluations", lambda v: evals(v, "priority", TARGET_EVALS_PRIORITY)),
            ("priority energy <= single's on >= 95 % of problems converging in both", energy),
            ("with the refinement, IPOPT gap (thrust fixed) <= 1 % on >= 95 % of converged problems", lambda v: gap[v])]
    lines = ["| target (adaptive) | " + " | ".join(f"`{v}`" for v in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    lines += [f"| {label} | " + " | ".join(fn(v) for v in cols) + " |" for label, fn in rows]
    return "\n".join(lines)


def refine_thrust_prose(tuning, first) -> str:
    """The paragraph under the second targets table: the refined `paper` plans above the single-task energy."""
    run = _tuned(tuning, "final+refine30")["paper"]
    rows = run["rows"]
    at = {(rows["problem_id"][i], rows["mode"][i]): i for i in range(len(rows["mode"]))}
    above, below = [], []
    for (pid, m), j in at.items():
        i = at.get((pid, "single"))
        if m != "priority" or i is None or "converged" != rows["status"][i] or "converged" != rows["status"][j]:
            continue
        dth = abs(rows["thrust"][j] - rows["thrust"][i])
        (above if rows["energy"][j] > rows["energy"][i] else below).append(dth)
    n = run["summary"]["priority"]["n"]
    new = _tuned(tuning, "final")["paper"]["summary"]["single"]["evaluations_median"]
    old = _runs(first)["paper"]["summary"]["single"]["evaluations_median"]
    norw = _tuned(tuning, "no-row-weights")["paper"]["summary"]["single"]["evaluations_median"]
    r100 = lambda v: f"{round(v, -2):,.0f}"  # noqa: E731
    return "\n".join([
        f"On `paper` the priority plans that stay above the single-task energy after refinement ({len(above)} of",
        f"{n}) end at a different thrust than the single-task plan (median difference {r100(np.median(above))} N "
        f"against",
        f"{r100(np.median(below))} N for the others, rows of `experiments/results/adaptive_tuning.json`, run "
        "`final+refine30`):",
        "the refinement keeps the thrust, so it minimises over a different manifold. The single-task",
        f"median of `paper` ({_num(new)}) is above the first version's ({_num(old)}); the row-weighted test accounts for",
        f"{_num(new - norw)} of the {_num(new - old)} evaluations (`no-row-weights`: {_num(norw)}).",
    ])


def _pct(x: float) -> str:
    """A gap as the table prints it: two decimals below 1 %, one below 100 %, none above."""
    v = 100 * x
    return f"{v:.2f} %" if abs(v) < 1 else (f"{v:.1f} %" if abs(v) < 100 else f"{v:.0f} %")


def planner_gaps(gaps) -> str:
    """"IPOPT gap (thrust fixed)": the table and the bullets of ``optimality_gap_planners.json``."""
    names = {"fixed": "fixed", "adaptive": "adaptive", "adaptive+refine": "adaptive + refine 30"}
    q = ("0.0", "0.1", "0.5", "0.9", "0.95", "1.0")
    lines = ["| planner | converged | evaluations median | gap min | 10 % | median | 90 % | 95 % | max | share with gap <= 1 % |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for label in gaps["planners"]:
        x = gaps["summary"][label]
        lines.append(f"| {names.get(label, label)} | {x['converged']}/{x['n']} | {_num(x['evaluations_median'])} | "
                     + " | ".join(_pct(x["gap_quantiles"][k]) for k in q) + f" | {100 * x['share_gap_le_1pct']:.1f} % |")
    ad, rf = gaps["summary"]["adaptive"], gaps["summary"]["adaptive+refine"]
    plans = [(r["index"], r["plans"]["adaptive+refine"]) for r in gaps["random"]
             if r["plans"]["adaptive+refine"]["status"] == "converged" and r["plans"]["adaptive+refine"]["gap_fixed"] is not None]
    out = [(i, p) for i, p in plans if abs(p["gap_fixed"]) > 0.01]
    rest = max(abs(p["gap_fixed"]) for i, p in plans if abs(p["gap_fixed"]) <= 0.01)
    good = len(plans) - len(out)
    lines += ["",
              "- Without the refinement the adaptive priority plan is far from the minimum (median gap",
              f"  {_pct(ad['gap_quantiles']['0.5'])}): the end point converges in a few long steps and the secondary part "
              "has no time to act."]
    if len(out) == 1:
        i, p = out[0]
        lines += [f"- With it, {good} of {len(plans)} plans are at IPOPT's minimum to rounding (|gap| <= {rest:.1e} for "
                  "all but one);",
                  f"  the one outlier (problem {i}, gap {p['gap_fixed']:.0f}×, stationarity {p['stationarity']:.1e}) is a "
                  "constrained stationary point on",
                  "  another branch of the one-dimensional solution set than IPOPT's best; the refinement, like the",
                  "  fixed rule, stays on the branch it starts on."]
    else:
        lines += [f"- With it, {good} of {len(plans)} plans are at IPOPT's minimum to rounding (|gap| <= {rest:.1e}); "
                  f"{len(out)} end on other branches of the solution set."]
    lines.append("- A negative gap means IPOPT, from its two starts, found a worse local minimum than the plan.")
    return "\n".join(lines).replace("e-0", "e-")


def paper_case_log(name: str) -> list[dict]:
    """The lines ``variant V mode M [refine R]: status S iterations I ... key value ...`` of
    ``experiments/results/<name>.log`` as dicts (numbers as floats; ``nan`` kept)."""
    import re

    out = []
    with open(os.path.join(RESULTS, name + ".log"), encoding="utf-8") as fh:
        for line in fh:
            m = re.match(r"variant (\S+) mode (\S+)(?: refine (\d+))?: (.*)", line.strip())
            if not m:
                continue
            row = {"variant": m.group(1), "mode": m.group(2), "refine": int(m.group(3) or 0)}
            words = m.group(4).split()
            for k, v in zip(words[::2], words[1::2]):
                try:
                    row[k] = float(v)
                except ValueError:
                    row[k] = v
            out.append(row)
    return out


def refine_convergence(gaps) -> str:
    """"Manifold refinement": the stationarity after 30 trials (``adaptive_paper_case.log``) and on the random
    problems (``optimality_gap_planners.json``)."""
    log = [r for r in paper_case_log("adaptive_paper_case") if r["refine"] and r["mode"] == "priority"]
    st = [r["stationarity"] for r in log]
    rnd = [r["plans"]["adaptive+refine"]["stationarity"] for r in gaps["random"]
           if r["plans"]["adaptive+refine"]["status"] == "converged" and r["plans"]["adaptive+refine"].get("stationarity") is not None]
    refine = log[0]["refine"]
    rng = _fmt_e(st[0]) if _fmt_e(min(st)) == _fmt_e(max(st)) else f"{_fmt_e(min(st))}–{_fmt_e(max(st))}"
    return "\n".join([
        "The Hessian ignores the curvature of the constraint, so the refinement converges linearly:",
        f"on the paper case after {refine} trials the stationarity measure is {rng} (priority, both variants,",
        f"`experiments/results/adaptive_paper_case.log`); on the random problems below its median is",
        f"{_fmt_e(float(np.median(rnd)))} (`optimality_gap_planners.json`).",
    ])


def fixed_paper_case() -> dict:
    """(variant, mode) -> status, iterations, evaluations, energy of the fixed rule's paper case at dt = 2 s
    (``experiments/results/step_rules_paper_case.log``: one line per variant, lists by mode)."""
    import ast

    out = {}
    with open(os.path.join(RESULTS, "step_rules_paper_case.log"), encoding="utf-8") as fh:
        for line in fh:
            if line.startswith("#") or not line.strip():
                continue
            v, rest = line.split(" ", 1)
            lists = ast.literal_eval("[" + rest.strip().replace("] [", "], [") + "]")
            for i, m in enumerate(lists[0]):
                out[(v, m)] = dict(status=lists[1][i], iterations=lists[2][i], evaluations=lists[3][i],
                                   energy=float(lists[4][i]), energy_text=lists[4][i])
    return out


def fixed_rule_paper_case() -> str:
    """The sentence of the intro: the fixed rule's paper case is unchanged (``step_rules_paper_case.log``)."""
    fx = fixed_paper_case()
    it = lambda v: "/".join(str(fx[(v, m)]["iterations"]) for m in ("single", "priority"))  # noqa: E731
    en = lambda v: "/".join(fx[(v, m)]["energy_text"] for m in ("single", "priority"))  # noqa: E731
    return "\n".join([
        f"  still takes {it('paper')} iterations (variant `paper`, single/priority, energies",
        f"  {en('paper')}) and {it('son-nomoto')} (`son-nomoto`, {en('son-nomoto')}) at dt = 2 s",
        "  (`experiments/results/step_rules_paper_case.log`).",
    ])


def adaptive_paper_case(steps) -> str:
    """The paper case with ``step="adaptive"`` (``adaptive_paper_case.log``) against the fixed rule
    (``step_rules_paper_case.log``)."""
    log = {(r["variant"], r["mode"], r["refine"]): r for r in paper_case_log("adaptive_paper_case")}
    fx = fixed_paper_case()
    vs = ("paper", "son-nomoto")
    ev = {v: f"{log[(v, 'single', 0)]['evaluations']:.0f} / {log[(v, 'priority', 0)]['evaluations']:.0f}" for v in vs}
    conv = all(log[(v, m, 0)]["status"] == "converged" for v in vs for m in ("single", "priority"))
    thr = {v: sorted(log[(v, m, 0)]["thrust"] for m in ("single", "priority")) for v in vs}

    def th(v):
        a, b = thr[v]
        return f"{a / 1e5:.2f}e5 N" if f"{a:.3g}" == f"{b:.3g}" else f"{a / 1e5:.2f}–{b / 1e5:.2f}e5 N"

    def en(d, v, key=lambda m: m):
        spec = ".1f" if v == "paper" else ".3f"
        return " / ".join(format(d[key(m)]["energy"], spec) for m in ("single", "priority"))

    def en_fixed(v):
        spec = ".2f" if v == "paper" else ".3f"
        return " / ".join(format(fx[(v, m)]["energy"], spec) for m in ("single", "priority"))

    ref = {v: log[(v, "priority", 30)]["energy"] for v in vs}
    return "\n".join([
        "The paper case with `step=\"adaptive\"` (dt = 2 s; `experiments/results/adaptive_paper_case.log`)",
        ("converges in both variants" if conv else "does not converge everywhere")
        + f": `paper` {ev['paper']} evaluations (single / priority), `son-nomoto` {ev['son-nomoto']};",
        f"the thrust moves (to {th('paper')} and {th('son-nomoto')}), so the energies ({en(log, 'paper', lambda m: ('paper', m, 0))} "
        f"and {en(log, 'son-nomoto', lambda m: ('son-nomoto', m, 0))})",
        f"are above the fixed rule's ({en_fixed('paper')} and {en_fixed('son-nomoto')}, which keep 3e5 N; "
        "`experiments/results/step_rules_paper_case.log`). With",
        f"`refine=30` the priority energies fall to {ref['paper']:.2f} (`paper`) and {ref['son-nomoto']:.3f} (`son-nomoto`).",
    ])


def doc_step_rules_fixed_paper_case():
    print(fixed_rule_paper_case())


def doc_step_rules_refine_convergence():
    print(refine_convergence(load_result("optimality_gap_planners")))


def doc_step_rules_refine_convergence_paragraph():
    """``doc_step_rules_refine_convergence`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    doc_step_rules_refine_convergence()
    print("A BFGS update of the reduced Hessian from the change of the Lagrangian's\nreduced gradient along each accepted tangent step was tried: on 20 `son-nomoto` problems it\nbrought the measure further down on most of them, but on a unicycle test problem (three tangent\ndirections) one sample stopped at a large KKT residual, so it was not kept (not a committed\nresult; its figures are not quoted here).")


def doc_step_rules_adaptive_paper_case():
    print(adaptive_paper_case(None))


def doc_step_rules_ipopt_gap():
    print(planner_gaps(load_result("optimality_gap_planners")))


def doc_step_rules_targets_second():
    print(targets_second(load_result("adaptive_tuning"), load_result("step_rules"), load_result("optimality_gap_planners")))


def doc_step_rules_refine_thrust():
    print(refine_thrust_prose(load_result("adaptive_tuning"), load_result("step_rules")))



BLOCKS = {"step_rules_fixed_paper_case": doc_step_rules_fixed_paper_case,
          "step_rules_refine_convergence": doc_step_rules_refine_convergence_paragraph,
          "step_rules_adaptive_paper_case": doc_step_rules_adaptive_paper_case,
          "step_rules_ipopt_gap": doc_step_rules_ipopt_gap, "step_rules_targets_second": doc_step_rules_targets_second,
          "step_rules_refine_thrust": doc_step_rules_refine_thrust}
