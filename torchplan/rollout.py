"""Batched integration of ``x' = f(x) + G(x) Psi(t) lam`` with torchdiffeq.

With ``sensitivity=True`` the variational equations of the paper are
integrated alongside the state::

    xi' = A(t) xi + B(t) Psi(t),  xi(0) = 0,   A = d(f + G u)/dx,  B = G,

so that ``xi(T) = dx(T)/dlam`` (``(B, n, d)``).  For explicit Runge-Kutta
methods this is exactly the derivative of the discrete end-point map, which
is why the variational and autograd Jacobians agree to rounding.

Two backends integrate fixed-step ``"rk4"`` (torchdiffeq's 3/8-rule RK4 on
the grid ``t_k = k*dt``, last point clamped to ``T``):

* ``"torchdiffeq"``: ``odeint`` on the concatenated state ``(x, vec xi)``.
* ``"fused"``: the same scheme written out here, in torchdiffeq's operation
  order, without the ``(B, n + n d)`` concatenation (``x (B, n)`` and
  ``xi (B, n, d)`` are stepped as a pair, ``A xi + G Psi`` by one
  ``baddbmm`` per stage).  Any system with ``linearize`` works; results
  equal the torchdiffeq backend's to rounding (0 to 2e-15 relative in the
  tests).  With ``compile=True``, systems that provide
  :meth:`~torchplan.systems.base.AffineSystem.variational_pointwise` (the
  container ship) are stepped pointwise and batch last (``x_i`` as
  ``(1, B)``, ``xi_i`` as ``(d, B)``, ``A xi`` as explicit sums of products
  of the non-zero entries) through ``torch.compile``: one fused C++ kernel
  per RK4 step (``unroll`` steps per call).  The first call per system
  type, basis type, dtype, device and batch-size class (``B = 1`` or
  ``B >= 2``) compiles for ~25-55 s on a small CPU (inductor also caches on
  disk); agreement with torchdiffeq is then ~1e-13 relative.  Other systems
  compile the matrix-layout step.  Memory is ``O(B n d)`` in every case (no
  autograd graph).

``backend="auto"`` (the default) is ``"torchdiffeq"``, except with
``compile=True`` and ``method="rk4"`` (no extra ``options``), where it is
``"fused"``.  If ``torch.compile`` fails (e.g. no C++ compiler), a warning is
issued once and the eager fused stepper is used instead.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace

import torch
from torchdiffeq import odeint

from .basis import ControlBasis
from .systems.base import AffineSystem

__all__ = ["Integrator", "Trajectory", "rollout", "FIXED_STEP_METHODS", "BACKENDS", "time_grid"]

FIXED_STEP_METHODS = ("euler", "midpoint", "rk4", "explicit_adams", "implicit_adams", "heun2", "heun3")
BACKENDS = ("auto", "torchdiffeq", "fused")


@dataclass(frozen=True)
class Integrator:
    """torchdiffeq settings.

    ``method`` is any torchdiffeq method.  Fixed-step methods (default
    ``"rk4"``, torchdiffeq's 3/8-rule RK4) use ``step_size`` [s]; adaptive
    ones (``"dopri5"``, ``"dopri8"``, ...) use ``rtol``/``atol``.  Note that
    torchdiffeq picks one step size for the whole batch in adaptive methods,
    so samples are then coupled through the step-size control (not through
    the values); fixed steps keep every sample independent.

    ``backend``: ``"auto"`` (torchdiffeq; fused when ``compile=True``, see the module
    docstring), ``"torchdiffeq"`` or ``"fused"`` (``method="rk4"`` only).
    ``compile``: run the fused variational step through ``torch.compile``
    (needs a C++ compiler on CPU; the first call compiles, see the module
    docstring).  Ignored by the torchdiffeq backend.  ``unroll``: RK4 steps
    per compiled call (fewer Python calls at small batches, but the compile
    time grows about linearly with it).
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
        if self.backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "fused" and self.method != "rk4":
            raise ValueError(f"backend: 'fused' implements method='rk4' only, got method={self.method!r}; "
                             "use backend='torchdiffeq' for other methods")
        if not isinstance(self.unroll, int) or self.unroll < 1:
            raise ValueError(f"unroll: must be a positive integer, got {self.unroll!r}")
        if self.backend == "fused" and self.options:
            raise ValueError(f"options: the fused backend takes no torchdiffeq options, got {sorted(self.options)}; "
                             "use backend='torchdiffeq'")
        if self.method in FIXED_STEP_METHODS:
            if self.step_size is None or not (self.step_size > 0):
                raise ValueError(f"step_size: must be positive for the fixed-step method {self.method!r}, got {self.step_size}")
        if not (self.rtol > 0 and self.atol > 0):
            raise ValueError(f"rtol/atol: must be positive, got rtol={self.rtol}, atol={self.atol}")

    @property
    def fixed_step(self) -> bool:
        return self.method in FIXED_STEP_METHODS

    @property
    def resolved_backend(self) -> str:
        """The backend actually used: ``"fused"`` or ``"torchdiffeq"``."""
        if self.backend == "auto":
            # torchdiffeq is the reference integrator; the fused stepper is what
            # torch.compile needs (and reproduces torchdiffeq's rk4 to rounding)
            return "fused" if (self.compile and self.method == "rk4" and not self.options) else "torchdiffeq"
        return self.backend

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

    The fused backend (see the module docstring) is used when ``times`` is
    ``None``; with a time grid the torchdiffeq backend is used (it
    interpolates off-grid points).

    Differentiable with respect to ``lam`` and ``x0`` when
    ``sensitivity=False`` (used by the autograd Jacobian).
    """
    if times is None and integrator.resolved_backend == "fused":
        if integrator.compile and _COMPILE_FAILED:
            integrator = replace(integrator, compile=False)
        try:
            return _rollout_fused(system, basis, x0, lam, T, integrator=integrator, sensitivity=sensitivity)
        except Exception as exc:  # torch.compile unavailable (no C++ compiler, unsupported backend, ...)
            if not integrator.compile or not _is_compile_error(exc):
                raise
            _COMPILE_FAILED.append(repr(exc))
            warnings.warn(f"torch.compile failed ({type(exc).__name__}: {str(exc).splitlines()[0][:200]}); "
                          "falling back to the eager fused RK4 (same results, slower)", RuntimeWarning, stacklevel=2)
            return _rollout_fused(system, basis, x0, lam, T, integrator=replace(integrator, compile=False),
                                  sensitivity=sensitivity)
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


# ----------------------------------------------------------------------------- fused RK4
_ONE_THIRD = 1.0 / 3.0
_TWO_THIRDS = 2.0 / 3.0


def time_grid(T: float, step_size: float, *, dtype=torch.float64, device=None) -> torch.Tensor:
    """torchdiffeq's fixed grid on ``[0, T]``: ``t_k = k*step_size``, last point set to ``T``.

    ``ceil(T/step_size + 1)`` points, so the last step may be shorter.
    """
    t = torch.tensor([0.0, float(T)], dtype=dtype, device=device)
    niters = torch.ceil((t[-1] - t[0]) / step_size + 1).item()
    g = torch.arange(0, niters, dtype=dtype, device=device) * step_size + t[0]
    g[-1] = t[-1]
    return g


def _rk38(rhs, t0, dt, t1, y0):
    """One 3/8-rule RK4 step of ``rhs(t, y)`` in exactly torchdiffeq's operation order.

    ``y0`` is a tensor or a tuple of tensors (combined element by element).
    """
    if isinstance(y0, torch.Tensor):
        k1 = rhs(t0, y0)
        k2 = rhs(t0 + dt * _ONE_THIRD, y0 + dt * k1 * _ONE_THIRD)
        k3 = rhs(t0 + dt * _TWO_THIRDS, y0 + dt * (k2 - k1 * _ONE_THIRD))
        k4 = rhs(t1, y0 + dt * (k1 - k2 + k3))
        return y0 + (k1 + 3 * (k2 + k3) + k4) * dt * 0.125
    k1 = rhs(t0, y0)
    k2 = rhs(t0 + dt * _ONE_THIRD, tuple(y + dt * a * _ONE_THIRD for y, a in zip(y0, k1)))
    k3 = rhs(t0 + dt * _TWO_THIRDS, tuple(y + dt * (b - a * _ONE_THIRD) for y, a, b in zip(y0, k1, k2)))
    k4 = rhs(t1, tuple(y + dt * (a - b + c) for y, a, b, c in zip(y0, k1, k2, k3)))
    return tuple(y + (a + 3 * (b + c) + e) * dt * 0.125 for y, a, b, c, e in zip(y0, k1, k2, k3, k4))


def _step_matrix(system, basis, mask, lam, t0, dt, t1, x, xi):
    """Fused variational RK4 step, matrix layout (any system with ``linearize``).

    ``x (B, n)``, ``xi (B, n, d)``; ``dxi = A xi + G Psi`` by one ``baddbmm``.
    """
    def rhs(t, y):
        xs, xis = y
        P = basis.features(t) * mask  # (m, d)
        u = (lam.unsqueeze(1) * P).sum(-1)  # row-wise: independent of the batch composition
        F, A, Gx = system.linearize(xs, u)
        dxi = torch.baddbmm(Gx @ P, A, xis)
        return F, dxi

    return _rk38(rhs, t0, dt, t1, (x, xi))


def _steps_pointwise(system, basis, mask, lamT, tt, zT):
    """Fused variational RK4 steps, pointwise layout, batch last.

    ``tt (K, 3)`` holds ``(t0, dt, t1)`` of ``K`` consecutive steps (unrolled);
    ``zT (n + n*d, B)`` holds ``x`` then ``xi`` row by row, one sample per
    column, and ``lamT (d, B)``.  ``zT`` is split into ``n`` state rows
    ``(1, B)`` and ``n`` sensitivity blocks ``(d, B)`` (block ``i`` is
    ``d x_i / d lam``); the system's
    :meth:`~torchplan.systems.base.AffineSystem.variational_pointwise` gives
    their derivatives with ``Psi``'s rows as ``(d, 1)``.  Every operand is
    contiguous along the batch, so ``torch.compile`` fuses the chunk into a
    few vectorised loops; one tensor in and one out keeps strides fixed.
    """
    B = zT.shape[1]
    n, d = system.n, lamT.shape[0]
    m = mask.shape[0]
    y = tuple(zT[i:i + 1] for i in range(n)) + tuple(zT[n + i * d:n + (i + 1) * d] for i in range(n))

    def rhs(t, y):
        P = basis.features(t) * mask  # (m, d)
        rows = tuple(P[k].unsqueeze(1) for k in range(m))  # (d, 1)
        u = tuple((lamT * rows[k]).sum(0, keepdim=True) for k in range(m))  # (1, B)
        F, dxi = system.variational_pointwise(y[:n], y[n:], u, rows)
        return tuple(F) + tuple(dxi)

    for k in range(tt.shape[0]):
        y = _rk38(rhs, tt[k, 0], tt[k, 1], tt[k, 2], y)
    return torch.cat(y, dim=0).view(n + n * d, B)


def _step_state(system, basis, mask, lam, t0, dt, t1, x):
    """State-only RK4 step (differentiable; used by the autograd Jacobian)."""
    def rhs(t, xs):
        P = basis.features(t) * mask
        return system.dynamics(xs, (lam.unsqueeze(1) * P).sum(-1))

    return _rk38(rhs, t0, dt, t1, x)


_COMPILED: dict = {}
_COMPILE_FAILED: list = []  # set once torch.compile has failed in this process


def _is_compile_error(exc: Exception) -> bool:
    mod = type(exc).__module__ or ""
    return mod.startswith(("torch._dynamo", "torch._inductor", "torch._subclasses")) or isinstance(
        exc, (OSError, ImportError, NotImplementedError))


def _compiled(fn, key):
    """``torch.compile(fn)`` cached per ``key`` (system and basis types, dtype, device, unroll).

    Only the batch dimension is made symbolic (:func:`_mark_batch`), which
    keeps the compile short; ``B = 1`` gets its own specialised kernel.
    """
    full = (fn.__name__,) + key
    if full not in _COMPILED:
        _COMPILED[full] = torch.compile(fn, dynamic=None)
    return _COMPILED[full]


def _mark_batch(*tensors):
    for t in tensors:  # batch last
        if t.shape[-1] >= 2:
            torch._dynamo.mark_dynamic(t, t.dim() - 1)


def _has_pointwise(system) -> bool:
    return type(system).variational_pointwise is not AffineSystem.variational_pointwise


def _rollout_fused(system, basis, x0, lam, T, *, integrator: Integrator, sensitivity: bool) -> Trajectory:
    B, n = x0.shape
    d = lam.shape[1]
    dtype, device = x0.dtype, x0.device
    grid = time_grid(T, float(integrator.step_size), dtype=dtype, device=device)
    ts = grid.unbind(0)
    dts = (grid[1:] - grid[:-1]).unbind(0)
    mask = basis.mask(dtype=dtype, device=device)
    if not sensitivity:
        x = x0
        for k in range(len(dts)):
            x = _step_state(system, basis, mask, lam, ts[k], dts[k], ts[k + 1], x)
        return Trajectory(x_T=x)

    with torch.no_grad():
        lam_ = lam.detach()
        key = (type(system), type(basis), dtype, device.type)
        if integrator.compile and _has_pointwise(system):
            tt = torch.stack([grid[:-1], grid[1:] - grid[:-1], grid[1:]], dim=1)  # (steps, 3)
            K = integrator.unroll
            chunk = _compiled(_steps_pointwise, key + (K,))
            zT = torch.cat([x0.detach().T, torch.zeros(n * d, B, dtype=dtype, device=device)], dim=0).contiguous()
            lamT = lam_.T.contiguous()
            _mark_batch(zT, lamT)
            full = (tt.shape[0] // K) * K
            for k in range(0, full, K):
                zT = chunk(system, basis, mask, lamT, tt[k:k + K], zT)
            for k in range(full, tt.shape[0]):  # remainder, eager
                zT = _steps_pointwise(system, basis, mask, lamT, tt[k:k + 1], zT)
            return Trajectory(x_T=zT[:n].T.contiguous(), xi_T=zT[n:].reshape(n, d, B).permute(2, 0, 1).contiguous())
        step = _compiled(_step_matrix, key) if integrator.compile else _step_matrix
        x = x0.detach()
        xi = torch.zeros(B, n, d, dtype=dtype, device=device)
        for k in range(len(dts)):
            x, xi = step(system, basis, mask, lam_, ts[k], dts[k], ts[k + 1], x, xi)
        return Trajectory(x_T=x, xi_T=xi)
