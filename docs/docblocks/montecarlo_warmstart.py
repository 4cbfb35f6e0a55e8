"""docs/montecarlo.md, the warm starts: the first measurement (``docs/figures/montecarlo/ws_eval_*.json``, the
reports of ``torchplan warmstart eval``, ``experiments/montecarlo_study.sh`` step 3) and the comparison of the five
starts (``experiments/results/warmstart_compare.json`` and ``warmstart_compare_adaptive_data.json``, written by
``experiments/warmstart_compare.py``, whose ``--table`` prints :func:`markdown` or :func:`compact`)."""
from __future__ import annotations

import json
import math
import os

from . import ROOT
from ._results import load_result

DOC = "docs/montecarlo.md"
NAME = "warmstart_compare"


WS_MAX_ITER = {"single": 400, "priority": 500}  # the settings of the first warm-start evaluation


def _ws_first() -> dict:
    """(model, mode) -> the report ``docs/figures/montecarlo/ws_eval_<model>_<mode>.json`` (model: shard0, all)."""
    out = {}
    for w in ("shard0", "all"):
        for m in ("single", "priority"):
            with open(os.path.join(ROOT, "docs", "figures", "montecarlo", f"ws_eval_{w}_{m}.json"), encoding="utf-8") as fh:
                out[(w, m)] = json.load(fh)
    return out


def ws_first_tables(ws) -> str:
    """The two tables of "Learned warm start vs the paper's lam0 (first measurement)"."""
    def cells(st, rows=None):
        it = st["iterations_converged"]
        lo, hi = st["success_rate_wilson95"]
        div = st["status_counts"].get("diverged", 0)
        return [str(rows) if rows is not None else "–",
                f"{st['converged']}/{st['n']} = {st['success_rate']:.3f}" + (f" ({div} diverged)" if div else ""),
                f"[{lo:.3f}, {hi:.3f}]", f"{it['median']:g} / {it['mean']:.1f} / {it['p90']:.0f}"]

    lines = ["| mode (max_iter) | start | training rows | success | 95 % Wilson | iterations median / mean / p90 (converged) |",
             "|---|---|---|---|---|---|"]
    for m in ("single", "priority"):
        lab = f"{m} ({WS_MAX_ITER[m]})"
        lines.append("| " + " | ".join([lab, "paper's lam0"] + cells(ws[("shard0", m)]["starts"]["default"])) + " |")
        for w, name in (("shard0", "learned, shard 0"), ("all", "learned, all")):
            r = ws[(w, m)]
            lines.append("| " + " | ".join([lab, name] + cells(r["starts"]["learned"], r["model_config"]["n_train"])) + " |")
    lines += ["", "Iterations saved on problems that converge from both starts:", "",
              "| mode | model | problems | mean | median | mean relative |", "|---|---|---|---|---|---|"]
    for m in ("single", "priority"):
        for w, name in (("shard0", "shard 0"), ("all", "all")):
            r = ws[(w, m)]
            red = r["iteration_reduction_both_converged"]
            lines.append(f"| {m} | {name} | {r['both_converged']} | {red['mean']:.1f} | {red['median']:g} | "
                         f"{100 * red['mean_relative']:.1f} % |")
    return "\n".join(lines)


def ws_first_prose(ws) -> str:
    """The paragraph under the two tables (the same reports)."""
    saved = sorted(ws[(w, "single")]["iteration_reduction_both_converged"]["mean"] for w in ("shard0", "all"))
    rate = -math.log(0.92)
    logs = [x * rate for x in saved]
    p0 = ws[("shard0", "priority")]["starts"]["default"]["success_rate"]
    pl = sorted(ws[(w, "priority")]["starts"]["learned"]["success_rate"] for w in ("shard0", "all"))
    va, vs = ws[("all", "single")]["model_config"]["val_loss_last"], ws[("shard0", "single")]["model_config"]["val_loss_last"]
    n = ws[("shard0", "priority")]["n"]
    return "\n".join([
        f"The single-mode saving fits the linear rate: {saved[0]:.0f}–{saved[1]:.0f} iterations x {rate:.3f} ≈ "
        f"{logs[0]:.1f}–{logs[1]:.1f},",
        f"i.e. the learned guess starts ~{math.exp(logs[0]):.0f}–{math.exp(logs[1]):.0f}x closer than the paper's. "
        "In priority mode the learned start also raises",
        f"the success rate within {WS_MAX_ITER['priority']} iterations ({p0:.3f} -> {pl[0]:.2f}–{pl[1]:.2f}; the Wilson",
        f"intervals overlap at n = {n}). Twice the training data did not help: the",
        "validation MSE is dominated by a few outlying solutions (the single-mode",
        f"model trained on all rows has validation MSE {va:.2g} in standardised units",
        f"against {vs:.2g} for the shard-0 model; `model_config` of the reports), so a robust loss or more problems per",
        "region are the next steps.",
    ])


def markdown(res) -> str:
    lines = ["| variant | step | data | mode | start | converged | 95 % Wilson | evaluations median / p90 | "
             "success - lam0 [95 % Newcombe paired] | evaluations saved vs lam0, median (both converged) | "
             "initial ‖e1‖ median [m] |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in res["cells"]:
        for name, s in c["starts"].items():
            lo, hi = s["wilson95"]
            ev = s["evaluations"]
            p = c["paired"].get(name)
            diff = (f"{100 * p['success_difference']['difference']:+.1f} pp [{100 * p['success_difference']['low']:+.1f}, "
                    f"{100 * p['success_difference']['high']:+.1f}]" if p else "-")
            saved = f"{100 * p['evaluations_saved']['median_relative']:.0f} % (n = {p['both_converged']})" if p else "-"
            data = c.get("training_data_step", res["config"].get("train_step", "adaptive"))
            lines.append(f"| {c['variant']} | {c['step']} | {data} | {c['mode']} | {name} | {s['converged']}/{s['n']} | "
                         f"{100 * lo:.1f}-{100 * hi:.1f} % | {ev.get('median', float('nan')):.0f} / "
                         f"{ev.get('p90', float('nan')):.0f} | {diff} | {saved} | {s['initial_error']['median']:.3g} |")
    lines += ["", "Best per cell: " + ", ".join(f"{k}: {v}" for k, v in res["best"].items())]
    return "\n".join(lines)


def compact(res) -> str:
    """One row per (variant, step, mode); per start: success, median evaluations and the median
    per-problem evaluation saving against lam0 (problems converging from both)."""
    cells = res["cells"]
    names = list(cells[0]["starts"])
    lines = ["| variant | step | data | mode | " + " | ".join(names) + " |", "|" + "---|" * (4 + len(names))]
    for c in cells:
        data = c.get("training_data_step", res["config"].get("train_step", "adaptive"))
        out = []
        for n in names:
            s = c["starts"][n]
            p = c["paired"].get(n)
            saved = f", -{100 * p['evaluations_saved']['median_relative']:.0f} %" if p else ""
            out.append(f"{100 * s['success_rate']:.1f} % / {s['evaluations'].get('median', float('nan')):.0f}{saved}")
        lines.append(f"| {c['variant']} | {c['step']} | {data} | {c['mode']} | " + " | ".join(out) + " |")
    return "\n".join(lines)


def _pp(p) -> str:
    d = p["success_difference"]
    return f"{100 * d['difference']:+.1f} pp [{100 * d['low']:+.1f}, {100 * d['high']:+.1f}]"


def findings_gain(same: dict, adata: dict) -> str:
    """The first two bullets under the tables: what a warm start buys with each rule."""
    cell = {(c["variant"], c["step"], c["mode"]): c for c in same["cells"]}
    acell = {(c["variant"], c["step"], c["mode"]): c for c in adata["cells"]}
    ad = [c for c in same["cells"] if c["step"] == "adaptive"]
    fx = [c for c in same["cells"] if c["step"] == "fixed"]
    sv = lambda c, n: 100 * c["paired"][n]["evaluations_saved"]["median_relative"]  # noqa: E731
    sr = lambda c, n: 100 * c["starts"][n]["success_rate"]  # noqa: E731
    ev = lambda c, n: c["starts"][n]["evaluations"]["median"]  # noqa: E731
    ie = lambda c, n: c["starts"][n]["initial_error"]["median"]  # noqa: E731
    all_ad = [sv(c, n) for c in ad for n in c["paired"]]
    nfo = [sv(c, "nearest_first_order") for c in ad]
    ev_s = sorted({ev(c, "nearest_first_order") for c in ad if c["mode"] == "single"})
    ev_p = sorted({ev(c, "nearest_first_order") for c in ad if c["mode"] == "priority"})
    rng = lambda v, f="{:.0f}": f.format(v[0]) if f.format(v[0]) == f.format(v[-1]) else f"{f.format(v[0])}-{f.format(v[-1])}"  # noqa: E731
    pa_s, pa_p = cell[("paper", "adaptive", "single")], cell[("paper", "adaptive", "priority")]
    sn_s = cell[("son-nomoto", "adaptive", "single")]
    best_fx = [max(sv(c, n) for n in c["paired"]) for c in fx]
    k = -math.log(0.92)  # the fixed gain contracts ||e1|| by 1 - gamma_1 = 0.92 per iteration
    tol = same["config"]["tol"]
    e0 = {v: ie(cell[(v, "fixed", "single")], "lam0") for v in ("son-nomoto", "paper")}
    cm = sorted(100 * math.sqrt(e * tol) for e in e0.values())
    nfo_ie = sorted(ie(c, "nearest_first_order") for c in same["cells"])
    fs = cell[("son-nomoto", "fixed", "single")]
    e_nfo = ie(fs, "nearest_first_order")
    its = math.log(e0["son-nomoto"] / e_nfo) / k
    lam0_ev = ev(fs, "lam0")
    afs = acell[("son-nomoto", "fixed", "single")]
    pfp, pfs = cell[("paper", "fixed", "priority")], cell[("paper", "fixed", "single")]
    return "\n".join([
        f"- **With the adaptive rule a warm start pays**: every lookup saves {rng(sorted(all_ad))} % of",
        f"  the evaluations (median per problem), `nearest_first_order` the most ({rng(sorted(nfo))} %;",
        f"  {rng(ev_s)} evaluations median for the single task, {rng(ev_p)} for task priority). On",
        f"  variant `paper` the lookups also raise the success rate: `nearest` {sr(pa_s, 'nearest'):.1f} % /",
        f"  {sr(pa_p, 'nearest'):.1f} % against {sr(pa_s, 'lam0'):.1f} % / {sr(pa_p, 'lam0'):.1f} % from `lam0`, "
        f"{_pp(pa_s['paired']['nearest'])} and",
        f"  {_pp(pa_p['paired']['nearest'])} (95 % Newcombe paired); the first-order guess reaches",
        f"  {sr(pa_s, 'nearest_first_order'):.1f} % / {sr(pa_p, 'nearest_first_order'):.1f} % "
        f"({_pp(pa_s['paired']['nearest_first_order'])} and {_pp(pa_p['paired']['nearest_first_order'])}). "
        "On `son-nomoto` the",
        f"  paper's `lam0` already converges on {sr(sn_s, 'lam0'):.1f} %, so no success gain can be shown",
        f"  ({_pp(sn_s['paired']['nearest'])}, `nearest`).",
        f"- **With the fixed rule the best saving is {rng(sorted(best_fx))} %** (the target of 50 %",
        f"  is missed): the fixed gain contracts `||e1||` by 0.92 per iteration, so the",
        f"  count is `log(||e1(lam0)|| / tol) / {k:.3f}` and halving it needs a guess within",
        f"  `sqrt(||e1(lam0)|| tol)` of the target, about {cm[0]:.0f}-{cm[1]:.0f} cm for the paper's `lam0`",
        f"  (median end-point error {e0['son-nomoto'] / 1e3:.2f} km on `son-nomoto`, {e0['paper'] / 1e3:.1f} km on "
        "`paper`). The best",
        f"  lookup, `nearest_first_order`, starts {nfo_ie[0]:.0f}-{nfo_ie[-1]:.0f} m away (median initial `||e1||`,",
        f"  `--table`); on `son-nomoto` single ({e_nfo:.0f} m) that predicts `log({e0['son-nomoto']:.0f} / {e_nfo:.0f}) / "
        f"{k:.3f}`, about {its:.0f} of ~{lam0_ev:.0f}",
        f"  iterations ({100 * its / lam0_ev:.0f} %; measured: {sv(fs, 'nearest_first_order'):.0f} %). What the warm "
        "start buys with the fixed rule",
        f"  is success: on `son-nomoto` {_pp(fs['paired']['nearest_first_order'])} (single, same-rule data)",
        f"  and {_pp(afs['paired']['nearest_first_order'])} (adaptive-rule data, {sr(afs, 'nearest_first_order'):.1f} % "
        f"against {sr(afs, 'lam0'):.1f} %); in",
        f"  task priority on `paper` {_pp(pfp['paired']['nearest'])} (`nearest`, {sr(pfp, 'nearest'):.1f} % against",
        f"  {sr(pfp, 'lam0'):.1f} %); on `paper` single, where `lam0` already converges on {sr(pfs, 'lam0'):.1f} %,",
        f"  `nearest_first_order` gives {sr(pfs, 'nearest_first_order'):.1f} %, {_pp(pfs['paired']['nearest_first_order'])}.",
    ])


def findings_which(same: dict, adata: dict) -> str:
    """The last three bullets under the tables: which solutions, the MLP, the pick."""
    cell = {(c["variant"], c["step"], c["mode"]): c for c in same["cells"]}
    acell = {(c["variant"], c["step"], c["mode"]): c for c in adata["cells"]}
    sv = lambda c, n: c["paired"][n]["evaluations_saved"]["median_relative"]  # noqa: E731
    sr = lambda c, n: 100 * c["starts"][n]["success_rate"]  # noqa: E731
    ie = lambda c, n: c["starts"][n]["initial_error"]["median"]  # noqa: E731
    words = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six", 7: "seven", 8: "eight"}
    apf = acell[("paper", "fixed", "single")]
    sfs, sfp = cell[("son-nomoto", "fixed", "single")], cell[("son-nomoto", "fixed", "priority")]
    afs = acell[("son-nomoto", "fixed", "single")]
    cells = same["cells"]
    lookups = [n for n in cells[0]["paired"]]
    mlp_fewest = sum(min(lookups, key=lambda n: sv(c, n)) == "mlp" for c in cells)
    mlp_lowest = sum(min(lookups, key=lambda n: c["starts"][n]["converged"]) == "mlp" for c in cells)
    mlp_ie = sorted(ie(c, "mlp") for c in cells)
    nfo_ie = sorted(ie(c, "nearest_first_order") for c in cells)
    val_ad = sorted(c["mlp_loss"]["validation"] for c in cells if c["training_data_step"] == "adaptive")
    val_sf = sorted(c["mlp_loss"]["validation"] for c in cells if c["training_data_step"] == "fixed" and c["variant"] == "son-nomoto")
    both = cells + adata["cells"]  # 16 cells (the adaptive cells of both files are the same runs)
    nfo_most = [c for c in both if max(lookups, key=lambda n: sv(c, n)) == "nearest_first_order"]
    exc = [c for c in both if c not in nfo_most]
    nfo_best = sum(v == "nearest_first_order" for v in same["best"].values())
    pap, pfp = cell[("paper", "adaptive", "single")], cell[("paper", "fixed", "priority")]
    if len(exc) == 1:
        e = exc[0]
        top = max(lookups, key=lambda n: sv(e, n))
        exc_text = (f" (the\n  exception: `{e['variant']}`, {e['step']}, {e['mode']}, "
                    f"{'same-rule' if any(e is c for c in cells) else 'adaptive-rule'} data, where `{top}` saves {100 * sv(e, top):.0f} %\n"
                    f"  and the first-order guess {100 * sv(e, 'nearest_first_order'):.0f} %)")
    else:
        exc_text = ""
    return "\n".join([
        "- **Which solutions to look up matters more than how**: the adaptive rule's",
        "  solutions are another family (thrust far from 300 kN, see the step-rule",
        "  study above), and the fixed rule, whose Euclidean `J1#` barely moves the",
        "  thrust, does worse from them on variant `paper` (single: "
        f"{sr(apf, 'nearest'):.1f} % from",
        f"  `nearest` against {sr(apf, 'lam0'):.1f} % from `lam0`, second table). On `son-nomoto` the",
        f"  fixed-rule dataset holds only the problems the fixed rule solves ({sfs['n_train_rows']:,} of",
        f"  {same['config']['n_train']:,} single, {sfp['n_train_rows']:,} priority), so the hard half of the "
        "distribution has no",
        "  close neighbour and the adaptive-rule solutions serve the fixed rule better",
        f"  ({sr(afs, 'nearest_first_order'):.1f} % against {sr(sfs, 'nearest_first_order'):.1f} % for "
        "`nearest_first_order`).",
        "- **The MLP is the weakest warm start**: in `warmstart_compare.json` it saves the",
        f"  fewest evaluations in {mlp_fewest} of the {len(cells)} cells and has the lowest success of the four",
        f"  in {mlp_lowest}; its guesses start {mlp_ie[0] / 1e3:.2f}-{mlp_ie[-1] / 1e3:.1f} km from the target "
        "(median initial `||e1||`,",
        f"  against {nfo_ie[0]:.0f}-{nfo_ie[-1]:.0f} m for `nearest_first_order`): the solutions are not a smooth",
        f"  function of the target (validation MSE {val_ad[0]:.2f}-{val_ad[-1]:.2f} in standardised units on the",
        f"  adaptive-rule data, {val_sf[0]:.1f}-{val_sf[-1]:.1f} on the `son-nomoto` fixed-rule data; `mlp_loss`",
        "  in the result file).",
        "- **Pick (by measurement)**: `nearest` with `--first-order` — the most",
        f"  evaluations saved in {len(nfo_most)} of the {len(both)} cells of the two result files{exc_text}",
        f"  and the highest success in {words.get(nfo_best, nfo_best)} of the {words.get(len(cells), len(cells))}",
        "  cells of `warmstart_compare.json` (`best` in the file; the rule: highest",
        "  success, ties within one problem broken by fewer evaluations); plain",
        "  `nearest` where the success counts most: with the adaptive rule on `paper`",
        f"  ({sr(pap, 'nearest'):.1f} % against {sr(pap, 'nearest_first_order'):.1f} %) and with the fixed rule in "
        "task priority on `paper`",
        f"  ({sr(pfp, 'nearest'):.1f} % against {sr(pfp, 'nearest_first_order'):.1f} %). Build the dataset with the "
        "step rule that",
        "  will use it (`--step` of `torchplan dataset`), except where that rule fails",
        "  on much of the distribution (the fixed rule on `son-nomoto`).",
    ])


def _same():
    return load_result(NAME)


def _adaptive_data():
    return load_result(NAME + "_adaptive_data")


def compact_adaptive_data(res: dict) -> str:
    """:func:`compact` of the fixed-rule cells of ``res`` (``warmstart_compare_adaptive_data.json``)."""
    return compact(dict(res, cells=[c for c in res["cells"] if c["step"] == "fixed"]))


BLOCKS = {"ws_first_tables": lambda: print(ws_first_tables(_ws_first())),
          "ws_first_prose": lambda: print(ws_first_prose(_ws_first())),
          "ws_compare_table": lambda: print(compact(_same())),
          "ws_compare_adaptive_data_table": lambda: print(compact_adaptive_data(_adaptive_data())),
          "ws_compare_gain": lambda: print(findings_gain(_same(), _adaptive_data())),
          "ws_compare_which": lambda: print(findings_which(_same(), _adaptive_data()))}
