"""Replanning along the way: the ship replans every ``every`` seconds from a disturbed measured state.

A batch of ``B`` disturbance realisations of one problem (the paper's start and target, ``T = 1500 s``, the
rudder series with two full harmonics, :class:`~torchplan.basis.ShipBasis` ``harmonics=2`` at
``omega = 2 pi / T``: closed under time shifts).  The plan of ``[0, T]`` is applied; at each replanning time
``t_k = k every`` (up to ``until``) the true state is disturbed by Gaussian noise of standard deviations
``sigma`` (position, heading, velocities) and measured exactly, and the ship plans again for the rest of the
horizon, ``T - t_k``, from that state, starting from its previous plan shifted to local time
(:func:`~torchplan.planner.shift.shift_coefficients`), with the default rule and tolerances.  After the last
replanning the plan runs undisturbed to ``T``.  The true ship is integrated separately (8th order, 1 s steps)
with the controls each plan applies.

Reported per replanning: the evaluations (median, max over the batch), the converged count, how far the
shifted previous plan would end from the target from the disturbed state (``shifted_miss``), and the
evaluations of the same problems solved from the default ``lam0`` (the cold start); at the end, the miss of the
true end point against the target, replanned and open-loop (the first plan applied throughout with the same
disturbances).
"""
from __future__ import annotations

import math
import time

import numpy as np
import torch

from ..basis import ShipBasis
from ..integrate import Integrator, rollout
from ..planner import plan
from ..planner.shift import shift_coefficients
from ..ship.constants import PAPER
from ..ship.problem import ShipProblem

__all__ = ["SIGMA", "replanning_study", "simulate"]

#: standard deviations of the state disturbance at each replanning: n, e [m], phi [rad], u, v [m/s], r [rad/s]
SIGMA = (5.0, 5.0, 0.01, 0.02, 0.01, 1e-4)
#: the true ship's integration
TRUTH = Integrator(method="dop853", step_size=1.0)


def simulate(system, basis, x: torch.Tensor, lam: torch.Tensor, duration: float) -> torch.Tensor:
    """``(B, n)``: the true state after applying the plans ``lam (B, d)`` (local time) for ``duration`` from ``x``."""
    return rollout(system, basis, x, lam, duration, integrator=TRUTH).x_T


def _stats(v: torch.Tensor, ok: torch.Tensor) -> dict:
    e = v[ok].double()
    return dict(median=float(e.median()) if e.numel() else None, max=float(e.max()) if e.numel() else None)


def replanning_study(variant: str = "son-nomoto", *, B: int = 64, every: float = 60.0, until: float = 1200.0,
                     sigma=SIGMA, seed: int = 0, cold: bool = True, log=print) -> dict:
    """The study of the module docstring; returns a JSON-safe dict (one record per replanning, the final misses)."""
    T = float(PAPER["T"])
    ship = ShipProblem(variant=variant, harmonics=2, omega=2.0 * math.pi / T)
    system, basis = ship.system, ShipBasis(omega=2.0 * math.pi / T, harmonics=2)
    tasks = ship.tasks("priority")
    lam0 = basis.embed(torch.tensor(PAPER["lam0"], dtype=torch.float64)).expand(B, -1)
    x0 = torch.tensor(PAPER["x0"], dtype=torch.float64).expand(B, -1).clone()
    target = torch.tensor(PAPER["target"], dtype=torch.float64)
    gen = torch.Generator().manual_seed(seed)
    noise = torch.tensor(sigma, dtype=torch.float64)
    settings = ship.settings.replace(gains=tuple(ship.gains[:2]))

    def solve(x, start, horizon):
        return plan(system, basis, tasks, x, start, horizon, settings=settings)

    t0 = time.perf_counter()
    first = solve(x0, lam0, T)
    out = dict(variant=variant, B=B, every=every, until=until, sigma=list(sigma), seed=seed, T=T,
               basis=repr(basis), first=dict(converged=int(first.converged.sum()),
                                             evaluations=_stats(first.evaluations, first.converged)),
               replans=[])
    log(f"{variant}: first plan {int(first.converged.sum())}/{B} converged, median "
        f"{out['first']['evaluations']['median']:g} evaluations")
    lam, lam_open = first.lam, first.lam.clone()
    x, x_open = x0, x0.clone()
    t = 0.0
    k = 1
    while k * every <= until + 1e-9:
        x = simulate(system, basis, x, lam, every)
        x_open = simulate(system, basis, x_open, shift_coefficients(basis, lam_open, t, T) if t > 0 else lam_open,
                          every)
        dist = noise * torch.randn(B, len(sigma), generator=gen, dtype=torch.float64)
        x, x_open = x + dist, x_open + dist
        start = shift_coefficients(basis, lam, every, T - t)
        t = k * every
        res = solve(x, start, T - t)
        rec = dict(t=t, horizon=T - t, converged=int(res.converged.sum()), statuses=sorted(set(res.status_labels())),
                   evaluations=_stats(res.evaluations, res.converged),
                   shifted_miss=_stats(_miss(system, basis, x, start, T - t, target), torch.ones(B, dtype=torch.bool)))
        if cold:
            c = solve(x, lam0, T - t)
            rec["cold"] = dict(converged=int(c.converged.sum()), evaluations=_stats(c.evaluations, c.converged))
        out["replans"].append(rec)
        log(f"  t = {t:5.0f} s: {rec['converged']}/{B} converged, evaluations median {rec['evaluations']['median']:g} "
            f"max {rec['evaluations']['max']:g}" + (f" (cold: median {rec['cold']['evaluations']['median']:g})"
                                                   if cold else ""))
        lam = torch.where(res.converged[:, None], res.lam, start)  # a failed replanning keeps the previous plan
        k += 1
    x = simulate(system, basis, x, lam, T - t)
    x_open = simulate(system, basis, x_open, shift_coefficients(basis, lam_open, t, T), T - t)
    y, y_open = system.h(x), system.h(x_open)
    out["final"] = dict(replanned=_miss_parts(y, target), open_loop=_miss_parts(y_open, target))
    out["seconds"] = time.perf_counter() - t0
    return out


def _miss(system, basis, x, lam, horizon, target) -> torch.Tensor:
    """``(B,)``: how far the plans ``lam`` from ``x`` end from ``target`` (positions and heading in one norm)."""
    return (system.h(simulate(system, basis, x, lam, horizon)) - target).norm(dim=1)


def _miss_parts(y: torch.Tensor, target: torch.Tensor) -> dict:
    pos = (y[:, :2] - target[:2]).norm(dim=1).numpy()
    head = (y[:, 2] - target[2]).abs().numpy()
    return dict(position_median=float(np.median(pos)), position_max=float(pos.max()),
                heading_median=float(np.median(head)), heading_max=float(head.max()))
