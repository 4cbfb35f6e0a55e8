"""What a solve is told: :class:`PlannerSettings`, the callback's :class:`IterationState`, metric checks."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Sequence

import torch

from ..defaults import PLANNER
from ..integrate import Integrator
from ..jacobian import JACOBIAN_METHODS
from ..validation import check_positive
from .refine import Refinement
from .rules import StepRule, make_rule, resolve_step
from .update import metric_inverse

__all__ = ["PlannerSettings", "IterationState", "metric_inverse", "CONSTRAINT_PHASES"]

#: when :func:`~torchplan.planner.plan` stacks the constraint rows (its ``constraint_phase``)
CONSTRAINT_PHASES = ("after", "always")


@dataclass(frozen=True)
class IterationState:
    """What a :func:`~torchplan.planner.plan` callback sees before a batched evaluation.

    ``index (B_a,)``: the global indices of the samples about to be evaluated,
    at the coefficients ``lam (B_a, d)``.  Both are copies: changing them does
    not change the plan.  ``iteration``: the pass of the step rule (0: the
    evaluation of ``lam0``); ``-1``: an evaluation of the manifold refinement
    (``PlannerSettings.refine``).
    """

    iteration: int
    index: torch.Tensor
    lam: torch.Tensor


@dataclass(frozen=True)
class PlannerSettings:
    """Options of :func:`~torchplan.planner.plan` (defaults: :data:`torchplan.defaults.PLANNER`).

    gains: one gain ``gamma_i >= 0`` per task (paper: ``(0.08, 0.04)``).
    tol: primary-task tolerance on ``||e_1||``.  max_iter: update budget
    (accepted updates of the primary search).
    jacobian: ``"variational"`` or ``"autograd"``.  integrator: the
    integration settings (:class:`~torchplan.integrate.Integrator`; default
    ``method="auto"``: the planner chooses the method and a step that meets
    ``discretisation_tol``, and refines it per sample,
    :mod:`~torchplan.planner.discretisation`).
    damping: ``mu`` of the damped pseudo-inverse (0: plain).
    rcond: singularity threshold of the Gram matrices (default per dtype).
    history: record ``||e_1||`` and task values per pass;
    history_lam: also record ``lam`` per pass (``PlanHistory.lam``; implies ``history``).
    extra_iterations: after a sample first meets ``tol``, keep updating it
    for up to this many more iterations so that lower-priority tasks keep
    improving in the primary task's null space (0: stop at once, the
    paper's rule).  Such a sample ends ``converged`` if ``||e_1|| <= tol``
    after its last update; ``iterations`` counts every update.
    metric: ``None`` (Euclidean, the paper's algorithm) or an SPD ``W``
    ``(d, d)`` on ``lam``; every task then uses the weighted pseudo-inverse
    ``J#_W = W^{-1} J^T (J W^{-1} J^T)^{-1}`` and the ``W``-orthogonal
    projectors ``P = I - J#_W J``.  The paper's inner product
    ``<u1, u2> = int u1^T R u2 dt`` gives ``W = basis.gram(R, T)``.
    step: the step rule, a name of :data:`torchplan.defaults.STEP_RULES`
    (``"fixed"``: the paper's rule with the gains ``gains``; ``"adaptive"``:
    the restricted-step Gauss-Newton step on the primary task,
    :class:`~torchplan.planner.rules.adaptive.AdaptiveStep`; ``"priority"``:
    the prioritised SQP step that converges both levels,
    :class:`~torchplan.planner.rules.priority.PriorityStep`), ``"auto"`` (the
    default: ``"priority"`` for a primary and one secondary task with a
    positive gain, without ``refine`` or ``metric``, else ``"adaptive"``;
    ``docs/step_rules.md``)
    or a rule object with its own tuning, e.g. ``AdaptiveStep(kappa_primary=0.3)``.
    column_scaling (adaptive rule): compute the primary Newton step on the
    column-scaled Jacobian (``True``, unit invariant in ``lam``; what
    ``docs/step_rules.md`` measured on the ship) or on ``J1`` itself
    (``False``: the Euclidean minimum-norm step, better where weak columns
    are coefficients that should stay small, e.g. the unicycle's Fourier basis).
    refine: after a sample's primary task has converged, up to this many
    refinement steps that lower the second task on the solution manifold
    ``e1 = 0`` (:class:`~torchplan.planner.refine.Refinement`; rules that
    hand over to it: the adaptive one).  The first-order stationarity
    measure of every sample is in ``result.info["stationarity"]``.
    refinement: the refinement's tuning (:class:`~torchplan.planner.refine.Refinement`).
    discretisation_tol: every converged plan is re-integrated at half the
    step (:mod:`~torchplan.planner.check`); the estimated end-point error of
    the continuous system is ``result.info["discretisation_error"]``, and a
    plan whose estimate exceeds this ends ``discretisation`` (``None``: the
    same as ``tol``; ``inf``: no check).
    """

    gains: Sequence[float] | torch.Tensor = PLANNER["gains"]
    tol: float = PLANNER["tol"]
    max_iter: int = PLANNER["max_iter"]
    jacobian: str = PLANNER["jacobian"]
    integrator: Integrator = field(default_factory=lambda: Integrator(method="auto"))
    damping: float = 0.0
    rcond: float | None = None
    history: bool = False
    history_lam: bool = False
    extra_iterations: int = PLANNER["extra_iterations"]
    metric: torch.Tensor | None = None
    step: str | StepRule = PLANNER["step"]
    column_scaling: bool = True
    refine: int = PLANNER["refine"]
    refinement: Refinement = field(default_factory=Refinement)
    discretisation_tol: float | None = PLANNER["discretisation_tol"]

    def __post_init__(self):
        if isinstance(self.step, dict):  # a rule object as saved by PlanResult.save
            object.__setattr__(self, "step", make_rule(self.step))
        if isinstance(self.refinement, dict):
            object.__setattr__(self, "refinement", Refinement(**self.refinement))
        rule = None if self.step == "auto" else make_rule(self.step)  # validates the name
        check_positive("tol", self.tol)
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 0:
            raise ValueError(f"max_iter: must be a non-negative integer, got {self.max_iter!r}")
        if not isinstance(self.extra_iterations, int) or self.extra_iterations < 0:
            raise ValueError(f"extra_iterations: must be a non-negative integer, got {self.extra_iterations!r}")
        if isinstance(self.refine, bool) or not isinstance(self.refine, int) or self.refine < 0:
            raise ValueError(f"refine: must be a non-negative integer (max refinement steps), got {self.refine!r}")
        if self.refine and rule is not None and not rule.refinable:
            raise ValueError(f"refine: the manifold refinement runs after the adaptive rule, not after "
                             f"step={rule.name!r}; use step='adaptive' (or refine=0 with the {rule.name} rule)")
        if not isinstance(self.refinement, Refinement):
            raise ValueError(f"refinement: expected a torchplan.planner.Refinement, got {type(self.refinement).__name__}")
        if self.jacobian not in JACOBIAN_METHODS:
            raise ValueError(f"jacobian: expected one of {JACOBIAN_METHODS}, got {self.jacobian!r}")
        check_positive("damping", self.damping, allow_zero=True)
        if self.discretisation_tol is not None and self.discretisation_tol != float("inf"):
            check_positive("discretisation_tol", self.discretisation_tol)
        if self.metric is not None:
            metric_inverse(self.metric)  # validates

    @property
    def rule(self) -> StepRule:
        """The step rule object (:attr:`step` resolved through :data:`torchplan.defaults.STEP_RULES`;
        ``"auto"`` as for two tasks, see :meth:`rule_for`)."""
        return self.rule_for(2)

    def rule_for(self, tasks: int, *, secondary: bool = True) -> StepRule:
        """The step rule a solve with ``tasks`` tasks runs (``secondary``: the second task's gain is positive
        for some sample; ``"auto"``: :func:`~torchplan.planner.rules.resolve_step`)."""
        return make_rule(resolve_step(self.step, tasks=tasks, secondary=secondary, refine=self.refine,
                                      metric=self.metric))

    def replace(self, **changes) -> "PlannerSettings":
        """A copy with ``changes`` (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

