"""The time shift of a plan's coefficients (``torchplan/planner/shift.py``)."""
from __future__ import annotations

import math

import pytest
import torch

import torchplan as tp
from torchplan.basis import ShipBasis
from torchplan.planner.shift import shift_coefficients, shift_matrix

f64 = torch.float64


@pytest.mark.parametrize("basis, T, tau", [
    (ShipBasis(omega=2 * math.pi / 1500.0, harmonics=2), 1500.0, 60.0),
    (tp.FourierBasis(2, (1, 3), omega=2 * math.pi / 4.0), 4.0, 1.3),
    (tp.LegendreBasis(1, 4, T=10.0), 10.0, 3.0),
    (tp.PiecewiseConstantBasis(2, 10, T=10.0), 10.0, 2.0),  # a shift by whole pieces
])
def test_the_shifted_plan_applies_the_rest_of_the_plan_in_local_time(basis, T, tau):
    """``Psi(t) lam' = Psi(t + tau) lam`` on 400 points of ``[0, T - tau]`` (off the breakpoints), to 1e-12 of the
    controls' size."""
    lam = torch.randn(3, basis.d, generator=torch.Generator().manual_seed(0), dtype=f64)
    t = torch.linspace(0.0, T - tau, 400, dtype=f64) * (1 - 1e-6) + 1e-6 * (T - tau) / 2
    u_then = basis.controls(lam, t + tau)
    u_now = basis.controls(shift_coefficients(basis, lam, tau, T), t)
    assert float((u_now - u_then).abs().max()) <= 1e-12 * float(u_then.abs().max())


def test_a_fourier_shift_rotates_each_harmonic_by_k_omega_tau():
    """The closed form: ``a sin(w(t + tau)) + b cos(w(t + tau))`` has the sine coefficient
    ``a cos(w tau) - b sin(w tau)`` and the cosine coefficient ``a sin(w tau) + b cos(w tau)``; the constant stays."""
    w, tau = 0.7, 0.4
    A = shift_matrix(tp.FourierBasis(1, 2, omega=w), tau, 10.0)
    expect = torch.zeros(5, 5, dtype=f64)
    expect[0, 0] = 1.0
    for k in (1, 2):
        c, s = math.cos(k * w * tau), math.sin(k * w * tau)
        i = 2 * k - 1  # (s_k, c_k) at (i, i + 1)
        expect[i:i + 2, i:i + 2] = torch.tensor([[c, -s], [s, c]], dtype=f64)
    assert torch.allclose(A, expect, rtol=0, atol=1e-13)


def test_a_basis_not_closed_under_the_shift_is_refused_with_the_fix():
    with pytest.raises(ValueError, match=r"sin 2wt without cos 2wt: use ShipBasis\(omega=..., harmonics=2\)"):
        shift_coefficients(ShipBasis(omega=2 * math.pi / 1500.0), torch.zeros(5, dtype=f64), 60.0, 1500.0)
    with pytest.raises(ValueError, match="not closed under a time shift by tau = 1.5"):
        shift_coefficients(tp.PiecewiseConstantBasis(1, 10, T=10.0), torch.zeros(10, dtype=f64), 1.5, 10.0)
    with pytest.raises(ValueError, match=r"tau: the shift must lie in \(0, T\)"):
        shift_matrix(tp.FourierBasis(1, 1, omega=1.0), 5.0, 5.0)
