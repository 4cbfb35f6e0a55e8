"""Plans judged on the continuous system: an independent integration of every converged plan.

The planner meets ``||e_1|| <= tol`` on its own grid and estimates the rest (the half-step check).  This
module checks the claim independently: each plan is integrated by scipy's adaptive ``DOP853``
(``rtol = atol = 1e-12`` by default) on the system's pointwise ``rhs`` in Python floats (no torch, no
generated code), each plan alone, and its end point is compared with the target.

:func:`continuous_misses` returns the misses; :func:`continuous_check` summarises a results table of
:func:`torchplan.ship.batch.solve_batch` (``experiments/discretisation.py``, ``docs/reliability.md``).
"""
from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["continuous_endpoints", "continuous_misses", "continuous_check", "GROUP"]

#: plans per task of :func:`continuous_check`'s workers (each plan is integrated alone: integrated as one ODE
#: with shared steps, the ship's paper-variant plans came out up to 1.3e-6 m off their solo integrations)
GROUP = 1


def continuous_endpoints(system, basis, x0, lam, T: float, *, rtol: float = 1e-12, atol: float = 1e-12,
                         method: str = "DOP853") -> np.ndarray:
    """``x(T) (B, n)`` of the plans ``lam (B, d)`` from ``x0 (B, n)`` by scipy's ``method`` on ``system.rhs``,
    each plan alone (its own steps; NaN where scipy fails)."""
    x0, lam = np.asarray(x0, dtype=float), np.asarray(lam, dtype=float)
    return np.stack([_endpoint_alone(system, basis, x0[i], lam[i], T, rtol=rtol, atol=atol, method=method)
                     for i in range(len(x0))])


def _features(basis, t: float, ops) -> list:
    """The ``d`` features at ``t``: the basis' pointwise definition, else (piecewise-constant) its tensor one."""
    try:
        return basis.feature_list(t, ops)
    except NotImplementedError:
        return basis.features(torch.tensor([float(t)], dtype=torch.float64))[0].tolist()


def _endpoint_alone(system, basis, x0, lam, T, *, rtol, atol, method="DOP853") -> np.ndarray:
    """One plan in Python floats (:data:`torchplan.systems.symbolic.MATH`)."""
    from scipy.integrate import solve_ivp

    from ..systems.symbolic import MATH

    lam = [float(v) for v in lam]
    owner, m = basis.owner, basis.m

    def f(t, x):
        ph = _features(basis, t, MATH)
        u = [0.0] * m
        for j, k in enumerate(owner):
            u[k] += lam[j] * float(ph[j])
        return [float(v) for v in system.rhs(list(x), u, MATH)]

    sol = solve_ivp(f, (0.0, float(T)), np.asarray(x0, dtype=float), method=method, rtol=rtol, atol=atol)
    return sol.y[:, -1] if sol.success else np.full(len(x0), np.nan)


def continuous_misses(system, basis, x0, lam, target, T: float, *, rtol: float = 1e-12, atol: float = 1e-12,
                      method: str = "DOP853") -> np.ndarray:
    """``||h(x(T)) - target|| (B,)`` on the continuous system for ``x0 (B, n)``, ``lam (B, d)``, ``target (B, r)``
    (``method``: scipy's ``solve_ivp`` method)."""
    x0, lam, target = (np.asarray(a, dtype=float) for a in (x0, lam, target))
    xs = continuous_endpoints(system, basis, x0, lam, T, rtol=rtol, atol=atol, method=method)
    y = system.h(torch.as_tensor(xs, dtype=torch.float64)).numpy()
    return np.linalg.norm(y - target, axis=1)


def _second_opinion(d: dict, i: int, problem_for, rtol: float) -> dict:
    """A row that misses in DOP853, integrated again by scipy's implicit ``Radau`` (a trajectory near a
    singularity of the model, e.g. the ship at almost zero speed, can defeat the explicit method's step
    control): ``miss_radau`` [m]."""
    prob = problem_for(d["variant"][i], float(d["T"][i]))
    m = continuous_misses(prob.system, prob.basis, [d["x0"][i]], [d["lam"][i]], [d["target"][i]], float(d["T"][i]),
                          rtol=max(rtol, 1e-12), atol=max(rtol, 1e-12), method="Radau")[0]
    return dict(miss_radau=float(m), radau_rtol=max(rtol, 1e-12))


_JOB = None  # (problem_for, table columns, rtol, atol, problem cache) of the running continuous_check


def _check_chunk(chunk) -> dict:
    problem_for, d, rtol, atol, cache = _JOB
    key, idx = chunk
    if key not in cache:
        cache[key] = problem_for(*key)
    prob = cache[key]
    miss = continuous_misses(prob.system, prob.basis, [d["x0"][i] for i in idx], [d["lam"][i] for i in idx],
                             [d["target"][i] for i in idx], key[1], rtol=rtol, atol=atol)
    return {i: float(v) for i, v in zip(idx, miss)}


def continuous_check(table, problem_for, *, tol: float, rtol: float = 1e-12, atol: float = 1e-12,
                     progress: bool = False, workers: int = 1) -> dict:
    """Every ``converged`` row of a results table (a ``pyarrow.Table`` or its ``to_pydict()``) integrated on the
    continuous system; ``problem_for(variant, T)`` gives the row's problem (its ``system`` and ``basis``).

    ``workers``: forked processes sharing the rows (POSIX).  Returns per mode: ``checked``, ``within_tol``
    (rows whose continuous miss is ``<= tol``), ``miss_max``, ``miss_median`` [m], the rows that miss
    (``problem_id``, ``miss``, and ``miss_radau``: the same plan by scipy's implicit Radau at
    ``max(rtol, 1e-12)``, a second opinion), and ``within_tol_radau`` (how many of those Radau puts
    within ``tol``).
    """
    d = table if isinstance(table, dict) else table.to_pydict()
    out: dict = {}
    rows = [i for i, s in enumerate(d["status"]) if s == "converged"]
    groups = {}
    for i in rows:
        groups.setdefault((d["variant"][i], float(d["T"][i])), []).append(i)
    chunks = [(key, idx[k:k + GROUP]) for key, idx in groups.items() for k in range(0, len(idx), GROUP)]
    global _JOB
    _JOB = (problem_for, d, rtol, atol, {})
    misses = {}
    try:
        if workers > 1:  # forked workers inherit _JOB (the user's problem_for need not be picklable)
            import multiprocessing

            with multiprocessing.get_context("fork").Pool(workers) as pool:
                done = pool.imap(_check_chunk, chunks, chunksize=4)
                if progress:
                    from tqdm.auto import tqdm

                    done = tqdm(done, total=len(chunks), desc="continuous check", unit="chunk")
                for part in done:
                    misses.update(part)
        else:
            for c in chunks:
                misses.update(_check_chunk(c))
    finally:
        _JOB = None
    for mode in dict.fromkeys(d["mode"]):
        idx = [i for i in rows if d["mode"][i] == mode]
        v = np.array([misses[i] for i in idx], dtype=float)
        bad = [dict(problem_id=int(d["problem_id"][i]), miss=misses[i], **_second_opinion(d, i, problem_for, rtol))
               for i in idx if not misses[i] <= tol]
        out[mode] = dict(checked=len(idx), within_tol=int(np.sum(v <= tol)),
                         within_tol_radau=sum(b["miss_radau"] <= tol for b in bad),
                         miss_max=float(np.max(v)) if v.size else math.nan,
                         miss_median=float(np.median(v)) if v.size else math.nan, missing=bad)
    return out
