"""Per-sample end-point Jacobians ``J = dh(x(T))/dlam`` of shape ``(B, r, d)``.

Two methods:

* ``"variational"`` (default): integrate ``xi' = A xi + B Psi`` alongside the
  state and take ``J = C(T) xi(T)`` with ``C = dh/dx`` (memory ``O(B n d)``).
* ``"autograd"``: reverse mode through the torchdiffeq rollout, ``r``
  backward passes on the batch sum (:func:`~torchplan.systems.base.batch_jacobian`).

:func:`endpoint_vjp` gives the products ``J^T w`` and ``(dy/dx0)^T w`` for ``R`` output cotangents ``w`` per
sample instead, by the reverse mode of the discrete rollout (:func:`~torchplan.integrate.reverse.reverse_rollout`:
the generated reverse kernel, 0.45 to 0.46 of an evaluation's time on the ship whatever ``d`` and ``n``:
``experiments/results/sensitivity_cost.json``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .basis import ControlBasis
from .integrate import Integrator, PreparedRollout, Trajectory, rollout
from .integrate.reverse import reverse_rollout
from .systems.base import AffineSystem, batch_jacobian

__all__ = ["EndpointEval", "EndpointVJP", "endpoint_jacobian", "endpoint_map", "endpoint_evaluator", "endpoint_vjp",
           "JACOBIAN_METHODS"]

JACOBIAN_METHODS = ("variational", "autograd")


@dataclass
class EndpointEval:
    """``y (B, r)`` end-point output, ``J (B, r, d)`` its Jacobian, ``x_T (B, n)``.

    ``trajectory``: the rollout behind it (its ``backend``, ``compiled`` and
    ``fallback`` say what ran).
    """

    y: torch.Tensor
    J: torch.Tensor
    x_T: torch.Tensor
    trajectory: Trajectory | None = None


def endpoint_map(system, basis, x0, lam, T, *, integrator: Integrator = Integrator()) -> torch.Tensor:
    """``K_1(lam) = h(x(T; x0, lam))`` of shape ``(B, r)``."""
    return system.h(rollout(system, basis, x0, lam, T, integrator=integrator).x_T)


def endpoint_jacobian(
    system: AffineSystem,
    basis: ControlBasis,
    x0: torch.Tensor,
    lam: torch.Tensor,
    T: float,
    *,
    method: str = "variational",
    integrator: Integrator = Integrator(),
) -> EndpointEval:
    """End point and its per-sample Jacobian; see the module docstring."""
    if method == "variational":
        tr = rollout(system, basis, x0, lam, T, integrator=integrator, sensitivity=True)
        C = system.output_jacobian(tr.x_T)
        return EndpointEval(y=system.h(tr.x_T), J=C @ tr.xi_T, x_T=tr.x_T, trajectory=tr)
    if method == "autograd":
        with torch.enable_grad():
            lg = lam.detach().requires_grad_(True)
            tr = rollout(system, basis, x0.detach(), lg, T, integrator=integrator)
            y = system.h(tr.x_T)
            J = batch_jacobian(y, lg)
        tr.x_T = tr.x_T.detach()
        return EndpointEval(y=y.detach(), J=J, x_T=tr.x_T, trajectory=tr)
    raise ValueError(f"jacobian: expected one of {JACOBIAN_METHODS}, got {method!r}")


def endpoint_evaluator(system: AffineSystem, basis: ControlBasis, T: float, *, method: str = "variational",
                       integrator: Integrator = Integrator()):
    """``(x0, lam) -> EndpointEval``: :func:`endpoint_jacobian` for repeated calls of one kind (the
    planner's loop), the same results to the bit; the variational method's rollouts go through one
    :class:`~torchplan.integrate.PreparedRollout`."""
    if method != "variational":
        if method not in JACOBIAN_METHODS:
            raise ValueError(f"jacobian: expected one of {JACOBIAN_METHODS}, got {method!r}")
        return lambda x0, lam: endpoint_jacobian(system, basis, x0, lam, T, method=method, integrator=integrator)
    roll = PreparedRollout(system, basis, T, integrator=integrator, sensitivity=True)

    def evaluate(x0: torch.Tensor, lam: torch.Tensor) -> EndpointEval:
        tr = roll(x0, lam)
        C = system.output_jacobian(tr.x_T)
        return EndpointEval(y=system.h(tr.x_T), J=C @ tr.xi_T, x_T=tr.x_T, trajectory=tr)

    return evaluate


@dataclass
class EndpointVJP:
    """``y (B, r)`` the end-point output; ``lam (B, R, d)`` = ``J^T w_k`` and ``x0 (B, R, n)`` = ``(dy/dx0)^T w_k``
    for the cotangents ``w (B, R, r)``; ``backend``: what ran the reverse pass (``"kernel"`` or ``"autograd"``)."""

    y: torch.Tensor
    lam: torch.Tensor
    x0: torch.Tensor
    backend: str


def endpoint_vjp(system: AffineSystem, basis: ControlBasis, x0: torch.Tensor, lam: torch.Tensor, T: float,
                 w: torch.Tensor, *, integrator: Integrator = Integrator()) -> EndpointVJP:
    """The vector-Jacobian products of the end point ``y = h(x(T; x0, lam))`` for the output cotangents ``w (B, R,
    r)``: one reverse pass of the discrete rollout (:func:`~torchplan.integrate.reverse.reverse_rollout`).  For a
    system whose output selects state components (:meth:`~torchplan.systems.base.AffineSystem.output_selection`)
    the cotangents of ``x(T)`` are ``w`` put in place; for any other output a state-only rollout first gives
    ``x(T)`` and ``C = dh/dx`` there, and the cotangents ``C^T w``."""
    B, n = x0.shape
    if w.dim() != 3 or w.shape[0] != B or w.shape[2] != system.r:
        raise ValueError(f"w: expected ({B}, R, {system.r}), R output cotangents per sample, got {tuple(w.shape)}")
    sel = system.output_selection()
    if sel is not None:
        cot = torch.zeros(B, w.shape[1], n, dtype=x0.dtype, device=x0.device)
        cot[:, :, list(sel)] = w.to(x0.dtype)
    else:
        C = system.output_jacobian(rollout(system, basis, x0.detach(), lam.detach(), T, integrator=integrator).x_T)
        cot = w.to(x0.dtype) @ C  # (B, R, n)
    rv = reverse_rollout(system, basis, x0, lam, T, cot, integrator=integrator)
    return EndpointVJP(y=system.h(rv.x_T), lam=rv.lam, x0=rv.x0, backend=rv.backend)
