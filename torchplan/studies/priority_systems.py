"""The step rules in priority mode (end point > control energy) on systems other than the ship.

``step="priority"`` (``torchplan/planner/rules/priority.py``) against ``"adaptive"`` and ``"fixed"``
(``docs/beyond_the_paper.md``, ``experiments/results/priority_systems.json``).  A case is a dict
(``system``, ``basis``, ``integrator``, ``T``, ``x0 (N, n)``, ``target (N, r)``, ``lam_star (N, d)`` (the controls
whose end points the targets are), ``lam0 (N, d)``, ``gains``, ``sigma`` (energy weights)); :func:`hovercraft_case`
builds the hovercraft's.

Every plan is checked independently of the rules: the end-point error of a fresh rollout and the first-order
stationarity of the energy on the end-point manifold, ``||Z^T g|| / ||g_W||`` (:func:`stationarity`), with ``Z`` an
orthonormal basis (SVD) of the null space of the end-point Jacobian over the coefficients ``W`` the energy weighs
(the held ones fixed) and ``g = Q lam``.  "Both levels" (:func:`summary`) means ``converged`` and that stationarity
``<= STAT_TOL``.  The priority rule refuses a secondary that weighs no more coefficients than the primary has rows
(:func:`refusals`).
"""
from __future__ import annotations

import time

import numpy as np
import torch

from ..jacobian import endpoint_jacobian, endpoint_map
from ..planner import plan
from ..tasks import ControlEnergyTask, EndpointTask
from .hovercraft import mc_problems
from .summary import percentile

__all__ = ["STEPS", "STAT_TOL", "MAX_ITER", "hovercraft_case", "stationarity", "run_case", "refusals", "summary"]

F64 = torch.float64
STEPS = ("priority", "adaptive", "fixed")
STAT_TOL = 1e-6
MAX_ITER = 300


def hovercraft_case(*, output: str = "pose", sigma=(1.0, 1.0), N: int = 64, T: float = 5.0, dt: float = 0.1) -> dict:
    """The problems of the hovercraft Monte Carlo (:func:`torchplan.studies.hovercraft.mc_problems`: same seed,
    scales and start), ``lam0 = 0``, gains ``(0.5, 0.02)``, energy weights ``sigma``."""
    system, basis, integrator, x0, lam_star, y = mc_problems(N, T, dt, output=output)
    return dict(system=system, basis=basis, integrator=integrator, T=T, x0=x0, target=y, lam_star=lam_star,
                lam0=torch.zeros(N, basis.d, dtype=F64), gains=(0.5, 0.02), sigma=tuple(sigma))


def stationarity(system, basis, x0, lam, T: float, integrator, Q, weighted) -> torch.Tensor:
    """``||Z^T g|| / ||g_W|| (B,)`` for the plans ``lam (B, d)`` from ``x0 (B, n)``: ``Z`` the null space of
    ``J1[:, W]`` (the end-point Jacobian's columns ``weighted (d,)``, bool; SVD, rank from the singular values above
    ``1e-10`` of the largest), ``g = (Q lam)_W`` (``Q (d, d)``, symmetric); the coefficients outside ``W`` stay
    fixed."""
    J = endpoint_jacobian(system, basis, x0, lam, T, integrator=integrator).J[:, :, weighted]
    g = (lam @ Q)[:, weighted]
    _, S, Vh = torch.linalg.svd(J, full_matrices=True)
    rank = (S > 1e-10 * S[:, :1]).sum(1)
    out = torch.empty(lam.shape[0], dtype=lam.dtype)
    for b in range(lam.shape[0]):
        Z = Vh[b, int(rank[b]):, :].T
        out[b] = (Z.T @ g[b]).norm() / g[b].norm().clamp_min(1e-300)
    return out


def run_case(case: dict, step: str, *, max_iter: int = MAX_ITER) -> dict:
    """``case`` planned end point > energy with the rule ``step`` (the half-step check off: the discrete problem).
    Returns ``step``, ``wall_time``, per sample ``status``, ``iterations``, ``evaluations``, ``endpoint_error`` (a
    fresh rollout), ``stationarity`` (:func:`stationarity`), ``energy`` and ``energy_star`` (of ``lam_star``), the
    plans ``lam``, the number of ``held`` coefficients and the rule's ``rule_info`` (``stationarity``, ``freed``,
    ``held_drift`` where it reports them)."""
    system, basis, T, integrator = case["system"], case["basis"], case["T"], case["integrator"]
    Q = basis.gram(list(case["sigma"]), T)
    weighted = Q.abs().sum(1) > 0
    t0 = time.perf_counter()
    res = plan(system, basis, [EndpointTask(case["target"]), ControlEnergyTask(list(case["sigma"]))], case["x0"],
               case["lam0"], T, gains=case["gains"], step=step, max_iter=max_iter, integrator=integrator,
               discretisation_tol=float("inf"))
    wall = time.perf_counter() - t0
    err = (endpoint_map(system, basis, case["x0"], res.lam, T, integrator=integrator) - case["target"]).norm(dim=1)
    info = {k: res.info[k] for k in ("stationarity", "freed", "held_drift")
            if isinstance(res.info.get(k), torch.Tensor)}
    return dict(step=step, wall_time=wall, status=res.status_labels(), iterations=res.iterations,
                evaluations=res.evaluations, endpoint_error=err,
                stationarity=stationarity(system, basis, case["x0"], res.lam, T, integrator, Q, weighted),
                energy=0.5 * ((res.lam @ Q) * res.lam).sum(1),
                energy_star=0.5 * ((case["lam_star"] @ Q) * case["lam_star"]).sum(1),
                held=int((~weighted).sum()), lam=res.lam, rule_info=info)


def refusals() -> list[dict]:
    """What the priority rule refuses on the hovercraft: per (output, energy weights) of
    ``(pose, (1, 0))``, ``(pose, (0, 1))``, ``(position, (0, 1))`` whether a 5-step plan of 2 problems raised (and
    its message) or ran (and its statuses)."""
    out = []
    for output, sigma in (("pose", (1.0, 0.0)), ("pose", (0.0, 1.0)), ("position", (0.0, 1.0))):
        c = hovercraft_case(output=output, sigma=sigma, N=2)
        try:
            res = plan(c["system"], c["basis"], [EndpointTask(c["target"]), ControlEnergyTask(list(sigma))], c["x0"],
                       c["lam0"], c["T"], gains=c["gains"], step="priority", max_iter=5, integrator=c["integrator"],
                       discretisation_tol=float("inf"))
            out.append(dict(output=output, sigma=list(sigma), refused=False, statuses=res.status_labels()))
        except ValueError as exc:
            out.append(dict(output=output, sigma=list(sigma), refused=True, error=str(exc)))
    return out


def summary(run: dict) -> dict:
    """Counts and medians of one :func:`run_case` result (tensors or the lists of its JSON file): ``N``,
    ``converged``, ``both`` (converged and stationarity ``<= STAT_TOL``), ``freed`` (held coefficients freed; ``None``
    where the rule does not report it), ``statuses``, evaluations median / p90, stationarity median / max and the
    median ``energy / energy_star`` over the converged plans, ``wall``."""
    st = list(run["status"])
    conv = np.array([s == "converged" for s in st])
    stat = np.asarray(run["stationarity"], dtype=float)
    ev = np.asarray(run["evaluations"], dtype=float)
    E, Es = np.asarray(run["energy"], dtype=float), np.asarray(run["energy_star"], dtype=float)
    freed = run.get("rule_info", {}).get("freed")
    return dict(N=len(st), converged=int(conv.sum()), both=int((conv & (stat <= STAT_TOL)).sum()),
                freed=None if freed is None else int(np.asarray(freed, dtype=bool).sum()),
                statuses={s: st.count(s) for s in sorted(set(st))},
                ev_median=percentile(ev[conv], 50), ev_p90=percentile(ev[conv], 90),
                stat_median=percentile(stat[conv], 50), stat_max=float(stat[conv].max()) if conv.any() else None,
                energy_ratio=percentile((E / Es)[conv], 50), wall=run["wall_time"])
