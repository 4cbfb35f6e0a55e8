"""Systems: closed-form linearisations vs autograd, shapes, dtype, input checks."""
import pytest
import torch
import torchplan as tp
from torchplan.systems.base import AffineSystem, linearize_autograd


def random_ship_states(B, gen):
    x = torch.randn(B, 6, generator=gen, dtype=torch.float64)
    x[:, 0:2] *= 1000
    x[:, 3] = 0.5 + 5 * torch.rand(B, generator=gen, dtype=torch.float64)  # u in (0.5, 5.5)
    x[:, 5] *= 0.05
    x[:, 3] *= torch.where(torch.arange(B) % 5 == 0, -1.0, 1.0).double()  # some astern: |u| u branch
    return x


@pytest.mark.parametrize("variant", ["paper", "son-nomoto"])
def test_ship_linearize_matches_autograd(variant):
    gen = torch.Generator().manual_seed(0)
    ship = tp.ContainerShip(variant)
    x = random_ship_states(32, gen)
    u = torch.stack([3e5 * torch.rand(32, generator=gen), 0.3 * torch.randn(32, generator=gen)], 1).double()
    F, A, G = ship.linearize(x, u)
    F0, A0, G0 = linearize_autograd(ship, x, u)
    assert F.shape == (32, 6) and A.shape == (32, 6, 6) and G.shape == (32, 6, 2)
    torch.testing.assert_close(F, F0, rtol=1e-13, atol=1e-15)
    torch.testing.assert_close(A, A0, rtol=1e-12, atol=1e-15)
    torch.testing.assert_close(G, G0, rtol=1e-13, atol=0)
    torch.testing.assert_close(ship.dynamics(x, u), AffineSystem.dynamics(ship, x, u), rtol=1e-13, atol=1e-15)


def test_ship_equations_against_prime_system():
    """Expanded coefficients equal the prime-system equations of docs/method.md (both variants)."""
    p = tp.ShipParameters()
    x = torch.tensor([[10.0, -5.0, 0.3, 3.0, 0.4, 0.01]], dtype=torch.float64)
    u_ctl = torch.tensor([[2.5e5, 0.12]], dtype=torch.float64)
    for variant, s in (("paper", 1.0), ("son-nomoto", -1.0)):
        F = tp.ContainerShip(variant).dynamics(x, u_ctl)[0]
        phi, u, v, r = 0.3, 3.0, 0.4, 0.01
        U = (u * u + v * v) ** 0.5
        up, vp, rp = u / U, v / U, r * p.L / U
        Gam, dl = 2.5e5, 0.12
        udot = (p.X_uu * abs(up) * up + (p.m + p.m_y) * vp * rp + 2 * (1 - p.t_d) * Gam / (p.rho * U**2 * p.L**2)) / ((p.m + p.m_x) * p.L / U**2)
        vdot = (p.Y_v * vp + (p.Y_r + s * (p.m + p.m_x) * up) * rp + p.Y_delta * dl) / ((p.m + p.m_y) * p.L / U**2)
        rdot = (p.N_v * vp + p.N_r * rp + p.N_delta * dl) / ((p.I_z + p.J_z) * p.L**2 / U**2)
        import math
        ref = torch.tensor([u * math.cos(phi) - v * math.sin(phi), u * math.sin(phi) + v * math.cos(phi), r, udot, vdot, rdot],
                           dtype=torch.float64)
        torch.testing.assert_close(F, ref, rtol=1e-12, atol=1e-16)


def test_variants_differ_only_in_sway_coupling():
    x = torch.tensor([[0.0, 0.0, 0.0, 3.0, 0.1, 0.02]], dtype=torch.float64)
    u = torch.tensor([[3e5, 0.1]], dtype=torch.float64)
    d = tp.ContainerShip("paper").dynamics(x, u) - tp.ContainerShip("son-nomoto").dynamics(x, u)
    assert torch.all(d[0, [0, 1, 2, 3, 5]] == 0)
    p = tp.ShipParameters()
    # difference of the sway equation: 2 (m+m_x) u r / (m + m_y)
    assert d[0, 4].item() == pytest.approx(2 * (p.m + p.m_x) * 3.0 * 0.02 / (p.m + p.m_y), rel=1e-12)


def test_unicycle_linearize_matches_autograd():
    gen = torch.Generator().manual_seed(1)
    uni = tp.Unicycle()
    x = torch.randn(16, 3, generator=gen, dtype=torch.float64)
    u = torch.randn(16, 2, generator=gen, dtype=torch.float64)
    F, A, G = uni.linearize(x, u)
    F0, A0, G0 = linearize_autograd(uni, x, u)
    torch.testing.assert_close(F, F0, rtol=1e-14, atol=1e-15)
    torch.testing.assert_close(A, A0, rtol=1e-14, atol=1e-15)
    torch.testing.assert_close(G, G0, rtol=0, atol=0)
    torch.testing.assert_close(uni.output_jacobian(x), AffineSystem.output_jacobian(uni, x))


@pytest.mark.parametrize("system", [tp.ContainerShip("paper"), tp.Unicycle()], ids=["ship", "unicycle"])
def test_dtype_follows_input(system):
    x = torch.ones(3, system.n, dtype=torch.float32)
    u = torch.ones(3, system.m, dtype=torch.float32)
    for out in (system.f(x), system.G(x), system.h(x), *system.linearize(x, u)):
        assert out.dtype == torch.float32


def test_ship_rejects_zero_speed():
    ship = tp.ContainerShip()
    x = torch.tensor([[0, 0, 0, 2.0, 0, 0], [0, 0, 0, 0.0, 0, 0], [0, 0, 0, 1.0, 0, 0], [0, 0, 0, 0, 0, 0.1]], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"x0: .*zero speed.*samples \[1, 3\]"):
        ship.check_state(x, "x0")


def test_unknown_variant():
    with pytest.raises(ValueError, match="variant"):
        tp.ContainerShip("fossen")


@pytest.mark.parametrize("variant", ["paper", "son-nomoto"])
def test_generated_linearisation_equals_the_former_closed_form(variant):
    """The derivatives generated from ``ContainerShip.rhs`` equal the hand-derived ones to 1e-12 relative."""
    import dataclasses

    from .ship_closed_form import closed_form_linearize

    ship = tp.ContainerShip(variant)
    g = torch.Generator().manual_seed(7)
    x = torch.randn(64, 6, dtype=torch.float64, generator=g) * torch.tensor([1e3, 1e3, 3.0, 2.0, 0.5, 0.02],
                                                                             dtype=torch.float64)
    x[:, 3] += 4.0
    x[0, 3] = -3.0  # |u| branch
    u = torch.randn(64, 2, dtype=torch.float64, generator=g) * torch.tensor([3e5, 0.3], dtype=torch.float64)
    new = ship.linearize(x, u)
    old = closed_form_linearize(dataclasses.asdict(ship.coefficients), x, u)
    for a, b in zip(new, old):
        assert ((a - b).abs().max() / b.abs().max()).item() < 1e-12
    F_ad, A_ad, G_ad = linearize_autograd(ship, x, u)  # and both equal autograd of the one definition
    assert ((new[1] - A_ad).abs().max() / A_ad.abs().max()).item() < 1e-12
