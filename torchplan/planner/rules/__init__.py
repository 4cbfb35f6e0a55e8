"""Step rules: how a rule turns one batched evaluation into the next trial points.

A rule is a frozen dataclass whose fields are its tuning constants (the user may pass one:
``PlannerSettings(step=AdaptiveStep(kappa_primary=0.3))``); the loop that every rule runs in,
with its active set, budget, callback, history and progress bar, is
:func:`torchplan.planner.loop.run`.  A rule implements

* :meth:`StepRule.start`: its per-sample state, before the first evaluation;
* :meth:`StepRule.observe`: after each batched evaluation of the active samples'
  trial points, which trials to accept, which samples are done, and the next trial
  points (the shared :meth:`~torchplan.planner.loop.LoopState.accept` and
  :meth:`~torchplan.planner.loop.LoopState.converge` do the bookkeeping).

The registry is :data:`torchplan.defaults.STEP_RULES` (name -> ``"module:Class"``);
:func:`register` adds a rule at run time (``docs/architecture.md``).
"""
from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from typing import ClassVar

from ...defaults import AUTO_STEP, STEP_RULES, step_choices

__all__ = ["StepRule", "make_rule", "resolve_step", "rule_class", "register", "STEP_RULES"]


@dataclass(frozen=True)
class StepRule:
    """Base class of the step rules (see the module docstring)."""

    #: the rule's name in :data:`torchplan.defaults.STEP_RULES`
    name: ClassVar[str] = ""
    #: whether the manifold refinement (``PlannerSettings.refine``) may follow this rule
    refinable: ClassVar[bool] = False
    #: progress-bar label
    label: ClassVar[str] = "plan"
    #: whether the loop records a history row per pass (``PlannerSettings.history``)
    records_history: ClassVar[bool] = True

    def max_passes(self, settings) -> int:
        """Batched evaluations after which the loop stops (a safety net for rules with rejected trials)."""
        return settings.max_iter + 1

    def progress_total(self, settings) -> int | None:
        """The progress bar's total (``None``: unknown)."""
        return None

    def iteration(self, p: int) -> int:
        """What the callback's :class:`~torchplan.planner.IterationState` reports for pass ``p``."""
        return p

    def start(self, problem, loop):
        """Set up the rule's per-sample state (``loop.rule_state``) before the first evaluation; returns
        the samples to iterate, ``(B_a,)`` indices (default: all)."""
        import torch

        return torch.arange(problem.B, device=problem.lam0.device)

    def observe(self, problem, loop, active, z, ev):  # pragma: no cover - interface
        """Judge the evaluation ``ev`` of the trial points ``z (B_a, d)`` of the samples ``active (B_a,)``.

        Must settle, for every active sample, its status (still running, or a final
        :class:`~torchplan.result.Status`) and, for the running ones, ``loop.trial`` (the next point).
        Returns ``(B_a,)`` bool: the samples still running.
        """
        raise NotImplementedError

    def info(self, problem, loop) -> dict:
        """Per-sample entries the rule adds to ``PlanResult.info`` at the end of the solve (default: none)."""
        return {}

    def spec(self) -> dict:
        """``{"rule": name, **fields}``: what :class:`~torchplan.result.PlanResult` saves."""
        return {"rule": self.name, **dataclasses.asdict(self)}


def rule_class(name: str) -> type[StepRule]:
    """The :class:`StepRule` subclass registered as ``name``."""
    if name not in STEP_RULES:
        raise ValueError(f"step: expected one of {step_choices()} or a StepRule, got {name!r}")
    target = STEP_RULES[name]
    if isinstance(target, str):
        module, _, cls = target.partition(":")
        target = getattr(importlib.import_module(module), cls)
    return target


def resolve_step(step, *, tasks: int, secondary: bool = True, refine: int = 0, metric=None):
    """``step``, with ``"auto"`` replaced by the rule it stands for (:data:`torchplan.defaults.AUTO_STEP`):
    ``"priority"`` for a primary and one secondary task (``secondary``: its gain is positive for some
    sample) without ``refine`` or ``metric``, else ``"adaptive"``."""
    if isinstance(step, str) and step == "auto":
        two = tasks == 2 and secondary and not refine and metric is None
        return AUTO_STEP["two_tasks"] if two else AUTO_STEP["otherwise"]
    return step


def make_rule(step) -> StepRule:
    """A rule object from a name, a rule object, or a saved ``{"rule": name, **fields}`` (``"auto"``:
    resolve it first with :func:`resolve_step`, which knows the tasks)."""
    if isinstance(step, StepRule):
        return step
    if isinstance(step, dict):
        fields = dict(step)
        return rule_class(fields.pop("rule"))(**fields)
    if isinstance(step, str):
        return rule_class(step)()
    raise ValueError(f"step: expected one of {step_choices()} or a StepRule, got {type(step).__name__}")


def register(cls: type[StepRule]) -> type[StepRule]:
    """Add ``cls`` to :data:`torchplan.defaults.STEP_RULES` under ``cls.name`` (usable as a decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, StepRule)) or not cls.name:
        raise ValueError("register: expected a StepRule subclass with a non-empty class attribute `name`")
    STEP_RULES[cls.name] = cls
    return cls
