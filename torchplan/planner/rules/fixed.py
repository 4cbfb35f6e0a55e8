"""The paper's rule: the prioritised update with fixed gains, every trial accepted.

    lam <- lam - sum_{i=1..l} gamma_i (P_0 P_1 ... P_{i-1}) J_i# e_i

(:func:`~torchplan.planner.update.priority_update`).  A sample ends ``diverged`` where a value or
a Jacobian is not finite, ``singular`` where its primary Gram matrix is singular (its ``lam`` is
the last evaluated one), else ``converged`` or ``max_iter``.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ...result import Status
from ..update import priority_update
from . import StepRule

__all__ = ["FixedStep"]


@dataclass(frozen=True)
class FixedStep(StepRule):
    """The paper's fixed-gain update (gains ``PlannerSettings.gains``); no tuning of its own."""

    name = "fixed"

    def progress_total(self, settings):
        return settings.max_iter

    def observe(self, problem, loop, active, z, ev):
        s = problem.settings
        loop.accept(active, None, z, ev)
        finite = ev.finite
        if not bool(finite.all()):
            loop.status[active[~finite]] = int(Status.DIVERGED)
        go = loop.converge(active, ev.e1, finite, s)
        whole = bool(go.all())
        if not whole and not go.any():
            return go
        idx, sub = (active, ev.tasks) if whole else (active[go], [t.select(go) for t in ev.tasks])
        gains = problem.gains if idx.numel() == problem.B else problem.gains[idx]
        step, singular = priority_update(sub, gains, damping=s.damping, rcond=s.rcond, metric=s.metric)
        if idx.numel() == problem.B and not singular.any():
            loop.trial = loop.lam - step
            return go
        loop.trial[idx] = loop.lam[idx] - step
        if singular.any():
            loop.status[idx[singular]] = int(Status.SINGULAR)
            go = go.clone()
            go[torch.nonzero(go).flatten()[singular]] = False
        return go
