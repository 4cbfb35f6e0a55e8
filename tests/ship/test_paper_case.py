"""The paper's experiment (docs/paper_reproduction.md): convergence, energy, thrust, and an independent scipy check.

Both modes of one variant are solved in one batch (per-sample gains; gamma_2 = 0
is exactly the single-task algorithm, see test_planner).  The solves use the
compiled fused RK4 (``Integrator(compile=True)``, equal to torchdiffeq's rk4 to
~1e-13, see test_fused) to keep the suite short; the default eager torchdiffeq
path solves the same case in test_readme and test_paper.
"""
import math

import numpy as np
import pytest
import torch
import torchplan as tp
from torchplan.ship.problem import PAPER, paper_problem

from ..ship_reference import integrate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=["paper", "son-nomoto"])
def solved(request):
    prob = paper_problem(request.param)
    gains = torch.tensor([[0.08, 0.0], [0.08, 0.04]], dtype=torch.float64)
    res = tp.plan(prob.system, prob.basis, prob.tasks("priority"), prob.x0, prob.lam0, prob.T, gains=gains,
                  integrator=tp.Integrator(compile=True), step="fixed")
    return request.param, prob, res


# The paper case pinned: (single, priority) iterations to ||e1|| <= 1e-6 and rudder energies
# 1/2 int delta^2 dt [rad^2 s] at convergence (dt = 2 s).  The same numbers come out of two
# implementations written outside this package (CasADi, NumPy); a change of the algorithm, the
# basis, the model or the quadrature moves them.
PINNED = {
    "paper": dict(iterations=[269, 269], energy=[102.6609, 102.6346]),
    "son-nomoto": dict(iterations=[268, 298], energy=[2.1872, 1.8189]),
}


def test_both_modes_converge_in_the_pinned_number_of_iterations(solved):
    variant, prob, res = solved
    assert res.status_labels() == ["converged", "converged"]
    assert (res.error_norm <= 1e-6).all()
    assert res.iterations.tolist() == PINNED[variant]["iterations"]


def test_energies_are_pinned_and_thrust_stays_at_300_kN(solved):
    variant, prob, res = solved
    met = prob.metrics(res.lam)
    single, prio = met.energy.tolist()
    assert prio <= single
    # to 1e-4 absolute: the pinned values have four decimals
    for got, want in zip((single, prio), PINNED[variant]["energy"]):
        assert abs(got - want) <= 1e-4, (variant, got, want)
    # thrust barely moves (the Euclidean pseudo-inverse hardly touches a 3e5 N coefficient): 1e-3 N
    assert (met.thrust - 3e5).abs().max().item() < 1e-3, met.thrust


def test_independent_scipy_integration_reaches_target(solved):
    variant, prob, res = solved
    target = np.array(PAPER["target"])
    for k in range(2):
        end = integrate(PAPER["x0"], res.lam[k].numpy(), prob.T, 2 * math.pi / prob.T, variant)
        assert np.linalg.norm(end[:3] - target) < 1e-4
