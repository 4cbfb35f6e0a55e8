"""docs/montecarlo.md, the 1,000-problem study: its table, time and findings, from the study's summary
(``docs/figures/montecarlo/summary.json``) and ``experiments/results/montecarlo_1000.json``
(:func:`torchplan.studies.mode_comparison.compare_modes`, written by ``experiments/montecarlo_report.py``)."""
from __future__ import annotations

import json
import os

from . import ROOT
from ._results import load_result

DOC = "docs/montecarlo.md"
SUMMARY = os.path.join(ROOT, "docs", "figures", "montecarlo", "summary.json")


def _summary() -> dict:
    with open(SUMMARY, encoding="utf-8") as fh:
        return json.load(fh)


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


BLOCKS = {"montecarlo_1000_table": lambda: print(summary_table(_summary())),
          "montecarlo_1000_time": lambda: print(time_sentence(_summary(), load_result("montecarlo_1000"))),
          "montecarlo_1000_findings": lambda: print(findings(_summary(), load_result("montecarlo_1000")))}
