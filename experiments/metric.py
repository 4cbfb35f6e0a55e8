"""Issue 7.3: the weighted metric W = basis.gram(R, T) on the ship (paper case, dt = 2 s).

R = diag(1 / Gamma_ref^2, 1 / delta_ref^2) with Gamma_ref = 3e5 N (the paper's
thrust) and delta_ref = 0.175 rad (the rudder bound) makes both controls
count alike in <u1, u2> = int u1^T R u2 dt.  Runs single-task and end point >
energy (one batch, per-sample gains) with that metric; the Euclidean runs are
in experiments/rudder_bound.py.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/metric.py
"""
from __future__ import annotations

import argparse
import time

import torch

from _common import setup, write_json
import torchplan as tp
from torchplan.ship.problem import paper_problem

GAMMA_REF, DELTA_REF = 3e5, 0.175


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    ap.add_argument("--max-iter", type=int, default=1500)
    ap.add_argument("--out", default="metric", help="results/<out>.json")
    ap.add_argument("--dt", type=float, default=5.0, help="RK4 step [s] (paper case: 2 s; 5 s moves the end point by ~4e-5 m)")
    args = ap.parse_args()
    setup()
    rows = []
    for variant in args.variants:
        prob = paper_problem(variant, settings=tp.PlannerSettings(integrator=tp.Integrator(step_size=args.dt)))
        W = prob.basis.gram([1.0 / GAMMA_REF**2, 1.0 / DELTA_REF**2], prob.T)
        t0 = time.perf_counter()
        res = tp.plan(prob.system, prob.basis, prob.tasks("priority"), prob.x0, prob.lam0, prob.T, settings=prob.settings, gains=torch.tensor([[0.08, 0.0], [0.08, 0.04]], dtype=torch.float64),
                         max_iter=args.max_iter, metric=W, history=True)
        wt = time.perf_counter() - t0
        m = prob.metrics(res.lam)
        for b, mode in enumerate(["single", "priority"]):
            rows.append(dict(variant=variant, mode=mode, metric="W=gram(R,T)", status=tp.Status(int(res.status[b])).name.lower(),
                             iterations=int(res.iterations[b]), energy=float(m.energy[b]),
                             max_abs_rudder=float(m.max_abs_rudder[b]), thrust=float(m.thrust[b]),
                             fraction_outside=float(m.fraction_outside[b]), lam=res.lam[b], wall_time=wt,
                             error_history=res.history.error_norm[:, b]))
            print({k: rows[-1][k] for k in ("variant", "mode", "status", "iterations", "energy", "max_abs_rudder", "thrust")}, flush=True)
        write_json(args.out, dict(dt=args.dt, R=[1.0 / GAMMA_REF**2, 1.0 / DELTA_REF**2], rows=rows))


if __name__ == "__main__":
    main()
