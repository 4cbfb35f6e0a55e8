"""The backend contract and the table of registered backends.

A backend is an object with a ``name``, :meth:`Backend.unsupported` (why it
cannot serve a request, or ``None``) and :meth:`Backend.run`.  It may raise
:class:`BackendUnavailable` from ``run`` when something outside the request
fails (no C++ compiler, a compile error); :func:`~torchplan.integrate.rollout`
then warns once per backend, remembers the reason on the backend object
(``get_backend(name).failure``, cleared by :meth:`Backend.reset`) and runs the
backend's ``fallback``.  Adding a backend is one module with a
:class:`Backend` subclass and one :func:`register_backend` call (see
``docs/backends.md``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Backend", "BackendUnavailable", "RolloutRequest", "register_backend", "get_backend", "backend_names",
           "rk4_only", "tableau_only", "TABLEAU_METHODS"]

#: the fixed-step methods the generated kernel and the fused backend integrate (:mod:`torchplan.integrate.tableau`)
TABLEAU_METHODS = ("rk4", "dop853")


def tableau_only(integrator) -> str | None:
    """Why a backend that implements the methods of :data:`TABLEAU_METHODS` cannot serve ``integrator``, or ``None``."""
    if integrator.method not in TABLEAU_METHODS:
        return f"implements method in {TABLEAU_METHODS} only, got method={integrator.method!r}"
    if integrator.options:
        return f"takes no torchdiffeq options, got {sorted(integrator.options)}"
    return None


def rk4_only(integrator) -> str | None:
    """Why a backend that implements fixed-step RK4 alone cannot serve ``integrator`` settings, or ``None``."""
    if integrator.method != "rk4":
        return f"implements method='rk4' only, got method={integrator.method!r}"
    if integrator.options:
        return f"takes no torchdiffeq options, got {sorted(integrator.options)}"
    return None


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
    integrator: "Integrator"  # noqa: F821  (torchplan.integrate.settings.Integrator)
    times: torch.Tensor | None
    sensitivity: bool


class Backend:
    """Base class of integration backends (see the module docstring)."""

    name: str = ""
    #: backend that runs instead when this one raises :class:`BackendUnavailable`
    fallback: str | None = None

    def __init__(self):
        self.failure: str | None = None

    def check_settings(self, integrator) -> str | None:
        """Why ``integrator`` settings can never be served by this backend, or ``None``."""
        return None

    def unsupported(self, request: RolloutRequest) -> str | None:
        """Why ``request`` cannot be served (a short phrase), or ``None``."""
        return self.check_settings(request.integrator)

    def run(self, request: RolloutRequest):
        """Integrate ``request``; returns a :class:`~torchplan.integrate.settings.Trajectory`."""
        raise NotImplementedError

    def prepare(self, request: RolloutRequest):
        """A function ``(x0, lam) -> Trajectory`` that integrates requests like ``request`` (the same system,
        basis, horizon, settings, dtype and device; other ``x0 (B, n)`` and ``lam (B, d)``) with the same
        results as :meth:`run`, the work that does not depend on ``x0`` and ``lam`` done once; ``None``
        (the default) where the backend has nothing to save (:class:`~torchplan.integrate.PreparedRollout`
        then calls :func:`~torchplan.integrate.rollout`)."""
        return None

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
