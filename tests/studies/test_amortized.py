"""Warm starts from a solved dataset with the plans' sensitivities (``torchplan/studies/amortized.py``)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import torchplan as tp

from torchplan.studies.amortized import nearest, solve_set, warm_starts
from torchplan.studies.sampling import SamplerConfig, sample_problems

INTEG = tp.Integrator(method="dop853", step_size=15.0)


def test_nearest_is_the_brute_force_argmin_in_standardised_coordinates():
    rng = np.random.default_rng(0)
    data = rng.normal(size=(500, 3)) * np.array([3000.0, 3000.0, 1.0])
    query = rng.normal(size=(50, 3)) * np.array([3000.0, 3000.0, 1.0])
    z = data / data.std(axis=0)
    d = (((query / data.std(axis=0))[:, None, :] - z[None]) ** 2).sum(-1)
    assert (nearest(data, query, chunk=7) == d.argmin(axis=1)).all()


@pytest.mark.parametrize("mode", ["single", "priority"])
def test_a_query_near_a_dataset_problem_starts_from_its_plan_moved_by_the_sensitivity(mode):
    """Held-out problems 1 m and 1 mrad from dataset problems: the first-order start misses the target by at most
    1 % of the neighbour plan's miss (first order: O(dy^2)), and from it every one converges within 3
    evaluations (single) or 5 (priority, Newton steps counted; 2 to 4 measured here: one more leaves room for
    another CPU's rounding), each fewer than its cold start; in priority mode with the neighbour's Lagrangian
    Hessian as ``hessian0`` within 3 (2 measured), never more than without it, and fewer in all."""
    ps = sample_problems(SamplerConfig(), 0, np.arange(6))
    data = solve_set("son-nomoto", ps, mode, sensitivity=True)
    assert data["converged"].all()
    test = sample_problems(SamplerConfig(), 0, np.arange(6))
    test.target = test.target + np.array([1.0, -1.0, 1e-3])
    cold = solve_set("son-nomoto", test, mode)
    pred, _, _ = warm_starts("son-nomoto", data, ps.target, test, mode)
    ship = tp.ShipProblem(variant="son-nomoto")
    miss = lambda lam: (tp.endpoint_map(ship.system, ship.basis, torch.as_tensor(test.x0), torch.as_tensor(lam),  # noqa: E731
                                        1500.0, integrator=INTEG) - torch.as_tensor(test.target)).norm(dim=1)
    assert (miss(pred) <= 1e-2 * miss(data["lam"])).all(), (miss(pred), miss(data["lam"]))  # first order: O(dy^2)
    for newton in ((0, 1) if mode == "priority" else (0,)):
        lam0, spent, H0 = warm_starts("son-nomoto", data, ps.target, test, mode, newton=newton)
        warm = solve_set("son-nomoto", test, mode, lam0=lam0)
        total = warm["evaluations"] + spent
        bound = 3 if mode == "single" else 5
        assert warm["converged"].all() and (total <= bound).all() and (total < cold["evaluations"]).all(), total
        if mode == "priority":
            hess = solve_set("son-nomoto", test, mode, lam0=lam0, hessian0=H0)["evaluations"] + spent
            assert (hess <= 3).all() and (hess <= total).all(), (hess, total)
            if newton == 0:  # here 2 on every sample against up to 4 from the energy's Hessian
                assert hess.sum() < total.sum(), (hess, total)


def test_a_guess_whose_rollout_overflows_misses_by_inf_not_nan():
    """``start_miss``: a finite miss for a sane guess, ``inf`` for one whose rollout overflows (a wild learned
    guess), so a median over both is finite and ranks it last."""
    from torchplan.studies.amortized import start_miss

    ps = sample_problems(SamplerConfig(), 0, np.arange(2))
    lam = np.array(ps.lam0, dtype=np.float64)
    lam[1, 1:] = 1e300  # rudder coefficients that overflow the rollout
    miss = start_miss("son-nomoto", ps, lam)
    assert np.isfinite(miss[0]) and miss[1] == np.inf
