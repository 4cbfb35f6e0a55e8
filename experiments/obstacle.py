"""Issue 7.2: circular obstacles on the ship's route, stack end point > obstacle > energy.

The baseline is the paper case solved with end point > energy (read from
results/rudder_bound.json when present, else solved here).  Obstacles are put
on the baseline route (and hence in the way), at the times given by
--at (fractions of T); --straight puts them on the straight segment from the
start to the target instead.  Writes results/obstacle.json and
docs/figures/obstacle_route.png.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/obstacle.py
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from _common import RESULTS, pyplot, save_figure, setup, write_json
import torchplan as tp
from torchplan.ship.problem import PAPER, paper_problem


def route(prob, lam, dt, K=601):
    t = torch.linspace(0, prob.T, K, dtype=torch.float64)
    tr = tp.rollout(prob.system, prob.basis, torch.tensor([PAPER["x0"]], dtype=torch.float64),
                    torch.as_tensor(lam, dtype=torch.float64).view(1, -1), prob.T,
                    integrator=tp.Integrator(step_size=dt), times=t)
    return tr.times.numpy(), tr.x[0].numpy()


def plot_routes(routes, obstacles, clearance, target, ax=None):
    plt = pyplot()
    fig = ax.figure if ax is not None else plt.figure(figsize=(6, 5))
    ax = ax or fig.add_subplot(111)
    for label, (t, x), style in routes:
        ax.plot(x[:, 1], x[:, 0], style, label=label)  # east on the abscissa, north up
    for (cn, ce), r in obstacles:
        ax.add_patch(plt.Circle((ce, cn), r, color="tab:red", alpha=0.4))
        ax.add_patch(plt.Circle((ce, cn), r + clearance, color="tab:red", fill=False, ls=":"))
    ax.plot([0, target[1]], [0, target[0]], "k--", lw=0.8, label="straight line")
    ax.plot(0, 0, "ko")
    ax.plot(target[1], target[0], "k*", ms=10)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    return fig


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--variant", default="son-nomoto")
    ap.add_argument("--dt", type=float, default=5.0)
    ap.add_argument("--radius", type=float, default=80.0)
    ap.add_argument("--clearance", type=float, default=20.0)
    ap.add_argument("--at", type=float, nargs="+", default=[0.35, 0.7])
    ap.add_argument("--straight", action="store_true")
    ap.add_argument("--gain", type=float, default=0.1)
    ap.add_argument("--extra", type=int, default=300)
    ap.add_argument("--max-iter", type=int, default=1500)
    ap.add_argument("--warm", action="store_true", help="start from the baseline plan (end point already met) "
                    "instead of the paper's lam0; then only extra_iterations serve the obstacle")
    args = ap.parse_args()
    setup()
    integ = tp.Integrator(step_size=args.dt)
    prob = paper_problem(args.variant, settings=tp.PlannerSettings(integrator=integ))
    base = None
    for name in ("rudder_bound", f"rudder_bound_{args.variant}"):
        path = os.path.join(RESULTS, name + ".json")
        if os.path.exists(path):
            with open(path) as fh:
                rb = json.load(fh)
            for r in rb["rows"]:
                if r["variant"] == args.variant and r["stack"] == "priority" and rb.get("dt", 5.0) == args.dt:
                    base = dict(lam=r["lam"], iterations=r["iterations"], source=name + ".json")
    if base is None:
        res = tp.plan(prob.system, prob.basis, prob.tasks("priority"), prob.x0, prob.lam0, prob.T, settings=prob.settings,
                      gains=(0.08, 0.04), max_iter=args.max_iter)
        base = dict(lam=res.lam[0].tolist(), iterations=int(res.iterations[0]), source="solved here")
    t_b, x_b = route(prob, base["lam"], args.dt)
    tgt = np.asarray(PAPER["target"])
    if args.straight:
        centers = [(f * tgt[0], f * tgt[1]) for f in args.at]
    else:
        centers = [tuple(x_b[int(round(f * (len(t_b) - 1))), :2]) for f in args.at]
    times = torch.arange(0.0, prob.T + 1e-9, args.dt, dtype=torch.float64)
    obst = tp.ObstacleTask(centers, [args.radius] * len(centers), clearance=args.clearance, times=times)
    tasks = [tp.EndpointTask(prob.target), obst, tp.ControlEnergyTask(prob.sigma)]
    t0 = time.perf_counter()
    start = base["lam"] if args.warm else prob.lam0
    res = tp.plan(prob.system, prob.basis, tasks, prob.x0, start, prob.T, settings=prob.settings,
                  gains=(0.08, args.gain, 0.04), max_iter=args.max_iter, extra_iterations=args.extra, history=True)
    wt = time.perf_counter() - t0
    t_o, x_o = route(prob, res.lam[0], args.dt)

    def min_clear(x):
        d = np.sqrt(((x[:, None, :2] - np.asarray(centers)[None]) ** 2).sum(-1)) - args.radius
        return float(d.min())

    m_b, m_o = prob.metrics(torch.tensor([base["lam"]], dtype=torch.float64)), prob.metrics(res.lam)
    out = dict(variant=args.variant, dt=args.dt, warm=args.warm, gain=args.gain, extra=args.extra, centers=centers, radius=args.radius, clearance=args.clearance,
               baseline=dict(**base, min_clearance=min_clear(x_b), energy=float(m_b.energy[0]),
                             max_abs_rudder=float(m_b.max_abs_rudder[0]), thrust=float(m_b.thrust[0])),
               obstacle=dict(lam=res.lam[0], status=tp.Status(int(res.status[0])).name.lower(), iterations=int(res.iterations[0]),
                             error_norm=float(res.error_norm[0]), task_value=float(res.task_values[1][0, 0]),
                             min_clearance=min_clear(x_o), energy=float(m_o.energy[0]),
                             max_abs_rudder=float(m_o.max_abs_rudder[0]), thrust=float(m_o.thrust[0]), wall_time=wt,
                             obstacle_history=res.history.task_values[1][:, 0, 0], error_history=res.history.error_norm[:, 0]))
    write_json("obstacle" + ("_straight" if args.straight else ""), out)
    print(json.dumps({k: v for k, v in out["obstacle"].items() if not isinstance(v, (list, torch.Tensor))}),
          out["baseline"]["min_clearance"], flush=True)
    fig = plot_routes([("end point > energy", (t_b, x_b), "tab:blue"),
                       ("end point > obstacle > energy", (t_o, x_o), "tab:green")],
                      [(c, args.radius) for c in centers], args.clearance, tgt)
    fig.axes[0].set_title(f"ship ({args.variant}), obstacles r = {args.radius:g} m, clearance {args.clearance:g} m")
    save_figure(fig, "obstacle_route" + ("_straight" if args.straight else ""))


if __name__ == "__main__":
    main()
