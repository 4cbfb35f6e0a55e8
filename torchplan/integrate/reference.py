"""The reference backend: ``torchdiffeq.odeint`` on the state, or on ``(x, vec xi)``.

Serves every torchdiffeq method (fixed-step and adaptive) and time grids
(off the step grid, fixed-step methods interpolate linearly).
"""
from __future__ import annotations

import torch

from .backend import Backend, RolloutRequest, register_backend
from .rhs import state_rhs, variational_rhs
from .settings import Trajectory, output_grid

__all__ = ["TorchdiffeqBackend"]


class TorchdiffeqBackend(Backend):
    name = "torchdiffeq"

    def check_settings(self, integrator) -> str | None:
        if integrator.method == "dop853":
            return "has no fixed-step dop853 (the generated kernel and backend='fused' integrate it)"
        return None

    def run(self, req: RolloutRequest) -> Trajectory:
        from torchdiffeq import odeint  # imported on first use: it pulls in scipy (~0.5 s of a CLI start)

        system, basis, x0, lam, T = req.system, req.basis, req.x0, req.lam, req.T
        B, n = x0.shape
        d = lam.shape[1]
        dtype, device = x0.dtype, x0.device
        if req.times is None:
            t = torch.tensor([0.0, T], dtype=dtype, device=device)
        else:
            t = output_grid(req.times, T)
        mask = basis.mask(dtype=dtype, device=device)
        if req.sensitivity:
            pair = variational_rhs(system, basis, mask, lam)

            def rhs(tt, z):  # (x, vec xi) concatenated: odeint integrates one tensor
                F, dxi = pair(tt, (z[:, :n], z[:, n:].view(B, n, d)))
                return torch.cat([F, dxi.flatten(1)], dim=1)

            z0 = torch.cat([x0, torch.zeros(B, n * d, dtype=dtype, device=device)], dim=1)
        else:
            rhs, z0 = state_rhs(system, basis, mask, lam), x0
        Z = odeint(rhs, z0, t, **req.integrator.odeint_kwargs())  # (K, B, .)
        zT = Z[-1]
        out = Trajectory(x_T=zT[:, :n], backend=self.name)
        if req.sensitivity:
            out.xi_T = zT[:, n:].view(B, n, d)
        if req.times is not None:
            out.times = t
            out.x = Z[..., :n].transpose(0, 1)
        return out


register_backend(TorchdiffeqBackend())
