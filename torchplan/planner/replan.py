"""Replanning from a converged plan: a new start or target, a first-order prediction from the plan's
sensitivity (:meth:`~torchplan.result.PlanResult.sensitivity`), then the planner's corrections."""
from __future__ import annotations

import torch

from ..result import PlanResult
from ..tasks import EndpointTask
from .solve import plan

__all__ = ["replan"]


def replan(previous: PlanResult, tasks, *, x0=None, settings=None, **overrides) -> PlanResult:
    """Plan again from the converged plans of ``previous`` for a new start ``x0`` (``(B, n)`` or ``(n,)``;
    ``None``: the previous one) and the target of ``tasks[0]`` (an :class:`~torchplan.tasks.EndpointTask`).

    The start of each sample is the first-order prediction ``lam* + S_target dy_d + S_x0 dx0``
    (:meth:`PlanResult.sensitivity`; the previous plan itself where it has none), then
    :func:`~torchplan.planner.plan` corrects it with the previous settings (``settings``/``overrides``
    replace them), on the previous plan's discretisation.  Returns the new :class:`PlanResult`;
    ``info["sensitivity_evaluations"]`` is what the prediction cost per sample (end-point evaluations)."""
    info = previous.info
    tasks = list(tasks)
    if not tasks or not isinstance(tasks[0], EndpointTask):
        raise ValueError("tasks: expected the primary EndpointTask (with the new target) first")
    B, dt, dev = len(previous), previous.lam.dtype, previous.lam.device
    old_x0 = torch.as_tensor(info["x0"], dtype=dt, device=dev).expand(B, -1)
    new_x0 = old_x0 if x0 is None else torch.as_tensor(x0, dtype=dt, device=dev).expand(B, old_x0.shape[1])
    old_t = torch.as_tensor(info["target"], dtype=dt, device=dev).expand(B, -1)
    new_t = torch.as_tensor(tasks[0].target, dtype=dt, device=dev).expand(B, old_t.shape[1])
    sens = previous.sensitivity()
    guess = sens.predict(previous.lam, d_target=new_t - old_t, d_x0=new_x0 - old_x0)
    guess = torch.where(sens.valid[:, None], guess, previous.lam)
    base = settings or info["settings"]
    res = plan(info["system"], info["basis"], tasks, new_x0, guess, float(info["T"]), settings=base,
               **overrides)
    res.info["sensitivity_evaluations"] = sens.evaluations
    return res
