"""The backend registry and :func:`rollout`, which picks a backend and records what ran.

A backend is an object with a ``name``, :meth:`Backend.unsupported` (why it
cannot serve a request, or ``None``) and :meth:`Backend.run`.  It may raise
:class:`BackendUnavailable` from ``run`` when something outside the request
fails (no C++ compiler, a compile error); :func:`rollout` then warns once per
backend, remembers the reason on the backend object
(``get_backend(name).failure``, cleared by :meth:`Backend.reset`) and runs the
backend's ``fallback``.  Adding a backend is one module with a
:class:`Backend` subclass and one :func:`register_backend` call (see
``docs/backends.md``).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch

from .settings import Integrator, Trajectory

__all__ = ["Backend", "BackendUnavailable", "RolloutRequest", "register_backend", "get_backend", "backend_names",
           "auto_order", "rollout"]


class BackendUnavailable(RuntimeError):
    """Raised by :meth:`Backend.run` when the backend cannot run on this machine (e.g. compilation failed)."""


@dataclass(frozen=True)
class RolloutRequest:
    """One call of :func:`rollout`: ``x0 (B, n)``, ``lam (B, d)``, horizon ``T``; ``times`` a 1-D grid or ``None``."""

    system: object
    basis: object
    x0: torch.Tensor
    lam: torch.Tensor
    T: float
    integrator: Integrator
    times: torch.Tensor | None
    sensitivity: bool


class Backend:
    """Base class of integration backends (see the module docstring)."""

    name: str = ""
    #: backend that runs instead when this one raises :class:`BackendUnavailable`
    fallback: str | None = None

    def __init__(self):
        self.failure: str | None = None

    def check_settings(self, integrator: Integrator) -> str | None:
        """Why ``integrator`` settings can never be served by this backend, or ``None``."""
        return None

    def unsupported(self, request: RolloutRequest) -> str | None:
        """Why ``request`` cannot be served (a short phrase), or ``None``."""
        return self.check_settings(request.integrator)

    def run(self, request: RolloutRequest) -> Trajectory:
        raise NotImplementedError

    def reset(self) -> None:
        """Forget a recorded failure, so the next call tries this backend again."""
        self.failure = None


_REGISTRY: dict[str, Backend] = {}


def register_backend(backend: Backend) -> Backend:
    """Add ``backend`` under ``backend.name`` (replacing one of that name); returns it."""
    if not backend.name or backend.name == "auto":
        raise ValueError(f"backend: a backend needs a name other than 'auto', got {backend.name!r}")
    _REGISTRY[backend.name] = backend
    return backend


def get_backend(name: str) -> Backend:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"backend: expected one of {backend_names()}, got {name!r}") from None


def backend_names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def auto_order(integrator: Integrator) -> tuple[str, ...]:
    """Backends ``backend="auto"`` tries, in order.

    The generated kernel first (whenever it can serve the request: fixed-step
    RK4, a pointwise system, float64, no autograd); then, with
    ``compile=True``, the compiled fused RK4 and the eager fused RK4; then
    torchdiffeq, the reference, which serves everything else (adaptive
    methods, options, autograd through the rollout).
    """
    if integrator.compile:
        return ("kernel", "compiled", "fused", "torchdiffeq")
    return ("kernel", "torchdiffeq")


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

