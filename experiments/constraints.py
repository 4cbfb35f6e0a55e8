"""The constraints study of docs/constraints.md: an IPOPT feasibility oracle, and torchplan's plans.

CasADi + IPOPT decide whether the ship reaches the target with a bounded rudder or round a disc;
torchplan plans the same cases.

The study lives in the package: the cases and the independent check of a plan
(``torchplan/studies/constraint_cases.py``), the CasADi model and the IPOPT oracle (``oracle.py``), its runs
over the case sets (``oracle_study.py``), the planner's side (``constraint_planner.py``).  This script runs
them and writes the result files; the text of docs/constraints.md is rendered from those files by
``docs/docblocks/constraints.py`` and ``constraints_planner.py``
(``python experiments/render_docs.py docs/constraints.md``).

Commands (``PYTHONPATH=$PWD OMP_NUM_THREADS=1 nice python experiments/constraints.py ...``; each writes
``experiments/results/<file>.json``):

    table       the paper case: variants x bounds x thrust x bases, then minimax -> constraints_oracle
    minimax     add the smallest reachable max |delta| per case to constraints_oracle (run by table)
    mc          random targets, son-nomoto, bound 0.1 rad, thrust free -> constraints_oracle_mc[_h<K>][_fixed]
    obstacles   discs on the straight start-target segment -> constraints_oracle_obstacles[_h<K>][_fixed][_partLO-HI]
    check       the CasADi model against torchplan's rollouts -> constraints_oracle_checks
    torchplan   fill the ``torchplan`` sub-dicts of the oracle's files (IPOPT is not rerun); ``--step priority``:
                the priority rule's runs into new files <group>_priority (the oracle's files are not touched)
    choices     saturation vs ControlBound rows, rows stacked from the start or after convergence
                -> constraints_choices
    figures     docs/figures/constraints_rudder.png, constraints_obstacles.png, constraints_torchplan.png
                (``docs/docblocks/_figures_constraints.py``, from the result files)

Doc sections (docs/constraints.md): "Method" (the model checks), "The paper case", "Random targets (Monte
Carlo)", "Obstacles on the straight route", "What this means for the planner", "How torchplan keeps
constraints" (choices, which to use, saturation), "torchplan against the oracle" (and the figures),
"The priority rule on the oracle's cases".
"""
from __future__ import annotations

import argparse
import functools
import os
import sys
import time

import torch

import _common
from _common import RESULTS, pyplot, save_figure, setup, write_json
from torchplan.studies import constraint_cases as cc
from torchplan.studies import constraint_planner as cp
from torchplan.studies import oracle_study as study

log = functools.partial(print, flush=True)


def priority_rule(kind):
    """The rule of a ``PRIORITY_RUNS`` kind: ``"priority"`` by name (the rule before the active-rows change in
    the committed files), ``"rows"`` / ``"rows-free"`` the rule with the change (``_priority_rows.py``)."""
    if kind == "priority":
        return "priority"
    from _priority_rows import PriorityActiveRows

    if kind == "rows":
        return PriorityActiveRows()
    if kind == "rows-free":
        return PriorityActiveRows(secondary_free=True, reg=0.01)
    raise ValueError(kind)


def _planner(args):
    """``--torchplan``: the first run of ``TORCHPLAN_RUNS`` on every case as it is solved."""
    return (lambda case: cp.torchplan_rows([case])[0]) if args.torchplan else None


def _oracle_kw(args):
    return dict(dt=args.dt, starts=args.starts, seed=args.seed, max_iter=args.max_iter, jit=args.jit, log=log)


def cmd_table(args):
    for data in study.table_study(variants=args.variants, planner=_planner(args), **_oracle_kw(args)):
        write_json("constraints_oracle", data)
    cmd_minimax(args)


def cmd_minimax(args):
    data = _common.load_result("constraints_oracle")
    for data in study.minimax_study(data, variants=args.variants, thrusts=args.thrusts, **_oracle_kw(args)):
        write_json("constraints_oracle", data)


def _basis(text):
    return "paper" if text == "paper" else int(text)


def cmd_mc(args):
    basis = _basis(args.basis)
    for data in study.mc_study(n=args.n, basis=basis, bound=args.bound, thrust=args.thrust, more_starts=args.more_starts,
                               planner=_planner(args), **_oracle_kw(args)):
        write_json(study.mc_name(basis, args.thrust), data)


def cmd_obstacles(args):
    basis = _basis(args.basis)
    for data in study.obstacle_study(n=args.n, basis=basis, thrust=args.thrust, ids=args.ids, planner=_planner(args),
                                     **_oracle_kw(args)):
        write_json(study.obstacle_name(basis, args.thrust, args.ids), data)


def cmd_check(args):
    out = study.check_model(dt=args.dt, log=log)
    write_json("constraints_oracle_checks", out)
    print("worst", out["worst"], "PASSED" if out["passed"] else "FAILED")
    if not out["passed"]:
        sys.exit(1)


def cmd_torchplan(args):
    """Fill the ``torchplan`` sub-dicts of the oracle's files with every run of ``TORCHPLAN_RUNS``; ``--step
    priority``: the runs of ``PRIORITY_RUNS`` on every result group (parts merged) into ``<group>_priority``."""
    if args.step == "priority":
        groups = cc.load_groups(RESULTS, "constraints_oracle")
        rules = {kind: priority_rule(kind) for _, _, kind in cp.PRIORITY_RUNS}
        for base in args.files or sorted(groups):
            data = groups[base]
            if len(data["files"]) == 1:  # one file: its rows as they are (the paper-case table has no index to merge by)
                data = dict(_common.load_result(base), files=[base])
            t0 = time.perf_counter()
            rows, walls = cp.priority_rows(data, rules, log=lambda s: log(f"{base} {s}"))
            meta = dict(source=data["files"], cases_as_generated=cc.cases_as_generated(data),
                        runs=[list(r) for r in cp.PRIORITY_RUNS], mode="priority", refine=0,
                        max_iter=500, dt=data["meta"].get("dt"), wall_time=walls, discretisation_tol="inf",
                        rules={label: (rules[kind] if isinstance(rules[kind], str)
                                       else {"class": type(rules[kind]).__name__, **rules[kind].spec()})
                               for label, _, kind in cp.PRIORITY_RUNS},
                        torch=torch.__version__, total_wall_time=time.perf_counter() - t0)
            write_json(base + cc.STEP_SUFFIX, dict(meta=meta, rows=rows))
            log(f"{base}{cc.STEP_SUFFIX}: {len(rows)} cases, {time.perf_counter() - t0:.0f} s")
        return
    for name in args.files or cc.result_files(RESULTS):
        data = _common.load_result(name)
        t0 = time.perf_counter()
        rows = cp.torchplan_rows([row["case"] for row in data["rows"]], runs=cp.TORCHPLAN_RUNS)
        for row, tpr in zip(data["rows"], rows):
            row["torchplan"] = tpr
        data["meta"]["torchplan_runs"] = [list(r) for r in cp.TORCHPLAN_RUNS]
        data["meta"]["torchplan_wall_time"] = time.perf_counter() - t0
        write_json(name, data)
        log(f"{name}: {len(rows)} cases, {time.perf_counter() - t0:.0f} s")


def cmd_choices(args):
    """The planner (adaptive step, single task, from the paper's ``lam0``) on the 200 random targets (bound
    0.1 rad, thrust free) with the bound by saturation or by ``ControlBound`` rows stacked from the first
    iteration ("always") or after a first convergence ("after"), and on the 200 obstacle placements (thrust
    fixed at 300 kN) with the obstacle rows "always" or "after" -> ``constraints_choices.json``."""
    out = dict(mc=dict(), obstacles=dict())
    mc = cc.mc_cases(200)
    out["mc"]["saturation"] = cp.choices_run(mc, method="saturation")
    log("mc saturation", out["mc"]["saturation"])
    for phase in ("always", "after"):
        out["mc"][f"constraint/{phase}"] = cp.choices_run(mc, method="constraint", constraint_phase=phase)
        log("mc constraint", phase, out["mc"][f"constraint/{phase}"])
    obs = cc.obstacle_cases(200, thrust="fixed")
    for phase in ("after", "always"):
        out["obstacles"][phase] = cp.choices_run(obs, constraint_phase=phase)
        log("obstacles", phase, out["obstacles"][phase])
    out["setup"] = dict(step="adaptive", mode="single", dt=5.0, max_iter=500, clearance=cp.CLEARANCE,
                        mc="son-nomoto, SamplerConfig() seed 0, ids 0-199, bound 0.1 rad, thrust free",
                        obstacles="son-nomoto, paper case, seed 13, 200 discs (fraction 0.3-0.7, radius 50-150 m), "
                                  "thrust fixed at 300 kN +- 1 N")
    write_json("constraints_choices", out)


def cmd_figures(args):
    sys.path.insert(0, os.path.join(_common.ROOT, "docs"))
    from docblocks import _figures_constraints as figs

    plt = pyplot()
    for name, fn in (("constraints_rudder", figs.rudder), ("constraints_obstacles", figs.obstacles),
                     ("constraints_torchplan", figs.torchplan_plans)):
        fig = fn(plt)
        print(save_figure(fig, name) if fig is not None else f"{name}: no result file")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(p, starts, seed):
        p.add_argument("--dt", type=float, default=5.0, help="RK4 step [s] (a multiple of the 1 s grid)")
        p.add_argument("--starts", type=int, default=starts, help="random IPOPT starts besides lam0 (and the nested plans)")
        p.add_argument("--seed", type=int, default=seed)
        p.add_argument("--max-iter", type=int, default=300)
        p.add_argument("--no-jit", dest="jit", action="store_false", help="CasADi VM instead of generated C")
        p.add_argument("--torchplan", action="store_true", help="also plan every case with torchplan (first run)")

    for name, starts, text in (("table", 3, "the paper-case table, then minimax"),
                               ("minimax", 2, "add the smallest reachable max |delta| to constraints_oracle.json")):
        p = sub.add_parser(name, help=text)
        common(p, starts, 0)
        p.add_argument("--variants", nargs="+", choices=cc.VARIANTS)
        p.add_argument("--thrusts", nargs="+", choices=cc.THRUSTS, help="minimax pass only")
    p = sub.add_parser("mc", help="random targets")
    common(p, 1, 0)
    p.add_argument("--more-starts", type=int, default=2, help="random starts added when none of the first is feasible")
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--basis", default="paper", help="'paper' or a number of rudder harmonics")
    p.add_argument("--bound", type=float, default=0.1)
    p.add_argument("--thrust", choices=cc.THRUSTS, default="free")
    p = sub.add_parser("obstacles", help="discs on the straight route")
    common(p, 1, 13)
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--basis", default="paper")
    p.add_argument("--thrust", choices=cc.THRUSTS, default="free")
    p.add_argument("--ids", type=int, nargs=2, metavar=("LO", "HI"), help="only placements LO..HI-1 (a part)")
    p = sub.add_parser("check", help="the CasADi model against torchplan's rollout")
    p.add_argument("--dt", type=float, default=5.0)
    p = sub.add_parser("torchplan", help="torchplan's plans of the oracle's cases")
    p.add_argument("files", nargs="*", help="result names (default: every results/constraints_oracle*.json; "
                                            "--step priority: the groups, parts merged)")
    p.add_argument("--step", choices=("adaptive", "priority"), default="adaptive",
                   help="adaptive: the runs of TORCHPLAN_RUNS, filled into the files; priority: the runs of "
                        "PRIORITY_RUNS, written to <group>_priority.json")
    sub.add_parser("choices", help="saturation vs constraint rows, early vs late (results/constraints_choices.json)")
    sub.add_parser("figures", help="the three figures of docs/constraints.md from the result files")
    args = ap.parse_args(argv)
    setup()
    commands = dict(table=cmd_table, minimax=cmd_minimax, mc=cmd_mc, obstacles=cmd_obstacles, check=cmd_check,
                    torchplan=cmd_torchplan, choices=cmd_choices, figures=cmd_figures)
    commands[args.cmd](args)


if __name__ == "__main__":
    main()
