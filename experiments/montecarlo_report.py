"""Numbers of docs/montecarlo.md's 1,000-problem study that the summary does not hold.

Reads a study's ``results.parquet`` (``torchplan montecarlo ... --out DIR``) and writes
``experiments/results/montecarlo_1000.json``: the failures of the single-task runs by target
quadrant, success against target heading, the comparison of the two modes on the problems
that converge in both, and the number of sample-iterations.

    PYTHONPATH=. python experiments/montecarlo_report.py DIR/results.parquet
    PYTHONPATH=. python experiments/montecarlo_report.py --doc     # docs/montecarlo.md's blocks of the study
"""
from __future__ import annotations

import os
import sys

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import write_json  # noqa: E402


def main(path):
    d = pq.read_table(path).to_pydict()
    mode = np.array(d["mode"])
    pid = np.array(d["problem_id"])
    status = np.array(d["status"])
    tgt, x0 = np.array(d["target"]), np.array(d["x0"])
    dn, de, heading = tgt[:, 0] - x0[:, 0], tgt[:, 1] - x0[:, 1], tgt[:, 2]
    it = np.array(d["iterations"])
    energy, rud, thrust = (np.array(d[k], dtype=float) for k in ("energy", "max_abs_rudder", "thrust"))
    out = dict(source=os.path.relpath(os.path.abspath(path), os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), rows=len(pid), backend=sorted(set(d["backend"])))
    single, prio = mode == "single", mode == "priority"
    fail = single & (status != "converged")
    out["single_failures"] = dict(n=int(fail.sum()), behind_ship_dn_lt_0=int((fail & (dn < 0)).sum()),
                                  behind_and_west_de_lt_0=int((fail & (dn < 0) & (de < 0)).sum()),
                                  statuses={s: int((fail & (status == s)).sum()) for s in set(status[fail])})
    bins = [(-np.pi, -2.5), (-2.5, -1.0), (-1.0, 0.0), (0.0, 1.0), (1.0, 2.5), (2.5, np.pi)]
    out["priority_success_by_heading"] = [
        dict(heading=[lo, hi], n=int((prio & (heading >= lo) & (heading < hi)).sum()),
             success=float((status[prio & (heading >= lo) & (heading < hi)] == "converged").mean()))
        for lo, hi in bins]
    by = {(m, p): i for i, (m, p) in enumerate(zip(mode, pid))}
    both = [p for p in sorted(set(pid)) if status[by[("single", p)]] == "converged" and status[by[("priority", p)]] == "converged"]
    s_i = np.array([by[("single", p)] for p in both])
    p_i = np.array([by[("priority", p)] for p in both])
    out["both_converged"] = dict(
        n=len(both),
        priority_lower_energy=float((energy[p_i] < energy[s_i]).mean()),
        energy_ratio_median=float(np.median(energy[p_i] / energy[s_i])),
        priority_lower_max_abs_rudder=float((rud[p_i] < rud[s_i]).mean()),
        max_abs_rudder_ratio_median=float(np.median(rud[p_i] / rud[s_i])),
        iterations_ratio_of_sums=float(it[p_i].sum() / it[s_i].sum()),
        iterations_ratio_median=float(np.median(it[p_i] / np.maximum(it[s_i], 1))),
        max_thrust_deviation_N=float(np.abs(thrust[np.concatenate([s_i, p_i])] - 3e5).max()),
        within_0175_single=int((rud[s_i] <= 0.175).sum()), within_0175_priority=int((rud[p_i] <= 0.175).sum()))
    out["sample_iterations"] = dict(sum_of_iterations=int(it.sum()), updates_plus_final_evaluation=int((it + 1).sum()))
    print(write_json("montecarlo_1000", out))
    return out


# ----------------------------------------------------------------------------- docs/montecarlo.md
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SUMMARY = os.path.join(ROOT, "docs", "figures", "montecarlo", "summary.json")


def _load(path):
    import json

    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def _report():
    return _load(os.path.join(ROOT, "experiments", "results", "montecarlo_1000.json"))


def _pct(x, digits=1) -> str:
    return f"{100 * x:.{digits}f} %"


def summary_table(summary) -> str:
    """The per-mode table of the 1,000-problem study (``docs/figures/montecarlo/summary.json``)."""
    out = ["| mode | success | 95 % Wilson | converged / max_iter / diverged / singular | iterations median / p90 / max "
           "(converged) | rows with final ‖e1‖ ≤ 1e-3 m | median max \\|δ\\| (converged) |",
           "|---|---|---|---|---|---|---|"]
    for m, x in summary["modes"].items():
        lo, hi = x["success_rate_wilson95"]
        c, it = x["status_counts"], x["iterations_converged"]
        out.append(f"| {m} | {x['converged']}/{x['n']} = {x['success_rate']:.3f} | [{lo:.3f}, {hi:.3f}] | "
                   f"{c.get('converged', 0)} / {c.get('max_iter', 0)} / {c.get('diverged', 0)} / {c.get('singular', 0)} | "
                   f"{it['median']:.0f} / {it['p90']:.0f} / {it['max']:.0f} | {x['fraction_error_below']['0.001']:.3f} | "
                   f"{x['max_abs_rudder_converged']['median']:.3f} rad |")
    return "\n".join(out)


def time_sentence(summary, report) -> str:
    """Solve time and sample-iterations of the study."""
    t = summary["config"]["solve_time_all_shards"]
    n = report["sample_iterations"]["sum_of_iterations"]
    return (f"Solve time {t:.0f} s wall for both batches (`solve_time_all_shards` in\n"
            f"summary.json, on the shared 2-core machine with other jobs running); {n:,}\n"
            f"sample-iterations (sum of `iterations`: rollout + variational Jacobian, "
            f"{summary['config']['sampler']['T_range'][0] / summary['config']['solver']['dt']:.0f}\n"
            f"RK4 steps each), i.e. ~{round(n / t, -2):,.0f} sample-iterations per wall second at "
            f"B = {summary['config']['shard_size'] * len(summary['config']['solver']['modes'])}, "
            f"shrinking as samples converge.")


def findings(summary, report) -> str:
    """The three bullets under the study's table (``summary.json``, ``montecarlo_1000.json``)."""
    s, p = summary["modes"]["single"], summary["modes"]["priority"]
    f = report["single_failures"]
    st = f["statuses"]
    order = [("diverged", "diverge"), ("singular", "singular"), ("max_iter", "max_iter")]
    fails = ", ".join(f"{st[k]} {w}" for k, w in order if st.get(k))
    heads = report["priority_success_by_heading"]
    neg = [h["success"] for h in heads if h["heading"][1] <= -1.0]
    pos = [h["success"] for h in heads if h["heading"][0] >= 0.0]
    b = report["both_converged"]
    tol = summary["config"]["solver"]["tol"]
    rng = lambda xs: f"{min(xs):.2f}–{max(xs):.2f}"  # noqa: E731
    bound = ("no converged solution keeps\n  |δ| ≤ 0.175 rad" if b["within_0175_single"] + b["within_0175_priority"] == 0
             else f"{b['within_0175_single']} / {b['within_0175_priority']} converged solutions keep\n  |δ| ≤ 0.175 rad")
    return "\n".join([
        f"- **Single task**: {_pct(s['success_rate'])} reach ‖e1‖ ≤ {tol:.0e} m, in {s['iterations_converged']['median']:.0f} "
        f"iterations (median;".replace("e-06", "e-6"),
        f"  p90 {s['iterations_converged']['p90']:.0f}), the linear rate `log(||e1(lam0)|| / tol) / 0.083` of "
        "gamma_1 = 0.08",
        f"  from the paper's guess. All {f['n']} failures are targets behind the ship"
        + (" (n < 0; it starts" if f["behind_ship_dn_lt_0"] == f["n"] else f" ({f['behind_ship_dn_lt_0']} with n < 0; it starts"),
        f"  heading north), {f['behind_and_west_de_lt_0']} of them with e < 0: {fails}.",
        f"- **Task priority** (gamma_2 = 0.04): only {_pct(p['success_rate'])} meet 1e-6 m within "
        f"{summary['config']['solver']['max_iter']}",
        f"  iterations, although {_pct(p['fraction_error_below']['0.001'])} are below 1e-3 m and "
        f"{_pct(p['fraction_error_below']['1'])} below 1 m: the",
        "  secondary step, projected on the null space of the *linearised* end-point",
        "  map, disturbs the nonlinear end point a little at every iteration, so the",
        f"  primary error contracts more slowly (median {p['iterations_converged']['median']:.0f} iterations when it does",
        "  converge) or settles on a small floor. Success depends strongly on the",
        f"  target heading: {rng(neg)} for headings in [-pi, -1) rad, {rng(pos)} for",
        "  positive headings (`success_vs_distance_heading.png`). This is a property of",
        "  the paper's fixed-gain update, not of the sampler; `PlannerSettings(extra_iterations=...)`",
        "  or a decaying gamma_2 would be the fixes to study.",
        f"- On the {b['n']} problems that converge in both modes, task priority lowers the",
        f"  rudder energy in {_pct(b['priority_lower_energy'])} of them (median ratio {b['energy_ratio_median']:.3f}) "
        f"and max |δ| in {_pct(b['priority_lower_max_abs_rudder'])}",
        f"  (median ratio {b['max_abs_rudder_ratio_median']:.3f}) at {b['iterations_ratio_median']:.2f}x the iterations "
        "(median ratio); thrust stays at",
        f"  300 kN (to {b['max_thrust_deviation_N']:.1e} N) in both. Variant `{summary['config']['solver']['variant']}`: "
        f"{bound} (median max |δ| {s['max_abs_rudder_converged']['median']:.2f} vs "
        f"{p['max_abs_rudder_converged']['median']:.2f} rad), as for the paper case",
        "  (max |δ| 0.67 rad, `docs/paper_reproduction.md`).",
    ]).replace("e-05 N", "e-5 N")


def doc_summary_table():
    print(summary_table(_load(SUMMARY)))


def doc_time():
    print(time_sentence(_load(SUMMARY), _report()))


def doc_findings():
    print(findings(_load(SUMMARY), _report()))


WS_FIRST = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "figures", "montecarlo")
WS_MAX_ITER = {"single": 400, "priority": 500}  # the settings of the first warm-start evaluation


def _ws_first() -> dict:
    """(model, mode) -> the report ``docs/figures/montecarlo/ws_eval_<model>_<mode>.json`` (model: shard0, all)."""
    import json

    out = {}
    for w in ("shard0", "all"):
        for m in ("single", "priority"):
            with open(os.path.join(WS_FIRST, f"ws_eval_{w}_{m}.json"), encoding="utf-8") as fh:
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
    import math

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


def doc_ws_first_tables():
    print(ws_first_tables(_ws_first()))


def doc_ws_first_prose():
    print(ws_first_prose(_ws_first()))


if __name__ == "__main__":
    import json

    if sys.argv[1:] == ["--doc"]:
        from _common import fill_docs

        print(", ".join(fill_docs("montecarlo_report", globals())))
    else:
        print(json.dumps(main(sys.argv[1]), indent=1))
