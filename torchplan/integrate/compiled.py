"""The compiled backend: the fused RK4 step through ``torch.compile``.

Pointwise systems (with :meth:`~torchplan.systems.base.AffineSystem.rhs`) are
stepped batch last (``x_i`` as ``(1, B)``, ``xi_i`` as ``(d, B)``, ``A xi``
as explicit sums over the non-zero entries of the generated ``A``), which
inductor fuses into one vectorised C++ kernel per RK4 step (``unroll`` steps
per call); other systems compile the matrix-layout step.  The first call per
system type, basis type, dtype, device and batch-size class (``B = 1`` or
``B >= 2``) compiles (tens of seconds on a small CPU; inductor also caches on
disk); agreement with the reference backend is then ~1e-13 relative.

Sensitivity rollouts only (``sensitivity=True``, end points): state-only
rollouts and time grids are left to the other backends.  When
``torch.compile`` fails (e.g. no C++ compiler), :class:`BackendUnavailable`
is raised and :func:`~torchplan.integrate.rollout` falls back to the eager
``"fused"`` backend, with one warning and the reason recorded in every
:class:`~torchplan.integrate.Trajectory` it returns.
"""
from __future__ import annotations

import torch

from .fused import FusedBackend, fixed_steps
from .backend import BackendUnavailable, RolloutRequest, register_backend, rk4_only
from .rhs import pointwise_variational_rhs, rk38_step, variational_rhs
from .settings import Trajectory

__all__ = ["CompiledBackend"]


def _steps_pointwise(system, basis, mask, lamT, tt, zT):
    """``K = tt.shape[0]`` RK4 steps in the pointwise layout; ``tt (K, 3)`` rows ``(t0, dt, t1)``.

    ``zT (n + n*d, B)`` holds ``x`` then ``xi`` row by row, one sample per
    column; one tensor in and one out keeps the compiled strides fixed.
    """
    B = zT.shape[1]
    n, d = system.n, lamT.shape[0]
    y = tuple(zT[i:i + 1] for i in range(n)) + tuple(zT[n + i * d:n + (i + 1) * d] for i in range(n))
    rhs = pointwise_variational_rhs(system, basis, mask, lamT)
    for k in range(tt.shape[0]):
        y = rk38_step(rhs, tt[k, 0], tt[k, 1], tt[k, 2], y)
    return torch.cat(y, dim=0).view(n + n * d, B)


def _step_matrix(system, basis, mask, lam, t0, dt, t1, x, xi):
    return rk38_step(variational_rhs(system, basis, mask, lam), t0, dt, t1, (x, xi))


def _is_compile_error(exc: Exception) -> bool:
    mod = type(exc).__module__ or ""
    return mod.startswith(("torch._dynamo", "torch._inductor", "torch._subclasses")) or isinstance(
        exc, (OSError, ImportError, NotImplementedError))


def _mark_batch(*tensors):
    for t in tensors:  # batch last
        if t.shape[-1] >= 2:
            torch._dynamo.mark_dynamic(t, t.dim() - 1)


class CompiledBackend(FusedBackend):
    name = "compiled"
    fallback = "fused"

    def __init__(self):
        super().__init__()
        self._compiled: dict = {}

    def check_settings(self, integrator) -> str | None:
        return rk4_only(integrator)

    def unsupported(self, req: RolloutRequest) -> str | None:
        if not req.sensitivity:
            return "compiles sensitivity rollouts only (state-only rollouts run eagerly)"
        return super().unsupported(req)

    def _fn(self, fn, key):
        """``torch.compile(fn)`` cached per ``key``; only the batch dimension is symbolic."""
        full = (fn.__name__,) + key
        if full not in self._compiled:
            self._compiled[full] = torch.compile(fn, dynamic=None)
        return self._compiled[full]

    def run(self, req: RolloutRequest) -> Trajectory:
        try:
            return self._run(req)
        except Exception as exc:  # torch.compile unavailable (no C++ compiler, unsupported backend, ...)
            if not _is_compile_error(exc):
                raise
            raise BackendUnavailable(f"torch.compile failed: {type(exc).__name__}: "
                                     f"{str(exc).splitlines()[0][:200] if str(exc) else ''}") from exc

    def _run(self, req: RolloutRequest) -> Trajectory:
        system, basis, x0 = req.system, req.basis, req.x0
        B, n = x0.shape
        d = req.lam.shape[1]
        dtype, device = x0.dtype, x0.device
        grid, ts, dts = fixed_steps(req)
        mask = basis.mask(dtype=dtype, device=device)
        key = (type(system), type(basis), dtype, device.type)
        with torch.no_grad():
            lam = req.lam.detach()
            if system.pointwise:
                system.generated_linearization()  # generate (sympy) outside the compiled region
                tt = torch.stack([grid[:-1], grid[1:] - grid[:-1], grid[1:]], dim=1)  # (steps, 3)
                K = req.integrator.unroll
                chunk = self._fn(_steps_pointwise, key + (K,))
                zT = torch.cat([x0.detach().T, torch.zeros(n * d, B, dtype=dtype, device=device)], dim=0).contiguous()
                lamT = lam.T.contiguous()
                _mark_batch(zT, lamT)
                full = (tt.shape[0] // K) * K
                for k in range(0, full, K):
                    zT = chunk(system, basis, mask, lamT, tt[k:k + K], zT)
                for k in range(full, tt.shape[0]):  # remainder, eager
                    zT = _steps_pointwise(system, basis, mask, lamT, tt[k:k + 1], zT)
                return Trajectory(x_T=zT[:n].T.contiguous(), xi_T=zT[n:].reshape(n, d, B).permute(2, 0, 1).contiguous(),
                                  backend=self.name, compiled=True)
            step = self._fn(_step_matrix, key)
            x, xi = x0.detach(), torch.zeros(B, n, d, dtype=dtype, device=device)
            for k in range(len(dts)):
                x, xi = step(system, basis, mask, lam, ts[k], dts[k], ts[k + 1], x, xi)
        return Trajectory(x_T=x, xi_T=xi, backend=self.name, compiled=True)


register_backend(CompiledBackend())
