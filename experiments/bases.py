"""Issue 7.5: basis type and size vs convergence on a fixed Monte Carlo set (hovercraft).

32 targets y_d = h(x(T)) of smooth random controls (3 random harmonics per
control, not in any tested basis), x0 moving at u = 0.5 m/s, T = 6 s,
dt = 0.1 s (the piece boundaries of the piecewise-constant bases lie on the
step grid).  Single-task algorithm, gain 0.5, lam0 = 0, 200 iterations.
Reports success, iterations and the median per-iteration contraction of
||e_1|| over the converged samples.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/bases.py
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from _common import pyplot, save_figure, setup, write_json
import torchplan as tp

F64 = torch.float64


def targets(hc, N, T, dt, seed=5, amp_scale=1.0):
    g = torch.Generator().manual_seed(seed)
    ref = tp.FourierBasis.for_horizon(2, 3, T)
    amp = amp_scale * torch.tensor([0.3 if o == 0 else 0.06 for o in ref.owner], dtype=F64)
    lam = torch.randn(N, ref.d, dtype=F64, generator=g) * amp
    x0 = torch.zeros(N, 6, dtype=F64)
    x0[:, 3] = 0.5
    return x0, tp.endpoint_map(hc, ref, x0, lam, T, integrator=tp.Integrator(step_size=dt))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--N", type=int, default=32)
    ap.add_argument("--max-iter", type=int, default=200)
    ap.add_argument("--gain", type=float, default=0.5)
    ap.add_argument("--amp", type=float, default=1.0, help="scale of the random target-generating controls")
    ap.add_argument("--name", default="bases")
    args = ap.parse_args()
    setup()
    T, dt = 6.0, 0.1
    hc = tp.Hovercraft()
    x0, y = targets(hc, args.N, T, dt, amp_scale=args.amp)
    configs = [("fourier", k, tp.FourierBasis.for_horizon(2, k, T)) for k in (1, 2, 4)]
    configs += [("legendre", k, tp.LegendreBasis(2, k, T=T)) for k in (2, 4, 8)]
    configs += [("piecewise", k, tp.PiecewiseConstantBasis(2, k, T=T)) for k in (3, 5, 10)]
    rows, hists = [], {}
    for kind, size, basis in configs:
        t0 = time.perf_counter()
        res = tp.plan(hc, basis, [tp.EndpointTask(y)], x0, torch.zeros(args.N, basis.d, dtype=F64), T,
                      gains=(args.gain,), integrator=tp.Integrator(step_size=dt), max_iter=args.max_iter, history=True)
        wt = time.perf_counter() - t0
        conv = res.status == int(tp.Status.CONVERGED)
        H = res.history.error_norm
        rates = []
        for b in torch.nonzero(conv).flatten().tolist():
            h = H[: int(res.iterations[b]) + 1, b]
            if h.numel() > 2 and h[0] > 0:
                rates.append(float((h[-1] / h[0]) ** (1.0 / (h.numel() - 1))))
        it = res.iterations[conv].double()
        row = dict(basis=kind, size=size, d=basis.d, converged=int(conv.sum()), N=args.N,
                   status=[tp.Status(int(s)).name.lower() for s in res.status],
                   iter_median=float(it.median()) if conv.any() else None, iter_max=int(it.max()) if conv.any() else None,
                   rate_median=float(np.median(rates)) if rates else None, wall_time=wt,
                   max_abs_control=basis.controls(res.lam[conv], torch.linspace(0, T, 601, dtype=F64)).abs().amax(dim=(0, 1)) if conv.any() else None)
        rows.append(row)
        hists[f"{kind}-{size}"] = torch.nanmedian(H, dim=1).values.numpy()
        print({k: v for k, v in row.items() if k != "status"}, flush=True)
        write_json(args.name, dict(T=T, dt=dt, gain=args.gain, amp=args.amp, rows=rows))
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.8))
    styles = {"fourier": "-", "legendre": "--", "piecewise": ":"}
    for key, h in hists.items():
        kind = key.split("-")[0]
        ax.semilogy(h, styles[kind], label=key)
    ax.axhline(1e-6, color="k", lw=0.6)
    ax.set_xlabel("iteration")
    ax.set_ylabel("median ||e_1|| over active samples")
    ax.set_title(f"hovercraft, {args.N} fixed targets (amplitude x{args.amp:g}), single-task, gain {args.gain:g}")
    ax.legend(fontsize=7, ncol=3)
    save_figure(fig, args.name + "_convergence")


if __name__ == "__main__":
    main()
