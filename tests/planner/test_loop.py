"""The loop's per-sample state (``torchplan/planner/loop.py``): what it hands to the result."""
from __future__ import annotations

import pytest
import torch

import torchplan as tp
from torchplan.sensitivity import step_groups


@pytest.mark.parametrize("small_batch", [0, 8])
@pytest.mark.parametrize("mode", ["single", "priority"])
def test_the_result_keeps_the_end_point_jacobian_at_each_plan(monkeypatch, small_batch, mode):
    """``info["jacobian"] (B, r, d)``: the end-point Jacobian at the returned ``lam`` on the step each plan ended
    at, on the batched and the small path, with the automatic discretisation (its refinement merges it):
    equal to a fresh evaluation to 1e-12 relative (the same kernel, another batch)."""
    from torchplan.planner import small

    monkeypatch.setattr(small, "SMALL_BATCH", small_batch)
    prob = tp.paper_problem("son-nomoto")
    x0 = torch.tensor(prob.x0, dtype=torch.float64).expand(3, -1)
    target = torch.tensor(prob.target, dtype=torch.float64) + torch.tensor([[0.0, 0.0, 0.0], [300.0, -200.0, 0.1],
                                                                            [-500.0, 400.0, -0.2]], dtype=torch.float64)
    ship = tp.ShipProblem(variant="son-nomoto", x0=x0, target=target)
    res = ship.solve(mode)
    assert res.converged.all(), res.status_labels()
    J = res.info["jacobian"]
    assert J.shape == (3, 3, ship.basis.d)
    for sel, integ in step_groups(res):
        fresh = tp.endpoint_jacobian(ship.system, ship.basis, x0[sel], res.lam[sel], ship.T, integrator=integ).J
        assert float((J[sel] - fresh).norm() / fresh.norm()) <= 1e-12
