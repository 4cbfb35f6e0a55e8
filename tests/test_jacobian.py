"""End-point Jacobians: variational vs autograd vs central finite differences."""
import math

import pytest
import torch
import torchplan as tp

from .helpers import central_fd_jacobian


def mismatch(J, ref):
    """Largest ``|J - ref|`` of ``(r, d)`` Jacobians relative to the scale of its column AND of its row.

    Columns carry the units of the coefficients (the ship's thrust coefficient is ~3e5 N, the rudder
    ones ~0.1 rad: six orders apart), rows those of the outputs (metres, radians), so an entry is
    compared with ``min(max |ref[:, j]|, max |ref[i, :]|)``: a column that is wrong (zeroed, say)
    cannot hide behind the larger columns of its row, nor a row behind the larger rows of its column.
    """
    scale = torch.minimum(ref.abs().amax(dim=0, keepdim=True), ref.abs().amax(dim=1, keepdim=True))
    return ((J - ref).abs() / scale.clamp_min(torch.finfo(ref.dtype).tiny)).max().item()


def _check(system, basis, x0, lam, T, integ, rtol):
    var = tp.endpoint_jacobian(system, basis, x0, lam, T, method="variational", integrator=integ)
    ag = tp.endpoint_jacobian(system, basis, x0, lam, T, method="autograd", integrator=integ)
    assert var.J.shape == (x0.shape[0], system.r, basis.d)
    torch.testing.assert_close(var.y, ag.y, rtol=1e-14, atol=1e-12)
    fds = []
    for k in range(x0.shape[0]):
        fd = central_fd_jacobian(
            lambda L: tp.endpoint_map(system, basis, x0[k].expand(L.shape[0], -1), L, T, integrator=integ), lam[k])
        assert mismatch(var.J[k], ag.J[k]) < 1e-10
        assert mismatch(var.J[k], fd) < rtol
        fds.append(fd)
    return var, torch.stack(fds)


@pytest.mark.parametrize("variant", ["paper", "son-nomoto"])
def test_ship_jacobians_agree(variant):
    T = 1500.0
    x0 = torch.tensor([[0.0, 0.0, 0.0, 2.0, 0.0, 0.0], [0.0, 0.0, 0.5, 3.0, 0.1, 0.001]], dtype=torch.float64)
    lam = torch.tensor([[3e5, 0.0, 0.1, 0.0, 0.0], [2.5e5, 0.02, -0.05, 0.03, 0.01]], dtype=torch.float64)
    var, fd = _check(tp.ContainerShip(variant), tp.ShipBasis.for_horizon(T), x0, lam, T, tp.Integrator(step_size=2.0),
                     1e-6)
    # the comparison sees the thrust column: zeroing it (a lost thrust path) is a mismatch of 1
    broken = var.J.clone()
    broken[:, :, 0] = 0.0
    for k in range(2):
        assert mismatch(broken[k], fd[k]) > 0.5


def test_unicycle_jacobians_agree():
    T = 2.0
    gen = torch.Generator().manual_seed(3)
    basis = tp.FourierBasis(2, 2, omega=2 * math.pi / T)
    x0 = torch.randn(3, 3, generator=gen, dtype=torch.float64)
    lam = torch.randn(3, basis.d, generator=gen, dtype=torch.float64)
    _check(tp.Unicycle(), basis, x0, lam, T, tp.Integrator(step_size=0.02), 1e-6)


def test_generic_autograd_linearisation_path():
    """A system given batched (f and G, no pointwise rhs) uses the autograd default and agrees."""

    class PlainUnicycle(tp.AffineSystem):
        n, m, r = 3, 2, 3

        def f(self, x):
            return torch.zeros_like(x)

        def G(self, x):
            c, s = torch.cos(x[:, 2]), torch.sin(x[:, 2])
            z, o = torch.zeros_like(c), torch.ones_like(c)
            return torch.stack([c, z, s, z, z, o], dim=1).view(-1, 3, 2)

        def h(self, x):
            return x

    assert not PlainUnicycle().pointwise and tp.Unicycle().pointwise

    T = 1.0
    basis = tp.FourierBasis(2, 1, omega=2 * math.pi)
    x0 = torch.tensor([[0.1, 0.2, 0.3]], dtype=torch.float64)
    lam = torch.tensor([[1.0, 0.2, -0.1, 0.5, 0.3, 0.1]], dtype=torch.float64)
    integ = tp.Integrator(step_size=0.05)
    a = tp.endpoint_jacobian(PlainUnicycle(), basis, x0, lam, T, integrator=integ)
    b = tp.endpoint_jacobian(tp.Unicycle(), basis, x0, lam, T, integrator=integ)
    torch.testing.assert_close(a.J, b.J, rtol=1e-13, atol=1e-14)


def test_unknown_method():
    with pytest.raises(ValueError, match="jacobian"):
        tp.endpoint_jacobian(tp.Unicycle(), tp.FourierBasis(2, 0, omega=1.0), torch.zeros(1, 3), torch.zeros(1, 2), 1.0,
                             method="forward")
