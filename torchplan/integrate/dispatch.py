""":func:`rollout`: picks a registered backend (:mod:`torchplan.integrate.backend`),
falls back where one is unavailable, and records what ran in the :class:`Trajectory`.
"""
from __future__ import annotations

import warnings

import torch

from ..defaults import AUTO_ORDER, AUTO_ORDER_COMPILE
from .backend import Backend, BackendUnavailable, RolloutRequest, get_backend
from .settings import Integrator, Trajectory

__all__ = ["auto_order", "rollout", "PreparedRollout"]


def auto_order(integrator: Integrator) -> tuple[str, ...]:
    """Backends ``backend="auto"`` tries, in order.

    The generated kernel first (whenever it can serve the request: fixed-step
    RK4, a pointwise system, float64, no autograd); then, with
    ``compile=True``, the compiled fused RK4 and the eager fused RK4; then
    torchdiffeq, the reference, which serves everything else (adaptive
    methods, options, autograd through the rollout).
    """
    return AUTO_ORDER_COMPILE if integrator.compile else AUTO_ORDER


def _run_with_fallback(backend: Backend, request: RolloutRequest, reasons: list[str]) -> Trajectory:
    seen = set()
    while True:
        seen.add(backend.name)
        if backend.failure is None:
            try:
                tr = backend.run(request)
                break
            except BackendUnavailable as exc:
                backend.failure = str(exc)
                warnings.warn(f"torchplan: backend {backend.name!r} is unavailable ({exc}); "
                              f"using {backend.fallback!r} instead (same results, slower)", RuntimeWarning, stacklevel=4)
        reasons.append(f"{backend.name}: {backend.failure}")
        if backend.fallback is None or backend.fallback in seen:
            raise RuntimeError(f"backend: {backend.name!r} is unavailable ({backend.failure}) and has no fallback")
        failed, backend = backend, get_backend(backend.fallback)
        why = backend.unsupported(request)
        if why:  # e.g. the kernel's fallback torchdiffeq has no dop853: the next of the auto order that can serve it
            later = [get_backend(n) for n in AUTO_ORDER_COMPILE if n not in seen and n != backend.name]
            able = [b for b in later if b.failure is None and b.unsupported(request) is None]
            if not able:
                raise ValueError(f"backend: fallback {backend.name!r} of {failed.name!r} {why}")
            reasons.append(f"{backend.name}: {why}")
            backend = able[0]
    if reasons:
        tr.fallback = "; ".join(reasons)
    return tr


def rollout(system, basis, x0: torch.Tensor, lam: torch.Tensor, T: float, *, integrator: Integrator = Integrator(),
            times=None, sensitivity: bool = False) -> Trajectory:
    """Integrate the closed loop ``u = Psi(t) lam`` over ``[0, T]``.

    Parameters
    ----------
    x0: ``(B, n)`` initial states.  lam: ``(B, d)`` coefficients.
    T: horizon (> 0), shared by the batch.
    times: optional increasing grid in ``[0, T]``; ``0`` and ``T`` are added
        when missing and the trajectory is returned on it.
    sensitivity: also integrate the variational equations (returns ``xi_T``).

    Notes
    -----
    The backend is ``integrator.backend``; with ``"auto"`` the first of
    :func:`auto_order` that can serve the request.  An explicitly named
    backend that cannot serve it raises ``ValueError``.  The returned
    :class:`Trajectory` names the backend that ran.  Differentiable with
    respect to ``lam`` and ``x0`` when ``sensitivity=False`` (the autograd
    Jacobian relies on it).
    """
    if times is not None:
        times = torch.as_tensor(times, dtype=x0.dtype, device=x0.device).flatten()
    integrator = integrator.resolved(T)  # a step that follows from the horizon made explicit for the backends
    request = RolloutRequest(system=system, basis=basis, x0=x0, lam=lam, T=float(T), integrator=integrator,
                             times=times, sensitivity=sensitivity)
    name = integrator.requested_backend
    reasons: list[str] = []
    if name != "auto":
        backend = get_backend(name)
        why = backend.unsupported(request)
        if why:
            raise ValueError(f"backend: {name!r} {why}; use backend='auto' or 'torchdiffeq'")
        return _run_with_fallback(backend, request, reasons)
    for cand in auto_order(integrator):
        backend = get_backend(cand)
        why = backend.unsupported(request)
        if why is None:
            return _run_with_fallback(backend, request, reasons)
        reasons.append(f"{cand}: {why}")
    raise ValueError("backend: no backend can serve this rollout (" + "; ".join(reasons) + ")")



class PreparedRollout:
    """Repeated :func:`rollout` calls of one kind (the planner's: one per iteration), with what does not
    depend on ``x0`` and ``lam`` resolved once.

    ``PreparedRollout(system, basis, T, integrator=..., sensitivity=...)(x0, lam)`` returns what
    ``rollout(system, basis, x0, lam, T, integrator=..., sensitivity=...)`` returns, to the bit.  The
    first call goes through :func:`rollout` (backend choice, fallback, warnings); where the backend
    that ran was the first choice and offers :meth:`~torchplan.integrate.backend.Backend.prepare`, the
    later calls with the same dtype and device, no autograd, go straight to its prepared function (the
    generated kernel: one library call, ~20 us less per call than :func:`rollout`).
    """

    def __init__(self, system, basis, T: float, *, integrator: Integrator = Integrator(), sensitivity: bool = False):
        self.system, self.basis, self.T = system, basis, float(T)
        self.integrator, self.sensitivity = integrator.resolved(T), sensitivity
        self._fast = None
        self._key = None  # (dtype, device) the prepared function serves

    def __call__(self, x0: torch.Tensor, lam: torch.Tensor) -> Trajectory:
        fast = self._fast
        if fast is not None and not (x0.requires_grad or lam.requires_grad) and (x0.dtype, x0.device) == self._key \
                and lam.dtype == x0.dtype:
            return fast(x0, lam)
        tr = rollout(self.system, self.basis, x0, lam, self.T, integrator=self.integrator, sensitivity=self.sensitivity)
        if self._key is None and tr.fallback is None and not (x0.requires_grad or lam.requires_grad):
            self._key = (x0.dtype, x0.device)
            request = RolloutRequest(system=self.system, basis=self.basis, x0=x0, lam=lam, T=self.T,
                                     integrator=self.integrator, times=None, sensitivity=self.sensitivity)
            self._fast = get_backend(tr.backend).prepare(request)
        return tr
