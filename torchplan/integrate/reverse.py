""":func:`reverse_rollout`: vector-Jacobian products of the end state, ``xi_T^T w`` and ``Phi(T, 0)^T w``.

The reverse mode of the discrete rollout: for cotangents ``w (B, R, n)`` of ``x(T)`` it returns the gradients
of ``w_r^T x(T; x0, lam)`` with respect to ``lam`` and ``x0``.  The generated reverse kernel
(:mod:`~torchplan.integrate.kernel.codegen_reverse`) serves fixed-step ``rk4`` and ``dop853`` rollouts of
pointwise systems in float64 on the CPU (C++) and on CUDA (its Triton twin,
:func:`~torchplan.integrate.kernel.triton.triton_reverse`), at about two state-only rollouts' time whatever ``d``
(measured on the CPU); everything else
goes through autograd on the eager rollout of the same method (``"fused"`` for the fixed-step methods, the
reference ``"torchdiffeq"`` for the adaptive ones): the same numbers to rounding, much slower.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .backend import BackendUnavailable, RolloutRequest
from .dispatch import rollout
from .settings import Integrator

__all__ = ["ReverseTrajectory", "reverse_rollout", "reverse_kernel_available"]


@dataclass
class ReverseTrajectory:
    """``x_T (B, n)``; ``lam (B, R, d)`` and ``x0 (B, R, n)``: the gradients of ``w_r^T x(T)``; ``backend``: what
    ran (``"kernel"``, or ``"autograd"`` with the reason the kernel did not in ``fallback``)."""

    x_T: torch.Tensor
    lam: torch.Tensor
    x0: torch.Tensor
    backend: str
    fallback: str | None = None


def _request(system, basis, x0, lam, T, integrator) -> RolloutRequest:
    return RolloutRequest(system=system, basis=basis, x0=x0, lam=lam, T=float(T),
                          integrator=integrator.resolved(float(T)), times=None, sensitivity=False)


def reverse_kernel_available(system, basis, x0, lam, T, *, integrator: Integrator = Integrator()) -> str | None:
    """``None`` where :func:`reverse_rollout` would run on the generated kernel, else why not."""
    from .kernel.reverse import kernel_reverse_unsupported

    return kernel_reverse_unsupported(_request(system, basis, x0.detach(), lam.detach(), T, integrator))


def reverse_rollout(system, basis, x0: torch.Tensor, lam: torch.Tensor, T: float, cot: torch.Tensor, *,
                    integrator: Integrator = Integrator()) -> ReverseTrajectory:
    """The gradients of ``cot[:, r]^T x(T; x0, lam)`` (``x0 (B, n)``, ``lam (B, d)``, ``cot (B, R, n)``, ``R >= 1``)
    with respect to ``lam`` and ``x0``, on the discretisation ``integrator``; see the module docstring."""
    B, n = x0.shape
    if cot.dim() != 3 or cot.shape[0] != B or cot.shape[2] != n or cot.shape[1] < 1:
        raise ValueError(f"cot: expected ({B}, R, {n}) with R >= 1, one cotangent of x(T) per row, got "
                         f"{tuple(cot.shape)}")
    x0, lam = x0.detach(), lam.detach()
    req = _request(system, basis, x0, lam, T, integrator)
    from .kernel.reverse import kernel_reverse, kernel_reverse_unsupported

    why = kernel_reverse_unsupported(req)
    if why is None:
        try:
            xT, gl, gx = kernel_reverse(req, cot.to(x0.dtype))
            return ReverseTrajectory(x_T=xT, lam=gl, x0=gx, backend="kernel")
        except (BackendUnavailable, ValueError) as exc:  # no compiler, an expression the emitter cannot write
            why = str(exc)
    integ = req.integrator
    eager = (Integrator(method=integ.method, step_size=integ.step_size, backend="fused") if integ.fixed_step else
             Integrator(method=integ.method, rtol=integ.rtol, atol=integ.atol, options=integ.options,
                        backend="torchdiffeq"))
    with torch.enable_grad():
        xg, lg = x0.clone().requires_grad_(True), lam.clone().requires_grad_(True)
        xT = rollout(system, basis, xg, lg, T, integrator=eager).x_T
        gl, gx = [], []
        for r in range(cot.shape[1]):
            a, b = torch.autograd.grad((xT * cot[:, r].to(xT.dtype)).sum(), (lg, xg), retain_graph=True)
            gl.append(a)
            gx.append(b)
    return ReverseTrajectory(x_T=xT.detach(), lam=torch.stack(gl, 1), x0=torch.stack(gx, 1), backend="autograd",
                             fallback=why)
