"""Issue 7.1: the rudder bound as a task, stack end point > rudder bound > energy.

For each ship variant, runs on the paper case (RK4 step --dt, default 5 s):
  * single-task and end point > energy (one batch, per-sample gains), as the baseline;
  * end point > |delta| <= 0.175 rad > energy.
Records max |delta| before/after, fraction of time outside, energy, thrust, iterations.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/rudder_bound.py [--variants paper son-nomoto]
"""
from __future__ import annotations

import argparse
import time

import torch

from _common import setup, write_json
import torchplan as tp
from torchplan.ship.problem import PAPER, paper_problem


def summarize(prob, res, mode, bound_task=None):
    m = prob.metrics(res.lam)
    out = []
    for b in range(res.lam.shape[0]):
        row = dict(mode=mode[b] if isinstance(mode, list) else mode, status=tp.Status(int(res.status[b])).name.lower(),
                   iterations=int(res.iterations[b]), error_norm=float(res.error_norm[b]),
                   energy=float(m.energy[b]), max_abs_rudder=float(m.max_abs_rudder[b]),
                   fraction_outside=float(m.fraction_outside[b]), thrust=float(m.thrust[b]), lam=res.lam[b])
        if bound_task is not None:
            row["bound_value"] = float(bound_task.value(prob.basis, res.lam[b:b + 1], prob.T)[0])
        out.append(row)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    ap.add_argument("--bound-gain", type=float, default=0.1)
    ap.add_argument("--bound", type=float, default=PAPER["rudder_bound"], help="|delta| bound [rad] (paper: 0.175)")
    ap.add_argument("--out", default="rudder_bound", help="results/<out>.json")
    ap.add_argument("--max-iter", type=int, default=1500)
    ap.add_argument("--dt", type=float, default=5.0, help="RK4 step [s] (paper case: 2 s; 5 s moves the end point by ~4e-5 m)")
    ap.add_argument("--extra", type=int, default=300)
    args = ap.parse_args()
    setup()
    rows = []
    bnd = args.bound
    for variant in args.variants:
        prob = paper_problem(variant, settings=tp.PlannerSettings(integrator=tp.Integrator(step_size=args.dt)))
        t0 = time.perf_counter()
        base = tp.plan(prob.system, prob.basis, prob.tasks("priority"), prob.x0, prob.lam0, prob.T, settings=prob.settings, gains=torch.tensor([[0.08, 0.0], [0.08, 0.04]], dtype=torch.float64),
                          max_iter=args.max_iter)
        wt_base = time.perf_counter() - t0
        bound = tp.ControlBoundTask(1, -bnd, bnd, samples=3001)
        for r in summarize(prob, base, ["single", "priority"], bound):
            rows.append(dict(variant=variant, stack=r["mode"], wall_time=wt_base, bound=bnd, **r))
            write_json(args.out, dict(dt=args.dt, bound=bnd, bound_gain=args.bound_gain, rows=rows))
            print(rows[-1]["variant"], rows[-1]["stack"], {k: rows[-1][k] for k in ("status", "iterations", "energy", "max_abs_rudder", "thrust")}, flush=True)
        for extra in (args.extra,):
            t0 = time.perf_counter()
            res = tp.plan(prob.system, prob.basis, [tp.EndpointTask(prob.target), bound, tp.ControlEnergyTask(prob.sigma)],
                          prob.x0, prob.lam0, prob.T, settings=prob.settings, gains=(0.08, args.bound_gain, 0.04), max_iter=args.max_iter,
                          extra_iterations=extra, history=True)
            wt = time.perf_counter() - t0
            r = summarize(prob, res, f"end>bound>energy (extra {extra})", bound)[0]
            r["bound_history"] = res.history.task_values[1][:, 0, 0]
            met = (res.history.error_norm[:, 0] <= 1e-6).nonzero()
            r["first_converged_iteration"] = int(met[0]) if met.numel() else None
            r["bound_at_first_convergence"] = float(res.history.task_values[1][int(met[0]), 0, 0]) if met.numel() else None
            r["error_history"] = res.history.error_norm[:, 0]
            rows.append(dict(variant=variant, stack=r["mode"], wall_time=wt, bound=bnd, **r))
            print(variant, r["mode"], {k: r[k] for k in ("status", "iterations", "energy", "max_abs_rudder", "thrust", "bound_value")}, f"{wt:.0f}s", flush=True)
            write_json(args.out, dict(dt=args.dt, bound=bnd, bound_gain=args.bound_gain, rows=rows))


if __name__ == "__main__":
    main()
