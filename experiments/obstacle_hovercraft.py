"""Issue 7.2 (second example): an obstacle on the hovercraft's route, where the null space is rich.

Fourier basis with 3 harmonics (d = 14, so ker J_1 has 11 dimensions), T = 10 s,
dt = 0.1 s.  The end point > energy route is solved first; a disc is put on it
at t = 0.45 T; then end point > obstacle > energy runs from the same lam0.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/obstacle_hovercraft.py
"""
from __future__ import annotations

import json
import time

import numpy as np
import torch

from _common import pyplot, save_figure, setup, write_json
import torchplan as tp

F64 = torch.float64


def main():
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--energy-gain", type=float, default=0.02)
    ap.add_argument("--extra", type=int, default=100)
    ap.add_argument("--name", default="obstacle_hovercraft")
    args = ap.parse_args()
    setup()
    T, dt = 10.0, 0.1
    hc = tp.Hovercraft()
    basis = tp.FourierBasis.for_horizon(2, 3, T)
    integ = tp.Integrator(step_size=dt)
    x0 = torch.tensor([[0.0, 0.0, 0.0, 0.5, 0.0, 0.0]], dtype=F64)
    target = [4.0, 2.0, 0.5]
    lam0 = torch.zeros(1, basis.d, dtype=F64)
    kw = dict(integrator=integ, max_iter=400)
    energy = tp.ControlEnergyTask([1.0, 1.0])
    t0 = time.perf_counter()
    base = tp.plan(hc, basis, [tp.EndpointTask(target), energy], x0, lam0, T, gains=(0.5, 0.02), extra_iterations=50, **kw)
    wt_b = time.perf_counter() - t0
    times = torch.linspace(0, T, 101, dtype=F64)
    tb = tp.rollout(hc, basis, x0, base.lam, T, integrator=integ, times=torch.linspace(0, T, 501, dtype=F64))
    xb = tb.x[0].numpy()
    c = xb[int(0.45 * 500), :2]
    radius, clearance = 0.4, 0.1
    obst = tp.ObstacleTask([c.tolist()], [radius], clearance=clearance, times=times)
    t0 = time.perf_counter()
    res = tp.plan(hc, basis, [tp.EndpointTask(target), obst, energy], x0, lam0, T, gains=(0.5, 0.5, args.energy_gain),
                  extra_iterations=args.extra, history=True, **kw)
    wt = time.perf_counter() - t0
    to = tp.rollout(hc, basis, x0, res.lam, T, integrator=integ, times=torch.linspace(0, T, 501, dtype=F64))
    xo = to.x[0].numpy()
    dist = lambda x: float(np.sqrt(((x[:, :2] - c) ** 2).sum(1)).min() - radius)
    Q = basis.gram([1.0, 1.0], T)
    E = lambda lam: float(0.5 * (lam @ Q * lam).sum())
    out = dict(energy_gain=args.energy_gain, extra=args.extra, T=T, dt=dt, d=basis.d, target=target, center=c.tolist(), radius=radius, clearance=clearance,
               baseline=dict(status=tp.Status(int(base.status[0])).name.lower(), iterations=int(base.iterations[0]),
                             min_clearance=dist(xb), energy=E(base.lam), wall_time=wt_b),
               obstacle=dict(status=tp.Status(int(res.status[0])).name.lower(), iterations=int(res.iterations[0]),
                             error_norm=float(res.error_norm[0]), task_value=float(res.task_values[1][0, 0]),
                             min_clearance=dist(xo), energy=E(res.lam), wall_time=wt,
                             obstacle_history=res.history.task_values[1][:, 0, 0]))
    write_json(args.name, out)
    print(json.dumps({k: {kk: vv for kk, vv in v.items() if not isinstance(vv, torch.Tensor)} if isinstance(v, dict) else v
                      for k, v in out.items()}), flush=True)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(xb[:, 0], xb[:, 1], "tab:blue", label="end point > energy")
    ax.plot(xo[:, 0], xo[:, 1], "tab:green", label="end point > obstacle > energy")
    ax.add_patch(plt.Circle(tuple(c), radius, color="tab:red", alpha=0.4))
    ax.add_patch(plt.Circle(tuple(c), radius + clearance, color="tab:red", fill=False, ls=":"))
    ax.plot([0, target[0]], [0, target[1]], "k--", lw=0.8, label="straight line")
    ax.plot(0, 0, "ko")
    ax.plot(target[0], target[1], "k*", ms=10)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"hovercraft, d = {basis.d}, r = {radius} m, clearance {clearance} m, gamma_3 = {args.energy_gain:g}")
    ax.legend(fontsize=8)
    save_figure(fig, args.name)


if __name__ == "__main__":
    main()
