"""One checked problem batch (:class:`Problem`) and its batched evaluation (:class:`Evaluation`)."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..basis import ControlBasis
from ..jacobian import endpoint_evaluator
from ..systems.base import AffineSystem
from ..tasks import Task, TaskContext, TaskEval
from ..validation import as_batched, batch_size_of, check_positive, infer_dtype_device

__all__ = ["Problem", "Evaluation", "check_inputs"]


@dataclass
class Problem:
    """What one single-batch solve works on: bound tasks, checked inputs, settings.

    ``x0 (B, n)``, ``lam0 (B, d)``, ``gains (B, l)``; ``tasks[0]`` is the primary task
    (with constraint rows stacked below it when the solve has constraints).  ``hessian0 (B, d, d)`` or
    ``None``: where its rows are finite, the priority rule's first quasi-Newton matrix of the Lagrangian
    (a nearby plan's :attr:`~torchplan.sensitivity.Sensitivity.hessian`) instead of the objective's Hessian.
    """

    system: AffineSystem
    basis: ControlBasis
    tasks: list[Task]
    x0: torch.Tensor
    lam0: torch.Tensor
    T: float
    gains: torch.Tensor
    settings: object  # PlannerSettings
    hessian0: torch.Tensor | None = None

    def rows(self, sel: torch.Tensor) -> torch.Tensor | None:
        """``hessian0`` of the samples ``sel`` (``None`` without one)."""
        return None if self.hessian0 is None else self.hessian0[sel]

    @property
    def B(self) -> int:
        return self.x0.shape[0]

    @property
    def sizes(self) -> list[int]:
        """``s_i`` of every task."""
        return [t.size(self.system, self.basis) for t in self.tasks]

    def evaluate(self, index: torch.Tensor, lam: torch.Tensor, ran: dict) -> "Evaluation":
        """End point, Jacobian and task evaluations of the samples ``index (B_a,)`` at ``lam (B_a, d)``.

        Records the backend that ran in ``ran`` (keys ``(backend, compiled, fallback)``, in order).
        """
        s = self.settings
        x0 = self.x0 if index.numel() == self.B else self.x0[index]
        endpoint = self.__dict__.get("_endpoint")
        if endpoint is None:  # one per problem: the rollouts of the loop resolved once
            endpoint = self._endpoint = endpoint_evaluator(self.system, self.basis, self.T, method=s.jacobian,
                                                           integrator=s.integrator)
        ep = endpoint(x0, lam)
        tr = ep.trajectory
        ran.setdefault((tr.backend, tr.compiled, tr.fallback), None)
        ctx = TaskContext(system=self.system, basis=self.basis, T=self.T, integrator=s.integrator, index=index,
                          lam=lam, x0=x0, y=ep.y, J_endpoint=ep.J, x_T=ep.x_T)
        evals = [t.evaluate(ctx) for t in self.tasks]
        e1 = evals[0].error.norm(dim=1)
        parts = [e1[:, None], lam]
        for ev in evals:
            parts += [ev.value, ev.jacobian.flatten(1)]
        finite = torch.isfinite(torch.cat(parts, dim=1)).all(dim=1)  # every value, Jacobian and lam finite
        return Evaluation(y=ep.y, x_T=ep.x_T, tasks=evals, e1=e1, finite=finite, J=ep.J)


@dataclass
class Evaluation:
    """One batched evaluation of ``B_a`` samples: end point ``y (B_a, r)``, ``x_T (B_a, n)``, the task
    evaluations, ``e1 = ||e_1|| (B_a,)``, ``finite (B_a,)`` (false where a value, a Jacobian or ``lam``
    is not finite) and the end-point Jacobian ``J (B_a, r, d)``."""

    y: torch.Tensor
    x_T: torch.Tensor
    tasks: list[TaskEval]
    e1: torch.Tensor
    finite: torch.Tensor
    J: torch.Tensor | None = None

    def select(self, sel: torch.Tensor) -> "Evaluation":
        """The rows ``sel`` (bool mask or index tensor)."""
        return Evaluation(y=self.y[sel], x_T=self.x_T[sel], tasks=[ev.select(sel) for ev in self.tasks],
                          e1=self.e1[sel], finite=self.finite[sel], J=None if self.J is None else self.J[sel])


def check_inputs(system, basis, tasks, x0, lam0, T, gains):
    """Checked, batched ``(x0 (B, n), lam0 (B, d), T, gains (B, l), dtype, device, B)``; ``ValueError``
    naming the argument (and the samples) otherwise."""
    if not isinstance(system, AffineSystem):
        raise ValueError(f"system: expected an AffineSystem, got {type(system).__name__}")
    if not isinstance(basis, ControlBasis):
        raise ValueError(f"basis: expected a ControlBasis, got {type(basis).__name__}")
    if basis.m != system.m:
        raise ValueError(f"basis: has {basis.m} controls but the system has m = {system.m}")
    if not tasks or not all(isinstance(t, Task) for t in tasks):
        raise ValueError("tasks: expected a non-empty list of Task objects, the primary (end-point) task first")
    T = check_positive("T", T)
    per_sample = {f"{t.name}.target": t.target for t in tasks if getattr(t, "target", None) is not None}
    dtype, device = infer_dtype_device(x0=x0, lam0=lam0, gains=gains, **per_sample)
    B = batch_size_of(x0=x0, lam0=lam0, gains=gains, **per_sample)
    x0 = as_batched("x0", x0, B, width=system.n, dtype=dtype, device=device)
    lam0 = as_batched("lam0", lam0, B, width=basis.d, dtype=dtype, device=device)
    x0 = x0.expand(B, -1).clone() if x0.dim() == 1 else x0.clone()
    lam0 = lam0.expand(B, -1).clone() if lam0.dim() == 1 else lam0.clone()
    system.check_state(x0, "x0")
    g = as_batched("gains", gains, B, width=len(tasks), dtype=dtype, device=device)
    g = g.expand(B, -1) if g.dim() == 1 else g
    neg = torch.nonzero((g < 0).any(dim=1)).flatten().tolist()
    if neg:
        raise ValueError(f"gains: must be non-negative, negative in samples {neg[:10]}; use gains >= 0 (paper: 0.08, 0.04)")
    return x0, lam0, T, g, dtype, device, B
