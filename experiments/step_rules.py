"""Step-rule studies: the paper's fixed gain against the adaptive rule and the default (``auto``).

The study logic is :mod:`torchplan.studies.step_rules` and :mod:`torchplan.studies.step_rules_mc`; this script
runs it, writes the result files and draws the figures.  Problems: ``SamplerConfig()`` defaults, seed 2026, ids
``0 .. n-1`` (the first ``n`` problems of the 1,000-problem study of ``docs/montecarlo.md``); the paper's gains,
``max_iter`` 500, tol 1e-6 m, RK4 step ``--dt`` (default 5 s), one thread.  One subcommand per study:

``compare``
    both variants x both rules x both modes on 200 problems, the first version of the adaptive rule:
    ``experiments/results/step_rules.json``, figure ``docs/figures/step_rules.png``; ``docs/step_rules.md``,
    "Study (first version of the adaptive rule)" and "Against the targets".
``tune``
    variants of the adaptive rule on the same problems, one entry per ``--label`` (``--set NAME=VALUE``:
    fields of ``AdaptiveStep`` or ``PlannerSettings``): ``experiments/results/adaptive_tuning.json`` (with
    ``--diagnose`` and ``--name adaptive_diagnosis``: ``adaptive_diagnosis.json``); ``docs/step_rules.md``,
    "Second version of the adaptive rule" (the tuning table, "Diagnosis", the second targets table).
``montecarlo``
    the 1,000 problems with ``fixed``, ``adaptive``, ``adaptive+refine30`` and ``auto``, both variants, both
    modes: ``experiments/results/montecarlo_steps.json`` and ``montecarlo_steps_results.parquet``, figures
    ``docs/figures/montecarlo_steps_{evaluations,heading,energy}.png``; ``docs/montecarlo.md``, "The same 1,000
    problems with each step rule", and the step-rule line of ``README.md``.

Each subcommand takes ``--plot-only`` (redraw the figures from the committed results).  The generated blocks of
the pages are rewritten from the result files by ``python experiments/render_docs.py docs/step_rules.md
docs/montecarlo.md README.md`` (``docs/docblocks/step_rules*.py``, ``montecarlo_steps.py``, ``readme_steps.py``)::

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/step_rules.py compare --n 200 --chunk 200 --compile
    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/step_rules.py tune --label final
    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/step_rules.py tune --label kappa03 --set kappa_primary=0.3
    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/step_rules.py montecarlo

Also rendered on ``docs/step_rules.md`` and made elsewhere: the paper-case logs (``step_rules_paper_case.log``,
``adaptive_paper_case.log``: their commands are in their headers), ``step_rules_kappa025.json`` and
``adaptive_diagnosis.json`` (made when the adaptive rule's tuning was module constants; today ``tune --set ...``),
and the priority rule's files (``priority_rule_proto*.json``, ``priority_rule_1000*.json``: its prototype study
``experiments/priority_rule_proto.py``, removed; in the git history up to commit af1247f).
"""
from __future__ import annotations

import argparse
import os

import numpy as np

from _common import RESULTS, load_result, pyplot, save_figure, setup, write_json
from torchplan.studies import step_rules as sr
from torchplan.studies import step_rules_mc as mc
from torchplan.studies.summary import paired_ratio

MC_NAME = "montecarlo_steps"
COMMITTED = "montecarlo_1000_results.parquet"


def study_config(args, **extra) -> dict:
    return dict(seed=sr.SEED, sampler="SamplerConfig() defaults", dt=args.dt, max_iter=args.max_iter, **extra)


def progress_line(variant, label, wall, s):
    er = s["energy_ratio_priority_single"]
    return (f"{variant:10s} {label:12s} {wall:7.1f} s | "
            + " | ".join(f"{m}: {s[m]['converged']}/{s[m]['n']} ev med {s[m]['evaluations_median']} "
                         f"p90 {s[m]['evaluations_p90']}" for m in ("single", "priority"))
            + f" | E ratio med {er['median']} <=1: {er['fraction_le_1']}")


# ----------------------------------------------------------------------------- compare
def cmd_compare(args):
    if args.plot_only:
        return plot_compare(load_result(args.name)["runs"])
    setup(1)
    problems = sr.problems_of(np.arange(args.n))
    config = dict(n=args.n, **study_config(args, compile=args.compile, backend=args.backend, gains=sr.GAINS, threads=1))
    runs = []
    for variant in args.variants:
        for step in args.steps:
            run = sr.compare_run(problems, variant=variant, step=step, dt=args.dt, max_iter=args.max_iter,
                                 compile=args.compile, backend=args.backend, chunk=args.chunk)
            runs.append(run)
            print(progress_line(variant, step, run["wall_s"], run["summary"]), flush=True)
            write_json(args.name, dict(config=config, runs=runs))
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


# ----------------------------------------------------------------------------- tune
def cmd_tune(args, ap):
    if not args.label:
        ap.error("tune: --label is required to run")
    from torchplan.planner import PlannerSettings

    try:
        overrides = sr.parse_overrides(args.set)
        sr.tuned_settings(PlannerSettings(), overrides)  # names checked before any solve
    except ValueError as exc:
        ap.error(str(exc))
    setup(1)
    ids = np.array(args.ids) if args.ids else np.arange(args.n)
    problems = sr.problems_of(ids)
    runs = (load_result(args.name) or {}).get("runs", [])
    for variant in args.variants:
        run = sr.tune_run(problems, variant=variant, label=args.label, overrides=overrides, dt=args.dt,
                          max_iter=args.max_iter, modes=args.modes, diagnosis=args.diagnose)
        runs.append(run)
        write_json(args.name, dict(config=study_config(args, compile=True, threads=1, gains=sr.GAINS), runs=runs))
        if run["summary"]:
            print(progress_line(variant, args.label, run["wall_s"], run["summary"]), flush=True)


# ----------------------------------------------------------------------------- montecarlo
def cmd_montecarlo(args):
    if args.plot_only:
        return plot_montecarlo(args.name)
    import pyarrow as pa
    import pyarrow.parquet as pq

    setup(1)
    problems = sr.problems_of(np.arange(args.n))
    committed = os.path.join(RESULTS, COMMITTED)
    config = dict(n=args.n, **study_config(args, tol=1e-6, gains=sr.GAINS, compile=True, backend="auto", threads=1),
                  batch="all problems, both modes, one planner batch per (variant, step)",
                  same_problems=mc.same_problems(problems, committed, label=f"experiments/results/{COMMITTED}"))
    runs, parts = [], []
    for variant in args.variants:
        for step in args.steps:
            ref = committed if variant == "paper" and step == "fixed" and args.n <= 1000 else None
            run, part = mc.montecarlo_run(problems, variant=variant, step=step, dt=args.dt, max_iter=args.max_iter,
                                          reference=ref)
            runs.append(run)
            parts.append(part)
            print(f"{variant:10s} {step:8s} {run['wall_s']:6.1f} s | " + " | ".join(
                f"{m}: {x['converged']}/{x['n']} ev med {x['evaluations_converged'].get('median')} {x['status_counts']}"
                for m, x in run["modes"].items()) + f" | E ratio med {run['priority_over_single']['energy']['median']}",
                flush=True)
            write_json(args.name, mc.montecarlo_record(config, runs, parts))
    pq.write_table(pa.concat_tables(parts), os.path.join(RESULTS, args.name + "_results.parquet"))
    plot_montecarlo(args.name)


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(p, n, name):
        p.add_argument("--n", type=int, default=n, help="problems per variant (ids 0 .. n-1)")
        p.add_argument("--dt", type=float, default=5.0)
        p.add_argument("--max-iter", type=int, default=500)
        p.add_argument("--variants", nargs="+", default=["paper", "son-nomoto"])
        p.add_argument("--name", default=name, help="result file results/<name>.json")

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
    if args.cmd == "tune":
        return cmd_tune(args, ap)
    dict(compare=cmd_compare, montecarlo=cmd_montecarlo)[args.cmd](args)


if __name__ == "__main__":
    main()
