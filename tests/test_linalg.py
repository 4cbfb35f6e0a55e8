"""Pseudo-inverse and projector identities on random batched matrices."""
import pytest
import torch

import torchplan as tp


@pytest.mark.parametrize("s,d", [(1, 5), (3, 5), (3, 8), (2, 2)])
def test_projector_identities(s, d):
    gen = torch.Generator().manual_seed(s * 10 + d)
    J = torch.randn(64, s, d, generator=gen, dtype=torch.float64)
    J[::7] *= 1e4  # badly scaled rows like the ship's (metres vs radians)
    Jp, singular = tp.pinv(J)
    assert not singular.any()
    I_s = torch.eye(s, dtype=torch.float64)
    P = tp.projector(J, Jp)
    torch.testing.assert_close(J @ Jp, I_s.expand(64, s, s), rtol=0, atol=1e-10)
    torch.testing.assert_close(P @ P, P, rtol=0, atol=1e-10)
    torch.testing.assert_close(J @ P, torch.zeros(64, s, d, dtype=torch.float64), rtol=0, atol=1e-9)
    torch.testing.assert_close(P, P.transpose(1, 2), rtol=0, atol=1e-12)
    # agrees with the SVD pseudo-inverse for full row rank
    torch.testing.assert_close(Jp, torch.linalg.pinv(J), rtol=1e-8, atol=1e-12)


def test_singular_detection_per_sample():
    J = torch.randn(4, 2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    J[1, 1] = 2.0 * J[1, 0]  # rank 1
    J[2] = 0.0  # rank 0
    J[3, 0, 0] = float("nan")
    Jp, singular = tp.pinv(J)
    assert singular.tolist() == [False, True, True, True]
    assert torch.isfinite(Jp).all()
    assert torch.all(Jp[1:] == 0)


def test_damped_pseudo_inverse():
    J = torch.tensor([[[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]], dtype=torch.float64)  # rank deficient
    mu = 0.1
    Jp, singular = tp.pinv(J, damping=mu)
    assert not singular.any()
    ref = J[0].T @ torch.linalg.inv(J[0] @ J[0].T + mu**2 * torch.eye(2, dtype=torch.float64))
    torch.testing.assert_close(Jp[0], ref, rtol=1e-12, atol=1e-14)
