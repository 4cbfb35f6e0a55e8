"""Problems with known solutions for tests and studies: targets that are end points of random controls."""
from __future__ import annotations

import math

import torch

from ..basis import FourierBasis
from ..integrate import rollout
from ..systems import Unicycle

__all__ = ["reachable_unicycle", "UNICYCLE_LAM0"]

#: the unicycle's initial guess of these problems (forward speed 0.5, turn rate 0.1; d = 6)
UNICYCLE_LAM0 = (0.5, 0.0, 0.0, 0.1, 0.0, 0.0)


def reachable_unicycle(B: int, seed: int, *, T: float, integrator):
    """``(basis, x0 (B, 3), lam_star (B, 6), target (B, 3))``: unicycle problems on a Fourier basis with one
    harmonic (``omega = 2 pi / T``), starts ``0.1 N(0, 1)``, controls ``lam_star ~ N(0, 1)`` and their end
    points as targets (one ``torch.Generator`` seeded with ``seed``, float64)."""
    gen = torch.Generator().manual_seed(seed)
    basis = FourierBasis(2, 1, omega=2 * math.pi / T)
    x0 = 0.1 * torch.randn(B, 3, generator=gen, dtype=torch.float64)
    lam_star = torch.randn(B, basis.d, generator=gen, dtype=torch.float64)
    target = rollout(Unicycle(), basis, x0, lam_star, T, integrator=integrator).x_T
    return basis, x0, lam_star, target
