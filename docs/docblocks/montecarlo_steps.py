"""docs/montecarlo.md, "The same 1,000 problems with each step rule": its tables and findings
(``experiments/results/montecarlo_steps.json``, ``montecarlo_steps_results.parquet``; ``experiments/step_rules.py
montecarlo``)."""
from __future__ import annotations

import json
import os

import numpy as np

from . import ROOT
from ._results import RESULTS, load_result
from ._step_rules import TARGET_ENERGY

DOC = "docs/montecarlo.md"
MC_NAME = "montecarlo_steps"


def _step_cell(r, m) -> str:
    """The rule column: the step setting, with the rule it ran where that differs (``auto``)."""
    rule = r.get("rules", {}).get(m, r["step"].partition("+refine")[0])
    return r["step"] if rule == r["step"].partition("+refine")[0] else f"{r['step']} ({rule})"


def mc_table(res) -> str:
    """The per-(variant, step, mode) table of ``docs/montecarlo.md`` from ``results/montecarlo_steps.json``."""
    lines = ["| variant | step | mode | converged | 95 % Wilson | max_iter / diverged / singular / secondary_unmet "
             "| evaluations median / p90 / max | iterations median / p90 | E_prio / E_single median (p10-p90), share <= 1 "
             "| wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    nan = float("nan")
    for r in res["runs"]:
        ps = r["priority_over_single"]
        for m in ("single", "priority"):
            x = r["modes"][m]
            lo, hi = x["success_rate_wilson95"]
            c, ev, it = x["status_counts"], x["evaluations_converged"], x["iterations_converged"]
            e = ps["energy"]
            ratio = (f"{e['median']:.4f} ({e['p10']:.3f}-{e['p90']:.3f}), {100 * e['fraction_le_1']:.1f} % of {ps['n_both']}"
                     if m == "priority" and ps["n_both"] else "")
            wall = f"{r['wall_s']:.0f}" if m == "single" else ""
            other = set(c) - {"converged", "max_iter", "diverged", "singular", "secondary_unmet"}
            assert not any(c[k] for k in other), f"unexpected statuses {other} in {r['variant']} {r['step']} {m}"
            lines.append(f"| {r['variant']} | {_step_cell(r, m)} | {m} | {x['converged']}/{x['n']} ({100 * x['success_rate']:.1f} %) "
                         f"| {100 * lo:.1f}-{100 * hi:.1f} % | {c['max_iter']} / {c['diverged']} / {c['singular']} "
                         f"/ {c.get('secondary_unmet', 0)} "
                         f"| {ev.get('median', nan):.0f} / {ev.get('p90', nan):.0f} / {ev.get('max', nan):.0f} "
                         f"| {it.get('median', nan):.0f} / {it.get('p90', nan):.0f} | {ratio} | {wall} |")
    return "\n".join(lines)


def mc_vs_fixed_table(res) -> str:
    """Priority-mode energy of each rule's plan over the fixed rule's plan of the same problem
    (``priority_energy_vs_fixed`` of ``results/montecarlo_steps.json``)."""
    lines = ["| variant | step | problems both converge | E / E_fixed median (p10-p90) | share <= 1 | share <= 1.01 |",
             "|---|---|---|---|---|---|"]
    run = {(r["variant"], r["step"]): r for r in res["runs"]}
    for key, e in res["priority_energy_vs_fixed"].items():
        v, st = key.split("/")
        lines.append(f"| {v} | {_step_cell(run[(v, st)], 'priority')} | {e['n_both']} "
                     f"| {e['median']:.4f} ({e['p10']:.3f}-{e['p90']:.3f}) | {100 * e['fraction_le_1']:.1f} % "
                     f"| {100 * e['fraction_le_1_01']:.1f} % |")
    return "\n".join(lines)


def mc_paired_table(res) -> str:
    """The paired success differences rule - fixed of ``docs/montecarlo.md``."""
    lines = ["| variant | step | mode | success step - fixed | 95 % Newcombe paired | only step / only fixed converged |",
             "|---|---|---|---|---|---|"]
    run = {(r["variant"], r["step"]): r for r in res["runs"]}
    for key, p in res["paired"].items():
        v, st, m = key.split("/")
        lines.append(f"| {v} | {_step_cell(run[(v, st)], m)} | {m} | {100 * p['difference']:+.1f} pp "
                     f"| [{100 * p['low']:+.1f}, {100 * p['high']:+.1f}] pp | {p['rule_only']} / {p['fixed_only']} |")
    return "\n".join(lines)


def mc_findings(res, committed, thrust) -> str:
    """The bullets under the step-rule tables of ``docs/montecarlo.md`` (``results/montecarlo_steps.json``;
    ``committed``: the 1,000-problem study's ``docs/figures/montecarlo/summary.json``; ``thrust``:
    :func:`median_thrust` of the result parquet)."""
    vs = ("paper", "son-nomoto")
    run = {(r["variant"], r["step"]): r for r in res["runs"]}
    rate = lambda v, st, m: f"{100 * run[(v, st)]['modes'][m]['success_rate']:.1f} %"  # noqa: E731
    med = lambda v, st, m, q="median": run[(v, st)]["modes"][m]["evaluations_converged"][q]  # noqa: E731
    both = lambda v, st: f"{rate(v, st, 'single')} / {rate(v, st, 'priority')}"  # noqa: E731
    count = lambda v, st, s: run[(v, st)]["modes"]["priority"]["status_counts"].get(s, 0)  # noqa: E731
    fixed = [med(v, "fixed", m) for v in vs for m in ("single", "priority")]
    new = [run[("paper", "fixed")]["modes"][m]["converged"] for m in ("single", "priority")]
    old = [committed["modes"][m]["converged"] for m in ("single", "priority")]
    er = lambda v, st: run[(v, st)]["priority_over_single"]["energy"]  # noqa: E731
    pair = lambda st, k, fmt: " / ".join(  # noqa: E731
        format(er(v, st)[k], fmt) if k != "share" else f"{100 * er(v, st)['fraction_le_1']:{fmt}} %"
        for v in vs)
    vf = lambda v, st: res["priority_energy_vs_fixed"][f"{v}/{st}"]  # noqa: E731
    energy_steps = [st for st in ("adaptive+refine30", "auto") if all((v, st) in run for v in vs)]
    verdict = []
    for st in energy_steps:
        share = {v: er(v, st)["fraction_le_1"] for v in vs}
        parts = [f"met on `{v}`" if share[v] >= TARGET_ENERGY
                 else f"missed by {100 * (TARGET_ENERGY - share[v]):.1f} points on `{v}`" for v in ("son-nomoto", "paper")]
        verdict.append(f"{parts[0]} and {parts[1]} with `{st}`")
    excl = lambda st: all(p["low"] > 0 for k, p in res["paired"].items() if k.split("/")[1] == st)  # noqa: E731
    auto = all((v, "auto") in run for v in vs)
    rules = run[("paper", "auto")].get("rules", {}) if auto else {}
    same_single = auto and all(run[(v, "auto")]["modes"]["single"] == run[(v, "adaptive")]["modes"]["single"] for v in vs)
    out = [
        "- **The fixed rule** (variant `paper`) reproduces the committed study within",
        f"  rounding: {new[0]} / {new[1]} converged against {old[0]} / {old[1]} (`versus_committed_study` in",
        "  the result file; the committed table ran the compiled fused RK4, this one the",
        "  C++ kernel, and the fixed-gain iteration amplifies rounding on hard targets).",
        f"  On `son-nomoto` at dt = {res['config']['dt']:g} s it converges on only {both('son-nomoto', 'fixed')}.",
        f"- **The adaptive rule** converges on {both('paper', 'adaptive')} (`paper`) and {both('son-nomoto', 'adaptive')}",
        "  (`son-nomoto`) of the problems, more than the fixed rule in every",
        "  variant and mode" + (" (every paired interval above excludes zero)" if excl("adaptive") else "") + ", with medians of",
        f"  {med('paper', 'adaptive', 'single'):.0f} / {med('paper', 'adaptive', 'priority'):.0f} (`paper`) and "
        f"{med('son-nomoto', 'adaptive', 'single'):.0f} / {med('son-nomoto', 'adaptive', 'priority'):.0f} "
        "(`son-nomoto`) end-point evaluations against",
        f"  {min(fixed):.0f}-{max(fixed):.0f}. Its p90 on `paper` ({med('paper', 'adaptive', 'single', 'p90'):.0f} / "
        f"{med('paper', 'adaptive', 'priority', 'p90'):.0f}) comes from the Euclidean restart of",
        "  `docs/step_rules.md`, which rescues the problems where the column-scaled",
        "  search stalls. Its solutions move the thrust (the fixed rule keeps 300 kN),",
        "  so a thrust range (`--thrust-range`, `docs/constraints.md`) is the way to",
        "  keep it physical.",
    ]
    if auto:
        cnt = ", ".join(f"`{v}` {count(v, 'auto', 'converged')} / {count(v, 'auto', 'secondary_unmet')} / "
                        f"{count(v, 'auto', 'max_iter')}" for v in vs)
        other = [f"{k} {n} (`{v}`)" for v in vs for k, n in run[(v, "auto")]["modes"]["priority"]["status_counts"].items()
                 if k not in ("converged", "secondary_unmet", "max_iter") and n]
        vfs = lambda st, k: " / ".join(  # noqa: E731
            f"{100 * vf(v, st)[k]:.1f} %" if k.startswith("fraction") else f"{vf(v, st)[k]:.3f}" for v in vs)
        out += [
            f"- **The default, `step=\"auto\"`** (`torchplan/defaults.py`), runs the `{rules.get('priority')}` rule",
            f"  in priority mode and the `{rules.get('single')}` rule in single mode"
            + ("" if same_single else "."),
            *(["  (its single rows are the adaptive rule's)."] if same_single else []),
            "  In priority mode `converged` means both levels: the end point met and the",
            "  energy task's first-order stationarity on the solution set. Converged /",
            "  `secondary_unmet` (end point met, stationarity not) / `max_iter` of the",
            f"  1,000 priority-mode samples: {cnt}" + (f"; also {', '.join(other)}" if other else "") + ",",
            f"  with medians of {med('paper', 'auto', 'priority'):.0f} (`paper`) and "
            f"{med('son-nomoto', 'auto', 'priority'):.0f} (`son-nomoto`) end-point evaluations",
            f"  (p90 {med('paper', 'auto', 'priority', 'p90'):.0f} / {med('son-nomoto', 'auto', 'priority', 'p90'):.0f}) "
            f"against the adaptive rule's {med('paper', 'adaptive', 'priority'):.0f} / "
            f"{med('son-nomoto', 'adaptive', 'priority'):.0f} and, with 30",
            f"  refinement steps, {med('paper', 'adaptive+refine30', 'priority'):.0f} / "
            f"{med('son-nomoto', 'adaptive+refine30', 'priority'):.0f} (which converge the end point only)"
            + (";" if excl("auto") else "."),
            *(["  it converges on more problems than the fixed rule in every variant and",
               "  mode (every paired interval above excludes zero)."] if excl("auto") else []),
            "  Against the fixed rule's priority plan, on the problems where both converge,",
            f"  its rudder energy ratio has the median {vfs('auto', 'median')} and is <= 1.01 on",
            f"  {vfs('auto', 'fraction_le_1_01')} of them (adaptive: {vfs('adaptive', 'median')}, "
            f"{vfs('adaptive', 'fraction_le_1_01')}; with",
            f"  30 refinement steps: {vfs('adaptive+refine30', 'median')}, {vfs('adaptive+refine30', 'fraction_le_1_01')}).",
        ]
    out += [
        "- **Energy**: the priority plan's rudder energy relative to the single-task",
        "  plan of the same step setting, on the problems converging in both modes (`paper` / `son-nomoto`): fixed",
        f"  median {pair('fixed', 'median', '.3f')}, adaptive {pair('adaptive', 'median', '.3f')} "
        f"(<= 1 on {pair('adaptive', 'share', '.1f')}),",
        f"  adaptive with 30 refinement steps {pair('adaptive+refine30', 'median', '.3f')} "
        f"(<= 1 on {pair('adaptive+refine30', 'share', '.1f')})" + ("," if auto else ";"),
        *([f"  auto {pair('auto', 'median', '.3f')} (<= 1 on {pair('auto', 'share', '.1f')}; its single plan",
           "  is the adaptive rule's, whose median thrust is "
           + " / ".join(f"{thrust[(v, 'auto', 'single')] / 1e3:.0f}" for v in vs) + " kN against the priority",
           "  rule's " + " / ".join(f"{thrust[(v, 'auto', 'priority')] / 1e3:.0f}" for v in vs)
           + " kN and the fixed rule's " + " / ".join(f"{thrust[(v, 'fixed', 'priority')] / 1e3:.0f}" for v in vs)
           + " kN; medians over the converged plans);"] if auto else []),
        "  `montecarlo_steps_energy.png`. The target \"<= the single plan's on >= 95 %\" is",
        *[f"  {x}" + (";" if k < len(verdict) - 1 else ".") for k, x in enumerate(verdict)],
    ]
    return "\n".join(out)


def median_thrust(name=MC_NAME) -> dict:
    """(variant, step, mode) -> median thrust [N] of the converged plans (``results/<name>_results.parquet``)."""
    import pyarrow.parquet as pq

    from torchplan.studies.summary import percentile

    d = pq.read_table(os.path.join(RESULTS, name + "_results.parquet"),
                      columns=["variant", "step", "mode", "status", "thrust"]).to_pydict()
    groups = {}
    for v, st, m, s, t in zip(d["variant"], d["step"], d["mode"], d["status"], d["thrust"]):
        if s == "converged":
            groups.setdefault((v, st, m), []).append(t)
    return {k: percentile(np.array(x), 50) for k, x in groups.items()}


def doc_montecarlo_steps_table():
    print(mc_table(load_result(MC_NAME)))


def doc_montecarlo_steps_paired():
    print(mc_paired_table(load_result(MC_NAME)))


def doc_montecarlo_steps_vs_fixed():
    print(mc_vs_fixed_table(load_result(MC_NAME)))


def doc_montecarlo_steps_findings():
    with open(os.path.join(ROOT, "docs", "figures", "montecarlo", "summary.json"), encoding="utf-8") as fh:
        committed = json.load(fh)
    print(mc_findings(load_result(MC_NAME), committed, median_thrust()))



BLOCKS = {"montecarlo_steps_table": doc_montecarlo_steps_table, "montecarlo_steps_paired": doc_montecarlo_steps_paired,
          "montecarlo_steps_vs_fixed": doc_montecarlo_steps_vs_fixed,
          "montecarlo_steps_findings": doc_montecarlo_steps_findings}
