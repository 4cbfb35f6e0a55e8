"""Step-rule studies: the paper's fixed gain against the adaptive (restricted-step Gauss-Newton) rule.

Problems: ``torchplan.studies.sampling.SamplerConfig()`` defaults, seed 2026, ids ``0 .. n-1`` (the
first ``n`` problems of the 1,000-problem study of ``docs/montecarlo.md``); the paper's gains
(priority ``(0.08, 0.04)``, single ``(0.08, 0)``), ``max_iter`` 500, tol 1e-6 m, RK4 step ``--dt``
(default 5 s, coarser than the paper's 2 s so that the studies fit a shared CPU), one thread.
Three studies, one subcommand each:

``compare``
    both variants x both rules x both modes on 200 problems, the first version of the adaptive
    rule (``results/step_rules.json``, figure ``docs/figures/step_rules.png``,
    ``docs/step_rules.md``, section "Study").  Per (variant, step, mode): success with a 95 %
    Wilson interval, evaluations and iterations (median, p90) of the converged problems, and
    the energy ratio priority / single on the problems converging in both modes.
``tune``
    variants of the adaptive rule on the same problems (``results/adaptive_tuning.json``, one
    entry per ``--label``; ``results/adaptive_diagnosis.json`` with ``--diagnose``).  A variant
    is a set of ``--set NAME=VALUE`` overrides: fields of :class:`torchplan.planner.AdaptiveStep`
    (``kappa_primary``, ``fallback_evals``, ...; they build ``AdaptiveStep(**...)``) or of
    :class:`torchplan.planner.PlannerSettings` (``column_scaling``, ``refine``; applied with
    ``dataclasses.replace``), passed to ``solve_batch(..., settings=...)``.
``montecarlo``
    the 1,000 problems with ``fixed``, ``adaptive``, ``adaptive+refine30`` and ``auto`` (the
    default: the priority rule in priority mode, the adaptive rule in single mode), both variants,
    both modes in ONE planner batch per (variant, rule) (``auto``: one per mode, see
    :func:`solve_modes`), the generated C++ kernel (``results/montecarlo_steps.json`` +
    ``montecarlo_steps_results.parquet``, figures ``docs/figures/montecarlo_steps_*.png``,
    ``docs/montecarlo.md``); adds the paired success differences adaptive - fixed and auto - fixed
    (Newcombe), the priority-mode energy of each rule's plan over the fixed rule's, and checks that
    the problems are bit-identical to ``results/montecarlo_1000_results.parquet``.

Each subcommand takes ``--table`` (print its markdown from the committed result file) and
``--plot-only`` where it draws a figure; ``--doc`` rewrites the generated blocks of
``docs/step_rules.md`` and ``docs/montecarlo.md`` from the committed results (no solving)::

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/step_rules.py compare --n 200 --chunk 200 --compile
    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/step_rules.py tune --label final
    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/step_rules.py tune --label kappa03 --set kappa_primary=0.3
    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/step_rules.py montecarlo
    PYTHONPATH=$PWD python experiments/step_rules.py --doc
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from _common import RESULTS, fill_docs, load_result, pyplot, save_figure, setup, write_json
from torchplan.studies.summary import paired_difference_interval, paired_ratio, percentile, ratio_summary, wilson_interval

#: the studies measure the discrete problem (made before the planner's half-step check of the
#: continuous end point, torchplan/planner/check.py): the check is off
DISCRETE = float("inf")
SEED = 2026
GAINS = "paper (0.08, 0.04); single (0.08, 0)"
MC_NAME = "montecarlo_steps"
MC_KEEP = ("problem_id", "mode", "target", "status", "iterations", "evaluations", "error_norm", "energy",
           "max_abs_rudder", "thrust", "backend")
ROW_COLUMNS = ("problem_id", "mode", "status", "iterations", "evaluations", "energy", "error_norm")


# ----------------------------------------------------------------------------- shared
def problems_of(ids):
    from torchplan.studies.sampling import SamplerConfig, sample_problems

    return sample_problems(SamplerConfig(), SEED, np.asarray(ids))


def solve(problems, config, *, settings=None, chunk=None):
    """``(BatchSolution of the last chunk, pyarrow table of all rows, wall s, cpu s)``."""
    import pyarrow as pa

    from torchplan.ship.batch import solve_batch

    n = len(problems.problem_id)
    chunk = chunk or n
    t0, c0 = time.perf_counter(), time.process_time()
    sols = [solve_batch(problems.subset(np.arange(lo, min(lo + chunk, n))), config, seed=SEED,
                        **({} if settings is None else {"settings": settings})) for lo in range(0, n, chunk)]
    table = pa.concat_tables([s.table for s in sols])
    return sols, table, time.perf_counter() - t0, time.process_time() - c0


def short_summary(d) -> dict:
    """The per-mode summary of ``step_rules.json`` / ``adaptive_tuning.json`` from the columns ``d``."""
    mode, status = np.array(d["mode"]), np.array(d["status"])
    conv = status == "converged"
    out = {}
    for m in ("single", "priority"):
        sel = mode == m
        n, k = int(sel.sum()), int((sel & conv).sum())
        it, ev = np.array(d["iterations"])[sel & conv], np.array(d["evaluations"])[sel & conv]
        out[m] = dict(n=n, converged=k, success_rate=k / n, wilson95=list(wilson_interval(k, n)),
                      statuses={s: int(((status == s) & sel).sum()) for s in set(d["status"])},
                      iterations_median=percentile(it, 50), iterations_p90=percentile(it, 90),
                      evaluations_median=percentile(ev, 50), evaluations_p90=percentile(ev, 90))
    ids, ratio = paired_ratio(d["problem_id"], mode, d["energy"], conv)
    r = ratio_summary(ratio)
    out["energy_ratio_priority_single"] = dict(n_both=int(ids.size), median=r["median"], p10=r["p10"], p90=r["p90"],
                                               fraction_le_1=r["fraction_le_1"])
    return out


def rows_of(d, extra=()):
    return {c: d[c] for c in ROW_COLUMNS + tuple(extra)}


def progress_line(variant, label, wall, s):
    er = s["energy_ratio_priority_single"]
    return (f"{variant:10s} {label:12s} {wall:7.1f} s | "
            + " | ".join(f"{m}: {s[m]['converged']}/{s[m]['n']} ev med {s[m]['evaluations_median']} "
                         f"p90 {s[m]['evaluations_p90']}" for m in ("single", "priority"))
            + f" | E ratio med {er['median']} <=1: {er['fraction_le_1']}")


# ----------------------------------------------------------------------------- compare
def cmd_compare(args):
    from torchplan.ship.batch import SolveConfig

    if args.plot_only:
        return plot_compare(load_result(args.name)["runs"])
    if args.table:
        return print(compare_table(load_result(args.name)))
    setup(1)
    problems = problems_of(np.arange(args.n))
    runs = []
    for variant in args.variants:
        for step in args.steps:
            cfg = SolveConfig(variant=variant, step=step, dt=args.dt, discretisation_tol=DISCRETE, max_iter=args.max_iter, compile=args.compile,
                              backend="auto" if args.compile else args.backend)
            _, table, wall, cpu = solve(problems, cfg, chunk=args.chunk)
            d = table.to_pydict()
            s = short_summary(d)
            runs.append(dict(variant=variant, step=step, wall_s=wall, cpu_s=cpu, backend=sorted(set(d["backend"])),
                             summary=s, rows=rows_of(d)))
            print(progress_line(variant, step, wall, s), flush=True)
            write_json(args.name, dict(config=dict(n=args.n, seed=SEED, sampler="SamplerConfig() defaults", dt=args.dt,
                                                   max_iter=args.max_iter, compile=args.compile, backend=args.backend,
                                                   gains=GAINS, threads=1), runs=runs))
    plot_compare(runs)


def plot_compare(runs):
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, mode in zip(axes, ("single", "priority")):
        for r in runs:
            ev = [e for e, m, s in zip(r["rows"]["evaluations"], r["rows"]["mode"], r["rows"]["status"])
                  if m == mode and s == "converged"]
            if ev:
                xs = np.sort(ev)
                ax.step(xs, np.arange(1, len(xs) + 1) / len(r["rows"]["mode"]) * 2, where="post",
                        label=f"{r['variant']}, {r['step']}")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(plt.NullFormatter())
        ax.set_xlabel("end-point evaluations"), ax.set_ylabel("fraction converged")
        ax.set_title(mode), ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    save_figure(fig, "step_rules")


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


# ----------------------------------------------------------------------------- tune
def parse_value(v: str):
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(v.lower(), v)


def tuned_settings(base, overrides: dict):
    """``base`` (PlannerSettings) with the adaptive rule's fields of ``overrides`` in
    ``step=AdaptiveStep(**...)`` and the other PlannerSettings fields replaced."""
    from torchplan.planner import AdaptiveStep, PlannerSettings

    rule_fields = {f.name for f in dataclasses.fields(AdaptiveStep)}
    settings_fields = {f.name for f in dataclasses.fields(PlannerSettings)} - {"step"}
    unknown = sorted(set(overrides) - rule_fields - settings_fields)
    if unknown:
        raise SystemExit(f"--set {', '.join(unknown)}: neither an AdaptiveStep nor a PlannerSettings field "
                         f"(AdaptiveStep: {', '.join(sorted(rule_fields))})")
    rule = AdaptiveStep(**{k: v for k, v in overrides.items() if k in rule_fields})
    return dataclasses.replace(base, step=rule, **{k: v for k, v in overrides.items() if k in settings_fields})


def diagnose(sol) -> list:
    """Per unconverged sample: where its iteration stopped (see ``--diagnose``)."""
    import torch

    from torchplan.jacobian import endpoint_jacobian

    out = []
    for g in sol.groups:
        res, pr = g.result, g.problem
        bad = torch.nonzero(res.status != 0).flatten()
        if not bad.numel():
            continue
        ep = endpoint_jacobian(pr.system, pr.basis, pr.x0[bad], res.lam[bad], pr.T, integrator=pr.settings.integrator)
        e = ep.y - pr.target[bad]
        Js = ep.J / ep.J.norm(dim=1, keepdim=True)
        sv = torch.linalg.svdvals(Js)
        grad = (Js.transpose(1, 2) @ e.unsqueeze(-1)).squeeze(-1).norm(dim=1) / (sv[:, 0] * e.norm(dim=1))
        n = len(g.problem_ids)
        for j, b in enumerate(bad.tolist()):
            out.append(dict(problem_id=int(g.problem_ids[b % n]), mode=g.modes[b // n], status=res.status_labels()[b],
                            error_norm=float(e[j].norm()), singular_values=sv[j].tolist(),
                            relative_gradient=float(grad[j]), thrust=float(res.lam[b, 0])))
    return out


def cmd_tune(args):
    from torchplan.ship.batch import SolveConfig

    if args.table:
        return print(tune_table(load_result(args.name)))
    if not args.label:
        raise SystemExit("tune: --label is required to run")
    setup(1)
    overrides = {k: parse_value(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    ids = np.array(args.ids) if args.ids else np.arange(args.n)
    problems = problems_of(ids)
    runs = (load_result(args.name) or {}).get("runs", [])
    for variant in args.variants:
        cfg = SolveConfig(variant=variant, step="adaptive", dt=args.dt, discretisation_tol=DISCRETE, max_iter=args.max_iter, compile=True,
                          backend="auto", modes=tuple(args.modes))
        sols, table, wall, cpu = solve(problems, cfg, settings=tuned_settings(cfg.settings(), overrides))
        d = table.to_pydict()
        s = short_summary(d) if len(args.modes) == 2 else None
        runs.append(dict(variant=variant, label=args.label, overrides=overrides, wall_s=wall, cpu_s=cpu,
                         ids=ids.tolist(), summary=s, diagnosis=diagnose(sols[0]) if args.diagnose else None,
                         rows=rows_of(d, ("thrust",))))
        write_json(args.name, dict(config=dict(seed=SEED, sampler="SamplerConfig() defaults", dt=args.dt,
                                               max_iter=args.max_iter, compile=True, threads=1, gains=GAINS), runs=runs))
        if s:
            print(progress_line(variant, args.label, wall, s), flush=True)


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


# ----------------------------------------------------------------------------- montecarlo
def same_problems(problems) -> dict:
    """Compare ``problems`` with the committed 1,000-problem study table (where present)."""
    import pyarrow.parquet as pq

    path = os.path.join(RESULTS, "montecarlo_1000_results.parquet")
    if not os.path.exists(path):
        return dict(checked=False)
    d = pq.read_table(path, columns=["problem_id", "mode", "target", "T", "lam0"]).to_pydict()
    rows = {p: i for i, (p, m) in enumerate(zip(d["problem_id"], d["mode"])) if m == "single"}
    ids = [int(p) for p in problems.problem_id if int(p) in rows]
    idx = [rows[p] for p in ids]
    k = np.searchsorted(problems.problem_id, ids)
    equal = (np.array_equal(np.array([d["target"][i] for i in idx]), problems.target[k])
             and np.array_equal(np.array([d["T"][i] for i in idx]), problems.T[k])
             and np.array_equal(np.array([d["lam0"][i] for i in idx]), problems.lam0[k]))
    return dict(checked=True, problems_compared=len(ids), bit_identical=bool(equal),
                table="experiments/results/montecarlo_1000_results.parquet")


def mc_ratios(d) -> dict:
    """priority / single ratios of energy and max |delta| on the problems converging in both modes."""
    conv = np.array(d["status"]) == "converged"
    out = {}
    for key in ("energy", "max_abs_rudder"):
        ids, ratio = paired_ratio(d["problem_id"], d["mode"], d[key], conv)
        out["n_both"] = int(ids.size)
        out[key] = ratio_summary(ratio)
    return out


def versus_committed(d) -> dict | None:
    """Statuses of this run against the committed study (variant paper, fixed step, compiled fused RK4)."""
    import pyarrow.parquet as pq

    path = os.path.join(RESULTS, "montecarlo_1000_results.parquet")
    if not os.path.exists(path):
        return None
    c = pq.read_table(path, columns=["problem_id", "mode", "status", "iterations"]).to_pydict()
    old = {(p, m): (s, it) for p, m, s, it in zip(c["problem_id"], c["mode"], c["status"], c["iterations"])}
    out = {}
    for mode in ("single", "priority"):
        keys = [(p, m, s, it) for p, m, s, it in zip(d["problem_id"], d["mode"], d["status"], d["iterations"])
                if m == mode and (p, m) in old]
        out[mode] = dict(compared=len(keys), same_status=sum(old[(p, m)][0] == s for p, m, s, _ in keys),
                         same_status_and_iterations=sum(old[(p, m)] == (s, it) for p, m, s, it in keys))
    return out


#: the rules whose success the paired table compares with the fixed rule's (``adaptive+refine30`` converges where ``adaptive`` does)
PAIRED_STEPS = ("adaptive", "auto")


def paired(runs, parts) -> dict:
    """Per (variant, rule of :data:`PAIRED_STEPS`, mode): success rule - fixed on the same problems
    (Newcombe paired interval); keys ``variant/rule/mode``."""
    status = {}
    for t in parts:
        d = t.to_pydict()
        for v, st, p, m, s in zip(d["variant"], d["step"], d["problem_id"], d["mode"], d["status"]):
            status[(v, st, m, p)] = s == "converged"
    out = {}
    for variant in dict.fromkeys(r["variant"] for r in runs):
        for step in PAIRED_STEPS:
            for mode in ("single", "priority"):
                ids = sorted(p for (v, st, m, p) in status if (v, st, m) == (variant, "fixed", mode)
                             and (variant, step, mode, p) in status)
                if not ids:
                    continue
                a = np.array([status[(variant, step, mode, p)] for p in ids])
                f = np.array([status[(variant, "fixed", mode, p)] for p in ids])
                diff, lo, hi = paired_difference_interval(int((a & f).sum()), int((a & ~f).sum()), int((~a & f).sum()),
                                                          int((~a & ~f).sum()))
                out[f"{variant}/{step}/{mode}"] = dict(n=len(ids), rule_only=int((a & ~f).sum()), fixed_only=int((~a & f).sum()),
                                                       difference=diff, low=lo, high=hi,
                                                       interval="95 % Newcombe paired score (hybrid Wilson)")
    return out


def solve_modes(problems, cfg):
    """``(table, wall s, cpu s, {mode: rule})``: both modes of ``cfg`` in ONE planner batch, except for
    ``step="auto"``, whose rule depends on the batch's second gain (``resolve_step``: the priority rule
    when some sample has a positive one): one batch per mode there, so that the single mode runs the
    adaptive rule and the priority mode the priority rule, as ``auto`` means per mode."""
    import pyarrow as pa

    from torchplan.planner.rules import resolve_step

    rules = {m: resolve_step(cfg.step, tasks=2, secondary=cfg.mode_gains(m)[1] > 0, refine=cfg.refine)
             for m in cfg.modes}
    if cfg.step != "auto":
        _, table, wall, cpu = solve(problems, cfg)
        return table, wall, cpu, rules
    tables, wall, cpu = [], 0.0, 0.0
    for m in cfg.modes:
        _, t, w, c = solve(problems, dataclasses.replace(cfg, modes=(m,)))
        tables.append(t)
        wall, cpu = wall + w, cpu + c
    table = pa.concat_tables(tables)
    d = table.to_pydict()
    order = sorted(range(table.num_rows), key=lambda i: (d["problem_id"][i], cfg.modes.index(d["mode"][i])))
    return table.take(order), wall, cpu, rules


def energy_vs_fixed(table) -> dict:
    """Per variant and rule: the priority-mode rudder energy of the rule's plan over the fixed rule's plan of
    the same problem, on the problems where both converge (``table``: the rows of the result parquet)."""
    from torchplan.studies.summary import share_at_most

    d = table.to_pydict()
    out = {}
    for variant in dict.fromkeys(d["variant"]):
        sel = [i for i, (v, m) in enumerate(zip(d["variant"], d["mode"])) if v == variant and m == "priority"]
        if "fixed" not in {d["step"][i] for i in sel}:
            continue
        for step in dict.fromkeys(d["step"][i] for i in sel):
            if step == "fixed":
                continue
            rows = [i for i in sel if d["step"][i] in (step, "fixed")]
            ids, ratio = paired_ratio([d["problem_id"][i] for i in rows], [d["step"][i] for i in rows],
                                      [d["energy"][i] for i in rows], [d["status"][i] == "converged" for i in rows],
                                      numerator=step, denominator="fixed")
            out[f"{variant}/{step}"] = dict(n_both=int(ids.size), **ratio_summary(ratio),
                                            fraction_le_1_01=share_at_most(ratio, 1.01))
    return out


def cmd_montecarlo(args):
    if args.table:
        res = load_result(args.name)
        return print("\n\n".join((mc_table(res), mc_vs_fixed_table(res), mc_paired_table(res))))
    if args.plot_only:
        return plot_montecarlo(args.name)
    import pyarrow as pa
    import pyarrow.parquet as pq

    from torchplan.ship.batch import SolveConfig
    from torchplan.studies.montecarlo import summarize

    setup(1)
    problems = problems_of(np.arange(args.n))
    config = dict(n=args.n, seed=SEED, sampler="SamplerConfig() defaults", dt=args.dt, max_iter=args.max_iter,
                  tol=1e-6, gains=GAINS, compile=True, backend="auto", threads=1,
                  batch="all problems, both modes, one planner batch per (variant, step)",
                  same_problems=same_problems(problems))
    runs, parts = [], []
    for variant in args.variants:
        for step in args.steps:
            rule, _, refine = step.partition("+refine")  # "adaptive+refine30": the adaptive rule, 30 refinement steps
            cfg = SolveConfig(variant=variant, modes=("single", "priority"), step=rule, dt=args.dt, discretisation_tol=DISCRETE,
                              max_iter=args.max_iter, compile=True, refine=int(refine or 0))
            table, wall, cpu, rules = solve_modes(problems, cfg)
            d = table.to_pydict()
            s = summarize(table)
            run = dict(variant=variant, step=step, rules=rules, wall_s=wall, cpu_s=cpu, backend=sorted(set(d["backend"])),
                       sample_evaluations=int(sum(d["evaluations"])),
                       modes={m: {k: s[m][k] for k in ("n", "converged", "success_rate", "success_rate_wilson95",
                                                      "status_counts", "evaluations_converged", "iterations_converged",
                                                      "fraction_error_below", "max_abs_rudder_converged",
                                                      "energy_converged")} for m in ("single", "priority")},
                       priority_over_single=mc_ratios(d))
            if variant == "paper" and step == "fixed" and args.n <= 1000:
                run["versus_committed_study"] = versus_committed(d)
            runs.append(run)
            parts.append(pa.table({"variant": [variant] * table.num_rows, "step": [step] * table.num_rows,
                                   **{c: table[c] for c in MC_KEEP}}))
            print(f"{variant:10s} {step:8s} {wall:6.1f} s | " + " | ".join(
                f"{m}: {s[m]['converged']}/{s[m]['n']} ev med {s[m]['evaluations_converged'].get('median')} {s[m]['status_counts']}"
                for m in ("single", "priority")) + f" | E ratio med {run['priority_over_single']['energy']['median']}",
                flush=True)
            write_json(args.name, dict(config=config, runs=runs, paired=paired(runs, parts),
                                       priority_energy_vs_fixed=energy_vs_fixed(pa.concat_tables(parts))))
    pq.write_table(pa.concat_tables(parts), os.path.join(RESULTS, args.name + "_results.parquet"))
    plot_montecarlo(args.name)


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


def readme_defaults(res) -> str:
    """README's sentence on the default step rule (``auto``): success of it, the adaptive and the fixed rule
    on both variants."""
    run = {(r["variant"], r["step"]): r for r in res["runs"]}
    variants = list(dict.fromkeys(r["variant"] for r in res["runs"]))

    def a(v, st, m):
        return f"{100 * run[(v, st)]['modes'][m]['success_rate']:.1f} %"

    def more(st):
        return all(run[(v, st)]["modes"][m]["converged"] > run[(v, "fixed")]["modes"][m]["converged"]
                   for v in variants for m in ("single", "priority"))

    cells = "; ".join(f"`{v}` {a(v, 'auto', 'single')} / {a(v, 'auto', 'priority')} against "
                      f"{a(v, 'adaptive', 'single')} / {a(v, 'adaptive', 'priority')} with the adaptive rule and "
                      f"{a(v, 'fixed', 'single')} / {a(v, 'fixed', 'priority')} with the fixed rule" for v in variants)
    head = ("on the 1,000-problem study `auto` converges on more problems than the fixed rule in both variants "
            "and both modes" if more("auto") else "on the 1,000-problem study")
    return (f"{head} (single / priority, a priority-mode sample counting only where both levels converged: "
            f"{cells}; `experiments/results/montecarlo_steps.json`, [docs/montecarlo.md](docs/montecarlo.md))")


def plot_montecarlo(name=MC_NAME):
    import pyarrow.parquet as pq

    plt = pyplot()
    d = pq.read_table(os.path.join(RESULTS, name + "_results.parquet")).to_pydict()
    v, st, m, s = (np.array(d[k]) for k in ("variant", "step", "mode", "status"))
    ev, energy, pid, tgt = np.array(d["evaluations"]), np.array(d["energy"]), np.array(d["problem_id"]), np.array(d["target"])
    variants, steps = list(dict.fromkeys(v)), list(dict.fromkeys(st))
    conv = s == "converged"

    fig, axes = plt.subplots(len(variants), 2, figsize=(10, 3.4 * len(variants)), squeeze=False)
    for row, variant in zip(axes, variants):
        for ax, mode in zip(row, ("single", "priority")):
            for step in steps:
                sel = (v == variant) & (st == step) & (m == mode)
                xs = np.sort(ev[sel & conv])
                if xs.size:
                    ax.step(xs, np.arange(1, xs.size + 1) / sel.sum(), where="post", label=f"{step}")
            ax.set_xscale("log"), ax.set_ylim(0, 1.02), ax.grid(alpha=0.3)
            ax.xaxis.set_minor_formatter(plt.NullFormatter())
            ax.set_xlabel("end-point evaluations [-]"), ax.set_ylabel("fraction converged [-]")
            ax.set_title(f"{variant}, {mode}")
            ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    save_figure(fig, name + "_evaluations")

    fig, axes = plt.subplots(1, len(variants), figsize=(5.5 * len(variants), 3.6), squeeze=False)
    edges = np.linspace(-np.pi, np.pi, 13)
    centres = 0.5 * (edges[1:] + edges[:-1])
    for ax, variant in zip(axes[0], variants):
        for step in steps:
            for mode, ls in (("single", "-"), ("priority", "--")):
                sel = (v == variant) & (st == step) & (m == mode)
                h = tgt[:, 2]
                rate = [conv[sel & (h >= a) & (h < b)].mean() if (sel & (h >= a) & (h < b)).any() else np.nan
                        for a, b in zip(edges[:-1], edges[1:])]
                ax.plot(centres, rate, "o" + ls, ms=3, label=f"{step}, {mode}")
        ax.set_xlabel("target heading [rad]"), ax.set_ylabel("success rate [-]"), ax.set_ylim(-0.02, 1.02)
        ax.set_title(variant), ax.grid(alpha=0.3), ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, name + "_heading")

    fig, axes = plt.subplots(1, len(variants), figsize=(5.5 * len(variants), 3.4), squeeze=False)
    for ax, variant in zip(axes[0], variants):
        for step in steps:
            sel = (v == variant) & (st == step)
            _, r = paired_ratio(pid[sel], m[sel], energy[sel], conv[sel])
            if r.size:
                ax.hist(np.clip(r, 0.5, 1.5), bins=np.linspace(0.5, 1.5, 41), alpha=0.6, label=f"{step} ({r.size})")
        ax.axvline(1.0, color="k", lw=0.8)
        ax.set_xlabel("rudder energy priority / single [-] (clipped to [0.5, 1.5])"), ax.set_ylabel("problems [-]")
        ax.set_title(f"{variant}: converged in both modes"), ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, name + "_energy")


# ----------------------------------------------------------------------------- docs
def doc_step_rules_table():
    print(compare_table(load_result("step_rules")))


def doc_adaptive_tuning_table():
    print(tune_table(load_result("adaptive_tuning")))


def doc_montecarlo_steps_table():
    print(mc_table(load_result(MC_NAME)))


def doc_montecarlo_steps_paired():
    print(mc_paired_table(load_result(MC_NAME)))


def doc_montecarlo_steps_vs_fixed():
    print(mc_vs_fixed_table(load_result(MC_NAME)))


def doc_readme_step_defaults():
    print(readme_defaults(load_result(MC_NAME)))


# ----------------------------------------------------------------------------- the targets of docs/step_rules.md
TARGET_SINGLE, TARGET_PRIORITY, TARGET_EVALS_SINGLE, TARGET_EVALS_PRIORITY, TARGET_ENERGY = 0.995, 0.99, 15, 40, 0.95


def _runs(d, step="adaptive") -> dict:
    """variant -> run of ``results/step_rules.json`` with the given step rule."""
    return {r["variant"]: r for r in d["runs"] if r["step"] == step}


def _tuned(d, label) -> dict:
    """variant -> run of ``results/adaptive_tuning.json`` with the given label."""
    return {r["variant"]: r for r in d["runs"] if r["label"] == label}


def _num(v) -> str:
    return f"{v:.0f}" if float(v).is_integer() else f"{v:g}"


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


def doc_step_rules_ipopt_gap():
    print(planner_gaps(load_result("optimality_gap_planners")))


def _fmt_e(v: float) -> str:
    m, e = f"{v:.1e}".split("e")
    return f"{m}e{int(e)}"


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


def doc_step_rules_diagnosis():
    print(diagnosis(load_result("adaptive_diagnosis"), load_result("step_rules")))


def doc_step_rules_first_rerun():
    print(first_version_rerun(load_result("adaptive_diagnosis"), load_result("step_rules")))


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


def doc_step_rules_tuning_findings():
    print(tuning_findings(load_result("adaptive_tuning"), load_result("step_rules")))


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


def doc_step_rules_fixed_paper_case():
    print(fixed_rule_paper_case())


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


def doc_step_rules_refine_convergence():
    print(refine_convergence(load_result("optimality_gap_planners")))


def doc_step_rules_adaptive_paper_case():
    print(adaptive_paper_case(None))


def doc_step_rules_targets():
    print(targets_first(load_result("step_rules")))


def doc_step_rules_observations():
    print(observations_first(load_result("step_rules"), load_result("step_rules_kappa025")))


def doc_step_rules_targets_second():
    print(targets_second(load_result("adaptive_tuning"), load_result("step_rules"), load_result("optimality_gap_planners")))


def doc_step_rules_refine_thrust():
    print(refine_thrust_prose(load_result("adaptive_tuning"), load_result("step_rules")))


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


def doc_montecarlo_steps_findings():
    import json

    with open(os.path.join(os.path.dirname(RESULTS), "..", "docs", "figures", "montecarlo", "summary.json"),
              encoding="utf-8") as fh:
        committed = json.load(fh)
    print(mc_findings(load_result(MC_NAME), committed, median_thrust()))


def median_thrust(name=MC_NAME) -> dict:
    """(variant, step, mode) -> median thrust [N] of the converged plans (``results/<name>_results.parquet``)."""
    import pyarrow.parquet as pq

    d = pq.read_table(os.path.join(RESULTS, name + "_results.parquet"),
                      columns=["variant", "step", "mode", "status", "thrust"]).to_pydict()
    groups = {}
    for v, st, m, s, t in zip(d["variant"], d["step"], d["mode"], d["status"], d["thrust"]):
        if s == "converged":
            groups.setdefault((v, st, m), []).append(t)
    return {k: percentile(np.array(x), 50) for k, x in groups.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--doc", action="store_true", help="rewrite the generated blocks of the docs from the results and exit")
    sub = ap.add_subparsers(dest="cmd")

    def common(p, n, name):
        p.add_argument("--n", type=int, default=n, help="problems per variant (ids 0 .. n-1)")
        p.add_argument("--dt", type=float, default=5.0)
        p.add_argument("--max-iter", type=int, default=500)
        p.add_argument("--variants", nargs="+", default=["paper", "son-nomoto"])
        p.add_argument("--name", default=name, help="result file results/<name>.json")
        p.add_argument("--table", action="store_true", help="print the markdown table(s) of the result file and exit")

    p = sub.add_parser("compare", help="fixed vs the first adaptive rule, 200 problems (step_rules.json)")
    common(p, 200, "step_rules")
    p.add_argument("--compile", action="store_true")
    p.add_argument("--backend", default="fused")
    p.add_argument("--steps", nargs="+", default=["adaptive", "fixed"])
    p.add_argument("--chunk", type=int, default=100, help="problems per planner batch")
    p.add_argument("--plot-only", action="store_true", help="redraw the figure from the results file and exit")
    p = sub.add_parser("tune", help="variants of the adaptive rule (adaptive_tuning.json)")
    common(p, 200, "adaptive_tuning")
    p.add_argument("--ids", type=int, nargs="*", help="problem ids instead of 0 .. n-1")
    p.add_argument("--modes", nargs="+", default=["single", "priority"])
    p.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE",
                   help="AdaptiveStep fields (kappa_primary=0.3, fallback_evals=0, ...) or PlannerSettings fields "
                        "(column_scaling=false, refine=30)")
    p.add_argument("--label", help="name of this variant in the result file (required to run)")
    p.add_argument("--diagnose", action="store_true",
                   help="also record, for every unconverged sample, the column-scaled Jacobian's singular values, "
                        "the relative merit gradient ||Jt^T e1|| / (sigma_max ||e1||), thrust and error at its last lam")
    p = sub.add_parser("montecarlo", help="the 1,000 problems, fixed / adaptive / adaptive+refine30 / auto (montecarlo_steps.json)")
    common(p, 1000, MC_NAME)
    p.add_argument("--steps", nargs="+", default=["fixed", "adaptive", "adaptive+refine30", "auto"],
                   help="step rules; 'adaptive+refineN': the adaptive rule with N manifold refinement steps; 'auto' "
                        "(the default rule): the priority rule in priority mode, the adaptive rule in single mode")
    p.add_argument("--plot-only", action="store_true", help="redraw the figures from the result files and exit")
    args = ap.parse_args(argv)
    if args.doc:
        print(", ".join(fill_docs("step_rules", globals())))
        return
    if args.cmd is None:
        ap.error("a subcommand (compare, tune, montecarlo) or --doc")
    dict(compare=cmd_compare, tune=cmd_tune, montecarlo=cmd_montecarlo)[args.cmd](args)


def doc_step_rules_refine_convergence_paragraph():
    """``doc_step_rules_refine_convergence`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    doc_step_rules_refine_convergence()
    print("A BFGS update of the reduced Hessian from the change of the Lagrangian's\nreduced gradient along each accepted tangent step was tried: on 20 `son-nomoto` problems it\nbrought the measure further down on most of them, but on a unicycle test problem (three tangent\ndirections) one sample stopped at a large KKT residual, so it was not kept (not a committed\nresult; its figures are not quoted here).")


if __name__ == "__main__":
    main()
