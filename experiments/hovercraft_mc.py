"""Issue 7.4: Monte Carlo on the underactuated hovercraft, the planner unchanged.

Random reachable targets: y_d = h(x(T; x0, lam*)) for random lam* (Fourier
basis, 1 harmonic, d = 6).  Single-task and end point > energy run in one
batch (per-sample gains), from lam0 = 0 and a moving start (u = 0.5 m/s).

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/hovercraft_mc.py
"""
from __future__ import annotations

import argparse
import time

import torch

from _common import pyplot, save_figure, setup, write_json
import torchplan as tp

F64 = torch.float64


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--N", type=int, default=64)
    ap.add_argument("--T", type=float, default=5.0)
    ap.add_argument("--dt", type=float, default=0.1)
    ap.add_argument("--max-iter", type=int, default=300)
    args = ap.parse_args()
    setup()
    N, T = args.N, args.T
    hc = tp.Hovercraft()
    basis = tp.FourierBasis.for_horizon(2, 1, T)
    integ = tp.Integrator(step_size=args.dt)
    g = torch.Generator().manual_seed(2024)
    scale = torch.tensor([0.3 if o == 0 else 0.05 for o in basis.owner], dtype=F64)
    lam_star = torch.randn(N, basis.d, dtype=F64, generator=g) * scale
    x0 = torch.zeros(N, 6, dtype=F64)
    x0[:, 3] = 0.5
    y = tp.endpoint_map(hc, basis, x0, lam_star, T, integrator=integ)
    gains = torch.cat([torch.tensor([[0.5, 0.0]], dtype=F64).expand(N, 2), torch.tensor([[0.5, 0.02]], dtype=F64).expand(N, 2)])
    t0 = time.perf_counter()
    res = tp.plan(hc, basis, [tp.EndpointTask(y.repeat(2, 1)), tp.ControlEnergyTask([1.0, 1.0])], x0.repeat(2, 1),
                  torch.zeros(2 * N, basis.d, dtype=F64), T, gains=gains, integrator=integ, max_iter=args.max_iter, history=True)
    wt = time.perf_counter() - t0
    Q = basis.gram([1.0, 1.0], T)
    E = 0.5 * ((res.lam @ Q) * res.lam).sum(1)
    E_star = 0.5 * ((lam_star @ Q) * lam_star).sum(1)
    out = dict(N=N, T=T, dt=args.dt, wall_time=wt, y=y, lam_star=lam_star, energy_star=E_star, modes={})
    for k, mode in enumerate(("single", "priority")):
        sl = slice(k * N, (k + 1) * N)
        st = res.status[sl]
        conv = st == int(tp.Status.CONVERGED)
        out["modes"][mode] = dict(status=[tp.Status(int(s)).name.lower() for s in st], iterations=res.iterations[sl],
                                  converged=int(conv.sum()), energy=E[sl], error_norm=res.error_norm[sl],
                                  iter_median=float(res.iterations[sl][conv].double().median()) if conv.any() else None,
                                  iter_max=int(res.iterations[sl][conv].max()) if conv.any() else None,
                                  energy_ratio_median=float((E[sl][conv] / E_star[conv]).median()) if conv.any() else None)
        print(mode, {kk: v for kk, v in out["modes"][mode].items() if not isinstance(v, (list, torch.Tensor))}, flush=True)
    write_json("hovercraft_mc", out)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    H = res.history.error_norm.numpy()
    for k, (mode, c) in enumerate((("single", "tab:blue"), ("priority", "tab:orange"))):
        for b in range(k * N, (k + 1) * N):
            ax.semilogy(H[:, b], color=c, alpha=0.25, lw=0.8, label=mode if b == k * N else None)
    ax.axhline(1e-6, color="k", ls=":", lw=0.8)
    ax.set_xlabel("iteration")
    ax.set_ylabel("||e_1||")
    ax.set_title(f"hovercraft, {N} random reachable targets (T = {T:g} s)")
    ax.legend()
    save_figure(fig, "hovercraft_mc")


if __name__ == "__main__":
    main()
