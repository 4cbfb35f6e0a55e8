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
    planar_pose = (0, 1, 2)

    def spec(self) -> dict:
        return {"type": "Unicycle"}

    def rhs(self, x, u, ops):
        _, _, th = x
        v, w = u
        return (v * ops.cos(th), v * ops.sin(th), w)

    def h(self, x: torch.Tensor) -> torch.Tensor:
        return x

    def output_selection(self):
        return self._own_selection(Unicycle, (0, 1, 2))

    def output_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        return torch.eye(3, dtype=x.dtype, device=x.device).expand(x.shape[0], 3, 3).clone()
