"""Replanning from a converged plan: a new start or target, a first-order prediction from the plan's
sensitivity (:meth:`~torchplan.result.PlanResult.sensitivity`), Newton corrections on the KKT system
with the plan's Lagrangian Hessian, then the planner (which certifies both levels, in one evaluation
where the corrected plan already meets them)."""
from __future__ import annotations

import torch

from ..integrate import Integrator
from ..jacobian import endpoint_jacobian
from ..result import PlanResult
from ..sensitivity import step_groups
from ..tasks import EndpointTask
from .solve import plan

__all__ = ["replan", "newton_corrections"]


def newton_corrections(system, basis, x0, lam, T, target, *, integrator: Integrator, Q, weighted, hessian,
                       steps: int = 1):
    """``steps`` Newton steps on the priority plan's KKT system ``grad_W phi + J_W^T nu = 0``, ``e1 = 0`` with a
    frozen Lagrangian Hessian: ``[H, J_W^T; J_W, 0] [dlam_W; nu] = -[g_W; e1]``, the held coefficients fixed.

    ``x0 (B, n)``, ``lam (B, d)`` (the first-order prediction), ``target (B, r)``, ``Q (d, d)`` the energy's
    Hessian, ``weighted (d,)`` bool (``W``), ``hessian (B, d, d)`` the Lagrangian Hessian of a nearby plan
    (:attr:`~torchplan.sensitivity.Sensitivity.hessian`; rows with NaN are left as they are).  One end-point
    evaluation per step.  Returns the corrected ``lam (B, d)``."""
    rows = torch.nonzero(weighted).flatten()
    w = rows.numel()
    ok = torch.isfinite(hessian[:, rows][:, :, rows]).all(dim=-1).all(dim=-1)
    lam = lam.clone()
    for _ in range(steps):
        ev = endpoint_jacobian(system, basis, x0, lam, T, integrator=integrator)
        J_W = ev.J[:, :, rows]
        r = J_W.shape[1]
        K = torch.zeros(lam.shape[0], w + r, w + r, dtype=lam.dtype, device=lam.device)
        K[:, :w, :w] = torch.nan_to_num(hessian[:, rows][:, :, rows])
        K[:, :w, w:], K[:, w:, :w] = J_W.transpose(-1, -2), J_W
        rhs = -torch.cat([(lam @ Q.T)[:, rows], ev.y - target], dim=1)
        good = ok & torch.isfinite(K).all(dim=-1).all(dim=-1) & torch.isfinite(rhs).all(dim=-1)
        eye = torch.eye(w + r, dtype=lam.dtype, device=lam.device).expand_as(K)
        step = torch.linalg.solve(torch.where(good[:, None, None], K, eye), torch.nan_to_num(rhs).unsqueeze(-1))
        lam[:, rows] += torch.where(good[:, None], step[:, :w, 0], torch.zeros_like(step[:, :w, 0]))
    return lam


def replan(previous: PlanResult, tasks, *, x0=None, newton: int = 1, settings=None, **overrides) -> PlanResult:
    """Plan again from the converged plans of ``previous`` for a new start ``x0`` (``(B, n)`` or ``(n,)``;
    ``None``: the previous one) and the target of ``tasks[0]`` (an :class:`~torchplan.tasks.EndpointTask`).

    The start of each sample is the first-order prediction ``lam* + S_target dy_d + S_x0 dx0``
    (:meth:`PlanResult.sensitivity`; the previous plan itself where it has none), then, in priority mode,
    ``newton`` KKT Newton steps with the previous plan's Lagrangian Hessian (:func:`newton_corrections`),
    then :func:`~torchplan.planner.plan` from there with the previous settings (``settings``/``overrides``
    replace them), on the previous plan's discretisation, its priority rule's quasi-Newton model started at that
    Hessian (``hessian0``).  Returns the new :class:`PlanResult`; its
    ``evaluations`` include the Newton steps; ``info["sensitivity_evaluations"]`` and
    ``info["sensitivity_reverse"]`` are what the prediction cost per sample (end-point evaluations and reverse
    passes of the rollout, spent on the previous plan: :class:`~torchplan.sensitivity.Sensitivity`)."""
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
    objective = info.get("secondary_objective")
    spent = torch.zeros(B, dtype=torch.int64, device=dev)
    if newton > 0 and objective:
        Q = torch.as_tensor(objective["Q"], dtype=dt, device=dev)
        W = torch.as_tensor(objective["weighted"], dtype=torch.bool, device=dev)
        for sel, integ in step_groups(previous):
            sel = sel[torch.isfinite(sens.hessian[sel]).all(dim=-1).all(dim=-1)]
            if sel.numel():
                guess[sel] = newton_corrections(info["system"], info["basis"], new_x0[sel], guess[sel],
                                                float(info["T"]), new_t[sel], integrator=integ, Q=Q, weighted=W,
                                                hessian=sens.hessian[sel], steps=newton)
                spent[sel] += newton
    base = settings or info["settings"]
    hessian0 = sens.hessian if objective else None  # NaN rows (single mode, no sensitivity): the objective's
    res = plan(info["system"], info["basis"], tasks, new_x0, guess, float(info["T"]), settings=base,
               hessian0=hessian0, **overrides)
    if res.evaluations is not None:
        res.evaluations = res.evaluations + spent
    res.info["sensitivity_evaluations"], res.info["sensitivity_reverse"] = sens.evaluations, sens.reverse
    return res
