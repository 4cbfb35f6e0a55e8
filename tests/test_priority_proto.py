"""The prototype prioritised SQP rule (``torchplan/priority_proto.py``) on problems with known solutions."""
from __future__ import annotations

import math

import pytest
import torch

import torchplan as tp
from torchplan.jacobian import endpoint_jacobian
from torchplan.priority_proto import CONVERGED, PriorityRule, solve


class Linear(tp.AffineSystem):
    """``x1' = x2 + c u1``, ``x2' = u2`` (output the state): linear, so RK4's end point is affine in ``lam``."""

    n, m, r = 2, 2, 2

    def __init__(self, c: float):
        self.c = c

    def rhs(self, x, u, ops):
        return (x[1] + self.c * u[0], u[1])

    def h(self, x):
        return x


def _affine_map(system, basis, x0, T, integ):
    """``y(lam) = y0 + A lam`` of the discretised end point (exact for a linear system)."""
    lam = torch.zeros(1, basis.d, dtype=torch.float64)
    ep = endpoint_jacobian(system, basis, x0[None], lam, T, integrator=integ)
    return ep.y[0], ep.J[0]


def _kkt(Q, A, b):
    """``argmin 1/2 lam^T Q lam s.t. A lam = b`` (``Q`` SPD) from the KKT system."""
    d, s = Q.shape[0], A.shape[0]
    K = torch.zeros(d + s, d + s, dtype=torch.float64)
    K[:d, :d], K[:d, d:], K[d:, :d] = Q, A.T, A
    return torch.linalg.solve(K, torch.cat([torch.zeros(d, dtype=torch.float64), b]))[:d]


T = 2.0
BASIS = tp.FourierBasis(2, 1, omega=2 * math.pi / T)  # d = 6: (u1: const, sin, cos), (u2: const, sin, cos)
INTEG = tp.Integrator(step_size=0.05)
SIGMA = (0.0, 1.0)  # the energy weighs u2 only: u1's coefficients are held


def test_linear_quadratic_matches_the_kkt_solution_and_holds_the_unweighted_coefficients():
    system = Linear(c=0.5)
    x0 = torch.tensor([0.3, -0.2], dtype=torch.float64)
    target = torch.tensor([[1.0, 0.5], [-0.4, 1.2]], dtype=torch.float64)
    lam0 = torch.tensor([0.2, 0.1, -0.3, 0.0, 0.0, 0.0], dtype=torch.float64)
    tasks = [tp.EndpointTask(target), tp.ControlEnergyTask(SIGMA)]
    out = solve(system, BASIS, tasks, x0.expand(2, -1), lam0, T, INTEG, PriorityRule(tol=1e-10, stationarity_tol=1e-10))
    y0, A = _affine_map(system, BASIS, x0, T, INTEG)
    Q = BASIS.gram(SIGMA, T)
    W = torch.tensor([False, False, False, True, True, True])
    for b in range(2):
        assert int(out["status"][b]) == CONVERGED and not bool(out["freed"][b])
        rhs = target[b] - y0 - A[:, ~W] @ lam0[~W]
        lam_w = _kkt(Q[W][:, W], A[:, W], rhs)
        torch.testing.assert_close(out["lam"][b, W], lam_w, rtol=0, atol=1e-10)
        assert torch.equal(out["lam"][b, ~W], lam0[~W])  # held: not moved at all
        assert float(out["stationarity"][b]) <= 1e-10
        assert int(out["evaluations"][b]) <= 6  # Newton on a quadratic with linear constraints


def test_held_coefficients_are_freed_where_the_primary_needs_them():
    """``x1' = u1``, ``x2' = u2``: with u1's coefficients held, x1 cannot move, so the rule must free them."""

    class Decoupled(Linear):
        def rhs(self, x, u, ops):
            return (self.c * u[0], u[1])

    system = Decoupled(c=1.0)
    x0 = torch.tensor([0.0, 0.0], dtype=torch.float64)
    target = torch.tensor([0.7, -0.3], dtype=torch.float64)
    lam0 = torch.zeros(6, dtype=torch.float64)
    tasks = [tp.EndpointTask(target), tp.ControlEnergyTask(SIGMA)]
    out = solve(system, BASIS, tasks, x0, lam0, T, INTEG, PriorityRule(tol=1e-10, stationarity_tol=1e-10))
    assert int(out["status"][0]) == CONVERGED and bool(out["freed"][0])
    y0, A = _affine_map(system, BASIS, x0, T, INTEG)
    lam = out["lam"][0]
    torch.testing.assert_close(y0 + A @ lam, target, rtol=0, atol=1e-10)
    # only the held coefficient the end point sees moves (u1's constant; its sin/cos integrate to ~0)
    assert abs(float(lam[0]) - 0.7 / T) <= 1e-10 and float(lam[1:3].abs().max()) <= 1e-12
    # the weighted part is the energy minimum given the held values
    W = torch.tensor([False, False, False, True, True, True])
    rows = A[:, W].norm(dim=1) > 1e-12  # u2 acts on x2 only
    rhs = (target - y0 - A[:, ~W] @ lam[~W])[rows]
    torch.testing.assert_close(lam[W], _kkt(BASIS.gram(SIGMA, T)[W][:, W], A[rows][:, W], rhs), rtol=0, atol=1e-10)


@pytest.mark.parametrize("variant, energy", [("son-nomoto", 1.81885), ("paper", 102.6346)])
def test_paper_case_reaches_the_fixed_rules_energy_in_few_evaluations(variant, energy):
    from torchplan.ship.problem import paper_problem

    p = paper_problem(variant)
    out = solve(p.system, p.basis, p.tasks("priority"), p.x0, p.initial_lam(), p.T, tp.Integrator(step_size=2.0))
    assert int(out["status"][0]) == CONVERGED
    assert float(out["energy"][0]) <= 1.0001 * energy
    assert int(out["evaluations"][0]) <= 40
    assert float(out["held_drift"][0, 0]) == 0.0  # the thrust stays at the user's 300 kN
