"""Amortized planning: warm starts from a solved dataset with the plans' sensitivities.

A dataset of ``N`` problems from the Monte Carlo distribution (:class:`~torchplan.studies.sampling.SamplerConfig`)
is solved once with the defaults, and every converged plan's sensitivity is computed
(:meth:`~torchplan.result.PlanResult.sensitivity`: ``dlam*/d y_d`` and, in priority mode, the Lagrangian
Hessian).  A held-out problem then starts from its nearest solved neighbour (standardised target
offsets), moved by the neighbour's sensitivity, ``lam_n + S_n (y_q - y_n)``; in priority mode followed by
``newton`` KKT Newton steps with the neighbour's Hessian (:func:`~torchplan.planner.replan.newton_corrections`);
then the planner runs from there with the defaults, in priority mode with its quasi-Newton model started at the
neighbour's Lagrangian Hessian (``hessian0`` of :func:`~torchplan.planner.plan`, as :func:`~torchplan.planner.replan`
does; the study also measures the start from the objective's Hessian).  Evaluations count the Newton steps and the planner's;
the dataset's cost (its solves and the sensitivities) is reported beside them.
"""
from __future__ import annotations

import time

import numpy as np
import torch

from ..integrate import Integrator
from ..jacobian import endpoint_map
from ..planner.replan import newton_corrections
from ..ship.problem import ShipProblem
from .sampling import SamplerConfig, sample_problems
from .summary import ratio_counts

__all__ = ["ship_problems", "solve_set", "k_nearest", "nearest", "neighbour_predictions", "warm_starts", "dataset_and_cold", "evaluation_stats", "start_miss",
           "energy_record", "amortized_study", "learned_study"]


def ship_problems(variant, ps, lam0=None):
    """One batched :class:`~torchplan.ship.problem.ShipProblem` of the problems ``ps`` (one horizon), starting
    at ``lam0`` (``(N, d)``; ``None``: the problems' own)."""
    f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
    return ShipProblem(variant=variant, T=float(ps.T[0]), x0=f(ps.x0), target=f(ps.target),
                       lam0=f(ps.lam0) if lam0 is None else lam0)


def solve_set(variant: str, ps, mode: str, *, lam0=None, hessian0=None, chunk: int = 1024,
              sensitivity: bool = False) -> dict:
    """Solve the problems ``ps`` (one horizon) in ``mode`` with the defaults, in chunks of ``chunk``.

    ``hessian0 (N, d, d)``: the priority rule's first Lagrangian Hessians (:func:`~torchplan.planner.plan`).
    Returns numpy arrays: ``lam (N, d)``, ``converged (N,)``, ``evaluations (N,)``, ``energy (N,)``,
    ``step (N,)`` (the step each plan converged at) and, with ``sensitivity``, ``S (N, d, r)``
    (``dlam*/d y_d``) and ``H (N, d, d)`` (the Lagrangian Hessian, priority mode), plus ``seconds`` (planner)
    and ``sensitivity_seconds``."""
    out: dict = {k: [] for k in ("lam", "converged", "evaluations", "energy", "step", "S", "H")}
    solve_s = sens_s = 0.0
    Q = W = None
    for a in range(0, len(ps), chunk):
        part = _slice(ps, a, a + chunk)
        start = None if lam0 is None else torch.as_tensor(lam0[a:a + chunk], dtype=torch.float64)
        prob = ship_problems(variant, part, start)
        t0 = time.perf_counter()
        H0 = None if hessian0 is None else torch.as_tensor(hessian0[a:a + chunk], dtype=torch.float64)
        res = prob.solve(mode, hessian0=H0)
        solve_s += time.perf_counter() - t0
        out["lam"].append(res.lam.numpy())
        out["converged"].append(res.converged.numpy())
        out["evaluations"].append(res.evaluations.numpy())
        out["energy"].append(res.task_values[1][:, 0].numpy() if len(res.task_values) > 1
                             else np.full(len(res), np.nan))
        out["step"].append(res.info["step_size"].numpy())
        if sensitivity:
            t0 = time.perf_counter()
            S = res.sensitivity(wrt=("target",))  # dlam/d y_d and the Hessian: what the warm starts use
            sens_s += time.perf_counter() - t0
            out["S"].append(S.target.numpy())
            out["H"].append(S.hessian.numpy())
            obj = res.info.get("secondary_objective")
            if obj:
                Q, W = np.asarray(obj["Q"]), np.asarray(obj["weighted"])
    result = {k: np.concatenate(v) for k, v in out.items() if v}
    result.update(seconds=solve_s, sensitivity_seconds=sens_s, Q=Q, W=W)
    return result


def _slice(ps, a, b):
    mask = np.zeros(len(ps), dtype=bool)
    mask[a:b] = True
    return ps.subset(mask)


def k_nearest(data_targets: np.ndarray, query_targets: np.ndarray, k: int, *, chunk: int = 4096) -> np.ndarray:
    """``(M, k)``: the indices of each query's ``k`` nearest dataset targets, nearest first, in coordinates
    standardised by the dataset's spread (``(N, 3)`` and ``(M, 3)``; positions in metres and the heading in
    radians weigh alike)."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= len(data_targets):
        raise ValueError(f"k: expected 1 to {len(data_targets)} neighbours (the dataset's size), got {k!r}")
    scale = data_targets.std(axis=0)
    scale[scale == 0] = 1.0
    D = torch.as_tensor(data_targets / scale)
    out = []
    for a in range(0, len(query_targets), chunk):
        q = torch.as_tensor(query_targets[a:a + chunk] / scale)
        out.append(torch.topk(torch.cdist(q, D), k, dim=1, largest=False, sorted=True).indices.numpy())
    return np.concatenate(out)


def nearest(data_targets: np.ndarray, query_targets: np.ndarray, *, chunk: int = 4096) -> np.ndarray:
    """``(M,)``: the index of each query's nearest dataset target (:func:`k_nearest` with ``k = 1``)."""
    return k_nearest(data_targets, query_targets, 1, chunk=chunk)[:, 0]


def neighbour_predictions(data: dict, data_targets: np.ndarray, targets: np.ndarray, k: int):
    """``(nb (M, k), lam (M, k, d))``: for each target of ``targets (M, r)`` its ``k`` nearest converged plans of
    ``data`` (:func:`solve_set` with ``sensitivity=True``; rows without a finite sensitivity left out), nearest
    first (:func:`k_nearest`), and each moved by its sensitivity, ``lam_n + S_n (y_q - y_n)``."""
    ok = data["converged"] & np.isfinite(data["S"]).all(axis=(1, 2))
    idx_ok = np.nonzero(ok)[0]
    nb = idx_ok[k_nearest(data_targets[idx_ok], targets, k)]  # (M, k)
    M, r = targets.shape
    dy = (targets[:, None, :] - data_targets[nb]).reshape(M * k, r)
    lam = data["lam"][nb] + np.einsum("mdr,mr->md", data["S"][nb].reshape(M * k, -1, r), dy).reshape(M, k, -1)
    return nb, lam


def warm_starts(variant: str, data: dict, data_targets, test_ps, mode: str, *, newton: int = 0):
    """``(lam0 (M, d), newton evaluations (M,), hessian0 (M, d, d))``: the first-order starts of the held-out
    problems ``test_ps`` from their nearest converged dataset plans (``data``: :func:`solve_set` with
    ``sensitivity=True``) and those plans' Lagrangian Hessians (NaN in single mode)."""
    nb, lam = neighbour_predictions(data, data_targets, test_ps.target, 1)
    nb, lam = nb[:, 0], lam[:, 0]
    spent = np.zeros(len(test_ps), dtype=np.int64)
    if mode == "priority" and newton > 0:
        prob = ship_problems(variant, test_ps)
        lam_t = torch.as_tensor(lam)
        for h in np.unique(data["step"][nb]):
            sel = np.nonzero(data["step"][nb] == h)[0]
            H = torch.as_tensor(data["H"][nb][sel])
            lam_t[sel] = newton_corrections(prob.system, prob.basis, torch.as_tensor(test_ps.x0[sel]), lam_t[sel],
                                            float(test_ps.T[0]), torch.as_tensor(test_ps.target[sel]),
                                            integrator=Integrator(method="dop853", step_size=float(h)),
                                            Q=torch.as_tensor(data["Q"]), weighted=torch.as_tensor(data["W"]),
                                            hessian=H, steps=newton)
            spent[sel] = newton
        lam = lam_t.numpy()
    return lam, spent, data["H"][nb]


def dataset_and_cold(variant: str, data_ps, test_ps, mode: str, *, chunk: int = 1024, log=print):
    """``(data, cold, record)``: the dataset ``data_ps`` solved in ``mode`` with its sensitivities
    (:func:`solve_set`), the held-out problems ``test_ps`` solved cold, and the dataset's record (``n``,
    ``converged``, the planner's and the sensitivities' seconds, the median evaluations)."""
    t0 = time.perf_counter()
    data = solve_set(variant, data_ps, mode, chunk=chunk, sensitivity=True)
    log(f"{variant} {mode}: dataset {int(data['converged'].sum())}/{len(data_ps)} converged, "
        f"{time.perf_counter() - t0:.0f} s")
    cold = solve_set(variant, test_ps, mode, chunk=chunk)
    record = dict(converged=int(data["converged"].sum()), n=len(data_ps), solve_seconds=data["seconds"],
                  sensitivity_seconds=data["sensitivity_seconds"],
                  evaluations_median=float(np.median(data["evaluations"])))
    return data, cold, record


def evaluation_stats(evals: np.ndarray, conv: np.ndarray) -> dict:
    """``converged``, ``n`` and the ``median``, ``p90`` and ``mean`` of ``evals (M,)`` over the converged samples
    ``conv (M,)`` (``None`` where none converged)."""
    e = evals[conv]
    return dict(converged=int(conv.sum()), n=int(len(conv)),
                median=float(np.median(e)) if len(e) else None,
                p90=float(np.quantile(e, 0.9)) if len(e) else None, mean=float(e.mean()) if len(e) else None)


def energy_record(warm: dict, cold: dict) -> dict:
    """How the warm plans' energies compare with the cold plans' (the samples both converged), and where their
    thrusts (the first coefficient) ended: ``energy_compared``; ``energy_within_1pct`` (``|E_w / E_c - 1| <=
    0.01``), ``energy_at_most_1pct_above`` (``E_w <= 1.01 E_c``), ``energy_more_than_1pct_below``;
    ``energy_ratio_median``, ``energy_ratio_max``; ``thrust_as_cold`` (the same thrust to ``1e-9`` relative);
    ``thrust_warm_kN``, ``thrust_cold_kN``: the 5, 50 and 95 % quantiles."""
    both = warm["converged"] & cold["converged"]
    r = warm["energy"][both] / cold["energy"][both]
    tw, tc = warm["lam"][both, 0], cold["lam"][both, 0]
    q = [0.05, 0.5, 0.95]
    c = ratio_counts(r)
    return dict(energy_compared=int(both.sum()), energy_within_1pct=c["within"],
                energy_at_most_1pct_above=c["at_most_above"], energy_more_than_1pct_below=c["more_than_below"],
                energy_ratio_median=c["median"], energy_ratio_max=float(r.max()) if len(r) else None,
                thrust_as_cold=int((np.abs(tw - tc) <= 1e-9 * np.abs(tc)).sum()),
                thrust_warm_kN=(np.quantile(tw, q) / 1e3).tolist() if len(r) else None,
                thrust_cold_kN=(np.quantile(tc, q) / 1e3).tolist() if len(r) else None)


def amortized_study(variant: str, *, n_data: int, n_test: int, seed: int = 0, test_seed: int = 777,
                    modes=("single", "priority"), newton=(0, 1, 2, 3), chunk: int = 1024, log=print) -> dict:
    """The study of the module docstring for one ship variant: per mode, the cold start (the defaults'
    ``lam0``) and the sensitivity warm starts with each number of Newton steps on the same ``n_test``
    held-out problems, against a dataset of ``n_data`` problems (both from :class:`SamplerConfig` defaults,
    seeds ``seed`` and ``test_seed``).  Energies are compared with the cold-start plan's (priority mode).  In
    priority mode every ``newton`` count runs with ``hessian0`` (key ``"k"``), and ``newton[0]`` also without it
    (key ``"k-objective"``: the rule's quasi-Newton model started at the energy's Hessian)."""
    cfg = SamplerConfig()
    data_ps = sample_problems(cfg, seed, np.arange(n_data))
    test_ps = sample_problems(cfg, test_seed, np.arange(n_test))
    out = dict(variant=variant, n_data=n_data, n_test=n_test, seed=seed, test_seed=test_seed, modes={})
    for mode in modes:
        data, cold, dataset = dataset_and_cold(variant, data_ps, test_ps, mode, chunk=chunk, log=log)
        rec = dict(dataset=dataset, cold=evaluation_stats(cold["evaluations"], cold["converged"]), warm={})
        runs = ([(k, True) for k in newton] + [(newton[0], False)]) if mode == "priority" else [(0, False)]
        for k, with_h in runs:
            t1 = time.perf_counter()
            lam0, spent, H0 = warm_starts(variant, data, data_ps.target, test_ps, mode, newton=k)
            lookup = time.perf_counter() - t1
            warm = solve_set(variant, test_ps, mode, lam0=lam0, hessian0=H0 if with_h else None, chunk=chunk)
            total = warm["evaluations"] + spent
            key = str(k) if with_h or mode != "priority" else f"{k}-objective"
            rec["warm"][key] = dict(**evaluation_stats(total, warm["converged"]), newton=k, hessian0=with_h,
                                    lookup_and_newton_seconds=lookup, solve_seconds=warm["seconds"],
                                    **energy_record(warm, cold))
            log(f"  {key}: {rec['warm'][key]}")
        out["modes"][mode] = rec
    return out


def start_miss(variant: str, ps, lam: np.ndarray, step: float = 15.0) -> np.ndarray:
    """``(M,)``: how far the guesses ``lam`` end from the problems' targets (one norm, metres and radians); ``inf``
    for a guess whose rollout does not stay finite (a wild learned guess), so that medians and quantiles rank it
    last instead of turning NaN."""
    prob = ship_problems(variant, ps)
    y = endpoint_map(prob.system, prob.basis, torch.as_tensor(ps.x0), torch.as_tensor(lam), prob.T,
                     integrator=Integrator(method="dop853", step_size=step))
    miss = (y - torch.as_tensor(ps.target)).norm(dim=1).numpy()
    return np.where(np.isfinite(miss), miss, np.inf)


def learned_study(variant: str, *, n_data: int, n_test: int, seed: int = 0, test_seed: int = 777,
                  modes=("single", "priority"), sobolev=(0.0, 1.0), epochs: int = 2000, chunk: int = 1024,
                  log=print) -> dict:
    """The learned warm start against the lookup, on the problems of :func:`amortized_study`: per mode, the MLP
    ``(x0, target, T) -> lam0`` (:func:`~torchplan.studies.warmstart_mlp.train`, its defaults) fitted to the
    converged dataset plans, with each weight of ``sobolev`` on the plans' sensitivities as derivative targets
    (0: the plain fit), and the nearest plan moved by its sensitivity; each start's median miss of the target
    before the planner, and the planner's evaluations from it (the defaults; the lookup with ``hessian0`` in
    priority mode, as :func:`amortized_study`)."""
    from .warmstart_mlp import features, train

    cfg = SamplerConfig()
    data_ps = sample_problems(cfg, seed, np.arange(n_data))
    test_ps = sample_problems(cfg, test_seed, np.arange(n_test))
    out = dict(variant=variant, n_data=n_data, n_test=n_test, seed=seed, test_seed=test_seed, epochs=epochs,
               modes={})
    for mode in modes:
        data = solve_set(variant, data_ps, mode, chunk=chunk, sensitivity=True)
        ok = data["converged"] & np.isfinite(data["S"]).all(axis=(1, 2))
        rec = {}
        lam0, _, H0 = warm_starts(variant, data, data_ps.target, test_ps, mode)
        warm = solve_set(variant, test_ps, mode, lam0=lam0, hessian0=H0 if mode == "priority" else None, chunk=chunk)
        rec["nearest_sensitivity"] = dict(**evaluation_stats(warm["evaluations"], warm["converged"]),
                                          miss_median=float(np.median(start_miss(variant, test_ps, lam0))))
        z = features(data_ps.x0[ok], data_ps.target[ok], data_ps.T[ok])
        for beta in sobolev:
            t0 = time.perf_counter()
            fit = train(z, torch.as_tensor(data["lam"][ok]), epochs=epochs, seed=seed,
                        jacobian=torch.as_tensor(data["S"][ok]) if beta > 0 else None, sobolev=beta)
            seconds = time.perf_counter() - t0
            guess = fit.model.predict(test_ps.x0, test_ps.target, test_ps.T)
            warm = solve_set(variant, test_ps, mode, lam0=guess, chunk=chunk)
            rec[f"mlp_sobolev_{beta:g}"] = dict(**evaluation_stats(warm["evaluations"], warm["converged"]),
                                                miss_median=float(np.median(start_miss(variant, test_ps, guess))),
                                                val_loss=fit.val_loss[-1], train_seconds=seconds, sobolev=beta)
            log(f"{variant} {mode} sobolev {beta:g}: {rec[f'mlp_sobolev_{beta:g}']}")
        log(f"{variant} {mode} nearest + sensitivity: {rec['nearest_sensitivity']}")
        out["modes"][mode] = rec
    return out
