"""The Butcher tableaus (``torchplan/integrate/tableau.py``) and the eager ``dop853`` of the fused backend,
against independent references: scipy's DOP853 coefficients, quadrature conditions, a closed-form solution,
scipy's adaptive DOP853, finite differences."""
import math

import numpy as np
import pytest
import torch
import torchplan as tp
from torchplan.integrate import rollout
from torchplan.integrate.rhs import erk_step
from torchplan.integrate.tableau import DOP853, RK4_38, TABLEAUS, tableau

f64 = torch.float64


def test_dop853_coefficients_are_scipys():
    """The 12 stages of the 8th-order solution, to the last bit of scipy's table (an independent copy)."""
    pytest.importorskip("scipy")
    from scipy.integrate._ivp import dop853_coefficients as ref

    assert ref.N_STAGES == DOP853.stages == 12
    assert list(DOP853.c) == [float(v) for v in ref.C[:12]]
    assert list(DOP853.b) == [float(v) for v in ref.B]
    for i, row in enumerate(DOP853.a):
        assert list(row) == [float(v) for v in ref.A[i, :i]], i


@pytest.mark.parametrize("tab", list(TABLEAUS.values()), ids=list(TABLEAUS))
def test_row_sums_and_quadrature_conditions(tab):
    """c_i = sum_j a_ij, and the weights integrate t^k exactly for k < order (sum b_i c_i^k = 1 / (k + 1))."""
    for i, row in enumerate(tab.a):
        assert sum(row) == pytest.approx(tab.c[i], abs=1e-14), i
    for k in range(tab.order):
        assert sum(b * c ** k for b, c in zip(tab.b, tab.c)) == pytest.approx(1.0 / (k + 1), abs=1e-14), k
    assert tableau(tab.name) is tab


@pytest.mark.parametrize("tab,order", [(DOP853, 8), (RK4_38, 4)], ids=["dop853", "rk4"])
def test_convergence_order_on_a_closed_form_solution(tab, order):
    """y' = -y + sin t, y(0) = 1: y(t) = 1.5 e^-t + (sin t - cos t) / 2.  Halving the step divides the error at
    t = 10 by 2^order (within a factor 1.6)."""
    def f(t, y):
        return -y + torch.sin(t)

    errs = []
    for h in (0.5, 0.25):
        y, t = torch.tensor([1.0], dtype=f64), 0.0
        for _ in range(round(10 / h)):
            y = erk_step(f, tab, torch.tensor(t, dtype=f64), h, y)
            t += h
        errs.append(abs(float(y) - (1.5 * math.exp(-10) + (math.sin(10) - math.cos(10)) / 2)))
    ratio = errs[0] / errs[1]
    assert 2 ** order / 1.6 <= ratio <= 2 ** order * 1.6, (errs, ratio)


def _unicycle_case(B=3):
    sys_, T = tp.Unicycle(), 4.0
    basis = tp.FourierBasis(2, 2, omega=2 * math.pi / T)
    g = torch.Generator().manual_seed(3)
    x0 = 0.2 * torch.randn(B, 3, dtype=f64, generator=g)
    lam = 0.5 * torch.randn(B, basis.d, dtype=f64, generator=g)
    return sys_, basis, x0, lam, T


def test_fused_dop853_matches_scipys_adaptive_dop853_and_finite_differences():
    """The eager dop853 (the reference of the method) at 0.1 s against scipy's DOP853 at rtol 1e-13 (1e-10), and
    its sensitivity against central differences of its own end point (1e-7)."""
    from scipy.integrate import solve_ivp

    sys_, basis, x0, lam, T = _unicycle_case()
    integ = tp.Integrator(method="dop853", step_size=0.1, backend="fused")
    tr = rollout(sys_, basis, x0, lam, T, integrator=integ, sensitivity=True)
    assert tr.backend == "fused"
    for i in range(x0.shape[0]):
        def f(t, x, i=i):
            u = basis.controls(lam[i:i + 1], torch.tensor([t], dtype=f64))[0]
            return sys_.dynamics(torch.tensor(x, dtype=f64)[None], u)[0].numpy()

        ref = solve_ivp(f, (0, T), x0[i].numpy(), method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
        assert np.abs(tr.x_T[i].numpy() - ref).max() <= 1e-10
    eps = 1e-6
    for j in range(basis.d):
        dl = torch.zeros_like(lam)
        dl[:, j] = eps
        fd = (rollout(sys_, basis, x0, lam + dl, T, integrator=integ).x_T
              - rollout(sys_, basis, x0, lam - dl, T, integrator=integ).x_T) / (2 * eps)
        assert (fd - tr.xi_T[:, :, j]).abs().max() <= 1e-7, j


def test_dispatch_of_dop853():
    """torchdiffeq has no fixed-step dop853: ``auto`` runs the kernel, autograd the fused backend (differentiable),
    a named torchdiffeq is refused with the reason, and the state-only fused rollout's autograd gradient is
    its sensitivity."""
    sys_, basis, x0, lam, T = _unicycle_case(2)
    integ = tp.Integrator(method="dop853", step_size=0.2)
    assert rollout(sys_, basis, x0, lam, T, integrator=integ).backend == "kernel"
    lg = lam.clone().requires_grad_(True)
    tr = rollout(sys_, basis, x0, lg, T, integrator=integ)
    assert tr.backend == "fused"
    tr.x_T[:, 0].sum().backward()
    sens = rollout(sys_, basis, x0, lam, T, integrator=integ, sensitivity=True).xi_T[:, 0]
    assert torch.allclose(lg.grad, sens, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="torchdiffeq.*dop853"):
        rollout(sys_, basis, x0, lam, T, integrator=tp.Integrator(method="dop853", step_size=0.2, backend="torchdiffeq"))


def test_fused_trajectory_has_every_output_time_as_a_node():
    """With times, dop853 integrates on the union of its grid and the output times: the state at an output time
    equals the end point of a rollout to that time on the same nodes (no interpolation)."""
    sys_, basis, x0, lam, T = _unicycle_case(2)
    integ = tp.Integrator(method="dop853", step_size=1.0, backend="fused")
    times = torch.tensor([0.3, 1.7, 2.0], dtype=f64)
    tr = rollout(sys_, basis, x0, lam, T, integrator=integ, times=times)
    assert tr.times.tolist() == [0.0, 0.3, 1.7, 2.0, 4.0]
    # the nodes up to 1.7 are 0, 0.3, 1, 1.7: integrate them by hand
    from torchplan.integrate.rhs import state_rhs

    rhs = state_rhs(sys_, basis, basis.mask(dtype=f64), lam)
    y = x0
    for a, b in ((0.0, 0.3), (0.3, 1.0), (1.0, 1.7)):
        y = erk_step(rhs, DOP853, torch.tensor(a, dtype=f64), torch.tensor(b - a, dtype=f64), y)
    assert torch.allclose(tr.x[:, 2], y, rtol=1e-14, atol=1e-15)
