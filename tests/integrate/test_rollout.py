"""Rollout: torchdiffeq integration against an independent scipy DOP853 solve."""
import math

import numpy as np
import pytest
import torch
import torchplan as tp

from ..helpers import ship_batch
from ..ship_reference import integrate


@pytest.mark.parametrize("variant", ["paper", "son-nomoto"])
def test_rk4_end_point_matches_scipy(variant):
    T = 1500.0
    w = 2 * math.pi / T
    x0, lam = ship_batch(3)
    lam[1, 2] = 0.05
    lam[2] = torch.tensor([2.5e5, -0.01, 0.02, 0.03, -0.02])
    tr = tp.rollout(tp.ContainerShip(variant), tp.ShipBasis(omega=w), x0, lam, T)
    for k in range(3):
        ref = integrate(x0[k].numpy(), lam[k].numpy(), T, w, variant)
        # docs/method.md (numerics): RK4 at dt = 2 s is within ~1e-6 m of an adaptive solve on the paper case
        assert np.abs(tr.x_T[k, :3].numpy() - ref[:3]).max() < 1e-4
        assert np.abs(tr.x_T[k, 3:].numpy() - ref[3:]).max() < 1e-7


def test_adaptive_method_selectable():
    T = 300.0
    x0, lam = ship_batch(1)
    integ = tp.Integrator(method="dopri5", step_size=None, rtol=1e-10, atol=1e-10)
    tr = tp.rollout(tp.ContainerShip(), tp.ShipBasis.for_horizon(T), x0, lam, T, integrator=integ)
    ref = integrate(x0[0].numpy(), lam[0].numpy(), T, 2 * math.pi / T, "paper")
    assert np.abs(tr.x_T[0].numpy() - ref).max() < 1e-6


def test_trajectory_grid_and_sensitivity_shapes():
    T = 100.0
    x0, lam = ship_batch(2)
    grid = torch.linspace(0, T, 11, dtype=torch.float64)
    tr = tp.rollout(tp.ContainerShip(), tp.ShipBasis.for_horizon(T), x0, lam, T, times=grid, sensitivity=True)
    assert tr.x.shape == (2, 11, 6) and tr.times.shape == (11,)
    assert tr.xi_T.shape == (2, 6, 5)
    torch.testing.assert_close(tr.x[:, 0], x0)
    torch.testing.assert_close(tr.x[:, -1], tr.x_T)


def test_samples_are_independent():
    """A sample's end point does not depend on the rest of the batch (fixed steps)."""
    T = 200.0
    x0, lam = ship_batch(4)
    lam[:, 2] = torch.tensor([0.1, 0.3, -0.2, 0.05])
    basis, ship = tp.ShipBasis.for_horizon(T), tp.ContainerShip()
    batched = tp.rollout(ship, basis, x0, lam, T, sensitivity=True)
    for k in range(4):
        one = tp.rollout(ship, basis, x0[k:k + 1], lam[k:k + 1], T, sensitivity=True)
        torch.testing.assert_close(batched.x_T[k], one.x_T[0], rtol=1e-14, atol=1e-12)
        torch.testing.assert_close(batched.xi_T[k], one.xi_T[0], rtol=1e-13, atol=1e-10)


def test_float32_follows_input():
    T = 50.0
    x0, lam = ship_batch(2, dtype=torch.float32)
    tr = tp.rollout(tp.ContainerShip(), tp.ShipBasis.for_horizon(T), x0, lam, T, sensitivity=True)
    assert tr.x_T.dtype == torch.float32 and tr.xi_T.dtype == torch.float32


def test_integrator_validation():
    with pytest.raises(ValueError, match="step_size"):
        tp.Integrator(step_size=0.0)
    with pytest.raises(ValueError, match="step_size"):
        tp.Integrator(step_size=-2.0)
