"""Integrator settings, the :class:`Trajectory` a rollout returns, and the fixed-step grid."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch

from .backend import backend_names, get_backend

__all__ = ["Integrator", "Trajectory", "time_grid", "output_grid", "union_grid", "FIXED_STEP_METHODS",
           "DEFAULT_STEPS", "AUTO_STEPS", "AUTO_METHOD"]

#: torchdiffeq's fixed-step methods, and ``"dop853"``: the 8th-order DOP853 tableau at a fixed step
#: (:mod:`torchplan.integrate.tableau`; torchdiffeq has no fixed-step form of it)
FIXED_STEP_METHODS = ("euler", "midpoint", "rk4", "explicit_adams", "implicit_adams", "heun2", "heun3", "dop853")
#: fixed steps on the horizon when ``Integrator.step_size`` is ``None``
DEFAULT_STEPS = 1000
#: ``method="auto"`` outside the planner (a plain :func:`~torchplan.integrate.rollout`): :data:`AUTO_METHOD` with
#: this many steps on the horizon; the planner chooses the step from the problem instead
#: (:mod:`torchplan.planner.discretisation`)
AUTO_STEPS = 100
#: the method ``method="auto"`` resolves to for a smooth basis
AUTO_METHOD = "dop853"


@dataclass(frozen=True)
class Integrator:
    """How :func:`~torchplan.integrate.rollout` integrates.

    ``method`` is any torchdiffeq method, ``"dop853"`` or ``"auto"``.  Fixed-step methods (default
    ``"rk4"``, torchdiffeq's 3/8-rule RK4; ``"dop853"``, the 12-stage 8th-order
    DOP853 tableau at a fixed step) use ``step_size`` [s]; adaptive
    ones (``"dopri5"``, ``"dopri8"``, ...) use ``rtol``/``atol``.  torchdiffeq
    picks one step size for the whole batch in adaptive methods, so samples
    are then coupled through the step-size control (not through the values);
    fixed steps keep every sample independent.

    ``backend``: a registered backend name (:func:`~torchplan.integrate.backend_names`:
    ``"kernel"``, a C++/Triton kernel generated from the system's pointwise
    ``rhs`` that runs the whole rollout in one call; ``"torchdiffeq"``, the
    reference; ``"fused"``, the same RK4 written out eagerly; ``"compiled"``,
    the fused RK4 step through ``torch.compile``) or ``"auto"``: the first
    backend of :func:`~torchplan.integrate.auto_order` that can serve the
    request (the kernel first).  ``compile=True`` puts the compiled fused step
    before torchdiffeq in ``"auto"`` (and turns ``backend="fused"`` into
    ``"compiled"``).
    ``unroll``: RK4 steps per compiled call.  Every
    :class:`Trajectory` records the backend that actually ran.

    ``step_size=None`` (the default): the step follows from the horizon,
    ``T / DEFAULT_STEPS`` (:meth:`step_for`; no system's time constant is a
    generic default).  A problem that knows its time scale sets it (the ship:
    2 s, :class:`~torchplan.ship.problem.ShipProblem`); the planner checks every
    converged plan at half the step (``docs/reliability.md``).

    ``method="auto"`` (with ``step_size=None``; the planner's default,
    :class:`~torchplan.planner.PlannerSettings`): the planner picks the method
    (``"dop853"``) and a step that meets ``discretisation_tol`` from the problem
    itself, and refines the step of every plan that fails the half-step check
    (:mod:`torchplan.planner.discretisation`, ``docs/reliability.md``).  A plain
    :func:`~torchplan.integrate.rollout` resolves it to ``"dop853"`` with
    ``T / AUTO_STEPS`` (:meth:`resolved`).
    """

    method: str = "rk4"
    step_size: float | None = None
    rtol: float = 1e-9
    atol: float = 1e-9
    options: dict = field(default_factory=dict)
    backend: str = "auto"
    compile: bool = False
    unroll: int = 1

    def __post_init__(self):
        names = ("auto",) + backend_names()
        if self.backend not in names:
            raise ValueError(f"backend: expected one of {names}, got {self.backend!r}")
        if not isinstance(self.unroll, int) or self.unroll < 1:
            raise ValueError(f"unroll: must be a positive integer, got {self.unroll!r}")
        if self.method == "auto" and self.step_size is not None:
            raise ValueError(f"step_size: method='auto' picks the step itself, got step_size={self.step_size}; "
                             "name the method with the step, e.g. Integrator(method='rk4', step_size=2.0)")
        if self.method == "auto" and self.options:
            raise ValueError(f"options: method='auto' takes no torchdiffeq options, got {sorted(self.options)}")
        if self.method in FIXED_STEP_METHODS:
            if self.step_size is not None and not (self.step_size > 0):
                raise ValueError(f"step_size: must be positive for the fixed-step method {self.method!r}, got {self.step_size}")
        if not (self.rtol > 0 and self.atol > 0):
            raise ValueError(f"rtol/atol: must be positive, got rtol={self.rtol}, atol={self.atol}")
        if self.backend not in ("auto", "torchdiffeq") and self.method != "auto":
            reason = get_backend(self.requested_backend).check_settings(self)
            if reason:
                raise ValueError(f"backend: {self.backend!r} {reason}; use backend='torchdiffeq'")

    @property
    def fixed_step(self) -> bool:
        """A fixed-step method (``"auto"`` included: it resolves to one)."""
        return self.method in FIXED_STEP_METHODS or self.method == "auto"

    @property
    def automatic(self) -> bool:
        """``method="auto"``: the method and the step are left to the planner."""
        return self.method == "auto"

    def step_for(self, T: float) -> float:
        """The fixed step on a horizon ``T``: ``step_size``, or ``T / DEFAULT_STEPS`` when it is ``None``
        (``T / AUTO_STEPS`` for ``method="auto"``)."""
        if self.step_size is not None:
            return float(self.step_size)
        return float(T) / (AUTO_STEPS if self.automatic else DEFAULT_STEPS)

    def resolved(self, T: float) -> "Integrator":
        """These settings with the step on the horizon ``T`` made explicit (itself when nothing to resolve);
        ``method="auto"`` becomes :data:`AUTO_METHOD` at ``T / AUTO_STEPS``."""
        if self.automatic:
            return dataclasses.replace(self, method=AUTO_METHOD, step_size=self.step_for(T))
        if not self.fixed_step or self.step_size is not None:
            return self
        return dataclasses.replace(self, step_size=self.step_for(T))

    def with_step(self, method: str, step_size: float) -> "Integrator":
        """The same backend settings with ``method`` at ``step_size`` (what ``"auto"`` resolves to)."""
        return dataclasses.replace(self, method=method, step_size=float(step_size))

    def halved(self) -> "Integrator":
        """The same settings at half the (resolved) step: the planner's a-posteriori check."""
        return dataclasses.replace(self, step_size=0.5 * float(self.step_size))

    @property
    def requested_backend(self) -> str:
        """``backend`` with ``compile=True`` applied (``"fused"`` becomes ``"compiled"``)."""
        if self.backend == "fused" and self.compile:
            return "compiled"
        return self.backend

    def odeint_kwargs(self) -> dict:
        opts = dict(self.options)
        if self.fixed_step:
            opts.setdefault("step_size", float(self.step_size))
            return dict(method=self.method, options=opts)
        return dict(method=self.method, rtol=self.rtol, atol=self.atol, options=opts or None)


@dataclass
class Trajectory:
    """Output of :func:`~torchplan.integrate.rollout`.

    ``x_T (B, n)`` end state; ``xi_T (B, n, d)`` end-point sensitivity (only
    with ``sensitivity=True``); ``times (K,)`` and ``x (B, K, n)`` when a time
    grid was asked for.  ``backend``: the backend that ran; ``compiled``:
    whether compiled code ran; ``fallback``: why a preferred backend did not
    (``None`` when the first choice ran).
    """

    x_T: torch.Tensor
    xi_T: torch.Tensor | None = None
    times: torch.Tensor | None = None
    x: torch.Tensor | None = None
    backend: str = ""
    compiled: bool = False
    fallback: str | None = None


def output_grid(times: torch.Tensor, T: float) -> torch.Tensor:
    """The grid a rollout returns its trajectory on: ``times (K,)`` with ``0`` and ``T`` added when missing."""
    dtype, device = times.dtype, times.device
    t = times
    if t.numel() == 0 or t[0] > 0:
        t = torch.cat([torch.zeros(1, dtype=dtype, device=device), t])
    if t[-1] < T:
        t = torch.cat([t, torch.tensor([T], dtype=dtype, device=device)])
    return t


def union_grid(grid: torch.Tensor, times: torch.Tensor, T: float) -> torch.Tensor:
    """The step grid ``grid (N+1,)`` with every output time of ``times (K,)`` (an :func:`output_grid`) added
    as a node: a step grid on which a trajectory is computed at its output times, not interpolated
    (the high-order methods: a step of tens of seconds interpolated linearly would be useless on a
    1 s grid).  A grid node within ``1e-12 T`` of an output time is moved onto it."""
    tol = 1e-12 * float(T)
    keep = torch.ones_like(grid, dtype=torch.bool)
    if times.numel():
        idx = torch.searchsorted(times, grid).clamp(max=times.numel() - 1)
        near = (times[idx] - grid).abs() <= tol
        idx0 = (idx - 1).clamp(min=0)
        near |= (times[idx0] - grid).abs() <= tol
        keep = ~near
    return torch.sort(torch.cat([grid[keep], times])).values


def time_grid(T: float, step_size: float, *, dtype=torch.float64, device=None) -> torch.Tensor:
    """torchdiffeq's fixed grid on ``[0, T]``: ``t_k = k*step_size``, last point set to ``T``.

    ``ceil(T/step_size + 1)`` points, so the last step may be shorter.
    """
    t = torch.tensor([0.0, float(T)], dtype=dtype, device=device)
    niters = torch.ceil((t[-1] - t[0]) / step_size + 1).item()
    g = torch.arange(0, niters, dtype=dtype, device=device) * step_size + t[0]
    g[-1] = t[-1]
    return g
