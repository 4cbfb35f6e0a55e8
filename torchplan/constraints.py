"""Hard constraints: set-based rows stacked with the primary task, and a final check.

A :class:`Constraint` ``g(t; lam) <= 0`` (a control bound, an obstacle)
enters :func:`~torchplan.planner.plan` (``constraints=[...]``) in two ways:

* **while planning** it contributes residual rows ``rho_j >= 0`` that are
  zero exactly when the (margin-tightened) constraint holds on its planning
  grid::

      rho_j(lam) = sqrt( int_0^T max(g_j(t; lam) + margin, 0)^2 dt )

  (trapezoid rule).  The rows are *set-based*: a row is active only where
  ``rho_j > 0`` (the constraint is violated or within its margin) and is
  then stacked with the end-point error into one primary task ``[e_1;
  rho]``, so the update drives both to zero together and the end point is
  reached inside the constraint set; a satisfied row is inactive (zero
  error, left out of the pseudo-inverse: :func:`~torchplan.linalg.pinv`'s
  ``rows``) and does not restrict the step.  ``rho`` behaves like a
  distance (it vanishes linearly at the boundary, unlike the squared
  penalty ``rho^2`` of :class:`~torchplan.tasks.ControlBoundTask`), so the
  Gauss-Newton iteration on the stack converges.
* **after planning** every sample that met the tolerance is checked on a
  fine grid (:meth:`Constraint.violation`, spacing ``check_spacing``): one
  that violates a constraint by more than ``tolerance`` ends
  ``constraint_violated``, never ``converged``.

The planning margin (``margin`` for bounds, ``clearance`` for obstacles)
makes the converged plan satisfy the unmargined constraint between planning
grid points too.
"""
from __future__ import annotations

from abc import ABC, abstractmethod

import torch

from .basis import ControlBasis
from .integrate import Integrator, rollout, time_grid
from .systems.base import AffineSystem, batch_jacobian
from .tasks import Task, TaskContext, TaskEval, _ControlBand, _Discs, penalty_integral, trapezoid_weights

__all__ = ["Constraint", "ControlBound", "ObstacleAvoidance", "stack_constraints"]


class Constraint(ABC):
    """A hard constraint ``g_j(t; lam) <= 0``, ``j = 1..s`` (see the module docstring)."""

    name: str = "constraint"
    #: largest ``max_t g_j`` on the check grid that still counts as satisfied
    tolerance: float = 1e-9
    #: spacing [time units] of the check grid of :meth:`violation`
    check_spacing: float = 1.0
    #: factor on the residual rows in the stack (> 1: the step favours the constraint over the end point
    #: while both are violated; the solutions are the same)
    weight: float = 1.0
    #: when :func:`~torchplan.planner.plan` stacks the rows by default: ``"always"`` (from the first
    #: iteration) or ``"after"`` (once the sample has converged on the tasks alone)
    phase: str = "always"

    @property
    def planning_margin(self) -> float:
        """How far inside ``g <= 0`` the rows are planned (``margin`` of a bound, ``clearance`` of an obstacle):
        a plan whose ``max_t g`` stays below ``-planning_margin`` has all rows zero around it (the
        sensitivity then is that of the plan without the constraint)."""
        return 0.0

    @abstractmethod
    def size(self, system: AffineSystem, basis: ControlBasis) -> int:
        """Number ``s`` of constraint rows."""

    @abstractmethod
    def residual(self, ctx: TaskContext) -> TaskEval:
        """``rho (B_a, s)`` with its Jacobian and ``active = rho > 0`` for the active samples."""

    @abstractmethod
    def violation(self, system: AffineSystem, basis: ControlBasis, x0: torch.Tensor, lam: torch.Tensor, T: float,
                  integrator: Integrator, index: torch.Tensor) -> torch.Tensor:
        """``max_t g_j(t; lam)`` on the check grid, ``(B_a, s)`` (``<= tolerance``: satisfied), for the
        samples ``index (B_a,)`` of the batch whose ``x0``, ``lam`` are given."""

    #: a bound copy (``self`` unchanged): :meth:`~torchplan.tasks.Task.bind`, which calls :meth:`_bind` on the copy
    bind = Task.bind

    def _bind(self, system, basis, T: float, *, batch_size: int, dtype, device) -> None:
        self.size(system, basis)

    def check_grid(self, T: float, *, dtype, device) -> torch.Tensor:
        """The check grid ``(K,)``: ``0, check_spacing, ..., T`` (``T`` included)."""
        return time_grid(T, self.check_spacing, dtype=dtype, device=device)

    def _rows(self, K: torch.Tensor, dK: torch.Tensor) -> TaskEval:
        """``weight * sqrt(K)`` rows from penalty integrals ``K (B, s)`` and ``dK/dlam (B, s, d)``."""
        active = K > 0
        rho = torch.sqrt(torch.where(active, K, torch.ones_like(K)))
        J = torch.where(active[..., None], self.weight * dK / (2.0 * rho[..., None]), torch.zeros_like(dK))
        rho = torch.where(active, self.weight * rho, torch.zeros_like(rho))
        return TaskEval(value=rho, error=rho, jacobian=J, active=active)


class ControlBound(_ControlBand, Constraint):
    """``lower <= u_k(t) <= upper`` for all ``t`` in ``[0, T]`` (``u`` the applied control).

    ``control``: index or name (``"delta"``).  Planned on ``samples``
    equally spaced times with the band tightened by ``margin``; checked on a
    grid of spacing ``check_spacing`` (default 0.1) with ``tolerance``
    (default 1e-9).  ``g = max(u_k - upper, lower - u_k)``: one row.
    """

    def __init__(self, control, lower: float = -float("inf"), upper: float = float("inf"), *, margin: float = 1e-4,
                 samples: int = 3001, check_spacing: float = 0.1, tolerance: float = 1e-9, name: str | None = None):
        self._set_band(lower, upper, samples)
        if not margin >= 0 or not (upper - lower) > 2 * margin:
            raise ValueError(f"margin: need 0 <= margin < (upper - lower) / 2, got {margin}")
        if not check_spacing > 0:
            raise ValueError(f"check_spacing: must be > 0, got {check_spacing}")
        self.control, self.margin = control, float(margin)
        self.check_spacing, self.tolerance = float(check_spacing), float(tolerance)
        self.name = name or f"bound[{control}]"

    def _index(self, system) -> int:
        names = tuple(system.control_names)
        if isinstance(self.control, str):
            if self.control not in names:
                raise ValueError(f"control: unknown control {self.control!r}; the controls are {names}")
            return names.index(self.control)
        if not (isinstance(self.control, int) and -system.m <= self.control < system.m):
            raise ValueError(f"control: {self.control!r} does not exist, the system has m = {system.m} controls")
        return self.control % system.m

    @property
    def planning_margin(self) -> float:
        return self.margin

    def size(self, system, basis):
        self._index(system)
        return 1

    def _bind(self, system, basis, T, *, batch_size, dtype, device):
        self._k = self._index(system)
        self._psi, self._w = self.planning_grid(basis, T, dtype=dtype, device=device)  # (K, m, d), (K,)

    def residual(self, ctx):
        with torch.enable_grad():
            lg = ctx.lam.detach().requires_grad_(True)
            v = torch.einsum("kmd,bd->bkm", self._psi, lg)
            u = ctx.system.applied_controls(v)[..., self._k]  # (B, K)
            K = penalty_integral(self.excess(u, self.margin), self._w).unsqueeze(1)
            dK = batch_jacobian(K, lg)
        return self._rows(K.detach(), dK)

    def violation(self, system, basis, x0, lam, T, integrator, index=None):
        t = self.check_grid(T, dtype=lam.dtype, device=lam.device)
        u = system.applied_controls(basis.controls(lam, t))[..., self._index(system)]  # (B, K)
        return self.excess(u).amax(dim=1, keepdim=True)


class ObstacleAvoidance(_Discs, Constraint):
    """Keep positions ``p(t) = x(t)[position]`` outside discs: ``|p(t) - c_j| >= r_j``.

    ``centers (J, 2)``, ``radii (J,)`` shared by the batch, or per sample
    ``centers (B, J, 2)``, ``radii (B, J)``; one row per disc,
    ``g_j = r_j - |p(t) - c_j|``.  Planned with the discs grown by
    ``clearance`` on the integrator's step grid (the trajectory's nodes);
    checked on a grid of spacing ``check_spacing`` (default 1.0, the
    trajectory between nodes as :func:`~torchplan.integrate.rollout` returns
    it) with ``tolerance`` (default 1e-9, in position units).

    jacobian: ``"differences"`` (default): central differences of the
    penalty integrals, all ``2 d + 1`` state-only rollouts in one batched
    call (fast backends serve it; step ``h_j = eps^(1/3) max(|lam_j|,
    1e-3)``, relative accuracy ~1e-7 on the ship); ``"autograd"``: reverse
    mode through a differentiable rollout (exact, the cross-check; it runs
    on the torchdiffeq backend and is ~100x slower).
    """

    # the routes of the first iterations cross discs that the final route misses: stack after (docs/constraints.md)
    phase = "after"

    def __init__(self, centers, radii, *, clearance: float = 5.0, position: tuple[int, int] = (0, 1),
                 check_spacing: float = 1.0, tolerance: float = 1e-9, jacobian: str = "differences",
                 name: str = "obstacle"):
        if jacobian not in ("differences", "autograd"):
            raise ValueError(f"jacobian: expected 'differences' or 'autograd', got {jacobian!r}")
        self.jacobian = jacobian
        self._set_discs(centers, radii, clearance, position, per_sample=True, zero_radii=False)
        if not check_spacing > 0:
            raise ValueError(f"check_spacing: must be > 0, got {check_spacing}")
        self.check_spacing, self.tolerance, self.name = float(check_spacing), float(tolerance), name

    @property
    def planning_margin(self) -> float:
        return self.clearance

    def size(self, system, basis):
        self._check_position(system)
        return self.centers.shape[-2]

    def _bind(self, system, basis, T, *, batch_size, dtype, device):
        self.size(system, basis)
        if self.centers.dim() == 3 and self.centers.shape[0] != batch_size:
            raise ValueError(f"centers: per-sample obstacles for {self.centers.shape[0]} samples, the batch has "
                             f"{batch_size}; give (J, 2) shared discs or one row per sample")

    def residual(self, ctx):
        dt = ctx.integrator.step_for(ctx.T) if ctx.integrator.fixed_step else ctx.T / 500
        t = time_grid(ctx.T, float(dt), dtype=ctx.lam.dtype, device=ctx.lam.device)
        w = trapezoid_weights(t)
        if self.jacobian == "differences":
            return self._rows(*self._differences(ctx, t, w))
        with torch.enable_grad():
            lg = ctx.lam.detach().requires_grad_(True)
            tr = rollout(ctx.system, ctx.basis, ctx.x0, lg, ctx.T, integrator=ctx.integrator, times=t)
            K = self.penalty(tr.x, w, ctx.index)  # (B, J)
            if bool((K > 0).any()):
                dK = batch_jacobian(K, lg)
            else:
                dK = torch.zeros(*K.shape, lg.shape[1], dtype=lg.dtype, device=lg.device)
        return self._rows(K.detach(), dK.detach())

    def _differences(self, ctx, t, w):
        """``(K (B, J), dK/dlam (B, J, d))`` by central differences, one rollout of ``B (2 d + 1)`` samples."""
        lam = ctx.lam
        B, d = lam.shape
        h = float(torch.finfo(lam.dtype).eps) ** (1.0 / 3.0) * lam.abs().clamp_min(1e-3)  # (B, d)
        eye = torch.eye(d, dtype=lam.dtype, device=lam.device)
        pert = torch.cat([torch.zeros(1, d, dtype=lam.dtype, device=lam.device), eye, -eye])  # (2d+1, d)
        lams = (lam[:, None, :] + pert[None] * h[:, None, :]).reshape(B * (2 * d + 1), d)
        x0s = ctx.x0.repeat_interleave(2 * d + 1, dim=0)
        tr = rollout(ctx.system, ctx.basis, x0s, lams, ctx.T, integrator=ctx.integrator, times=t)
        K = self.penalty(tr.x, w, ctx.index.repeat_interleave(2 * d + 1)).reshape(B, 2 * d + 1, -1)  # (B, 2d+1, J)
        dK = (K[:, 1:d + 1] - K[:, d + 1:]) / (2.0 * h[:, :, None])  # (B, d, J)
        return K[:, 0], dK.transpose(1, 2)

    def violation(self, system, basis, x0, lam, T, integrator, index=None):
        t = self.check_grid(T, dtype=lam.dtype, device=lam.device)
        tr = rollout(system, basis, x0, lam, T, integrator=integrator, times=t)
        return self.gaps(tr.x, index).amax(dim=1)


def stack_constraints(primary: TaskEval, rows: list[TaskEval]) -> TaskEval:
    """``[e_1; rho_1; ...]``: the primary task with the constraint rows below it.

    ``value`` stays the primary task's; ``active`` is all-true for the
    primary rows.
    """
    if not rows:
        return primary
    B, s = primary.error.shape
    act = primary.active if primary.active is not None else torch.ones(B, s, dtype=torch.bool, device=primary.error.device)
    return TaskEval(value=primary.value, error=torch.cat([primary.error] + [r.error for r in rows], dim=1),
                    jacobian=torch.cat([primary.jacobian] + [r.jacobian for r in rows], dim=1),
                    active=torch.cat([act] + [r.active for r in rows], dim=1))


class StackedPrimary:
    """The primary task with the constraint rows stacked below it (what :func:`~torchplan.planner.plan`
    iterates on when given ``constraints``).  ``value``/``error``: ``(B, r + sum s_j)``: the primary's
    value and error, then the constraint residuals ``rho``."""

    def __init__(self, primary, constraints):
        self.primary, self.constraints = primary, list(constraints)
        self.name = primary.name

    @property
    def target(self):
        return getattr(self.primary, "target", None)

    def size(self, system, basis) -> int:
        return self.primary.size(system, basis) + sum(c.size(system, basis) for c in self.constraints)

    def evaluate(self, ctx) -> TaskEval:
        ev = self.primary.evaluate(ctx)
        rows = [c.residual(ctx) for c in self.constraints]
        st = stack_constraints(ev, rows)
        return TaskEval(value=torch.cat([ev.value] + [r.value for r in rows], dim=1), error=st.error,
                        jacobian=st.jacobian, active=st.active)
