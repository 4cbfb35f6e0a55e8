"""Bases: Psi(t) layout and the Gram matrix Q = int Psi^T sigma Psi dt against closed forms."""
import math

import pytest
import torch

import torchplan as tp


def test_ship_basis_layout():
    b = tp.ShipBasis(omega=0.01)
    t = torch.tensor([0.0, 30.0, 700.0], dtype=torch.float64)
    P = b.psi(t)
    assert P.shape == (3, 2, 5)
    w = 0.01
    for k, tk in enumerate(t.tolist()):
        ref = torch.tensor([[1, 0, 0, 0, 0], [0, 1, math.sin(w * tk), math.cos(w * tk), math.sin(2 * w * tk)]], dtype=torch.float64)
        torch.testing.assert_close(P[k], ref, rtol=0, atol=1e-15)
    lam = torch.tensor([[3e5, 0.01, 0.1, -0.2, 0.05]], dtype=torch.float64)
    u = b.controls(lam, t)
    assert u.shape == (1, 3, 2)
    torch.testing.assert_close(u[0, :, 1], 0.01 + 0.1 * torch.sin(w * t) - 0.2 * torch.cos(w * t) + 0.05 * torch.sin(2 * w * t))


def ship_gram_closed_form(w, T, s0, s1):
    """int_0^T of products of (1 | 1, sin wt, cos wt, sin 2wt), weighted by sigma = diag(s0, s1)."""
    def I_sin(a):  # int sin(a t)
        return (1 - math.cos(a * T)) / a

    def I_cos(a):
        return math.sin(a * T) / a

    def I_ss(a, b):  # int sin(a t) sin(b t)
        return 0.5 * ((T if a == b else I_cos(a - b)) - I_cos(a + b))

    def I_cc(a, b):
        return 0.5 * ((T if a == b else I_cos(a - b)) + I_cos(a + b))

    def I_sc(a, b):  # int sin(a t) cos(b t)
        return 0.5 * (I_sin(a + b) + (0.0 if a == b else I_sin(a - b)))

    Q = torch.zeros(5, 5, dtype=torch.float64)
    Q[0, 0] = s0 * T
    f = [("1", 0), ("s", w), ("c", w), ("s", 2 * w)]
    for i, (ki, ai) in enumerate(f):
        for j, (kj, aj) in enumerate(f):
            if ki == "1" and kj == "1":
                v = T
            elif ki == "1":
                v = I_sin(aj) if kj == "s" else I_cos(aj)
            elif kj == "1":
                v = I_sin(ai) if ki == "s" else I_cos(ai)
            elif ki == "s" and kj == "s":
                v = I_ss(ai, aj)
            elif ki == "c" and kj == "c":
                v = I_cc(ai, aj)
            elif ki == "s":
                v = I_sc(ai, aj)
            else:
                v = I_sc(aj, ai)
            Q[i + 1, j + 1] = s1 * v
    return Q


@pytest.mark.parametrize("w", [2 * math.pi / 1500, math.pi / 1500, 4 * math.pi / 1500, 0.0037])
def test_ship_gram_closed_form(w):
    T = 1500.0
    b = tp.ShipBasis(omega=w)
    Q = b.gram([0.3, 1.0], T)
    ref = ship_gram_closed_form(w, T, 0.3, 1.0)
    # relative to the matrix scale (entries that vanish analytically are ~1e-13 absolute)
    assert (Q - ref).abs().max().item() <= 1e-12 * ref.abs().max().item()
    torch.testing.assert_close(Q, Q.T, rtol=0, atol=1e-12)


def test_fourier_gram_closed_form_and_coupling():
    T = 10.0
    b = tp.FourierBasis(2, [2, 1], omega=2 * math.pi / T)
    assert b.d == 5 + 3
    sigma = torch.tensor([[2.0, 0.5], [0.5, 1.0]], dtype=torch.float64)
    Q = b.gram(sigma, T)
    # orthogonality over full periods: 1 -> T, sin^2/cos^2 -> T/2, cross terms 0
    norms = torch.tensor([T, T / 2, T / 2, T / 2, T / 2, T, T / 2, T / 2], dtype=torch.float64)
    own = torch.tensor(b.owner)
    ref = torch.zeros(8, 8, dtype=torch.float64)
    # same-feature pairs: constant-constant, sin k - sin k, cos k - cos k (k <= 1 for the coupling block)
    feat = ["1", "s1", "c1", "s2", "c2", "1", "s1", "c1"]
    for i in range(8):
        for j in range(8):
            if feat[i] == feat[j]:
                ref[i, j] = sigma[own[i], own[j]] * norms[i]
    assert (Q - ref).abs().max().item() <= 1e-12 * T


def test_bad_basis_arguments():
    with pytest.raises(ValueError, match="omega"):
        tp.ShipBasis(omega=0.0)
    with pytest.raises(ValueError, match="harmonics"):
        tp.FourierBasis(2, [1], omega=1.0)
    with pytest.raises(ValueError, match="sigma"):
        tp.ShipBasis(omega=1.0).gram([1.0, 2.0, 3.0], 10.0)
