"""CasADi baseline (torchplan/baseline.py) against torchplan's own end point, Jacobian and update."""
import numpy as np
import pytest
import torch
from torchplan import Integrator, endpoint_jacobian, plan
from torchplan.ship.problem import paper_problem
from torchplan.tasks import ControlEnergyTask, EndpointTask

pytest.importorskip("casadi")
from torchplan.ship.baseline import CasadiShipPlanner  # noqa: E402

f64 = torch.float64


@pytest.fixture(scope="module")
def short():
    pp = paper_problem(T=101.0)  # 51 steps, the last one 1 s
    return pp, CasadiShipPlanner(pp.system, pp.basis, pp.T, 2.0, jit=False)


def test_endpoint_and_jacobian_match_torchdiffeq(short):
    pp, cp = short
    lam = np.array([2.5e5, 0.02, 0.1, -0.05, 0.03])
    y, J = cp.endpoint_jacobian(pp.x0, lam)
    ep = endpoint_jacobian(pp.system, pp.basis, torch.tensor([pp.x0], dtype=f64), torch.tensor(lam[None], dtype=f64), pp.T,
                           integrator=Integrator(step_size=2.0, backend="torchdiffeq"))
    assert cp.steps == 51
    assert np.abs(y - ep.y[0].numpy()).max() / np.abs(y).max() < 1e-12
    assert np.abs(J - ep.J[0].numpy()).max() / np.abs(J).max() < 1e-10


@pytest.mark.parametrize("gains", [(0.08, 0.0), (0.08, 0.04)])
def test_update_and_solve_match_the_planner(short, gains):
    pp, cp = short
    y0, _ = cp.endpoint_jacobian(pp.x0, pp.lam0)
    target = y0 + np.array([5.0, 3.0, 0.02])  # reachable: a few metres off the initial end point
    res = plan(pp.system, pp.basis, [EndpointTask(target), ControlEnergyTask(pp.sigma)], pp.x0, pp.lam0, pp.T,
               gains=gains, max_iter=3, tol=1e-300, step="fixed", integrator=Integrator(step_size=2.0))  # the baseline's RK4
    run = cp.solve(pp.x0, target, pp.lam0, gains, tol=1e-300, max_iter=3)
    assert run.iterations == 3 and int(res.iterations[0]) == 3
    assert np.abs(run.lam - res.lam[0].numpy()).max() / np.abs(run.lam).max() < 1e-9
    assert np.abs(run.lam - np.array(pp.lam0)).max() > 1e-3  # the update did something
