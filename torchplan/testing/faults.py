"""Fault injection for reliability tests: a system wrapper that poisons chosen samples.

``faulty = FaultInjection(system, samples=[3, 7], after_iteration=5)`` behaves
exactly like ``system`` except that, from planner iteration
``after_iteration`` on, the rows of the listed global sample indices return
``value`` (NaN by default, or ``inf``) from every map.  It learns the
iteration and the active samples through the planner callback::

    plan(faulty, basis, tasks, x0, lam0, T, callback=faulty.callback)

The planner must then end those samples ``diverged`` and leave every other
sample bit-identical to a clean run.

``FaultInjection`` replaces the maps the backends integrate (``f``, ``G``,
``dynamics``, ``linearize``), so the generated kernel declines it and the
rollout runs on torchdiffeq.  :class:`OutputFaultInjection` keeps the wrapped
system's pointwise ``rhs`` (the default backend, the generated kernel,
integrates it unchanged, with the same cache key) and poisons only what the
planner applies to the kernel's end point: the output ``h(x_T)`` and its
Jacobian ``dh/dx`` (so ``y`` and ``J`` of the listed samples become ``value``).
"""
from __future__ import annotations

from typing import Sequence

import torch

from ..planner import IterationState
from ..systems.base import AffineSystem

__all__ = ["FaultInjection", "OutputFaultInjection"]


class _Schedule:
    """Which rows of the active batch are poisoned now (learnt from the planner callback)."""

    def _setup(self, system: AffineSystem, samples, after_iteration: int, value: float) -> None:
        self.base = system
        self.n, self.m, self.r = system.n, system.m, system.r
        self.state_names, self.control_names, self.output_names = system.state_names, system.control_names, system.output_names
        self.samples = torch.as_tensor(list(samples), dtype=torch.long)
        self.after_iteration = int(after_iteration)
        self.value = float(value)
        self._rows: torch.Tensor | None = None  # (B_a,) bool: poisoned rows of the active batch
        self.injected = 0  #: number of (iteration, sample) pairs poisoned so far

    def callback(self, state: IterationState) -> None:
        """Planner callback: poison the listed samples from ``after_iteration`` on."""
        if state.iteration >= self.after_iteration:
            self._rows = torch.isin(state.index, self.samples.to(state.index.device))
            self.injected += int(self._rows.sum())
        else:
            self._rows = None

    def _poison(self, out: torch.Tensor) -> torch.Tensor:
        if self._rows is None or out.shape[0] != self._rows.shape[0] or not self._rows.any():
            return out
        shape = (-1,) + (1,) * (out.dim() - 1)
        return torch.where(self._rows.view(shape), torch.full_like(out, self.value), out)


class FaultInjection(_Schedule, AffineSystem):
    """Wrap ``system``; see the module docstring."""

    def __init__(self, system: AffineSystem, *, samples: Sequence[int], after_iteration: int = 0,
                 value: float = float("nan")):
        self._setup(system, samples, after_iteration, value)

    def f(self, x):
        return self._poison(self.base.f(x))

    def G(self, x):
        return self._poison(self.base.G(x))

    def h(self, x):
        return self.base.h(x)

    def dynamics(self, x, u):
        return self._poison(self.base.dynamics(x, u))

    def linearize(self, x, u):
        F, A, Gx = self.base.linearize(x, u)
        return self._poison(F), self._poison(A), Gx

    def output_jacobian(self, x):
        return self.base.output_jacobian(x)

    def check_state(self, x, name="x0"):
        self.base.check_state(x, name)


class OutputFaultInjection(_Schedule, AffineSystem):
    """Wrap a pointwise ``system`` so that the default backend still runs; see the module docstring.

    The planner iterations and samples are chosen as for :class:`FaultInjection`; the listed samples get
    ``value`` in ``h`` and ``output_jacobian`` from ``after_iteration`` on, while the rollout (state and
    sensitivities) is the wrapped system's, integrated by whatever backend serves it.
    """

    def __init__(self, system: AffineSystem, *, samples: Sequence[int], after_iteration: int = 0,
                 value: float = float("nan")):
        if not system.pointwise:
            raise ValueError(f"system: {type(system).__name__} has no pointwise rhs; use FaultInjection")
        self._setup(system, samples, after_iteration, value)
        self.control_affine = system.control_affine

    def rhs(self, x, u, ops):
        return self.base.rhs(x, u, ops)

    def symbolic_key(self) -> tuple:
        return self.base.symbolic_key()  # the same rhs: the same generated code and cached kernel

    def applied_controls(self, v):
        return self.base.applied_controls(v)

    def h(self, x):
        return self._poison(self.base.h(x))

    def output_jacobian(self, x):
        return self._poison(self.base.output_jacobian(x))

    def check_state(self, x, name="x0"):
        self.base.check_state(x, name)
