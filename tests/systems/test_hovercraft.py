"""The underactuated hovercraft: generated linearisation and planning."""
import pytest
import torch
import torchplan as tp
from torchplan.systems.base import AffineSystem, linearize_autograd

F64 = torch.float64


@pytest.mark.parametrize("output", ["pose", "position"])
def test_linearize_matches_autograd_default(output):
    g = torch.Generator().manual_seed(1)
    hc = tp.Hovercraft(output=output)
    x = torch.randn(7, 6, dtype=F64, generator=g) * torch.tensor([50, 50, 3, 2, 1, 0.5], dtype=F64)
    u = torch.randn(7, 2, dtype=F64, generator=g)
    F, A, G = hc.linearize(x, u)
    F0, A0, G0 = linearize_autograd(hc, x, u)
    assert (F - F0).abs().max() < 1e-12
    assert (A - A0).abs().max() < 1e-12
    assert (G - G0).abs().max() == 0
    assert (hc.dynamics(x, u) - F0).abs().max() < 1e-12
    C = hc.output_jacobian(x)
    C0 = AffineSystem.output_jacobian(hc, x)
    assert C.shape == (7, hc.r, 6) and torch.equal(C, C0)
    assert hc.r == (3 if output == "pose" else 2)


def test_no_sway_actuator_and_coriolis_coupling():
    hc = tp.Hovercraft()
    x = torch.tensor([[0.0, 0.0, 0.0, 1.0, 0.0, 0.5]], dtype=F64)
    G = hc.G(x)
    assert torch.equal(G[0, 4], torch.zeros(2, dtype=F64))  # no control enters sway
    p = hc.params
    assert hc.f(x)[0, 4].item() == pytest.approx(-p.m11 * 1.0 * 0.5 / p.m22, rel=1e-14)


def test_bad_output():
    with pytest.raises(ValueError, match="output"):
        tp.Hovercraft(output="xy")


def _reachable(B, T, basis, integ, seed, output="pose"):
    g = torch.Generator().manual_seed(seed)
    hc = tp.Hovercraft(output=output)
    x0 = torch.zeros(B, 6, dtype=F64)
    x0[:, 3] = 0.5
    scale = torch.tensor([0.2 if o == 0 else 0.03 for o in basis.owner], dtype=F64)
    lam_star = torch.randn(B, basis.d, dtype=F64, generator=g) * scale
    y = tp.endpoint_map(hc, basis, x0, lam_star, T, integrator=integ)
    return hc, x0, y


@pytest.mark.parametrize("output", ["pose", "position"])
def test_converges_on_random_reachable_targets(output):
    """Targets are end points of random controls; the plain planner (unchanged) reaches all to 1e-6."""
    T = 4.0
    basis = tp.FourierBasis.for_horizon(2, 1, T)
    integ = tp.Integrator(step_size=0.1)
    hc, x0, y = _reachable(4, T, basis, integ, seed=11, output=output)
    res = tp.plan(hc, basis, [tp.EndpointTask(y), tp.ControlEnergyTask([1.0, 1.0])], x0,
                  torch.zeros(4, basis.d, dtype=F64), T, gains=(0.5, 0.02), integrator=integ, max_iter=100,
                  discretisation_tol=float("inf"))
    assert (res.status == int(tp.Status.CONVERGED)).all(), res.status
    y_T = tp.endpoint_map(hc, basis, x0, res.lam, T, integrator=integ)
    assert (y_T - y).norm(dim=1).max() <= 1e-6
