"""The hovercraft Monte Carlo problems of ``experiments/hovercraft.py mc``, shared with
``experiments/priority_systems.py`` (a helper module, not a script)."""
from __future__ import annotations

import torch

import torchplan as tp

F64 = torch.float64


def hovercraft_mc_problems(N: int, T: float, dt: float, *, output: str = "pose"):
    """``(system, basis, integrator, x0 (N, 6), lam_star (N, d), y (N, r))``: reachable targets ``y``, the end points
    of random controls ``lam_star`` (seed 2024; 0.3 on the surge force's coefficients, 0.05 on the yaw torque's),
    from a moving start (u = 0.5 m/s), Fourier basis with 1 harmonic per control."""
    hc = tp.Hovercraft(output=output)
    basis = tp.FourierBasis.for_horizon(2, 1, T)
    integ = tp.Integrator(step_size=dt)
    g = torch.Generator().manual_seed(2024)
    scale = torch.tensor([0.3 if o == 0 else 0.05 for o in basis.owner], dtype=F64)
    lam_star = torch.randn(N, basis.d, dtype=F64, generator=g) * scale
    x0 = torch.zeros(N, 6, dtype=F64)
    x0[:, 3] = 0.5
    y = tp.endpoint_map(hc, basis, x0, lam_star, T, integrator=integ)
    return hc, basis, integ, x0, lam_star, y
