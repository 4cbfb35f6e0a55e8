"""Is a plan a stationary point of the control energy on the solution set of its end point?

The measure of ``docs/paper_reproduction.md`` ("Stop vs continue"; ``experiments/stationarity.py`` writes
``experiments/results/stationarity.json``): for a plan ``lam (d,)`` with the energy ``E = 1/2 lam^T Q lam``,
``||P1 Q lam|| / ||Q lam||``, the energy gradient ``Q lam`` projected on the null space of the end-point Jacobian
``J1 (r, d)`` (``P1 = I - J1^+ J1``, the Euclidean metric), relative to its norm: 0 at a constrained stationary
point of ``E`` on ``e1 = 0``, 1 where the gradient lies in the null space.
"""
from __future__ import annotations

import math

import torch

__all__ = ["projected_gradient_ratio", "cell_rows"]


def projected_gradient_ratio(system, basis, x0, lam, T: float, *, sigma, dt: float) -> float:
    """``||P1 Q lam|| / ||Q lam||`` of one plan ``lam (d,)`` from ``x0 (n,)`` over the horizon ``T`` [s]:
    ``Q = basis.gram(sigma, T)`` (``sigma (m,)`` or ``(m, m)``), ``J1`` from the variational equations at
    ``Integrator(step_size=dt)``."""
    from ..integrate import Integrator
    from ..jacobian import endpoint_jacobian

    lam = torch.as_tensor(lam, dtype=torch.float64).reshape(1, -1)
    x0 = torch.as_tensor(x0, dtype=torch.float64).reshape(1, -1)
    J = endpoint_jacobian(system, basis, x0, lam, T, integrator=Integrator(step_size=dt)).J[0]
    P1 = torch.eye(J.shape[1], dtype=torch.float64) - torch.linalg.pinv(J) @ J
    g = basis.gram(sigma, T, dtype=torch.float64) @ lam[0]
    return float((P1 @ g).norm() / g.norm())


def cell_rows(cells: list, *, problem_of=None) -> list:
    """One row per converged plan (``stop``: at primary convergence, ``final``: at the end of the run) of every
    cell of ``docs/paper_reproduction_cells.json`` with ``omega = 2 pi / T``: ``cell``, ``variant``, ``dt``,
    ``extra_iterations``, ``reading``, ``algorithm``, ``iterations``, ``error_norm`` and ``P1_Qlam_over_Qlam``
    (:func:`projected_gradient_ratio` at the cell's ``dt`` and ``sigma``).  problem_of(variant): the problem
    (``system``, ``basis``, ``x0``, ``T``); default :func:`torchplan.ship.problem.paper_problem`."""
    if problem_of is None:
        from ..ship.problem import paper_problem as problem_of
    rows = []
    for cell in cells:
        cfg = cell["config"]
        if abs(cfg["omega"] * cfg["T"] - 2 * math.pi) > 1e-9:
            continue  # the omega = 2 pi / T cells only
        prob = problem_of(cfg["variant"])
        for reading in ("stop", "final"):
            for r in cell[reading]:
                if r["status"] != "converged":
                    continue
                ratio = projected_gradient_ratio(prob.system, prob.basis, prob.x0, r["lam"], prob.T, sigma=cfg["sigma"],
                                                 dt=cfg["dt"])
                rows.append(dict(cell=cell["cell"], variant=cfg["variant"], dt=cfg["dt"],
                                 extra_iterations=cfg["extra_iterations"], reading=reading, algorithm=r["algorithm"],
                                 iterations=r["iterations"], error_norm=r["error_norm"], P1_Qlam_over_Qlam=ratio))
    return rows
