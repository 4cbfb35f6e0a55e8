"""The fused backend: the fixed-step methods written out eagerly in torch.

``"rk4"``: torchdiffeq's 3/8-rule RK4 in the same scheme and operation order as torchdiffeq's
``rk4`` on the grid :func:`~torchplan.integrate.settings.time_grid`, without the
``(B, n + n d)`` concatenation: ``x (B, n)`` and ``xi (B, n, d)`` are stepped as a pair and
``A xi + G Psi`` is one ``baddbmm`` per stage; results equal the reference backend's to
rounding (0 to 2e-15 relative in the tests).  End points only.

``"dop853"``: the 12-stage 8th-order tableau of :mod:`~torchplan.integrate.tableau` at a fixed
step (:func:`~torchplan.integrate.rhs.erk_step`, the operation order of the generated kernel),
the variational equations on the same stages; the reference of that method (torchdiffeq has
no fixed-step form of it).  A time grid is integrated on
:func:`~torchplan.integrate.settings.union_grid` (every output time a step node).

Any system with ``linearize`` works.  Memory ``O(B n d)``, no autograd graph with
``sensitivity=True``; state-only rollouts are differentiable (the autograd Jacobian).
"""
from __future__ import annotations

import torch

from .backend import Backend, RolloutRequest, register_backend, tableau_only
from .rhs import erk_step, rk38_step, state_rhs, variational_rhs
from .settings import Integrator, Trajectory, output_grid, time_grid, union_grid
from .tableau import tableau

__all__ = ["FusedBackend", "fixed_steps"]


def fixed_steps(req: RolloutRequest):
    """``(grid, ts, dts)``: the grid and its times and step lengths as 0-d tensors of the request's dtype and device."""
    grid = time_grid(req.T, float(req.integrator.step_size), dtype=req.x0.dtype, device=req.x0.device)
    return grid, grid.unbind(0), (grid[1:] - grid[:-1]).unbind(0)


class FusedBackend(Backend):
    name = "fused"

    def check_settings(self, integrator: Integrator) -> str | None:
        return tableau_only(integrator)

    def unsupported(self, req: RolloutRequest) -> str | None:
        if req.times is not None and req.integrator.method == "rk4":
            return "returns end points only with method='rk4' (no time grid)"
        return self.check_settings(req.integrator)

    def run(self, req: RolloutRequest) -> Trajectory:
        system, basis, x0, lam = req.system, req.basis, req.x0, req.lam
        grid, ts, dts = fixed_steps(req)
        method = req.integrator.method
        times = None
        if req.times is not None:
            times = output_grid(req.times, req.T)
            grid = union_grid(grid, times, req.T)
            ts, dts = grid.unbind(0), (grid[1:] - grid[:-1]).unbind(0)
        tab = tableau(method) if method != "rk4" else None

        def step(rhs, k, y):
            if tab is None:
                return rk38_step(rhs, ts[k], dts[k], ts[k + 1], y)
            return erk_step(rhs, tab, ts[k], dts[k], y)

        mask = basis.mask(dtype=x0.dtype, device=x0.device)
        keep = times is not None  # the states at the nodes are kept only for a trajectory
        out = []
        if not req.sensitivity:
            rhs, y = state_rhs(system, basis, mask, lam), x0
            for k in range(len(dts)):
                y = step(rhs, k, y)
                if keep:
                    out.append(y)
            tr = Trajectory(x_T=y, backend=self.name)
        else:
            with torch.no_grad():
                rhs = variational_rhs(system, basis, mask, lam.detach())
                y = (x0.detach(), torch.zeros(x0.shape[0], system.n, lam.shape[1], dtype=x0.dtype, device=x0.device))
                for k in range(len(dts)):
                    y = step(rhs, k, y)
                    if keep:
                        out.append(y[0])
            tr = Trajectory(x_T=y[0], xi_T=y[1], backend=self.name)
        if keep:
            xs = [x0 if not req.sensitivity else x0.detach()] + out
            pos = torch.searchsorted(grid, times)  # every output time is a node of the union grid
            tr.times, tr.x = times, torch.stack([xs[int(i)] for i in pos.tolist()], dim=1)
        return tr


register_backend(FusedBackend())
