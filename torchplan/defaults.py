"""The one table of solver defaults and step-rule names (torch-free: the command line reads it for ``--help``).

:class:`torchplan.planner.PlannerSettings`, :class:`torchplan.ship.batch.SolveConfig` and the
``torchplan`` command line all take their defaults from :data:`PLANNER`, so a user who moves from
the command line to Python gets the same solver.  ``torchplan paper`` (the paper's experiment)
asks for the paper's fixed rule explicitly.

:data:`STEP_RULES` is the registry of step rules: name -> ``"module:Class"`` of a
:class:`torchplan.planner.rules.StepRule` subclass (imported on first use, so this module stays
torch-free).  A new rule is one module in ``torchplan/planner/rules/`` and one line here
(``docs/architecture.md``).

The built-in integration backends' names, in the order ``backend="auto"`` tries them, are here
too, read by :func:`torchplan.integrate.auto_order` and the command line's ``--backend`` choices;
each is the ``name`` of one backend module in ``torchplan/integrate/``.
"""
from __future__ import annotations

__all__ = ["PLANNER", "STEP_RULES", "RECOMMENDED_STEP", "AUTO_STEP", "step_choices", "BUILTIN_BACKENDS", "AUTO_ORDER", "AUTO_ORDER_COMPILE"]

#: step rule name -> "module:Class" (the registry; :func:`torchplan.planner.rules.rule_class` resolves it)
STEP_RULES = {
    "fixed": "torchplan.planner.rules.fixed:FixedStep",
    "adaptive": "torchplan.planner.rules.adaptive:AdaptiveStep",
    "priority": "torchplan.planner.rules.priority:PriorityStep",
}

#: ``step="auto"``: the priority rule where it applies (a primary and one secondary task with a positive
#: gain, no ``refine``, no ``metric``), else the adaptive rule (:func:`torchplan.planner.rules.resolve_step`)
AUTO_STEP = {"two_tasks": "priority", "otherwise": "adaptive"}

#: the rule every layer uses unless told otherwise (``docs/step_rules.md`` measures the choice)
RECOMMENDED_STEP = "auto"


def step_choices() -> tuple[str, ...]:
    """What ``step=`` / ``--step`` accept by name: ``"auto"`` and the registered rules."""
    return ("auto", *STEP_RULES)


#: defaults of :class:`torchplan.planner.PlannerSettings` (and of the same-named fields and flags
#: of :class:`torchplan.ship.batch.SolveConfig` and the command line)
PLANNER = dict(
    gains=(0.08, 0.04),
    tol=1e-6,
    max_iter=1000,
    jacobian="variational",
    step=RECOMMENDED_STEP,
    extra_iterations=0,
    refine=0,
    discretisation_tol=None,  # None: tol (the half-step check of torchplan.planner.check)
)

#: ``backend="auto"`` with ``compile=True``: the generated kernel, the compiled and the eager fused RK4, torchdiffeq
AUTO_ORDER_COMPILE = ("kernel", "compiled", "fused", "torchdiffeq")

#: ``backend="auto"`` otherwise: the generated kernel, then torchdiffeq (the reference, which serves every request
#: of a torchdiffeq method), then the eager fused backend (the fixed-step ``"dop853"``, which torchdiffeq lacks)
AUTO_ORDER = ("kernel", "torchdiffeq", "fused")

#: every built-in backend (each is tried by ``"auto"`` with ``compile=True``)
BUILTIN_BACKENDS = AUTO_ORDER_COMPILE
