"""Tasks ``(K_i, J_i, J_i#, e_i)`` of the task-priority method.

A task sees a :class:`TaskContext` (the active samples' ``lam``, end point
and end-point Jacobian) and returns a :class:`TaskEval` with, per sample,
the value ``K_i (B, s_i)``, the error ``e_i (B, s_i)`` driven to zero by the
update, and the Jacobian ``dK_i/dlam (B, s_i, d)``.

Per-sample task data (targets) are given for the whole batch; the planner
passes the indices of the active samples in ``ctx.index`` and tasks select
their rows with :meth:`Task.rows`.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import torch

from .basis import ControlBasis
from .rollout import Integrator, Trajectory, rollout
from .systems.base import AffineSystem

__all__ = ["TaskContext", "TaskEval", "Task", "EndpointTask", "ControlEnergyTask", "FunctionTask"]


@dataclass
class TaskContext:
    """What a task may use.  Shapes are those of the ``B_a`` active samples."""

    system: AffineSystem
    basis: ControlBasis
    T: float
    integrator: Integrator
    index: torch.Tensor  # (B_a,) indices into the full batch
    lam: torch.Tensor  # (B_a, d)
    x0: torch.Tensor  # (B_a, n)
    y: torch.Tensor  # (B_a, r) end-point output
    J_endpoint: torch.Tensor  # (B_a, r, d)
    x_T: torch.Tensor  # (B_a, n)


@dataclass
class TaskEval:
    value: torch.Tensor  # (B, s)
    error: torch.Tensor  # (B, s)
    jacobian: torch.Tensor  # (B, s, d)


class Task(ABC):
    """Base class; subclasses implement :meth:`size` and :meth:`evaluate`."""

    name: str = "task"

    @abstractmethod
    def size(self, system: AffineSystem, basis: ControlBasis) -> int:
        """Dimension ``s`` of the task value."""

    @abstractmethod
    def evaluate(self, ctx: TaskContext) -> TaskEval:
        """Value, error and Jacobian for the active samples."""

    def bind(self, batch_size: int, *, dtype, device) -> "Task":
        """Check per-sample data against the batch size; returns ``self``.

        The planner calls this once before iterating.  The default has no
        per-sample data.
        """
        return self

    def validate(self, system: AffineSystem, basis: ControlBasis) -> None:
        """Check bound data against the system and basis (called after :meth:`bind`)."""

    @staticmethod
    def rows(data: torch.Tensor, ctx: TaskContext) -> torch.Tensor:
        """Rows of per-sample ``data`` for the active samples (shared data: broadcast)."""
        if data.dim() == 1:
            return data.expand(ctx.index.numel(), -1)
        return data[ctx.index]


class EndpointTask(Task):
    """Primary task: reach ``target`` with the output, ``e = h(x(T)) - y_d``.

    ``target``: ``(r,)`` for every sample or ``(B, r)`` per sample.
    """

    name = "endpoint"

    def __init__(self, target):
        self.target = target

    def size(self, system, basis):
        return system.r

    def bind(self, batch_size, *, dtype, device):
        from .validation import as_batched

        self._target = as_batched("target", self.target, batch_size, dtype=dtype, device=device)
        return self

    def validate(self, system, basis):
        if self._target.shape[-1] != system.r:
            raise ValueError(f"target: expected {system.r} entries per sample (outputs {system.output_names or system.r}), "
                             f"got shape {tuple(self._target.shape)}")

    def evaluate(self, ctx):
        tgt = self.rows(self._target, ctx)
        return TaskEval(value=ctx.y, error=ctx.y - tgt, jacobian=ctx.J_endpoint)


class ControlEnergyTask(Task):
    """Secondary task: ``K = 1/2 lam^T Q lam`` with ``Q = int Psi^T sigma Psi dt``.

    ``J = (Q lam)^T`` (``(B, 1, d)``), ``e = K`` (target 0).  ``sigma`` is
    ``(m, m)`` or its diagonal ``(m,)``; the paper uses ``diag(0, 1)``
    (rudder energy only).
    """

    name = "energy"

    def __init__(self, sigma):
        self.sigma = sigma
        self._cache: dict = {}

    def size(self, system, basis):
        return 1

    def gram(self, basis: ControlBasis, T: float, *, dtype, device) -> torch.Tensor:
        key = (id(basis), float(T), dtype, str(device))
        if key not in self._cache:
            self._cache[key] = basis.gram(self.sigma, T, dtype=dtype, device=device)
        return self._cache[key]

    def energy(self, basis: ControlBasis, lam: torch.Tensor, T: float) -> torch.Tensor:
        """``1/2 lam^T Q lam`` of shape ``(B,)``."""
        Q = self.gram(basis, T, dtype=lam.dtype, device=lam.device)
        return 0.5 * ((lam @ Q) * lam).sum(dim=1)

    def evaluate(self, ctx):
        Q = self.gram(ctx.basis, ctx.T, dtype=ctx.lam.dtype, device=ctx.lam.device)
        Ql = ctx.lam @ Q  # Q symmetric
        K = 0.5 * (Ql * ctx.lam).sum(dim=1, keepdim=True)
        return TaskEval(value=K, error=K, jacobian=Ql.unsqueeze(1))


class FunctionTask(Task):
    """A task from any differentiable ``fn(lam, trajectory) -> (B, s)``.

    ``trajectory`` is a :class:`~torchplan.rollout.Trajectory` on the grid
    ``times`` (``x`` of shape ``(B, K, n)``), integrated differentiably; the
    Jacobian comes from reverse-mode autograd with the batch-sum trick
    (``s`` backward passes).  The error is ``value - target`` (``target``
    defaults to zero).  With ``times=None`` only ``trajectory.x_T`` is given.
    """

    def __init__(self, fn: Callable[[torch.Tensor, Trajectory], torch.Tensor], size: int, *,
                 times=None, target=None, name: str = "function"):
        self.fn = fn
        self._size = int(size)
        self.times = times
        self.target = target
        self.name = name

    def size(self, system, basis):
        return self._size

    def bind(self, batch_size, *, dtype, device):
        from .validation import as_batched

        tgt = torch.zeros(self._size) if self.target is None else self.target
        self._target = as_batched(f"{self.name}.target", tgt, batch_size, dtype=dtype, device=device)
        return self

    def evaluate(self, ctx):
        with torch.enable_grad():
            lg = ctx.lam.detach().requires_grad_(True)
            tr = rollout(ctx.system, ctx.basis, ctx.x0, lg, ctx.T, integrator=ctx.integrator, times=self.times)
            val = self.fn(lg, tr)
            if val.dim() == 1:
                val = val.unsqueeze(1)
            rows = []
            for i in range(val.shape[1]):
                (g,) = torch.autograd.grad(val[:, i].sum(), lg, retain_graph=i < val.shape[1] - 1, allow_unused=True)
                rows.append(torch.zeros_like(lg) if g is None else g)
        val = val.detach()
        return TaskEval(value=val, error=val - self.rows(self._target, ctx), jacobian=torch.stack(rows, dim=1))
