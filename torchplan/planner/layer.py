"""A plan as a differentiable layer.

When the primary task's ``target`` or ``x0`` require grad, :func:`~torchplan.planner.plan` returns a
``lam`` with a ``grad_fn``: its backward pass gives the incoming gradient's products with the plan's
sensitivity (the implicit function theorem on the optimality system of the rule that produced the plan) in
the adjoint form, :func:`torchplan.adjoint.plan_vjp` (the start's only when ``x0`` requires grad); it never
backpropagates through the iterations.
A sample that did not converge has no sensitivity: its gradient is NaN where the incoming gradient
on its row is non-zero.
"""
from __future__ import annotations

import copy

import torch

from ..result import PlanResult

__all__ = ["requires_grad", "detached", "attach"]


def requires_grad(tasks, x0) -> bool:
    """Whether ``x0`` or the primary task's target is a tensor that requires grad (grad mode on)."""
    if not torch.is_grad_enabled():
        return False
    target = getattr(tasks[0], "target", None) if tasks else None
    return any(isinstance(v, torch.Tensor) and v.requires_grad for v in (x0, target))


def detached(tasks, x0):
    """``(tasks, x0)`` with the primary's target and ``x0`` detached (the tasks shallow-copied, not changed)."""
    tasks = list(tasks)
    if isinstance(getattr(tasks[0], "target", None), torch.Tensor):
        tasks[0] = copy.copy(tasks[0])
        tasks[0].target = tasks[0].target.detach()
    return tasks, (x0.detach() if isinstance(x0, torch.Tensor) else x0)


class _PlanLayer(torch.autograd.Function):
    """``lam = plan(target, x0)``; backward: ``dL/dy_d = S_target^T g``, ``dL/dx0 = S_x0^T g`` per sample."""

    @staticmethod
    def forward(ctx, lam, target, x0, res):  # noqa: D401 - autograd signature
        ctx.res = res
        ctx.shapes = (target.shape, x0.shape)
        return lam.clone()

    @staticmethod
    def backward(ctx, grad):
        from ..adjoint import plan_vjp

        start = ctx.shapes[1].numel() > 0  # x0 requires grad: its vector-Jacobian product too
        # the adjoint form: H on the solution set's tangent space (q = |W| - r forward differences), the start's
        # gradient as n directional derivatives of one scalar (torchplan/adjoint.py), not the whole S_x0
        vjp = plan_vjp(ctx.res, grad, start=start)
        missing = ~vjp.valid & (grad != 0).any(dim=1)
        out = []
        for g, shape in ((vjp.target, ctx.shapes[0]), (vjp.x0, ctx.shapes[1])):
            if g is None or len(shape) == 0 or shape.numel() == 0:
                out.append(None)
                continue
            # a sample without a sensitivity: 0 where its incoming gradient is 0, else NaN
            g = torch.where(vjp.valid[:, None], g, torch.where(missing[:, None], float("nan"), 0.0).to(g.dtype))
            out.append(g if len(shape) == 2 else g.sum(dim=0))
        return None, out[0], out[1], None


def attach(res: PlanResult, target, x0) -> PlanResult:
    """``res`` with ``lam`` as the output of the plan's autograd function on ``target`` and ``x0`` (a tensor that does
    not require grad, or a non-tensor, gets no gradient)."""
    def arg(v):
        return v if isinstance(v, torch.Tensor) and v.requires_grad else torch.empty(0, dtype=res.lam.dtype)

    res.lam = _PlanLayer.apply(res.lam, arg(target), arg(x0), res)
    return res
