"""docs/step_rules.md, the adaptive rule's studies: "Study (first version)", its targets and observations,
"Diagnosis", "What was tried" (``experiments/results/step_rules.json``, ``step_rules_kappa025.json``,
``adaptive_diagnosis.json``, ``adaptive_tuning.json``; ``experiments/step_rules.py compare`` and ``tune``)."""
from __future__ import annotations

import numpy as np

from ._results import load_result
from ._step_rules import TARGET_ENERGY, TARGET_EVALS_PRIORITY, TARGET_EVALS_SINGLE, TARGET_PRIORITY, TARGET_SINGLE, \
    _fmt_e, _num, _runs, _tuned

DOC = "docs/step_rules.md"


def compare_table(d) -> str:
    """The table of ``docs/step_rules.md``, section "Study", from ``results/step_rules.json``."""
    lines = ["| variant | step | mode | converged | 95 % Wilson | evaluations median / p90 | iterations median / p90 "
             "| other statuses | E_prio / E_single median, share <= 1 |", "|---|---|---|---|---|---|---|---|---|"]
    for r in d["runs"]:
        s = r["summary"]
        er = s["energy_ratio_priority_single"]
        for m in ("single", "priority"):
            x = s[m]
            lo, hi = x["wilson95"]
            other = ", ".join(f"{k} {v}" for k, v in sorted(x["statuses"].items()) if k != "converged" and v)
            ratio = (f"{er['median']:.4f}, {100 * er['fraction_le_1']:.1f} % of {er['n_both']}"
                     if m == "priority" and er["n_both"] else "")
            lines.append(f"| {r['variant']} | {r['step']} | {m} | {x['converged']}/{x['n']} ({100 * x['success_rate']:.1f} %) "
                         f"| {100 * lo:.1f}-{100 * hi:.1f} % | {x['evaluations_median']:.0f} / {x['evaluations_p90']:.0f} "
                         f"| {x['iterations_median']:.0f} / {x['iterations_p90']:.0f} | {other or '-'} | {ratio} |")
    return "\n".join(lines)


def tune_table(d) -> str:
    """One row per (run, variant) of ``results/adaptive_tuning.json``: success and evaluations of both
    modes, the energy ratio."""
    lines = ["| variant | rule | single converged | single evaluations median / p90 | priority converged "
             "| priority evaluations median / p90 | E_prio / E_single median, share <= 1 |", "|---|---|---|---|---|---|---|"]
    for r in d["runs"]:
        s = r["summary"]
        er = s["energy_ratio_priority_single"]
        cells = [f"{s[m]['converged']}/{s[m]['n']} | {s[m]['evaluations_median']:.1f} / {s[m]['evaluations_p90']:.0f}"
                 for m in ("single", "priority")]
        lines.append(f"| {r['variant']} | {r['label']} | {cells[0]} | {cells[1]} | {er['median']:.4f}, "
                     f"{100 * er['fraction_le_1']:.1f} % of {er['n_both']} |")
    return "\n".join(lines)


def _conv_cell(x, target, *, wilson=False) -> str:
    rate = x["converged"] / x["n"]
    need = int(np.ceil(target * x["n"] - 1e-9))
    cell = f"{100 * rate:.1f} % ({x['converged']}/{x['n']}"
    if wilson:
        lo, hi = x["wilson95"]
        cell += f"; Wilson {100 * lo:.1f}–{100 * hi:.1f} %"
    cell += ")"
    if x["converged"] >= need:
        lo = x["wilson95"][0]
        return cell + (" — met" if lo >= target else " — met at the point estimate")
    k = need - x["converged"]
    return cell + (f" — missed by {k} problem{'s' if k > 1 else ''} in {x['n']}" if k <= 2 else " — missed")


def _evals_cell(v, target) -> str:
    return f"{_num(v)} — met" if v <= target else f"{_num(v)} — missed by {_num(v - target)}"


def targets_first(d) -> str:
    """"Against the targets" of the first version (``results/step_rules.json``, adaptive runs)."""
    runs = _runs(d)
    cols = [v for v in ("son-nomoto", "paper") if v in runs]
    lines = ["| target (adaptive) | " + " | ".join(f"measured, `{v}`" for v in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    S = {v: runs[v]["summary"] for v in cols}
    rows = [("single task >= 99.5 % converged", lambda s: _conv_cell(s["single"], TARGET_SINGLE, wilson=True)),
            ("single task median <= 15 evaluations", lambda s: _evals_cell(s["single"]["evaluations_median"], TARGET_EVALS_SINGLE)),
            ("priority >= 99 % converged within 500 iterations", lambda s: _conv_cell(s["priority"], TARGET_PRIORITY)),
            ("priority median <= 40 evaluations", lambda s: _evals_cell(s["priority"]["evaluations_median"], TARGET_EVALS_PRIORITY)),
            ("priority energy <= single's on >= 95 % of the problems converging in both",
             lambda s: (f"{100 * s['energy_ratio_priority_single']['fraction_le_1']:.1f} % (median ratio "
                        f"{s['energy_ratio_priority_single']['median']:.3f}) — "
                        + ("met" if s["energy_ratio_priority_single"]["fraction_le_1"] >= TARGET_ENERGY else "missed")))]
    for label, fn in rows:
        lines.append(f"| {label} | " + " | ".join(fn(S[v]) for v in cols) + " |")
    return "\n".join(lines)


def _failures(run, mode="single"):
    rows = run["rows"]
    return [(rows["status"][i], rows["error_norm"][i]) for i in range(len(rows["mode"]))
            if rows["mode"][i] == mode and rows["status"][i] != "converged"]


def observations_first(d, kappa) -> str:
    """The observations under the first "Against the targets" table (``step_rules.json``,
    ``step_rules_kappa025.json``)."""
    ad, fx = _runs(d, "adaptive"), _runs(d, "fixed")
    vs = [v for v in ("paper", "son-nomoto") if v in ad]
    fac = {m: [fx[v]["summary"][m]["evaluations_median"] / ad[v]["summary"][m]["evaluations_median"] for v in vs]
           for m in ("single", "priority")}
    rng = lambda xs: f"{min(xs):.0f}–{max(xs):.0f}" if round(min(xs)) != round(max(xs)) else f"{min(xs):.0f}"  # noqa: E731
    pct = lambda run, m: f"{100 * run['summary'][m]['success_rate']:.1f} %"  # noqa: E731
    sn_f, sn_a = fx["son-nomoto"]["summary"]["single"], ad["son-nomoto"]["summary"]["single"]
    fails = _failures(ad["paper"])
    count = lambda st: sum(s == st for s, _ in fails)  # noqa: E731
    errs = [e for _, e in fails]
    k = kappa["runs"][0]["summary"]
    er = {(st, v): (fx if st == "fixed" else ad)[v]["summary"]["energy_ratio_priority_single"]["median"]
          for st in ("adaptive", "fixed") for v in vs}
    other = lambda x: ", ".join(f"{n} `{s}`" for s, n in sorted(x["statuses"].items(), key=lambda t: -t[1]) if s != "converged")  # noqa: E731,E501
    return "\n".join([
        f"- The adaptive rule cuts the median evaluations by a factor of about {rng(fac['single'])} (single) and "
        f"{rng(fac['priority'])}",
        f"  (priority) against the fixed gain (medians over the converged problems of each rule), and it lifts the",
        f"  task-priority success from {pct(fx['paper'], 'priority')} / {pct(fx['son-nomoto'], 'priority')} (fixed) to "
        f"{pct(ad['paper'], 'priority')} / {pct(ad['son-nomoto'], 'priority')} (`paper` / `son-nomoto`).",
        f"- Variant `son-nomoto`: the fixed gain itself fails on {100 * (1 - sn_f['success_rate']):.1f} % of these problems at",
        f"  dt = {_num(d['config']['dt'])} s ({other(sn_f)}), the adaptive rule on {100 * (1 - sn_a['success_rate']):.1f} %.",
        f"- Variant `paper`: the {len(fails)} adaptive failures end `singular` ({count('singular')}) or `max_iter`",
        f"  ({count('max_iter')}) at `||e1||` of {min(errs):,.0f}–{max(errs):,.0f} m after long runs of short steps "
        f"(hundreds",
        "  of evaluations each, see the rows of the result file): the iterate crawls along a region where the end-point map is",
        "  nearly rank deficient. An earlier version of the rule without the column",
        "  scaling (Euclidean `J1#`, the paper's) did better on this variant",
        "  (with the former unscaled singularity test) but failed on many `son-nomoto` problems (ending `singular`",
        "  with thrust left at its initial value), so the column scaling was kept; that",
        "  earlier run is not a committed result, so its counts are not quoted. A stricter contraction test,",
        "  kappa = 0.25 (0.125 with a secondary part), run afterwards on the same "
        f"{k['single']['n']}",
        "  `paper` problems (`experiments/results/step_rules_kappa025.json`, made when these",
        "  thresholds were module constants of `torchplan/planner.py`; today",
        f"  `step_rules.py tune --set kappa_primary=0.25 kappa_combined=0.125`), converges "
        f"{k['single']['converged']}/{k['single']['n']} single and {k['priority']['converged']}/{k['priority']['n']} "
        f"priority with",
        f"  medians of {_num(k['single']['evaluations_median'])} and {_num(k['priority']['evaluations_median'])} "
        "evaluations: more robust, a little slower; it is not the",
        "  committed default and was not run on `son-nomoto`.",
        "- Energy: the adaptive priority plan is lower than the adaptive single-task plan",
        f"  only modestly (median ratio {er[('adaptive', 'son-nomoto')]:.3f} / {er[('adaptive', 'paper')]:.3f}, "
        "`son-nomoto` / `paper`), because the primary task converges",
        f"  in ~{_num(ad['son-nomoto']['summary']['priority']['iterations_median'])} accepted steps and leaves the "
        "secondary part little time; the fixed rule",
        f"  lowers the energy more (median {er[('fixed', 'son-nomoto')]:.3f} / {er[('fixed', 'paper')]:.3f}) on the "
        "problems where it",
        "  converges at all. The manifold refinement (keep lowering the energy on the",
        "  solution manifold after the end point is met) is in the section *Manifold",
        "  refinement* below.",
    ])


def diagnosis(diag, first) -> str:
    """"Diagnosis": the first version's failures re-run with its overrides (``adaptive_diagnosis.json``)."""
    run = next(r for r in diag["runs"] if r["variant"] == "paper")
    fails = [x for x in run["diagnosis"] if x["mode"] == "single"]
    en = [x["error_norm"] for x in fails]
    rg = [x["relative_gradient"] for x in fails]
    sv = [min(x["singular_values"]) / max(x["singular_values"]) for x in fails]
    neg = sum(x["thrust"] < 0 for x in fails)
    mine = run["summary"]["single"]
    theirs = _runs(first)["paper"]["summary"]["single"]
    same = "the same" if mine["converged"] == theirs["converged"] else f"against {theirs['converged']}/{theirs['n']}, not the same"
    ov = run["overrides"]
    over = (f"`alpha_switch={ov['_ALPHA_SWITCH']:g} fallback_evals={ov['_FALLBACK_EVALS']:g} "
            f"row_weights={str(ov['_ROW_WEIGHTS']).lower()}`")
    return "\n".join([
        f"The {len(fails)} variant-`paper` single-task problems on which the first version failed",
        "(`experiments/results/adaptive_diagnosis.json`, made by",
        "`experiments/step_rules.py tune --diagnose` with the overrides that reproduce the",
        f"first version, {over}: {same}",
        f"{mine['converged']}/{mine['n']} single-task successes as `step_rules.json`; the failures end `max_iter`",
        "there instead of `singular` because a singular Gram now gets a minimal damping",
        "instead of stopping the sample) are **not** stationary points of the residual:",
        f"at the last iterate `||e1||` is {min(en):,.0f}–{max(en):,.0f} m, the relative gradient of the merit",
        f"`||Jt^T e1|| / (sigma_max ||e1||)` (column-scaled Jacobian) is {min(rg):.2f}–{max(rg):.2f}, and the",
        "column-scaled Jacobian is nearly rank deficient (`sigma_min / sigma_max` from",
        f"{_fmt_e(min(sv))} to {_fmt_e(max(sv))}). In {neg} of the {len(fails)} the thrust has become **negative** "
        "(the ship",
        "runs backwards to a target behind it: the column-scaled Newton step treats a",
        "newton of thrust like a radian of rudder once scaled, and lowering the thrust is",
        "the cheapest way to shorten the path). There the rudder loses authority, the",
        "Newton direction is dominated by the near-null direction, and the step length",
        "shrinks without end: the iterate crawls.",
    ])


def first_version_rerun(diag, first) -> str:
    """The sentence of "What was tried" on the first version re-run on this machine (``adaptive_diagnosis.json``)."""
    runs = {r["variant"]: r["summary"] for r in diag["runs"]}
    old = _runs(first)
    cell = lambda v: f"{runs[v]['single']['converged']}/{runs[v]['single']['n']}, {runs[v]['priority']['converged']}/{runs[v]['priority']['n']}"  # noqa: E731
    med = lambda v: f"{_num(runs[v]['single']['evaluations_median'])} / {_num(runs[v]['priority']['evaluations_median'])}"  # noqa: E731
    diffs = [(v, m, old[v]["summary"][m]["converged"], runs[v][m]["converged"]) for v in ("paper", "son-nomoto")
             for m in ("single", "priority") if old[v]["summary"][m]["converged"] != runs[v][m]["converged"]]
    word = {1: "one", 2: "two", 3: "three"}
    note = "; ".join(f"the committed `step_rules.json` has {a} for `{v}` {m}:\n{word.get(abs(a - b), abs(a - b))} "
                     f"problem{'s' if abs(a - b) > 1 else ''} differ{'' if abs(a - b) > 1 else 's'} between the two runs"
                     for v, m, a, b in diffs)
    return "\n".join([
        "this machine (`experiments/results/adaptive_diagnosis.json`, rule `old-rule`) is",
        f"{cell('paper')} (paper) and {cell('son-nomoto')} (son-nomoto), medians {med('paper')} and",
        f"{med('son-nomoto')} evaluations" + (f" ({note})." if note else "."),
    ])


def tuning_findings(tuning, first) -> str:
    """"What the rows show": the bullets under the tuning table (``adaptive_tuning.json``, ``step_rules.json``)."""
    S = {lab: {v: r["summary"] for v, r in _tuned(tuning, lab).items()} for lab in
         ("final", "no-damping", "no-fallback", "no-damping-no-fallback", "lm-ratio-test", "kappa0.7")}
    old = _runs(first)["paper"]["summary"]["single"]["converged"]
    c = lambda lab, v, m: S[lab][v][m]["converged"]  # noqa: E731
    e = lambda lab, v, m: _num(S[lab][v][m]["evaluations_median"])  # noqa: E731
    p90 = [S["final"]["paper"][m]["evaluations_p90"] for m in ("single", "priority")]
    n = S["final"]["paper"]["single"]["n"]
    lm_gain = {v: c("final", v, "priority") - c("no-damping", v, "priority") for v in ("paper", "son-nomoto")}
    lm_loss = c("no-damping-no-fallback", "paper", "single") - c("no-fallback", "paper", "single")
    lm_p = c("lm-ratio-test", "paper", "single")
    lm_share = S["lm-ratio-test"]["son-nomoto"]["energy_ratio_priority_single"]["fraction_le_1"]
    k_fail = [c("final", "paper", m) - c("kappa0.7", "paper", m) for m in ("single", "priority")]
    per_variant = ("one problem per variant" if set(lm_gain.values()) == {1}
                   else f"{lm_gain['paper']} (paper) and {lm_gain['son-nomoto']} (son-nomoto) problems")
    return "\n".join([
        "- **Row-equilibrated model test** (`_ROW_WEIGHTS`): the first version measured the",
        "  deviation from the linear model in the raw output norm, where 1 rad of heading",
        "  weighs as much as 1 m, so heading errors were never controlled. Weighting the rows",
        "  by the inverse row norms of the column-scaled Jacobian at `lam0` alone lifts",
        f"  `paper` from {old} to {c('no-damping-no-fallback', 'paper', 'single')} (`no-damping-no-fallback`); test",
        "  `tests/test_planner.py::test_adaptive_row_equilibrated_test_where_the_unweighted_one_crawls`",
        "  (problems 19 and 82: at most 40 evaluations, the test's bound, instead of crawling for 500 updates).",
        "- **Euclidean fallback** (`AdaptiveStep.fallback_evals = 150`): a column-scaled search that fails or",
        "  has not converged after 150 evaluations restarts from `lam0` with the Euclidean step,",
        "  which keeps the thrust near 3e5 N and turns with the rudder. That is what takes",
        f"  `paper` to {c('final', 'paper', 'single')}/{n} (`no-fallback`: {c('no-fallback', 'paper', 'single')}). "
        f"It costs the 150 evaluations, so the p90",
        f"  of `paper` is {min(p90):.0f}–{max(p90):.0f} evaluations. Test `test_adaptive_falls_back_to_the_euclidean_step`.",
        "  The Euclidean step alone is no option: it cannot change the thrust, so it fails on",
        "  most `son-nomoto` problems, where the path length (speed) must change (a tuning run of",
        "  the damped variant `lm-ratio-test` with `column_scaling=False` said so; not a committed result).",
        "- **Levenberg–Marquardt damping** once `alpha` would fall below 0.01 (`_ALPHA_SWITCH`):",
        f"  with the fallback it gains {per_variant} in priority mode "
        f"({c('final', 'paper', 'priority')} vs {c('no-damping', 'paper', 'priority')}), without",
        f"  the fallback it loses {lm_loss} on `paper` ({c('no-fallback', 'paper', 'single')} vs "
        f"{c('no-damping-no-fallback', 'paper', 'single')}). It is kept in the default because the",
        "  combination measured best, but the evidence for it is weak: the two changes above do the work.",
        "- **Pure LM with the ratio test** (actual vs predicted decrease of `||R e1||^2`, `mu0 = 0.01`,",
        f"  no step length; `lm-ratio-test`): clearly worse on `paper` ({lm_p}/{n}): with the ratio test",
        "  far-away iterates take long steps that lead onto the negative-thrust branch more often.",
        f"  Its energies are lower on `son-nomoto` ({100 * lm_share:.0f} % of priority plans below the single-task",
        "  plan), because it moves away from `lam0` differently; not kept.",
        f"- `kappa = 0.7`: fewer evaluations on `son-nomoto` ({e('kappa0.7', 'son-nomoto', 'single')} / "
        f"{e('kappa0.7', 'son-nomoto', 'priority')}), more on `paper` ({e('kappa0.7', 'paper', 'single')} / "
        f"{e('kappa0.7', 'paper', 'priority')}),",
        ("  one failure more per `paper` mode" if k_fail == [1, 1] else
         f"  {k_fail[0]} / {k_fail[1]} failures more on `paper` (single / priority)") + "; not kept.",
    ])


def doc_step_rules_table():
    print(compare_table(load_result("step_rules")))


def doc_adaptive_tuning_table():
    print(tune_table(load_result("adaptive_tuning")))


def doc_step_rules_targets():
    print(targets_first(load_result("step_rules")))


def doc_step_rules_observations():
    print(observations_first(load_result("step_rules"), load_result("step_rules_kappa025")))


def doc_step_rules_diagnosis():
    print(diagnosis(load_result("adaptive_diagnosis"), load_result("step_rules")))


def doc_step_rules_first_rerun():
    print(first_version_rerun(load_result("adaptive_diagnosis"), load_result("step_rules")))


def doc_step_rules_tuning_findings():
    print(tuning_findings(load_result("adaptive_tuning"), load_result("step_rules")))



BLOCKS = {"step_rules_table": doc_step_rules_table, "adaptive_tuning_table": doc_adaptive_tuning_table,
          "step_rules_targets": doc_step_rules_targets, "step_rules_observations": doc_step_rules_observations,
          "step_rules_diagnosis": doc_step_rules_diagnosis, "step_rules_first_rerun": doc_step_rules_first_rerun,
          "step_rules_tuning_findings": doc_step_rules_tuning_findings}
