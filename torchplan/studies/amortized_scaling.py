"""How warm starts from a dataset scale with its size, and what a given number of evaluations asks of them.

:func:`scaling_study` solves one dataset of ``max(sizes)`` Monte Carlo problems with its sensitivities
(:func:`~torchplan.studies.amortized.solve_set`) and warm-starts the same held-out problems from its first
``N`` rows, for each ``N`` of ``sizes`` (the nearest converged plan moved by its sensitivity, in priority
mode with its Lagrangian Hessian as ``hessian0``: :func:`~torchplan.studies.amortized.warm_starts`).  Per
``N`` it records the start's miss of the target before the planner and the planner's evaluations from it.

The planner's steps converge quadratically: from a miss ``e`` the next evaluation misses by about
``c e^2``.  :func:`contraction` measures ``c`` on the warm starts' histories.  A start converges at its
``k``-th evaluation (the start's own counted) when ``c^(2^(k-1) - 1) e^(2^(k-1)) <= tol``, so ``k``
evaluations ask for a start miss below ``(tol / c^(2^(k-1) - 1))^(1 / 2^(k-1))``.  The first-order start's
miss is second order in the neighbour distance, ``~ N^(-2/3)`` for three target coordinates; the study fits
the exponent on its sizes and extrapolates the dataset size whose median start miss meets that bound.
(The bound is the primary level's; in priority mode the secondary level must converge as well.)
"""
from __future__ import annotations

import numpy as np
import torch

from .amortized import dataset_and_cold, evaluation_stats, ship_problems, solve_set, start_miss, warm_starts
from .sampling import SamplerConfig, sample_problems

__all__ = ["contraction", "miss_for_evaluations", "scaling_study"]


def contraction(error_norm, *, lo: float = 1e-3, hi: float = 50.0) -> np.ndarray:
    """The ratios ``e_{k+1} / e_k^2`` of consecutive accepted passes' ``||e1||`` (``error_norm (B, passes)``,
    NaN after a sample's last pass) where ``lo < e_k < hi`` (below ``lo`` the next miss is rounding, above
    ``hi`` the step is not yet in its quadratic region)."""
    E = np.asarray(error_norm, dtype=np.float64)
    a, b = E[:, :-1], E[:, 1:]
    keep = np.isfinite(a) & np.isfinite(b) & (a > lo) & (a < hi) & (b > 0) & (b < a)
    return b[keep] / a[keep] ** 2


def miss_for_evaluations(k: int, c: float, tol: float) -> float:
    """The largest start miss from which quadratic steps ``e -> c e^2`` meet ``tol`` at the ``k``-th evaluation
    (``k >= 2``; the start's own evaluation is the first)."""
    if k < 2:
        raise ValueError(f"k: at least 2 evaluations (the start's and one after a step), got {k}")
    m = 2 ** (k - 1)
    return float((tol / c ** (m - 1)) ** (1.0 / m))


def scaling_study(variant: str, *, sizes=(2500, 5000, 10000, 20000, 40000), n_test: int = 1000, seed: int = 0,
                  test_seed: int = 777, modes=("single", "priority"), goal=None, history: int = 200,
                  tol: float = 1e-6, chunk: int = 1024, log=print) -> dict:
    """The study of the module docstring for one ship variant.  ``goal``: per mode the median number of
    evaluations asked for (default: 2 single, 3 priority); ``history``: how many held-out problems are
    re-solved from the largest dataset's starts with the history on, for :func:`contraction`; ``tol``: the
    planner's (the default).  Energies are compared with each held-out problem's cold-start plan.  On the
    re-solved problems the record also counts those whose end point meets ``tol`` by the goal's evaluation
    (``primary_met_at_goal``) and those that converge at both levels by it (``converged_at_goal``): in priority
    mode the secondary level's convergence can be what the goal waits for."""
    goal = dict(single=2, priority=3) | dict(goal or {})
    sizes = sorted(int(n) for n in sizes)
    cfg = SamplerConfig()
    data_ps = sample_problems(cfg, seed, np.arange(sizes[-1]))
    test_ps = sample_problems(cfg, test_seed, np.arange(n_test))
    out = dict(variant=variant, sizes=sizes, n_test=n_test, seed=seed, test_seed=test_seed, tol=tol, modes={})
    for mode in modes:
        data, cold, dataset = dataset_and_cold(variant, data_ps, test_ps, mode, chunk=chunk, log=log)
        rec = dict(goal=goal[mode], dataset=dataset,
                   cold=evaluation_stats(cold["evaluations"], cold["converged"]), sizes={})
        for n in sizes:
            part = {k: (v[:n] if isinstance(v, np.ndarray) and v.ndim and len(v) == sizes[-1] else v)
                    for k, v in data.items()}
            lam0, _, H0 = warm_starts(variant, part, data_ps.target[:n], test_ps, mode)
            H0 = H0 if mode == "priority" else None
            miss = start_miss(variant, test_ps, lam0)
            bad = ~np.isfinite(miss)  # a start whose rollout leaves the floats: as far as can be
            miss[bad] = np.inf
            warm = solve_set(variant, test_ps, mode, lam0=lam0, hessian0=H0, chunk=chunk)
            conv, ev = warm["converged"], warm["evaluations"]
            row = dict(**evaluation_stats(ev, conv), miss_median=float(np.median(miss)),
                       miss_p90=float(np.quantile(miss, 0.9)), miss_nonfinite=int(bad.sum()), at_goal=int((conv & (ev <= goal[mode])).sum()))
            if mode == "priority":
                both = conv & cold["converged"]
                ratio = warm["energy"][both] / cold["energy"][both]
                row.update(energy_within_1pct=int((np.abs(ratio - 1) <= 0.01).sum()), energy_compared=int(both.sum()))
            rec["sizes"][str(n)] = row
            log(f"  N={n}: {row}")
        # the contraction constant, on the largest dataset's starts
        sub = test_ps.subset(np.arange(n_test) < history)
        prob = ship_problems(variant, sub, torch.as_tensor(lam0[:history]))
        res = prob.solve(mode, history=True, hessian0=None if H0 is None else torch.as_tensor(H0[:history]))
        E = torch.as_tensor(res.history.error_norm).T.numpy()  # (history, evaluations): one column per evaluation
        c = contraction(E)
        k = goal[mode]
        primary = (np.nan_to_num(E[:, :k], nan=np.inf) <= tol).any(axis=1)  # the end point met by evaluation k
        ns = np.array(sizes, dtype=np.float64)
        ms = np.array([rec["sizes"][str(n)]["miss_median"] for n in sizes])
        fit = (ms > 0) & np.isfinite(ms)
        slope = float(np.polyfit(np.log(ns[fit]), np.log(ms[fit]), 1)[0]) if fit.sum() > 1 else None
        rec["contraction"] = dict(samples=int(len(c)), median=None, p10=None, p90=None, miss_for_goal=None,
                                  miss_slope=slope, size_for_goal=None, history=int(len(E)),
                                  primary_met_at_goal=int(primary.sum()),
                                  converged_at_goal=int((res.converged & (res.evaluations <= k)).sum()))
        if len(c):  # none where every start already meets tol
            need = miss_for_evaluations(goal[mode], float(np.median(c)), tol)
            n_need = (float(ns[-1] * (ms[-1] / need) ** (-1.0 / slope)) if slope is not None and slope < 0
                      and ms[-1] > need else float(ns[-1]) if ms[-1] <= need else None)
            rec["contraction"].update(median=float(np.median(c)), p10=float(np.quantile(c, 0.1)),
                                      p90=float(np.quantile(c, 0.9)), miss_for_goal=need, size_for_goal=n_need)
        log(f"  contraction: {rec['contraction']}")
        out["modes"][mode] = rec
    return out
