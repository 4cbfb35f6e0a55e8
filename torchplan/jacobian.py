"""Per-sample end-point Jacobians ``J = dh(x(T))/dlam`` of shape ``(B, r, d)``.

Two methods:

* ``"variational"`` (default): integrate ``xi' = A xi + B Psi`` alongside the
  state and take ``J = C(T) xi(T)`` with ``C = dh/dx`` (memory ``O(B n d)``).
* ``"autograd"``: reverse mode through the torchdiffeq rollout, ``r``
  backward passes on the batch sum (:func:`~torchplan.systems.base.batch_jacobian`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .basis import ControlBasis
from .integrate import Integrator, PreparedRollout, Trajectory, rollout
from .systems.base import AffineSystem, batch_jacobian

__all__ = ["EndpointEval", "endpoint_jacobian", "endpoint_map", "endpoint_evaluator", "JACOBIAN_METHODS"]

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
