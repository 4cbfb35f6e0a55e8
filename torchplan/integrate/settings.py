"""Integrator settings, the :class:`Trajectory` a rollout returns, and the fixed-step grid."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .backend import backend_names, get_backend

__all__ = ["Integrator", "Trajectory", "time_grid", "output_grid", "FIXED_STEP_METHODS"]

FIXED_STEP_METHODS = ("euler", "midpoint", "rk4", "explicit_adams", "implicit_adams", "heun2", "heun3")


@dataclass(frozen=True)
class Integrator:
    """How :func:`~torchplan.integrate.rollout` integrates.

    ``method`` is any torchdiffeq method.  Fixed-step methods (default
    ``"rk4"``, torchdiffeq's 3/8-rule RK4) use ``step_size`` [s]; adaptive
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
    """

    method: str = "rk4"
    step_size: float | None = 2.0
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
        if self.method in FIXED_STEP_METHODS:
            if self.step_size is None or not (self.step_size > 0):
                raise ValueError(f"step_size: must be positive for the fixed-step method {self.method!r}, got {self.step_size}")
        if not (self.rtol > 0 and self.atol > 0):
            raise ValueError(f"rtol/atol: must be positive, got rtol={self.rtol}, atol={self.atol}")
        if self.backend not in ("auto", "torchdiffeq"):
            reason = get_backend(self.requested_backend).check_settings(self)
            if reason:
                raise ValueError(f"backend: {self.backend!r} {reason}; use backend='torchdiffeq'")

    @property
    def fixed_step(self) -> bool:
        return self.method in FIXED_STEP_METHODS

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


def time_grid(T: float, step_size: float, *, dtype=torch.float64, device=None) -> torch.Tensor:
    """torchdiffeq's fixed grid on ``[0, T]``: ``t_k = k*step_size``, last point set to ``T``.

    ``ceil(T/step_size + 1)`` points, so the last step may be shorter.
    """
    t = torch.tensor([0.0, float(T)], dtype=dtype, device=device)
    niters = torch.ceil((t[-1] - t[0]) / step_size + 1).item()
    g = torch.arange(0, niters, dtype=dtype, device=device) * step_size + t[0]
    g[-1] = t[-1]
    return g
