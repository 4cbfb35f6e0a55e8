"""LegendreBasis and PiecewiseConstantBasis (issue 7): features and exact Gram matrices."""
import numpy as np
import pytest
import torch

import torchplan as tp

F64 = torch.float64


def closed_form_gram(owner, sigma, diag_F):
    """``Q_jk = sigma[owner_j, owner_k] * int phi_j phi_k``, with orthogonal features: only j, k of equal order."""
    d = len(owner)
    Q = np.zeros((d, d))
    for j in range(d):
        for k in range(d):
            Q[j, k] = sigma[owner[j], owner[k]] * diag_F(j, k)
    return Q


def test_legendre_features_match_numpy():
    T = 7.0
    b = tp.LegendreBasis(2, [3, 12], T=T)
    t = torch.linspace(0.0, T, 41, dtype=F64)
    phi = b.features(t).numpy()
    s = 2 * t.numpy() / T - 1
    col = 0
    for i, k in enumerate(b.degree):
        for j in range(k + 1):
            ref = np.polynomial.legendre.legval(s, np.eye(k + 1)[j])
            np.testing.assert_allclose(phi[:, col], ref, rtol=0, atol=1e-12)
            col += 1
    assert b.d == 4 + 13 and b.owner[:4] == (0, 0, 0, 0)


@pytest.mark.parametrize("degrees", [(2, 4), (7, 7), (15, 25)])
def test_legendre_gram_closed_form(degrees):
    """int_0^T P_j P_k (2t/T - 1) dt = T/(2k+1) delta_jk, exact to 1e-12 relative (full sigma)."""
    T = 1500.0
    b = tp.LegendreBasis(2, list(degrees), T=T)
    sigma = np.array([[2.0, 0.3], [0.3, 0.5]])
    Q = b.gram(torch.tensor(sigma), T).numpy()
    order = [j for k in degrees for j in range(k + 1)]
    ref = closed_form_gram(b.owner, sigma, lambda j, k: T / (2 * order[j] + 1) if order[j] == order[k] else 0.0)
    scale = np.abs(ref).max()
    assert np.abs(Q - ref).max() <= 1e-12 * scale
    nz = ref != 0
    np.testing.assert_allclose(Q[nz], ref[nz], rtol=1e-12)


@pytest.mark.parametrize("pieces,T", [(1, 3.0), (5, 10.0), (30, 1500.0)])
def test_piecewise_gram_closed_form(pieces, T):
    b = tp.PiecewiseConstantBasis(2, pieces, T=T)
    sigma = np.array([[1.0, -0.4], [-0.4, 3.0]])
    Q = b.gram(torch.tensor(sigma), T).numpy()
    ref = closed_form_gram(b.owner, sigma, lambda j, k: T / pieces if j % pieces == k % pieces else 0.0)
    assert np.abs(Q - ref).max() <= 1e-12 * np.abs(ref).max()
    np.testing.assert_allclose(Q[ref != 0], ref[ref != 0], rtol=1e-12)


def test_piecewise_features_and_boundaries():
    b = tp.PiecewiseConstantBasis(2, 4, T=8.0)
    t = torch.tensor([0.0, 1.999, 2.0, 2.0 - 1e-13, 5.5, 8.0], dtype=F64)
    k = b.piece_index(t).tolist()
    assert k == [0, 0, 1, 1, 2, 3]  # boundaries (up to rounding) belong to the later piece; T to the last
    lam = torch.arange(8, dtype=F64).unsqueeze(0)
    u = b.controls(lam, t)[0]
    assert u[:, 0].tolist() == [0.0, 0.0, 1.0, 1.0, 2.0, 3.0]
    assert u[:, 1].tolist() == [4.0, 4.0, 5.0, 5.0, 6.0, 7.0]


def test_bad_arguments():
    with pytest.raises(ValueError, match="degree"):
        tp.LegendreBasis(2, [1], T=1.0)
    with pytest.raises(ValueError, match="pieces"):
        tp.PiecewiseConstantBasis(2, 0, T=1.0)
    with pytest.raises(ValueError, match="T"):
        tp.PiecewiseConstantBasis(2, 3, T=-1.0)
    with pytest.raises(ValueError, match="T"):
        tp.PiecewiseConstantBasis(2, 3, T=1.0).gram([1.0, 1.0], 2.0)
