"""The fused RK4 backend: torchdiffeq's 3/8-rule RK4 written out, eagerly.

Same scheme and operation order as torchdiffeq's ``rk4`` on the grid
:func:`~torchplan.integrate.settings.time_grid`, without the ``(B, n + n d)``
concatenation: ``x (B, n)`` and ``xi (B, n, d)`` are stepped as a pair and
``A xi + G Psi`` is one ``baddbmm`` per stage.  Any system with ``linearize``
works; results equal the reference backend's to rounding (0 to 2e-15
relative in the tests).  Memory ``O(B n d)``, no autograd graph with
``sensitivity=True``.  No time grids: end points only.
"""
from __future__ import annotations

import torch

from .backend import Backend, RolloutRequest, register_backend, rk4_only
from .rhs import rk38_step, state_rhs, variational_rhs
from .settings import Integrator, Trajectory, time_grid

__all__ = ["FusedBackend", "fixed_steps"]


def fixed_steps(req: RolloutRequest):
    """``(ts, dts)``: the grid times and step lengths as 0-d tensors of the request's dtype and device."""
    grid = time_grid(req.T, float(req.integrator.step_size), dtype=req.x0.dtype, device=req.x0.device)
    return grid, grid.unbind(0), (grid[1:] - grid[:-1]).unbind(0)


class FusedBackend(Backend):
    name = "fused"

    def check_settings(self, integrator: Integrator) -> str | None:
        return rk4_only(integrator)

    def unsupported(self, req: RolloutRequest) -> str | None:
        if req.times is not None:
            return "returns end points only (no time grid)"
        return self.check_settings(req.integrator)

    def run(self, req: RolloutRequest) -> Trajectory:
        system, basis, x0, lam = req.system, req.basis, req.x0, req.lam
        _, ts, dts = fixed_steps(req)
        mask = basis.mask(dtype=x0.dtype, device=x0.device)
        if not req.sensitivity:
            rhs, x = state_rhs(system, basis, mask, lam), x0
            for k in range(len(dts)):
                x = rk38_step(rhs, ts[k], dts[k], ts[k + 1], x)
            return Trajectory(x_T=x, backend=self.name)
        with torch.no_grad():
            rhs = variational_rhs(system, basis, mask, lam.detach())
            y = (x0.detach(), torch.zeros(x0.shape[0], system.n, lam.shape[1], dtype=x0.dtype, device=x0.device))
            for k in range(len(dts)):
                y = rk38_step(rhs, ts[k], dts[k], ts[k + 1], y)
        return Trajectory(x_T=y[0], xi_T=y[1], backend=self.name)


register_backend(FusedBackend())
