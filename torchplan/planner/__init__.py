"""The discrete task-priority update, batched over samples (``docs/method.md``).

For ``l`` tasks, with ``P_0 = I`` and ``P_i = I - J_i# J_i``::

    lam <- lam - sum_{i=1..l} gamma_i (P_0 P_1 ... P_{i-1}) J_i# e_i

The single-task (Jacobian pseudo-inverse) algorithm is the first term
alone: pass only the end-point task, or a zero gain for the others.

Per-sample semantics: every sample iterates until its own primary error
``||e_1|| <= tol``; it is then frozen and removed from the active batch, so
converged samples cost nothing.  Samples whose values or Jacobians become
non-finite end ``diverged``; samples whose primary Gram matrix is singular
end ``singular`` (their ``lam`` is the last finite one); the others end
``converged`` or ``max_iter``.  A lower-priority task whose Gram matrix is
singular at a sample (e.g. zero energy gradient) contributes nothing there.

The parts (``docs/architecture.md``):

- :mod:`~torchplan.planner.solve`: :func:`plan` (checks, constraint phases) and the single-batch solve;
- :mod:`~torchplan.planner.loop`: the one loop every rule runs in (active set, budget, callback,
  history, progress bar) and its per-sample :class:`~torchplan.planner.loop.LoopState`;
- :mod:`~torchplan.planner.rules`: the step rules behind one interface, one module each —
  :mod:`~torchplan.planner.rules.fixed` (the paper's fixed gains) and
  :mod:`~torchplan.planner.rules.adaptive` (the restricted-step Gauss-Newton rule, whose tuning
  is the fields of :class:`~torchplan.planner.rules.adaptive.AdaptiveStep`); the registry is
  :data:`torchplan.defaults.STEP_RULES`;
- :mod:`~torchplan.planner.refine`: the refinement on the solution manifold that a rule hands
  its converged samples over to (``PlannerSettings.refine``);
- :mod:`~torchplan.planner.update`: the paper's update formula :func:`priority_update`;
- :mod:`~torchplan.planner.replan` and ``torchplan.planner.shift``: planning again from a converged
  plan (a new start or target; the rest of the horizon after a time shift).

``PlanResult.iterations`` counts accepted updates of the primary search;
``evaluations`` counts every end-point evaluation (rollout + Jacobian),
rejected trials, restarts and refinement included (fixed rule:
``iterations + 1``).
"""
from __future__ import annotations

from ..defaults import STEP_RULES
from .refine import Refinement
from .rules import StepRule, make_rule, register
from .rules.adaptive import AdaptiveStep
from .rules.fixed import FixedStep
from .rules.priority import PriorityStep
from .settings import CONSTRAINT_PHASES, IterationState, PlannerSettings
from .replan import replan
from .shift import shift_coefficients
from .solve import plan
from .update import metric_inverse, priority_update

__all__ = ["PlannerSettings", "IterationState", "plan", "replan", "shift_coefficients", "priority_update", "metric_inverse", "STEP_RULES",
           "StepRule", "FixedStep", "AdaptiveStep", "PriorityStep", "Refinement", "register", "make_rule", "CONSTRAINT_PHASES"]
