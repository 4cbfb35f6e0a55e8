"""Fixed vs adaptive step rule on the Monte Carlo problem distribution.

Problems: ``torchplan.studies.sampling.SamplerConfig()`` defaults, seed 2026,
ids ``0 .. N-1`` (the first ``N`` problems of the 1,000-problem study of
``docs/montecarlo.md``).  Both ship variants, both modes (single task,
task priority), both step rules (``PlannerSettings.step``), the paper's
gains, ``max_iter`` 500, RK4 step ``--dt`` (default 5 s, coarser than the
paper's 2 s so that the study fits a shared CPU), ``--compile`` optional.

Reported per (variant, step, mode): success with a 95 % Wilson interval,
iterations and end-point evaluations (median, p90) of the converged
problems, and the energy ratio priority / single on the problems that
converge in both modes.  Result: ``results/step_rules.json``; figure
``docs/figures/step_rules.png``; text ``docs/step_rules.md``.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/step_rules.py --n 200
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from _common import RESULTS, pyplot, save_figure, setup, write_json
from torchplan.ship.batch import SolveConfig, solve_batch
from torchplan.studies.montecarlo import wilson_interval
from torchplan.studies.sampling import SamplerConfig, sample_problems

SEED = 2026


def _q(x, p):
    return float(np.percentile(x, p)) if len(x) else None


def summarize(table) -> dict:
    d = table.to_pydict()
    mode = np.array(d["mode"])
    conv = np.array(d["status"]) == "converged"
    pid = np.array(d["problem_id"])
    out = {}
    for m in ("single", "priority"):
        sel = mode == m
        n, k = int(sel.sum()), int((sel & conv).sum())
        it = np.array(d["iterations"])[sel & conv]
        ev = np.array(d["evaluations"])[sel & conv]
        statuses = {s: int(((np.array(d["status"]) == s) & sel).sum()) for s in set(d["status"])}
        out[m] = dict(n=n, converged=k, success_rate=k / n, wilson95=list(wilson_interval(k, n)), statuses=statuses,
                      iterations_median=_q(it, 50), iterations_p90=_q(it, 90),
                      evaluations_median=_q(ev, 50), evaluations_p90=_q(ev, 90))
    energy = {(int(p), m): e for p, m, e, c in zip(pid, mode, d["energy"], conv) if c}
    both = sorted(p for (p, m) in energy if m == "single" and (p, "priority") in energy)
    ratio = np.array([energy[(p, "priority")] / energy[(p, "single")] for p in both])
    out["energy_ratio_priority_single"] = dict(
        n_both=len(both), median=_q(ratio, 50), p10=_q(ratio, 10), p90=_q(ratio, 90),
        fraction_le_1=float((ratio <= 1.0 + 1e-9).mean()) if len(ratio) else None)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200, help="problems per variant")
    ap.add_argument("--dt", type=float, default=5.0)
    ap.add_argument("--max-iter", type=int, default=500)
    ap.add_argument("--compile", action="store_true")
    ap.add_argument("--backend", default="fused")
    ap.add_argument("--variants", nargs="+", default=["paper", "son-nomoto"])
    ap.add_argument("--steps", nargs="+", default=["adaptive", "fixed"])
    ap.add_argument("--chunk", type=int, default=100, help="problems per planner batch")
    ap.add_argument("--name", default="step_rules")
    ap.add_argument("--plot-only", action="store_true", help="redraw the figure from the results file and exit")
    ap.add_argument("--table", action="store_true", help="print the markdown table of the results file and exit")
    args = ap.parse_args()
    if args.plot_only:
        import json

        plot(json.load(open(os.path.join(RESULTS, args.name + ".json")))["runs"])
        return
    if args.table:
        print(markdown(os.path.join(RESULTS, args.name + ".json")))
        return
    setup(1)
    problems = sample_problems(SamplerConfig(), SEED, np.arange(args.n))
    runs, tables = [], {}
    for variant in args.variants:
        for step in args.steps:
            cfg = SolveConfig(variant=variant, step=step, dt=args.dt, max_iter=args.max_iter, compile=args.compile,
                              backend="auto" if args.compile else args.backend)
            t0, c0 = time.perf_counter(), time.process_time()
            parts = []
            for lo in range(0, args.n, args.chunk):
                sub = problems.subset(np.arange(lo, min(lo + args.chunk, args.n)))
                parts.append(solve_batch(sub, cfg, seed=SEED).table)
            import pyarrow as pa

            table = pa.concat_tables(parts)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            s = summarize(table)
            d = table.to_pydict()
            runs.append(dict(variant=variant, step=step, wall_s=wall, cpu_s=cpu, backend=sorted(set(d["backend"])),
                             summary=s,
                             rows=dict(problem_id=d["problem_id"], mode=d["mode"], status=d["status"],
                                       iterations=d["iterations"], evaluations=d["evaluations"],
                                       energy=d["energy"], error_norm=d["error_norm"])))
            print(f"{variant:10s} {step:8s} {wall:7.1f} s wall {cpu:7.1f} s cpu | "
                  + " | ".join(f"{m}: {s[m]['converged']}/{s[m]['n']} ev med {s[m]['evaluations_median']} "
                               f"p90 {s[m]['evaluations_p90']}" for m in ("single", "priority"))
                  + f" | E ratio med {s['energy_ratio_priority_single']['median']} "
                    f"<=1: {s['energy_ratio_priority_single']['fraction_le_1']}", flush=True)
            write_json(args.name, dict(config=dict(n=args.n, seed=SEED, sampler="SamplerConfig() defaults", dt=args.dt,
                                                   max_iter=args.max_iter, compile=args.compile, backend=args.backend,
                                                   gains="paper (0.08, 0.04); single (0.08, 0)", threads=1),
                                       runs=runs))
    plot(runs)


def plot(runs):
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


def markdown(path=None) -> str:
    """The table of ``docs/step_rules.md`` from ``results/step_rules.json``."""
    import json
    import os

    from _common import RESULTS

    d = json.load(open(path or os.path.join(RESULTS, "step_rules.json")))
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


if __name__ == "__main__":
    main()
