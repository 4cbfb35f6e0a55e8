"""How far is the task-priority plan from the minimum-energy plan (CasADi + IPOPT on the planner's map)?

The study is ``torchplan/studies/optimality_gap.py`` (``ipopt_min_energy`` and the cases; the name
``optimality_gap.ipopt_min_energy`` stays importable from this script).  Result files
(``experiments/results/``) and the doc sections that cite them:

* ``optimality_gap_paper.json`` (paper case; ``--fix-thrust``: ``optimality_gap_paper_fixed.json``) and
  ``optimality_gap.json`` (random problems), figure ``docs/figures/optimality_gap.png``:
  docs/beyond_the_paper.md, "6. Optimality gap against IPOPT";
* ``--planners ...``: ``optimality_gap_planners.json`` (``--name``; docs/step_rules.md, "IPOPT gap
  (thrust fixed)"; with ``--sampler-ids 1000:1100`` the held-out problems of the Monte Carlo
  distribution, ``optimality_gap_heldout*.json``: "Priority rule on the 1,000 problems").

The task-priority plans of the paper case are read from ``results/rudder_bound*.json`` when they have
the same ``dt`` (else IPOPT only, or ``--solve-tp``)::

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/optimality_gap.py --random 50
    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/optimality_gap.py --dt 10 --random 100 \\
        --random-max-iter 600 --planners fixed adaptive adaptive+refine
"""
from __future__ import annotations

import argparse
import functools
import json
import os

import numpy as np

from _common import RESULTS, pyplot, save_figure, setup, write_json
from torchplan.studies import optimality_gap as gap
from torchplan.studies.optimality_gap import ipopt_min_energy  # noqa: F401 (the name the older scripts import)

log = functools.partial(print, flush=True)


def cached_plans(variants, dt) -> dict:
    """``{(variant, stack): row}`` of ``results/rudder_bound.json`` and ``rudder_bound_<variant>.json`` at ``dt``."""
    cached = {}
    for name in ["rudder_bound"] + [f"rudder_bound_{v}" for v in variants]:
        path = os.path.join(RESULTS, name + ".json")
        if os.path.exists(path):
            with open(path) as fh:
                rb = json.load(fh)
            if rb.get("dt", 5.0) == dt:  # rudder_bound.py default dt = 5 s
                for r in rb["rows"]:
                    cached[(r["variant"], r["stack"])] = r
    return cached


def plot(rows_random):
    """The gap histogram (thrust free and fixed) and the wall times per problem."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    gaps = np.array([r["gap"] for r in rows_random if r["gap"] is not None])
    gf = np.array([r["gap_fixed"] for r in rows_random if r.get("gap_fixed") is not None])
    ax = axes[0]
    if gaps.size:
        bins = np.linspace(-0.05, max(0.1, np.quantile(np.r_[gaps, gf], 0.98)), 30) * 100
        ax.hist(np.clip(gaps * 100, bins[0], bins[-1]), bins=bins, color="tab:blue", alpha=0.6, label="thrust free")
        ax.hist(np.clip(gf * 100, bins[0], bins[-1]), bins=bins, color="tab:orange", alpha=0.6,
                label="thrust fixed to the plan's")
        ax.legend(fontsize=8)
    ax.set_xlabel("energy gap (E_tp - E_ipopt) / E_ipopt [%]")
    ax.set_ylabel("problems")
    ax.set_title(f"random ship problems (N = {gaps.size} converged)")
    ax = axes[1]
    ip_t = [sum(x["wall_time"] for x in r["ipopt_runs"]) for r in rows_random]
    tp_t = [r["tp_wall_time_batch"] / max(1, len(rows_random)) for r in rows_random]
    ax.boxplot([tp_t, ip_t])
    ax.set_xticks([1, 2], ["task priority\n(batch wall / N)", "IPOPT\n(all starts)"])
    ax.set_yscale("log")
    ax.set_ylabel("wall time per problem [s]")
    fig.tight_layout()
    return fig


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    ap.add_argument("--dt", type=float, default=5.0)
    ap.add_argument("--starts", type=int, default=4, help="random IPOPT starts on the paper case (besides lam0 and the plans)")
    ap.add_argument("--random", type=int, default=50)
    ap.add_argument("--random-T", type=float, default=600.0)
    ap.add_argument("--random-variant", default="son-nomoto")
    ap.add_argument("--random-max-iter", type=int, default=1500)
    ap.add_argument("--planners", nargs="+", choices=sorted(gap.PLANNERS),
                    help="random problems only: compare these planners (results/<--name>.json, no figure)")
    ap.add_argument("--name", default="optimality_gap_planners", help="result file of --planners")
    ap.add_argument("--sampler-ids", default=None, metavar="START:STOP",
                    help="with --planners: problems START..STOP-1 of the Monte Carlo distribution (SamplerConfig(), "
                         "seed 2026; the 1,000-problem studies use 0:1000, so 1000:1100 is held out) instead of the "
                         "seed-7 problems near the paper case; dt --dt, no half-step check")
    ap.add_argument("--skip-paper", action="store_true")
    ap.add_argument("--fix-thrust", action="store_true", help="paper case: fix lam_1 to the paper's 3e5 N "
                    "(results/optimality_gap_paper_fixed.json)")
    ap.add_argument("--solve-tp", action="store_true", help="paper case: solve the task-priority plans here when "
                    "results/rudder_bound.json lacks them (else IPOPT only)")
    args = ap.parse_args(argv)
    setup()
    problems = dict(n=args.random, T=args.random_T, dt=args.dt, variant=args.random_variant, max_iter=args.random_max_iter,
                    log=log)
    if args.planners:
        for rows in gap.random_planner_cases(planners=args.planners, sampler_ids=args.sampler_ids, **problems):
            write_json(args.name, dict(dt=args.dt, random_T=args.random_T, variant=args.random_variant,
                                       sampler_ids=args.sampler_ids, max_iter=args.random_max_iter,
                                       planners={k: gap.PLANNERS[k] for k in args.planners},
                                       summary=gap.summarize_planner_gaps(rows), random=rows))
        print(json.dumps(gap.summarize_planner_gaps(rows), indent=1))
        return
    rows_paper = [] if args.skip_paper else gap.paper_cases(
        variants=args.variants, dt=args.dt, starts=args.starts, fix_thrust=args.fix_thrust,
        cached=cached_plans(args.variants, args.dt), solve_tp=args.solve_tp, log=log)
    if rows_paper:
        write_json("optimality_gap_paper" + ("_fixed" if args.fix_thrust else ""), dict(dt=args.dt, paper=rows_paper))
    rows_random = []
    if args.random:
        for rows_random in gap.random_cases(**problems):
            write_json("optimality_gap", dict(dt=args.dt, random_T=args.random_T, random=rows_random))
        save_figure(plot(rows_random), "optimality_gap")


if __name__ == "__main__":
    main()
