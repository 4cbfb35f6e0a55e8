""":func:`rollout`: picks a registered backend (:mod:`torchplan.integrate.backend`),
falls back where one is unavailable, and records what ran in the :class:`Trajectory`.
"""
from __future__ import annotations

import warnings

import torch

from ..defaults import AUTO_ORDER, AUTO_ORDER_COMPILE
from .backend import Backend, BackendUnavailable, RolloutRequest, get_backend
from .settings import Integrator, Trajectory

__all__ = ["auto_order", "rollout"]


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
        backend = get_backend(backend.fallback)
        why = backend.unsupported(request)
        if why:
            raise ValueError(f"backend: fallback {backend.name!r} {why}")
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

