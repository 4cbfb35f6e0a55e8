"""Tasks ``(K_i, J_i, J_i#, e_i)`` of the task-priority method.

A task sees a :class:`TaskContext` (the active samples' ``lam``, end point
and end-point Jacobian) and returns a :class:`TaskEval` with, per sample,
the value ``K_i (B, s_i)``, the error ``e_i (B, s_i)`` driven to zero by the
update, and the Jacobian ``dK_i/dlam (B, s_i, d)``.

Per-sample task data (targets) are given for the whole batch; the planner
passes the indices of the active samples in ``ctx.index`` and tasks select
their rows with :meth:`Task.rows`.

Tasks are immutable: :meth:`Task.bind` returns a *bound copy* that holds what
depends on the problem (targets as tensors, Gram matrices, sampling grids),
so one task object can be reused with any system, basis or horizon.
"""
from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import torch

from .basis import ControlBasis
from .integrate import Integrator, Trajectory, rollout
from .systems.base import AffineSystem, batch_jacobian
from .validation import as_batched

__all__ = ["TaskContext", "TaskEval", "Task", "EndpointTask", "ControlEnergyTask", "FunctionTask",
           "ControlBoundTask", "ObstacleTask", "trapezoid_weights", "penalty_integral"]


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
    """``value (B, s)``, ``error (B, s)``, ``jacobian (B, s, d)``; ``active (B, s)`` bool or
    ``None`` (all rows active): rows of set-based constraints that are satisfied are inactive
    (zero error, left out of the pseudo-inverse, see :func:`~torchplan.linalg.pinv`)."""

    value: torch.Tensor  # (B, s)
    error: torch.Tensor  # (B, s)
    jacobian: torch.Tensor  # (B, s, d)
    active: torch.Tensor | None = None  # (B, s) bool

    def select(self, mask: torch.Tensor) -> "TaskEval":
        """The rows of the samples selected by ``mask`` (bool ``(B,)`` or an index tensor)."""
        return TaskEval(value=self.value[mask], error=self.error[mask], jacobian=self.jacobian[mask],
                        active=None if self.active is None else self.active[mask])


class Task(ABC):
    """Base class; subclasses implement :meth:`size` and :meth:`evaluate`."""

    name: str = "task"

    @abstractmethod
    def size(self, system: AffineSystem, basis: ControlBasis) -> int:
        """Dimension ``s`` of the task value."""

    @abstractmethod
    def evaluate(self, ctx: TaskContext) -> TaskEval:
        """Value, error and Jacobian for the active samples."""

    def bind(self, system: AffineSystem, basis: ControlBasis, T: float, *, batch_size: int, dtype, device) -> "Task":
        """A bound copy for one problem batch (``self`` is left unchanged).

        The planner calls this once before iterating.  Subclasses check
        their data against the system, the basis and the batch size and
        precompute what depends on them in :meth:`_bind`.
        """
        bound = copy.copy(self)
        bound._bind(system, basis, float(T), batch_size=batch_size, dtype=dtype, device=device)
        return bound

    def _bind(self, system, basis, T: float, *, batch_size: int, dtype, device) -> None:
        """Set the bound copy's data (called on the copy).  Default: nothing to bind."""

    def quadratic_model(self, ev: TaskEval):
        """The task as an objective for the refinement on the solution manifold: ``(phi (B,), g (B, d),
        H (B, d, d))``, value, gradient and Hessian in ``lam`` at the evaluation ``ev``.

        Default: ``phi = 1/2 ||e||^2`` with the Gauss-Newton Hessian ``H = J^T J``, ``g = J^T e``.
        A task that knows its exact quadratic form (:class:`ControlEnergyTask`) overrides it.
        """
        J = ev.jacobian
        return (0.5 * ev.error.pow(2).sum(dim=1), (J.transpose(-1, -2) @ ev.error.unsqueeze(-1)).squeeze(-1),
                J.transpose(-1, -2) @ J)

    def weighted_coefficients(self, d: int, device=None) -> torch.Tensor:
        """``(d,)`` bool: the coefficients of ``lam`` this task weighs (default: all).  The refinement moves
        only these (a coefficient the task does not see has no say in it)."""
        return torch.ones(d, dtype=torch.bool, device=device)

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

    def _bind(self, system, basis, T, *, batch_size, dtype, device):
        self._target = as_batched("target", self.target, batch_size, dtype=dtype, device=device)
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

    def size(self, system, basis):
        return 1

    def gram(self, basis: ControlBasis, T: float, *, dtype, device) -> torch.Tensor:
        """``Q = int_0^T Psi^T sigma Psi dt`` ``(d, d)`` of ``basis``."""
        return basis.gram(self.sigma, T, dtype=dtype, device=device)

    def _bind(self, system, basis, T, *, batch_size, dtype, device):
        self._Q = self.gram(basis, T, dtype=dtype, device=device)

    def energy(self, basis: ControlBasis, lam: torch.Tensor, T: float) -> torch.Tensor:
        """``1/2 lam^T Q lam`` of shape ``(B,)``."""
        Q = self.gram(basis, T, dtype=lam.dtype, device=lam.device)
        return 0.5 * ((lam @ Q) * lam).sum(dim=1)

    def evaluate(self, ctx):
        Ql = ctx.lam @ self._Q  # Q symmetric
        K = 0.5 * (Ql * ctx.lam).sum(dim=1, keepdim=True)
        return TaskEval(value=K, error=K, jacobian=Ql.unsqueeze(1))

    def quadratic_model(self, ev: TaskEval):
        """Exact: ``phi = K = 1/2 lam^T Q lam``, ``g = Q lam``, ``H = Q``."""
        g = ev.jacobian[:, 0, :]
        return ev.value[:, 0], g, self._Q.expand(g.shape[0], -1, -1)

    def hessian(self) -> torch.Tensor:
        """``Q (d, d)`` of the bound task (:meth:`bind` first)."""
        return self._Q

    def weighted_coefficients(self, d: int, device=None) -> torch.Tensor:
        """The coefficients with a non-zero row of ``Q`` (``sigma = diag(0, 1)``: not the ship's thrust)."""
        return self._Q.abs().sum(dim=1).to(device) > 0


class FunctionTask(Task):
    """A task from any differentiable ``fn(lam, trajectory) -> (B, s)``.

    ``trajectory`` is a :class:`~torchplan.integrate.Trajectory` on the grid
    ``times`` (``x`` of shape ``(B, K, n)``), integrated differentiably; the
    Jacobian comes from reverse-mode autograd with the batch-sum trick
    (``s`` backward passes, :func:`~torchplan.systems.base.batch_jacobian`).
    The error is ``value - target`` (``target`` defaults to zero).  With
    ``times=None`` only ``trajectory.x_T`` is given.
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

    def _bind(self, system, basis, T, *, batch_size, dtype, device):
        tgt = torch.zeros(self._size, dtype=dtype, device=device) if self.target is None else self.target
        self._target = as_batched(f"{self.name}.target", tgt, batch_size, dtype=dtype, device=device)

    def evaluate(self, ctx):
        with torch.enable_grad():
            lg = ctx.lam.detach().requires_grad_(True)
            tr = rollout(ctx.system, ctx.basis, ctx.x0, lg, ctx.T, integrator=ctx.integrator, times=self.times)
            val = self.fn(lg, tr)
            if val.dim() == 1:
                val = val.unsqueeze(1)
            J = batch_jacobian(val, lg)
        val = val.detach()
        return TaskEval(value=val, error=val - self.rows(self._target, ctx), jacobian=J)


# --- inequality tasks as smooth zero-iff-satisfied penalties -----------------
#
# A control band and a set of discs are each written once below: the violation ``g`` (``<= 0``:
# satisfied) and the penalty integral ``int max(g + margin, 0)^2 dt``.  The tasks use the integral
# itself (no margin); the hard constraints of :mod:`torchplan.constraints` build on the same
# classes and take the square root of the margin-tightened integral as a set-based row.


def trapezoid_weights(t: torch.Tensor) -> torch.Tensor:
    """Trapezoid-rule weights ``(K,)`` on an increasing grid ``t (K,)``."""
    dt = t[1:] - t[:-1]
    w = torch.zeros_like(t)
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    return w


def penalty_integral(g: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``int max(g, 0)^2 dt`` with quadrature weights ``w (K,)`` along axis 1 of ``g (B, K, ...)``: ``(B, ...)``.

    Zero iff ``g <= 0`` at every grid time, ``C^1`` in ``g``.
    """
    return (torch.clamp(g, min=0.0) ** 2 * w.reshape(-1, *([1] * (g.dim() - 2)))).sum(dim=1)


class _ControlBand:
    """``lower <= u <= upper`` on one control, planned on ``samples`` equally spaced times: the
    argument checks, the violation :meth:`excess` and the planning grid shared by
    :class:`ControlBoundTask` and :class:`~torchplan.constraints.ControlBound`."""

    def _set_band(self, lower: float, upper: float, samples: int) -> None:
        if not (lower < upper):
            raise ValueError(f"lower/upper: need lower < upper, got lower={lower}, upper={upper}")
        if not (isinstance(samples, int) and samples >= 2):
            raise ValueError(f"samples: need an integer >= 2, got {samples!r}")
        self.lower, self.upper, self.samples = float(lower), float(upper), samples

    def excess(self, u: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
        """``g + margin = max(u - upper + margin, lower + margin - u)`` elementwise (``g <= 0``: inside the band)."""
        return torch.maximum(u - (self.upper - margin), (self.lower + margin) - u)

    def planning_grid(self, basis: ControlBasis, T: float, *, dtype, device):
        """``(Psi (K, m, d), w (K,))``: the basis on the ``samples`` planning times and their trapezoid weights."""
        t = torch.linspace(0.0, float(T), self.samples, dtype=dtype, device=device)
        return basis.psi(t), trapezoid_weights(t)


class _Discs:
    """Discs that the positions ``p = x[..., position]`` keep out of, grown by ``clearance`` while
    planning: the argument checks, ``g_j = r_j - |p - c_j|`` (:meth:`gaps`) and its penalty
    integral shared by :class:`ObstacleTask` and :class:`~torchplan.constraints.ObstacleAvoidance`."""

    def _set_discs(self, centers, radii, clearance: float, position, *, per_sample: bool, zero_radii: bool) -> None:
        c = torch.as_tensor(centers, dtype=torch.float64)
        c = c.unsqueeze(0) if c.dim() == 1 else c
        if c.dim() not in ((2, 3) if per_sample else (2,)) or c.shape[-1] != 2:
            shapes = "(J, 2) or (B, J, 2)" if per_sample else "(J, 2)"
            raise ValueError(f"centers: expected shape {shapes}, got {tuple(c.shape)}")
        r = torch.as_tensor(radii, dtype=torch.float64)
        r = r.reshape(-1) if c.dim() == 2 else r.reshape(c.shape[0], -1)
        if r.shape[-1] == 1 and c.shape[-2] > 1:
            r = r.expand(*c.shape[:-1]).clone()
        if r.shape != c.shape[:-1] or not bool(((r >= 0) if zero_radii else (r > 0)).all()):
            kind = "non-negative" if zero_radii else "positive"
            raise ValueError(f"radii: expected {c.shape[-2]} {kind} radii per sample, got {r.tolist()}")
        if not clearance >= 0:
            raise ValueError(f"clearance: must be >= 0, got {clearance}")
        self.centers, self.radii, self.clearance = c, r, float(clearance)
        self.position = tuple(int(i) for i in position)

    def _check_position(self, system: AffineSystem) -> None:
        if not all(0 <= i < system.n for i in self.position):
            raise ValueError(f"position: state indices {self.position} out of range for n = {system.n}")

    def distances(self, x: torch.Tensor, index: torch.Tensor | None = None) -> torch.Tensor:
        """``|p - c_j|`` for states ``x (B_a, K, n)`` of the samples ``index``: ``(B_a, K, J)``.

        ``index`` selects the rows of per-sample discs ``(B, J, 2)`` (``None``: all); shared discs
        take states of any leading shape ``(..., n)``.
        """
        c = self.centers.to(dtype=x.dtype, device=x.device)
        if c.dim() == 3:  # per sample: (B, J, 2) -> (B_a, 1, J, 2)
            c = (c if index is None else c[index])[:, None]
        p = x[..., list(self.position)]
        return torch.sqrt(((p.unsqueeze(-2) - c) ** 2).sum(-1) + 1e-24)

    def gaps(self, x: torch.Tensor, index: torch.Tensor | None = None) -> torch.Tensor:
        """``g_j = r_j - |p - c_j|`` (``<= 0``: outside disc ``j``), shapes as :meth:`distances`."""
        r = self.radii.to(dtype=x.dtype, device=x.device)
        if r.dim() == 2:  # per sample: (B, J) -> (B_a, 1, J)
            r = (r if index is None else r[index])[:, None]
        return r - self.distances(x, index)

    def penalty(self, x: torch.Tensor, w: torch.Tensor, index: torch.Tensor | None = None) -> torch.Tensor:
        """``K_j = int max(g_j + clearance, 0)^2 dt`` ``(B_a, J)`` of states ``x (B_a, K, n)``, weights ``w (K,)``."""
        return penalty_integral(self.gaps(x, index) + self.clearance, w)


class ControlBoundTask(_ControlBand, Task):
    """Keep control ``index`` of the basis (``u = Psi lam``) inside ``[lower, upper]`` over ``[0, T]``.

    Value (``s = 1``), target 0::

        K(lam) = int_0^T  max(u_i - upper, 0)^2 + max(lower - u_i, 0)^2  dt

    by the trapezoid rule on ``samples`` equally spaced times (so the check
    is on that grid: choose ``samples`` fine enough for the basis).  ``K`` is
    ``C^1``, zero iff ``lower <= u_i(t_k) <= upper`` on every grid time, and
    positive otherwise.  ``J = dK/dlam (B, 1, d)`` comes by autograd through
    ``u = Psi lam`` only (no rollout), so the task costs microseconds.
    :class:`~torchplan.constraints.ControlBound` is the same band as a hard
    constraint (on the controls the system receives).

    Inside the bounds ``K = 0`` *and* ``J = 0``: the Gram matrix ``J J^T`` is
    singular, :func:`~torchplan.linalg.pinv` returns ``J# = 0`` and the
    projector ``I - J# J = I``; the planner then treats the task as absent
    for that sample (lower-priority tasks act in the null space of the
    higher ones only).  The task cannot be the primary task for that reason.
    """

    name = "bound"

    def __init__(self, index: int, lower: float = -float("inf"), upper: float = float("inf"), *,
                 samples: int = 3001, name: str | None = None):
        self._set_band(lower, upper, samples)
        self.index = int(index)
        if name is not None:
            self.name = name

    def size(self, system, basis):
        if not -basis.m <= self.index < basis.m:
            raise ValueError(f"index: control {self.index} does not exist, the basis has m = {basis.m} controls")
        return 1

    def _grid(self, basis: ControlBasis, T: float, *, dtype, device):
        """``(Phi (K, d), w (K,))``: the bounded control's basis rows on the grid and trapezoid weights."""
        psi, w = self.planning_grid(basis, T, dtype=dtype, device=device)
        return psi[:, self.index, :], w

    def _bind(self, system, basis, T, *, batch_size, dtype, device):
        self.size(system, basis)
        self._Phi, self._w = self._grid(basis, T, dtype=dtype, device=device)

    def value(self, basis: ControlBasis, lam: torch.Tensor, T: float) -> torch.Tensor:
        """``K(lam)`` of shape ``(B,)`` (differentiable)."""
        return self._value(lam, *self._grid(basis, T, dtype=lam.dtype, device=lam.device))

    def _value(self, lam, Phi, w):
        return penalty_integral(self.excess(lam @ Phi.T), w)  # u = lam @ Phi^T: (B, K)

    def evaluate(self, ctx):
        with torch.enable_grad():
            lg = ctx.lam.detach().requires_grad_(True)
            K = self._value(lg, self._Phi, self._w).unsqueeze(1)
            J = batch_jacobian(K, lg)
        K = K.detach()
        return TaskEval(value=K, error=K, jacobian=J)


class ObstacleTask(_Discs, FunctionTask):
    """Keep the route a ``clearance`` away from circular obstacles.

    ``centers (J, 2)``, ``radii (J,)`` in the units of the position
    coordinates ``position`` (state indices; ``(0, 1)`` is ``(n, e)`` for the
    ship, ``(x, y)`` for the hovercraft and the unicycle).  With the
    trajectory sampled on ``times`` (differentiable rollout; ``0`` and ``T``
    are added), the value (``s = 1``, target 0) is::

        K = int_0^T sum_j max(radii_j + clearance - |p(t) - c_j|, 0)^2 dt

    (trapezoid rule on the grid).  ``K = 0`` iff every sampled position keeps
    the clearance; between grid times it is not checked, so take the grid
    finer than ``clearance / speed``.  The Jacobian comes by reverse-mode
    autograd through the rollout (:class:`FunctionTask`); as for
    :class:`ControlBoundTask`, ``K = 0`` gives ``J = 0`` and the planner skips
    the task at that sample.  :class:`~torchplan.constraints.ObstacleAvoidance`
    is the same discs as a hard constraint.
    """

    def __init__(self, centers, radii, clearance: float = 0.0, times=None, *,
                 position: tuple[int, int] = (0, 1), name: str = "obstacle"):
        self._set_discs(centers, radii, clearance, position, per_sample=False, zero_radii=True)
        if times is None:
            raise ValueError("times: the obstacle task needs a sampling grid, e.g. torch.linspace(0, T, 301)")
        super().__init__(self._penetration, 1, times=times, name=name)

    def _bind(self, system, basis, T, *, batch_size, dtype, device):
        self._check_position(system)
        super()._bind(system, basis, T, batch_size=batch_size, dtype=dtype, device=device)

    def _penetration(self, lam, tr: Trajectory) -> torch.Tensor:
        return self.penalty(tr.x, trapezoid_weights(tr.times)).sum(-1)
