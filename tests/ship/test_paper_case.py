"""The paper's experiment (docs/method.md): convergence, energy, thrust, and an independent scipy check.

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
                  integrator=tp.Integrator(compile=True))
    return request.param, prob, res


def test_both_modes_converge_under_500_iterations(solved):
    variant, prob, res = solved
    assert res.status_labels() == ["converged", "converged"]
    assert (res.error_norm <= 1e-6).all()
    assert (res.iterations < 500).all(), res.iterations


def test_priority_uses_less_energy_and_keeps_thrust(solved):
    variant, prob, res = solved
    met = prob.metrics(res.lam)
    single, prio = met.energy.tolist()
    assert prio <= single
    assert torch.allclose(met.thrust, torch.full((2,), 3e5, dtype=torch.float64), rtol=0.01)


def test_independent_scipy_integration_reaches_target(solved):
    variant, prob, res = solved
    target = np.array(PAPER["target"])
    for k in range(2):
        end = integrate(PAPER["x0"], res.lam[k].numpy(), prob.T, 2 * math.pi / prob.T, variant)
        assert np.linalg.norm(end[:3] - target) < 1e-4
