"""Kinematic unicycle: a driftless system, ``x' = v cos th, y' = v sin th, th' = w``."""
from __future__ import annotations

import torch

from .base import AffineSystem

__all__ = ["Unicycle"]


class Unicycle(AffineSystem):
    """State ``(x, y, theta)``, controls ``(v, omega)``, output the whole state.

    Driftless (``f = 0``): at zero control the end-point Jacobian is rank
    deficient, which makes it the standard test of singular configurations.
    """

    n, m, r = 3, 2, 3
    state_names = ("x", "y", "theta")
    control_names = ("v", "omega")
    output_names = ("x", "y", "theta")

    def f(self, x: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(x)

    def G(self, x: torch.Tensor) -> torch.Tensor:
        th = x[:, 2]
        z, o = torch.zeros_like(th), torch.ones_like(th)
        return torch.stack([torch.cos(th), z, torch.sin(th), z, z, o], dim=1).view(-1, 3, 2)

    def h(self, x: torch.Tensor) -> torch.Tensor:
        return x

    def linearize(self, x: torch.Tensor, u: torch.Tensor):
        th, v, w = x[:, 2], u[:, 0], u[:, 1]
        c, s = torch.cos(th), torch.sin(th)
        z, o = torch.zeros_like(th), torch.ones_like(th)
        F = torch.stack([v * c, v * s, w], dim=1)
        A = torch.stack([z, z, -v * s, z, z, v * c, z, z, z], dim=1).view(-1, 3, 3)
        Gx = torch.stack([c, z, s, z, z, o], dim=1).view(-1, 3, 2)
        return F, A, Gx

    def output_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        return torch.eye(3, dtype=x.dtype, device=x.device).expand(x.shape[0], 3, 3).clone()
