"""Batched integration of ``x' = f(x) + G(x) Psi(t) lam`` with torchdiffeq.

With ``sensitivity=True`` the variational equations of the paper are
integrated alongside the state::

    xi' = A(t) xi + B(t) Psi(t),  xi(0) = 0,   A = d(f + G u)/dx,  B = G,

so that ``xi(T) = dx(T)/dlam`` (``(B, n, d)``).  For explicit Runge-Kutta
methods this is exactly the derivative of the discrete end-point map, which
is why the variational and autograd Jacobians agree to rounding.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torchdiffeq import odeint

from .basis import ControlBasis
from .systems.base import AffineSystem

__all__ = ["Integrator", "Trajectory", "rollout", "FIXED_STEP_METHODS"]

FIXED_STEP_METHODS = ("euler", "midpoint", "rk4", "explicit_adams", "implicit_adams", "heun2", "heun3")


@dataclass(frozen=True)
class Integrator:
    """torchdiffeq settings.

    ``method`` is any torchdiffeq method.  Fixed-step methods (default
    ``"rk4"``, torchdiffeq's 3/8-rule RK4) use ``step_size`` [s]; adaptive
    ones (``"dopri5"``, ``"dopri8"``, ...) use ``rtol``/``atol``.  Note that
    torchdiffeq picks one step size for the whole batch in adaptive methods,
    so samples are then coupled through the step-size control (not through
    the values); fixed steps keep every sample independent.
    """

    method: str = "rk4"
    step_size: float | None = 2.0
    rtol: float = 1e-9
    atol: float = 1e-9
    options: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.method in FIXED_STEP_METHODS:
            if self.step_size is None or not (self.step_size > 0):
                raise ValueError(f"step_size: must be positive for the fixed-step method {self.method!r}, got {self.step_size}")
        if not (self.rtol > 0 and self.atol > 0):
            raise ValueError(f"rtol/atol: must be positive, got rtol={self.rtol}, atol={self.atol}")

    @property
    def fixed_step(self) -> bool:
        return self.method in FIXED_STEP_METHODS

    def odeint_kwargs(self) -> dict:
        opts = dict(self.options)
        if self.fixed_step:
            opts.setdefault("step_size", float(self.step_size))
            return dict(method=self.method, options=opts)
        return dict(method=self.method, rtol=self.rtol, atol=self.atol, options=opts or None)


@dataclass
class Trajectory:
    """Output of :func:`rollout`.

    ``x_T (B, n)`` end state; ``xi_T (B, n, d)`` end-point sensitivity (only
    with ``sensitivity=True``); ``times (K,)`` and ``x (B, K, n)`` when a time
    grid was asked for.
    """

    x_T: torch.Tensor
    xi_T: torch.Tensor | None = None
    times: torch.Tensor | None = None
    x: torch.Tensor | None = None


def rollout(
    system: AffineSystem,
    basis: ControlBasis,
    x0: torch.Tensor,
    lam: torch.Tensor,
    T: float,
    *,
    integrator: Integrator = Integrator(),
    times=None,
    sensitivity: bool = False,
) -> Trajectory:
    """Integrate the closed loop ``u = Psi(t) lam`` over ``[0, T]``.

    Parameters
    ----------
    x0: ``(B, n)`` initial states.  lam: ``(B, d)`` coefficients.
    T: horizon (> 0), shared by the batch.
    times: optional increasing grid in ``[0, T]``; ``0`` and ``T`` are added
        when missing and the trajectory is returned on it.  With fixed-step
        methods, points off the step grid are linearly interpolated by
        torchdiffeq.
    sensitivity: also integrate the variational equations (returns ``xi_T``).

    Differentiable with respect to ``lam`` and ``x0`` when
    ``sensitivity=False`` (used by the autograd Jacobian).
    """
    B, n = x0.shape
    d = lam.shape[1]
    dtype, device = x0.dtype, x0.device
    if times is None:
        t = torch.tensor([0.0, float(T)], dtype=dtype, device=device)
    else:
        t = torch.as_tensor(times, dtype=dtype, device=device).flatten()
        if t.numel() == 0 or t[0] > 0:
            t = torch.cat([torch.zeros(1, dtype=dtype, device=device), t])
        if t[-1] < T:
            t = torch.cat([t, torch.tensor([float(T)], dtype=dtype, device=device)])
    mask = basis.mask(dtype=dtype, device=device)

    if sensitivity:
        def rhs(tt, z):
            x = z[:, :n]
            P = basis.features(tt) * mask  # (m, d)
            u = (lam.unsqueeze(1) * P).sum(-1)  # row-wise: bit-identical whatever the batch
            F, A, Gx = system.linearize(x, u)
            xi = z[:, n:].view(B, n, d)
            dxi = torch.baddbmm(Gx @ P, A, xi)
            return torch.cat([F, dxi.flatten(1)], dim=1)

        z0 = torch.cat([x0, torch.zeros(B, n * d, dtype=dtype, device=device)], dim=1)
    else:
        def rhs(tt, x):
            P = basis.features(tt) * mask
            return system.dynamics(x, (lam.unsqueeze(1) * P).sum(-1))

        z0 = x0

    Z = odeint(rhs, z0, t, **integrator.odeint_kwargs())  # (K, B, .)
    zT = Z[-1]
    out = Trajectory(x_T=zT[:, :n])
    if sensitivity:
        out.xi_T = zT[:, n:].view(B, n, d)
    if times is not None:
        out.times = t
        out.x = Z[..., :n].transpose(0, 1)
    return out
