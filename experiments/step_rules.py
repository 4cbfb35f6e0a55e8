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
    the 1,000 problems with ``fixed``, ``adaptive`` and ``adaptive+refine30``, both variants,
    both modes in ONE planner batch per (variant, rule), the generated C++ kernel
    (``results/montecarlo_steps.json`` + ``montecarlo_steps_results.parquet``, figures
    ``docs/figures/montecarlo_steps_*.png``, ``docs/montecarlo.md``); adds the paired success
    difference adaptive - fixed (Newcombe) and checks that the problems are bit-identical to
    ``results/montecarlo_1000_results.parquet``.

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


def paired(runs, parts) -> dict:
    """Per (variant, mode): success adaptive - fixed on the same problems (Newcombe paired interval)."""
    status = {}
    for t in parts:
        d = t.to_pydict()
        for v, st, p, m, s in zip(d["variant"], d["step"], d["problem_id"], d["mode"], d["status"]):
            status[(v, st, m, p)] = s == "converged"
    out = {}
    for variant in dict.fromkeys(r["variant"] for r in runs):
        for mode in ("single", "priority"):
            ids = sorted(p for (v, st, m, p) in status if (v, st, m) == (variant, "fixed", mode)
                         and (variant, "adaptive", mode, p) in status)
            if not ids:
                continue
            a = np.array([status[(variant, "adaptive", mode, p)] for p in ids])
            f = np.array([status[(variant, "fixed", mode, p)] for p in ids])
            diff, lo, hi = paired_difference_interval(int((a & f).sum()), int((a & ~f).sum()), int((~a & f).sum()),
                                                      int((~a & ~f).sum()))
            out[f"{variant}/{mode}"] = dict(n=len(ids), adaptive_only=int((a & ~f).sum()), fixed_only=int((~a & f).sum()),
                                            difference=diff, low=lo, high=hi,
                                            interval="95 % Newcombe paired score (hybrid Wilson)")
    return out


def cmd_montecarlo(args):
    if args.table:
        return print(mc_table(load_result(args.name)) + "\n\n" + mc_paired_table(load_result(args.name)))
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
            _, table, wall, cpu = solve(problems, cfg)
            d = table.to_pydict()
            s = summarize(table)
            run = dict(variant=variant, step=step, wall_s=wall, cpu_s=cpu, backend=sorted(set(d["backend"])),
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
                f"{m}: {s[m]['converged']}/{s[m]['n']} ev med {s[m]['evaluations_converged'].get('median')}"
                for m in ("single", "priority")) + f" | E ratio med {run['priority_over_single']['energy']['median']}",
                flush=True)
            write_json(args.name, dict(config=config, runs=runs, paired=paired(runs, parts)))
    pq.write_table(pa.concat_tables(parts), os.path.join(RESULTS, args.name + "_results.parquet"))
    plot_montecarlo(args.name)


def mc_table(res) -> str:
    """The per-(variant, step, mode) table of ``docs/montecarlo.md`` from ``results/montecarlo_steps.json``."""
    lines = ["| variant | step | mode | converged | 95 % Wilson | max_iter / diverged / singular | evaluations median / p90 / max "
             "| iterations median / p90 | E_prio / E_single median (p10-p90), share <= 1 | wall [s] |",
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
            lines.append(f"| {r['variant']} | {r['step']} | {m} | {x['converged']}/{x['n']} ({100 * x['success_rate']:.1f} %) "
                         f"| {100 * lo:.1f}-{100 * hi:.1f} % | {c['max_iter']} / {c['diverged']} / {c['singular']} "
                         f"| {ev.get('median', nan):.0f} / {ev.get('p90', nan):.0f} / {ev.get('max', nan):.0f} "
                         f"| {it.get('median', nan):.0f} / {it.get('p90', nan):.0f} | {ratio} | {wall} |")
    return "\n".join(lines)


def mc_paired_table(res) -> str:
    """The paired success differences adaptive - fixed of ``docs/montecarlo.md``."""
    lines = ["| variant | mode | success adaptive - fixed | 95 % Newcombe paired | only adaptive / only fixed converged |",
             "|---|---|---|---|---|"]
    for key, p in res["paired"].items():
        v, m = key.split("/")
        lines.append(f"| {v} | {m} | {100 * p['difference']:+.1f} pp | [{100 * p['low']:+.1f}, {100 * p['high']:+.1f}] pp "
                     f"| {p['adaptive_only']} / {p['fixed_only']} |")
    return "\n".join(lines)


def readme_defaults(res) -> str:
    """README's sentence on the default step rule: success of both rules on variant ``paper``."""
    cell = {(r["variant"], r["step"], m): r["modes"][m]["success_rate"] for r in res["runs"] for m in ("single", "priority")}

    def a(m, s):
        return f"{100 * cell[('paper', s, m)]:.1f} %"

    return (f"({a('single', 'adaptive')} vs {a('single', 'fixed')} single and {a('priority', 'adaptive')} vs "
            f"{a('priority', 'fixed')} priority on variant `paper`, `experiments/results/montecarlo_steps.json`; "
            f"[docs/montecarlo.md](docs/montecarlo.md))")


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


def doc_readme_step_defaults():
    print(readme_defaults(load_result(MC_NAME)))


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
    p = sub.add_parser("montecarlo", help="the 1,000 problems, fixed / adaptive / adaptive+refine30 (montecarlo_steps.json)")
    common(p, 1000, MC_NAME)
    p.add_argument("--steps", nargs="+", default=["fixed", "adaptive", "adaptive+refine30"],
                   help="step rules; 'adaptive+refineN': the adaptive rule with N manifold refinement steps")
    p.add_argument("--plot-only", action="store_true", help="redraw the figures from the result files and exit")
    args = ap.parse_args(argv)
    if args.doc:
        print(", ".join(fill_docs("step_rules", globals())))
        return
    if args.cmd is None:
        ap.error("a subcommand (compare, tune, montecarlo) or --doc")
    dict(compare=cmd_compare, tune=cmd_tune, montecarlo=cmd_montecarlo)[args.cmd](args)


if __name__ == "__main__":
    main()
