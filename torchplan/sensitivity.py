"""The sensitivity of a converged plan to its target and its start (implicit function theorem).

A converged plan ``lam*`` solves, per sample, the optimality system of the rule that produced it
(``docs/sensitivity.md``):

* **priority mode** (a primary end-point task and the control energy ``phi = 1/2 lam^T Q lam`` with a
  positive second gain): the KKT system of ``min phi`` subject to ``e1(lam; y_d, x0) = 0`` over the
  coefficients ``W`` the energy weighs; the held coefficients ``H`` (the ship's thrust with
  ``sigma = diag(0, 1)``) keep their values, so ``dlam_H = 0``, and ``K (dlam_W, dnu) = -(d(grad_W L)/dp,
  d e1/dp)`` with the KKT matrix ``K = (Hess_WW L, J_W^T; J_W, 0)``,
  ``L = phi + nu^T e1``, ``nu`` the least-squares multipliers ``J_W^T nu = -g_W``, and
  ``Hess L = Q + sum_i nu_i Hess e1_i``.  ``d e1/d y_d = -I``; ``d e1/d x0 = C(T) Phi(T, 0)``;
  ``d(grad_W L)/d x0 = d(J_W^T nu)/d x0`` at fixed ``lam``, ``nu``.
* **single task** (or a zero second gain): the solutions form a manifold; the sensitivity given is the
  minimum-norm one in the metric of the planner's own Gauss-Newton step, ``dlam = -J1^#_M de1`` with
  ``J1^#_M = M^{-1} J1^T (J1 M^{-1} J1^T)^{-1}`` over all coefficients, ``M^{-1} = diag(1/||J1[:, j]||)^2``
  with the default ``column_scaling`` (``W^{-1}`` with a ``metric`` ``W``, the identity without
  either): the first-order displacement the single-task (adaptive) rule takes from ``lam*`` when the
  target or the start moves.  It is not the derivative of the plan reached from a fixed ``lam0``
  (which point of the manifold that is depends on the whole path).

Every derivative is taken on the plan's own discretisation (the method and step it converged with), so
``dlam/dp`` is the derivative of the *discrete* plan.  ``J1`` comes from the variational equations; the
Lagrangian Hessian's rows, ``dy/dx0`` and the mixed ``x0`` terms from central differences of exact
end points and Jacobians, all in one batched evaluation (:func:`endpoint_derivatives`; reverse-mode
autograd through an eager rollout is the slow, exact cross-check).  Samples that did not converge, or whose optimality system
is singular or not a minimum, get NaN and a reason, never a silent value.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .integrate import Integrator, rollout
from .jacobian import endpoint_jacobian

__all__ = ["Sensitivity", "plan_sensitivity", "endpoint_derivatives", "step_groups"]


@dataclass
class Sensitivity:
    """``dlam*/dp`` for every sample of a batch.

    target ``(B, d, r)``: ``dlam*/d y_d``; x0 ``(B, d, n)``: ``dlam*/d x0``.  mode: per sample
    ``"priority"`` or ``"single"`` (which optimality system was differentiated).  valid ``(B,)`` bool;
    reason: per sample ``None`` or why its rows are NaN.  evaluations: what it cost, in end-point evaluations
    (rollout + Jacobian) per sample: ``1 + 2 n`` in single mode, ``1 + 2 n + 2 |W|`` in priority mode (without
    the ``2 n`` when only the target's was asked for: then ``x0`` is ``None``).
    hessian ``(B, d, d)``: the Lagrangian Hessian ``Q + sum_i nu_i Hess e1_i`` on the weighted coefficients
    (zero rows and columns elsewhere) of the priority samples, NaN for the others: what Newton corrections
    from this plan use (:func:`torchplan.planner.replan`).
    """

    target: torch.Tensor
    x0: torch.Tensor | None
    mode: list
    valid: torch.Tensor
    reason: list = field(default_factory=list)
    evaluations: int = 0
    hessian: torch.Tensor | None = None

    def predict(self, lam: torch.Tensor, *, d_target=None, d_x0=None) -> torch.Tensor:
        """The first-order plan ``lam + S_target d_target + S_x0 d_x0`` (``(B, d)``; ``d_target (B, r)`` or
        ``(r,)``, ``d_x0 (B, n)`` or ``(n,)``; ``None``: no change)."""
        out = lam.clone()
        for S, dp in ((self.target, d_target), (self.x0, d_x0)):
            if dp is not None and S is None:
                raise ValueError("d_x0: this sensitivity was computed with wrt=('target',); ask for wrt=('target', 'x0')")
            if dp is not None:
                dp = torch.as_tensor(dp, dtype=lam.dtype, device=lam.device).expand(lam.shape[0], S.shape[-1])
                out = out + (S @ dp.unsqueeze(-1)).squeeze(-1)
        return out


def _autograd_integrator(integrator: Integrator) -> Integrator:
    """The plan's discretisation on a backend autograd can go through: the eager ``"fused"`` backend for the
    fixed-step methods (the kernel backends have no graph), torchdiffeq for the adaptive ones."""
    if integrator.fixed_step:
        return Integrator(method=integrator.method, step_size=integrator.step_size, backend="fused",
                          rtol=integrator.rtol, atol=integrator.atol)
    return Integrator(method=integrator.method, rtol=integrator.rtol, atol=integrator.atol, options=integrator.options,
                      backend="torchdiffeq")


def endpoint_derivatives(system, basis, x0, lam, T, *, integrator: Integrator, nu=None, rows=None,
                         method: str = "differences", start: bool = True):
    """Derivatives of the end point ``y = h(x(T; x0, lam))`` on the discretisation ``integrator``.

    ``x0 (B, n)``, ``lam (B, d)``.  Returns ``y (B, r)``, ``J (B, r, d)`` = ``dy/dlam`` (the variational
    equations) and ``Jx (B, r, n)`` = ``dy/dx0``; with ``nu`` (``(B, r)``, or a function of ``J`` that gives
    it, e.g. the least-squares multipliers: then ``out["nu"]``) and ``rows (w,)`` (coefficient indices)
    also ``hess (B, w, d)``, the rows ``rows`` of ``d(J^T nu)/dlam = sum_i nu_i Hess y_i``, and
    ``mixed (B, w, n)``, the same rows of ``d(J^T nu)/dx0`` (``nu`` held fixed).  ``start=False``: without
    ``Jx`` and ``mixed`` (``None``), and without their ``2 n`` evaluations per sample.

    ``method="differences"`` (default): central differences of exact end points and Jacobians, one batched
    evaluation of ``B (1 + 2 n + 2 w)`` samples on the plan's own backend (the generated kernel where it
    runs), steps ``eps^(1/3) max(|p|, 1)``: truncation and rounding both near ``eps^(2/3) ~ 4e-11``
    relative.  ``"autograd"``: reverse mode through one eager rollout (``r`` backward passes, one batched
    double-backward over ``rows``): exact to rounding, but ~100x slower; the tests' cross-check."""
    if method == "autograd":
        return _autograd_derivatives(system, basis, x0, lam, T, integrator=integrator, nu=nu, rows=rows)
    if method != "differences":
        raise ValueError(f"method: expected 'differences' or 'autograd', got {method!r}")
    B, n = x0.shape
    d = lam.shape[1]
    rows = torch.as_tensor([] if rows is None else rows, dtype=torch.long, device=lam.device)
    second = nu is not None
    w = rows.numel() if second else 0
    eps3 = float(torch.finfo(lam.dtype).eps) ** (1.0 / 3.0)
    hx = eps3 * x0.abs().clamp_min(1.0)  # (B, n)
    ex = torch.diag_embed(hx)  # (B, n, n): row j perturbs x0_j
    ns = n if start else 0  # start perturbations
    X = [x0[:, None, :]] + ([x0[:, None, :] + ex, x0[:, None, :] - ex] if start else [])
    L = [lam[:, None, :]] + [lam[:, None, :].expand(B, n, d)] * (2 if start else 0)
    if second:
        hl = eps3 * lam[:, rows].abs().clamp_min(1.0)  # (B, w)
        el = torch.zeros(B, w, d, dtype=lam.dtype, device=lam.device)
        el[:, torch.arange(w), rows] = hl
        X += [x0[:, None, :].expand(B, w, n)] * 2
        L += [lam[:, None, :] + el, lam[:, None, :] - el]
    xs, ls = torch.cat(X, dim=1), torch.cat(L, dim=1)  # (B, 1 + 2n + 2w, .)
    k = xs.shape[1]
    ev = endpoint_jacobian(system, basis, xs.reshape(B * k, n), ls.reshape(B * k, d), T, integrator=integrator)
    y, J = ev.y.reshape(B, k, -1), ev.J.reshape(B, k, -1, d)
    plus, minus = slice(1, 1 + ns), slice(1 + ns, 1 + 2 * ns)
    out = dict(y=y[:, 0], J=J[:, 0], Jx=((y[:, plus] - y[:, minus]) / (2 * hx[:, :, None])).transpose(1, 2)
               if start else None)
    if second:
        nu = out["nu"] = nu(out["J"]) if callable(nu) else nu
        JTnu = (J * nu[:, None, :, None]).sum(dim=2)  # (B, k, d)
        out["mixed"] = (((JTnu[:, plus] - JTnu[:, minus]) / (2 * hx[:, :, None]))[:, :, rows].transpose(1, 2)
                        if start else None)
        lp, lm = slice(1 + 2 * ns, 1 + 2 * ns + w), slice(1 + 2 * ns + w, 1 + 2 * ns + 2 * w)
        out["hess"] = (JTnu[:, lp] - JTnu[:, lm]) / (2 * hl[:, :, None])
    return out


def _autograd_derivatives(system, basis, x0, lam, T, *, integrator: Integrator, nu=None, rows=None):
    """:func:`endpoint_derivatives` by reverse-mode autograd through one eager rollout."""
    integrator = _autograd_integrator(integrator)
    with torch.enable_grad():
        x0 = x0.detach().requires_grad_(True)
        lam = lam.detach().requires_grad_(True)
        y = system.h(rollout(system, basis, x0, lam, T, integrator=integrator).x_T)
        second = nu is not None
        grads = [torch.autograd.grad(y[:, i].sum(), (lam, x0), retain_graph=True, create_graph=second)
                 for i in range(y.shape[1])]
        J = torch.stack([g[0] for g in grads], dim=1)
        Jx = torch.stack([g[1] for g in grads], dim=1)
        out = dict(y=y.detach(), J=J.detach(), Jx=Jx.detach())
        if second:
            nu = out["nu"] = (nu(out["J"]) if callable(nu) else nu).detach()
            s = (J * nu.unsqueeze(-1)).sum(dim=1)  # (B, d): J^T nu, per sample
            w = len(rows)
            seeds = torch.zeros((w,) + tuple(s.shape), dtype=s.dtype, device=s.device)
            seeds[torch.arange(w), :, torch.as_tensor(rows, device=s.device)] = 1.0
            hess, mixed = torch.autograd.grad(s, (lam, x0), grad_outputs=seeds, is_grads_batched=True,
                                              allow_unused=True)
            out["hess"] = hess.transpose(0, 1).detach()  # (B, w, d)
            out["mixed"] = (torch.zeros_like(out["Jx"][:, :1]).expand(-1, w, -1) if mixed is None
                            else mixed.transpose(0, 1).detach())
    return out


def step_groups(res) -> list:
    """``[(sel (B_k,), Integrator)]``: the samples of ``res`` grouped by the step they converged at."""
    settings = res.info.get("settings")
    integ = settings.integrator if hasattr(settings, "integrator") else Integrator(**(settings or {}).get("integrator", {}))
    T = float(res.info["T"])
    integ = integ.resolved(T)
    steps = res.info.get("step_size")
    if not integ.fixed_step or not isinstance(steps, torch.Tensor):
        return [(torch.arange(len(res), device=res.lam.device), integ)]
    groups = []
    for h in torch.unique(steps[torch.isfinite(steps)]).tolist():
        groups.append((torch.nonzero(steps == h).flatten(), integ.with_step(integ.method, h)))
    return groups


def _objective(res):
    """``(Q (d, d), W (d,) bool)`` of the control-energy secondary recorded by the planner, or ``None``."""
    obj = res.info.get("secondary_objective")
    if not obj:
        return None
    Q = torch.as_tensor(obj["Q"], dtype=res.lam.dtype, device=res.lam.device)
    W = torch.as_tensor(obj["weighted"], dtype=torch.bool, device=res.lam.device)
    return Q, W


def plan_sensitivity(res, *, rcond: float = 1e-12, method: str = "differences", wrt=("target", "x0")) -> Sensitivity:
    """``dlam*/d y_d`` and ``dlam*/d x0`` of every sample of the result ``res`` of
    :func:`~torchplan.planner.plan` (see the module docstring for which system is differentiated).

    Rows of samples that did not converge, that had hard constraints stacked, whose secondary task is not
    the control energy, or whose optimality matrix is singular (reciprocal condition below ``rcond``) or
    not a minimum on the constraint's tangent space are NaN, with the reason in ``Sensitivity.reason``.
    ``method``: how the second derivatives are taken (:func:`endpoint_derivatives`).  ``wrt``: ``("target",
    "x0")`` or ``("target",)`` (the layer's backward pass when only the target requires grad: ``2 n`` fewer
    evaluations per sample, ``Sensitivity.x0`` is ``None``)."""
    wrt = tuple(wrt)
    if wrt not in (("target", "x0"), ("x0", "target"), ("target",)):
        raise ValueError(f"wrt: expected ('target', 'x0') or ('target',), got {wrt!r}")
    start = "x0" in wrt
    system, basis, x0, T = res.info["system"], res.info["basis"], res.info["x0"], float(res.info["T"])
    B, d, r, n = len(res), res.lam.shape[1], system.r, system.n
    dt, dev = res.lam.dtype, res.lam.device
    x0 = torch.as_tensor(x0, dtype=dt, device=dev).detach().expand(B, n)
    lam_all = res.lam.detach()  # a layer's output: the evaluations below stay on the kernel, off the graph
    S_t = torch.full((B, d, r), float("nan"), dtype=dt, device=dev)
    S_x = torch.full((B, d, n), float("nan"), dtype=dt, device=dev)
    H_all = torch.full((B, d, d), float("nan"), dtype=dt, device=dev)
    reason: list = [None] * B
    secondary = res.info.get("secondary")
    secondary = (torch.zeros(B, dtype=torch.bool, device=dev) if not isinstance(secondary, torch.Tensor)
                 else secondary.to(dev))
    objective = _objective(res)
    labels = res.status_labels()
    ok = res.converged.clone()
    for i in range(B):
        if not ok[i]:
            reason[i] = f"status {labels[i]}: only a converged plan has a sensitivity"
        elif res.constraint_names:
            reason[i] = f"hard constraints ({', '.join(res.constraint_names)}): their active set is not differentiated"
        elif secondary[i] and objective is None:
            reason[i] = (f"secondary task {res.task_names[1]!r}: the sensitivity needs the exact quadratic objective "
                         "of a ControlEnergyTask")
    ok &= torch.tensor([m is None for m in reason], device=dev)
    mode = ["priority" if bool(s) else "single" for s in secondary]
    evaluations = 0
    for sel, integ in step_groups(res):
        sel = sel[ok[sel]]
        for prio in (False, True):
            part = sel[secondary[sel] == prio]
            if part.numel() == 0:
                continue
            lam = lam_all[part]
            if not prio:
                ev = endpoint_derivatives(system, basis, x0[part], lam, T, integrator=integ, method=method,
                                          start=start)
                evaluations = max(evaluations, 1 + 2 * n * start)
                J, Jx = ev["J"], ev["Jx"]
                Minv = _step_metric_inverse(J, res.info.get("settings"))  # (b, d, d)
                gram = J @ Minv @ J.transpose(-1, -2)
                good = _well_conditioned(gram, rcond)
                eye = torch.eye(r, dtype=dt, device=dev).expand(part.numel(), r, r)  # (b, r, r): not a batch of vectors
                Jp = Minv @ J.transpose(-1, -2) @ torch.linalg.solve(_safe(gram, good), eye)
                st, sx = Jp, (-Jp @ Jx if start else None)
            else:
                st, sx, good, why, hl = _priority(system, basis, x0[part], lam, T, integ, objective, rcond, method,
                                                  start)
                evaluations = 1 + 2 * n * start + 2 * int(objective[1].sum())
            for k, i in enumerate(part.tolist()):
                if good[k]:
                    S_t[i] = st[k]
                    if start:
                        S_x[i] = sx[k]
                    if prio:
                        H_all[i] = hl[k]
                else:
                    reason[i] = why[k] if prio else "the end-point Jacobian J1 J1^T is singular"
    valid = torch.tensor([m is None for m in reason], device=dev)
    return Sensitivity(target=S_t, x0=S_x if start else None, mode=mode, valid=valid, reason=reason,
                       evaluations=evaluations, hessian=H_all)


def _step_metric_inverse(J: torch.Tensor, settings) -> torch.Tensor:
    """``(B, d, d)``: the inverse of the metric in which the single-task (adaptive) rule's Gauss-Newton step is
    minimum-norm at ``J (B, r, d)``: ``diag(1 / ||J[:, j]||)^2`` with ``column_scaling`` (the default),
    ``W^{-1}`` with a ``metric`` ``W``, else the identity."""
    get = (lambda k: settings.get(k)) if isinstance(settings, dict) else (lambda k: getattr(settings, k, None))
    B, _, d = J.shape
    metric = get("metric")
    if metric is not None:
        W = torch.as_tensor(metric, dtype=J.dtype, device=J.device)
        return torch.linalg.inv(0.5 * (W + W.T)).expand(B, d, d)
    if get("column_scaling") is False:
        return torch.eye(d, dtype=J.dtype, device=J.device).expand(B, d, d)
    cn = J.norm(dim=1)
    return torch.diag_embed(torch.where(cn > 0, cn.pow(-2), torch.ones_like(cn)))


def _well_conditioned(M: torch.Tensor, rcond: float) -> torch.Tensor:
    """``(B,)`` bool: finite and reciprocal 2-norm condition number above ``rcond``."""
    fin = torch.isfinite(M).all(dim=-1).all(dim=-1)
    sv = torch.linalg.svdvals(torch.where(fin[:, None, None], M, torch.zeros_like(M)))
    return fin & (sv[:, -1] > rcond * sv[:, 0])


def _safe(M: torch.Tensor, good: torch.Tensor) -> torch.Tensor:
    """``M`` with the identity in place of the samples that are not ``good`` (their results are dropped)."""
    eye = torch.eye(M.shape[-1], dtype=M.dtype, device=M.device).expand_as(M)
    return torch.where(good[:, None, None], M, eye)


def _priority(system, basis, x0, lam, T, integ, objective, rcond, method, start=True):
    """The KKT sensitivity of the priority plans ``lam (b, d)``: ``(S_target (b, d, r), S_x0 (b, d, n),
    good (b,), reasons, Lagrangian Hessian (b, d, d))``."""
    Q, W = objective
    b, d = lam.shape
    rows = torch.nonzero(W).flatten()
    w = rows.numel()
    g_W = (lam @ Q.T)[:, rows]  # grad phi = Q lam

    def multipliers(J):  # least squares: J_W^T nu = -g_W
        J_W = J[:, :, rows]
        gram = J_W @ J_W.transpose(-1, -2)
        return -torch.linalg.solve(_safe(gram, _well_conditioned(gram, rcond)), J_W @ g_W.unsqueeze(-1)).squeeze(-1)

    ev = endpoint_derivatives(system, basis, x0, lam, T, integrator=integ, nu=multipliers, rows=rows, method=method,
                              start=start)
    J_W = ev["J"][:, :, rows]  # (b, r, w)
    r = J_W.shape[1]
    g_ok = _well_conditioned(J_W @ J_W.transpose(-1, -2), rcond)
    hess = Q[rows][:, rows] + ev["hess"][:, :, rows]  # (b, w, w): Hess_WW L
    hess = 0.5 * (hess + hess.transpose(-1, -2))
    K = torch.zeros(b, w + r, w + r, dtype=lam.dtype, device=lam.device)
    K[:, :w, :w], K[:, :w, w:], K[:, w:, :w] = hess, J_W.transpose(-1, -2), J_W
    k_ok = _well_conditioned(K, rcond)
    # a minimum: the Hessian positive definite on the null space of J_W
    Z = _null_space(J_W)
    reduced = Z.transpose(-1, -2) @ hess @ Z
    pd = (torch.linalg.eigvalsh(torch.where(torch.isfinite(reduced), reduced, torch.zeros_like(reduced)))[:, 0] > 0
          if Z.shape[-1] else torch.ones(b, dtype=torch.bool, device=lam.device))
    good = g_ok & k_ok & pd
    eye = torch.eye(r, dtype=lam.dtype, device=lam.device).expand(b, r, r)
    rhs_t = torch.cat([torch.zeros(b, w, r, dtype=lam.dtype, device=lam.device), eye], dim=1)
    rhs = torch.cat([rhs_t, -torch.cat([ev["mixed"], ev["Jx"]], dim=1)], dim=2) if start else rhs_t
    sol = torch.linalg.solve(_safe(K, good), rhs)
    S_t = torch.zeros(b, d, r, dtype=lam.dtype, device=lam.device)
    S_x = torch.zeros(b, d, x0.shape[1], dtype=lam.dtype, device=lam.device)
    S_t[:, rows], S_x[:, rows] = sol[:, :w, :r], (sol[:, :w, r:] if start else float("nan"))
    H_full = torch.zeros(b, d, d, dtype=lam.dtype, device=lam.device)
    H_full[:, rows[:, None], rows[None, :]] = hess
    why = [None if good[k] else ("J1 over the weighted coefficients is rank deficient" if not g_ok[k] else
                                 "the KKT matrix is singular" if not k_ok[k] else
                                 "not a minimum: the Lagrangian Hessian is not positive definite on the solution set")
           for k in range(b)]
    return S_t, S_x, good, why, H_full


def _null_space(A: torch.Tensor) -> torch.Tensor:
    """``(B, w, w - r)`` orthonormal bases of the null spaces of the full-row-rank ``A (B, r, w)``."""
    r, w = A.shape[-2:]
    finite = torch.where(torch.isfinite(A), A, torch.zeros_like(A))
    _, _, Vh = torch.linalg.svd(finite, full_matrices=True)
    return Vh[:, r:, :].transpose(-1, -2)
