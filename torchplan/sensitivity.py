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
``dlam/dp`` is the derivative of the *discrete* plan.  ``J1`` comes from the variational equations (the
planner keeps it at every plan, ``info["jacobian"]``); ``dy/dx0``, the mixed ``x0`` terms and the
Lagrangian Hessian's rows from central differences of exact end points and Jacobians in batched
evaluations (:func:`endpoint_derivatives`; reverse-mode autograd through an eager rollout is the slow,
exact cross-check); the start's pose columns in closed form for a system with the planar rigid-motion
symmetry (:func:`pose_symmetry`, :func:`pose_derivatives`).  The KKT system is solved on the null space ``Z``
of ``J_W``, so the Hessian is needed only as ``H Z``: ``hessian=False`` takes just that, by forward differences along the
``q = |W| - r`` columns of ``Z`` (what the layer's backward pass uses).  Samples that did not converge,
or whose optimality system is singular or not a minimum, get NaN and a reason, never a silent value.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .integrate import Integrator, rollout
from .integrate.reverse import reverse_kernel_available
from .jacobian import endpoint_jacobian, endpoint_vjp
from .linalg import eigh

__all__ = ["Sensitivity", "plan_sensitivity", "endpoint_derivatives", "step_groups", "pose_symmetry",
           "pose_derivatives", "differenced"]


@dataclass
class Sensitivity:
    """``dlam*/dp`` for every sample of a batch.

    target ``(B, d, r)``: ``dlam*/d y_d``; x0 ``(B, d, n)``: ``dlam*/d x0``.  mode: per sample
    ``"priority"`` or ``"single"`` (which optimality system was differentiated).  valid ``(B,)`` bool;
    reason: per sample ``None`` or why its rows are NaN.  evaluations and reverse: what it cost per sample, in
    end-point evaluations (rollout + Jacobian) and in reverse passes of the rollout
    (:func:`~torchplan.jacobian.endpoint_vjp`, 0.45 to 0.46 of an evaluation's time on the ship:
    ``experiments/results/sensitivity_cost.json``).  Where the
    generated reverse kernel runs (:func:`endpoint_derivatives`, route ``"reverse"``): no evaluation; one pass
    for the start, ``2 |W|`` for the whole Hessian (``q + 1`` for its action on the null space alone,
    ``q = |W| - r``), and 2 evaluations for the horizon.  Elsewhere (route ``"forward"``): ``1 + 2 c`` evaluations
    in single mode, ``1 + 2 c + 2 |W|`` in priority mode (``q`` instead of ``2 |W|`` without the whole
    Hessian), ``c`` the start's components that are differenced (``n``, less the pose's three for a system that
    declares ``planar_pose``: :func:`differenced`); without the ``1 + 2 c`` when only the target's was asked for
    (then ``x0`` is ``None``: the plan's own Jacobian serves).
    T ``(B, d)``: ``dlam*/dT``, the horizon's (``wrt`` with ``"T"``; ``None`` otherwise): on the plan's number
    of steps, the basis as it is (a ``ShipBasis`` keeps its ``omega``).
    kkt: the priority samples' optimality system on the null space of ``J_W`` (``kkt=True``; ``None``
    otherwise): ``Z (B, d, q)`` its orthonormal basis embedded in the coefficients (zero rows off ``W``),
    ``reduced (B, q, q)`` the reduced Hessian ``Z^T Hess L Z`` and ``nu (B, r)`` the multipliers, NaN for the
    other samples; what the adjoint (:func:`torchplan.adjoint.plan_vjp`) solves with.  Where the reverse route
    took ``H Z`` (``hessian=False``) also ``start_dir (B, q, n)`` and ``start_base (B, n)``, the start's gradients
    of ``nu^T y`` at ``lam + h_k Z_k`` and at ``lam``, ``Jx_reverse (B, r, n)`` the whole ``dy/dx0`` and
    ``h_dir (B, q)`` the steps ``h_k`` (:func:`endpoint_derivatives`).
    hessian ``(B, d, d)``: the Lagrangian Hessian ``Q + sum_i nu_i Hess e1_i`` on the weighted coefficients
    (zero rows and columns elsewhere) of the priority samples, NaN for the others: what Newton corrections
    from this plan use (:func:`torchplan.planner.replan`); ``None`` when it was not asked for.
    """

    target: torch.Tensor
    x0: torch.Tensor | None
    mode: list
    valid: torch.Tensor
    reason: list = field(default_factory=list)
    evaluations: int = 0
    hessian: torch.Tensor | None = None
    T: torch.Tensor | None = None
    kkt: dict | None = None
    reverse: int = 0

    def predict(self, lam: torch.Tensor, *, d_target=None, d_x0=None, d_T=None) -> torch.Tensor:
        """The first-order plan ``lam + S_target d_target + S_x0 d_x0 + S_T d_T`` (``(B, d)``; ``d_target (B, r)``
        or ``(r,)``, ``d_x0 (B, n)`` or ``(n,)``, ``d_T`` a number or ``(B,)``; ``None``: no change)."""
        out = lam.clone()
        if d_T is not None:
            if self.T is None:
                raise ValueError("d_T: this sensitivity was computed without the horizon; ask for wrt=(..., 'T')")
            dT = torch.as_tensor(d_T, dtype=lam.dtype, device=lam.device).expand(lam.shape[0])
            out = out + self.T * dT[:, None]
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
                         method: str = "differences", start: bool = True, directions=None, base_J=None,
                         horizon: bool = False, adjoint: bool = False):
    """Derivatives of the end point ``y = h(x(T; x0, lam))`` on the discretisation ``integrator``.

    ``x0 (B, n)``, ``lam (B, d)``.  Returns ``y (B, r)``, ``J (B, r, d)`` = ``dy/dlam`` (the variational
    equations) and ``Jx (B, r, n)`` = ``dy/dx0``; with ``nu`` (``(B, r)``, or a function of ``J`` that gives
    it, e.g. the least-squares multipliers: then ``out["nu"]``) and ``rows (w,)`` (coefficient indices)
    also ``hess (B, w, d)``, the rows ``rows`` of ``d(J^T nu)/dlam = sum_i nu_i Hess y_i``, and
    ``mixed (B, w, n)``, the same rows of ``d(J^T nu)/dx0`` (``nu`` held fixed).  ``start=False``: without
    ``Jx`` and ``mixed`` (``None``).
    ``directions``: a function ``(J, nu) -> V (B, q, d)`` of the base point's Jacobian and multipliers; then, instead of ``hess``,
    ``hess_dir (B, q, d)``, the derivatives ``d(J^T nu)/dlam V_k = (sum_i nu_i Hess y_i) V_k`` along them, by
    forward differences (steps ``h_k ~ eps^(1/2)``, truncation ``~ eps^(1/2)`` relative), and ``out["V"]``;
    with ``start`` ``mixed_dir (B, q, n)`` = ``V_k^T d(J^T nu)/dx0`` instead of ``mixed`` where the reverse route
    ran.  ``base_J (B, r, d)``: the Jacobian at ``(x0, lam)`` already known (a plan's ``info["jacobian"]``).
    ``horizon``: also ``yT (B, r)`` and ``JT (B, r, d)``, the derivatives of the end point and its Jacobian with
    respect to the horizon ``T`` on the same number of steps (the step scaled with ``T``), by central
    differences of two more batched evaluations at ``T (1 +- eps^(1/3))``.  ``out["evaluations"]`` and
    ``out["reverse"]``: what it cost per sample, in evaluations (rollouts with their Jacobian) and reverse passes.

    ``method="differences"`` (default) takes one of two routes (``out["route"]``):

    * ``"reverse"``, where ``base_J`` is given and the generated reverse kernel runs
      (:func:`~torchplan.jacobian.endpoint_vjp`), unless only ``directions`` without ``start`` and without
      ``adjoint`` are asked for (then ``q`` evaluations are cheaper than ``q + 1`` passes): reverse passes of the rollout give ``J^T w`` and the start's
      gradient of ``w^T y`` at once.  One pass at ``lam`` with the ``r`` output cotangents gives ``Jx``
      exactly (every component); the second derivatives are central differences (``rows``: passes at ``lam +-
      h e_j``, steps ``eps^(1/3) max(|lam_j|, 1)``) or forward differences (``directions``: passes at ``lam +
      h_k V_k``, the base's ``J^T nu`` from the base pass, which then also takes the cotangent ``nu``) of the
      passes' ``J^T nu`` and of their start gradients of ``nu^T y`` (``mixed``).  With ``directions`` and
      ``adjoint`` also what the adjoint form of the backward pass needs (:func:`torchplan.adjoint.plan_vjp`): ``start_dir (B, q, n)``
      and ``start_base (B, n)``, the start's gradients of ``nu^T y`` at ``lam + h_k V_k`` and at ``lam``,
      ``Jx_reverse (B, r, n)`` the whole ``dy/dx0`` at ``lam`` and ``h_dir (B, q)`` the steps ``h_k``.
      Per sample: ``2 w`` (``rows``) or ``q + 1`` (``directions``) passes, one more with ``start`` and ``rows``,
      one in all for ``Jx`` alone; no evaluation.
    * ``"forward"`` (elsewhere): central differences of exact end points and Jacobians, one batched evaluation
      of ``B (1 + 2 c + 2 w)`` samples on the plan's own backend, steps ``eps^(1/3) max(|p|, 1)``: truncation
      and rounding both near ``eps^(2/3) ~ 4e-11`` relative (``c = n``, or ``n - 3`` for a system with
      :func:`pose_symmetry`: the start's pose columns in closed form, :func:`pose_derivatives`; with
      ``base_J`` and ``start=False`` the base point is not evaluated again, and ``out["y"]`` is NaN); the
      ``directions`` in a second batched evaluation of ``B q`` samples.

    ``"autograd"``: reverse mode through one eager rollout (``r`` backward passes, one batched
    double-backward over ``rows``): exact to rounding, but ~100x slower; the tests' cross-check."""
    if method == "autograd":
        out = _autograd_derivatives(system, basis, x0, lam, T, integrator=integrator, nu=nu,
                                    rows=torch.arange(lam.shape[1]) if directions is not None else rows)
        if directions is not None:  # H V_k from the full symmetric Hessian of nu^T y
            out["V"] = V = directions(out["J"], out["nu"])
            out["hess_dir"] = V @ out.pop("hess")
            out["mixed"] = out["mixed"][:, torch.as_tensor(rows, dtype=torch.long)]
        if horizon:
            out["yT"], out["JT"] = horizon_derivatives(system, basis, x0, lam, T, integrator)
        out.update(route="autograd", evaluations=0, reverse=0)
        return out
    if method != "differences":
        raise ValueError(f"method: expected 'differences' or 'autograd', got {method!r}")
    B, n = x0.shape
    d = lam.shape[1]
    rows = torch.as_tensor([] if rows is None else rows, dtype=torch.long, device=lam.device)
    only_directions = directions is not None and not start and not adjoint
    if base_J is not None and not only_directions and \
            reverse_kernel_available(system, basis, x0, lam, T, integrator=integrator) is None:
        return _reverse_derivatives(system, basis, x0, lam, T, integrator, base_J, nu, rows, start, directions,
                                    horizon, adjoint)
    second = nu is not None
    w = rows.numel() if second and directions is None else 0  # coordinate rows perturbed in lam
    eps3 = float(torch.finfo(lam.dtype).eps) ** (1.0 / 3.0)
    pose = pose_symmetry(system) if start else None  # the start's pose in closed form, the rest differenced
    cols = torch.tensor([j for j in range(n) if pose is None or j not in pose[0]], dtype=torch.long, device=x0.device)
    hx = eps3 * x0[:, cols].abs().clamp_min(1.0)  # (B, c)
    ns = cols.numel() if start else 0  # start perturbations
    ex = torch.zeros(B, ns, n, dtype=x0.dtype, device=x0.device)  # row k perturbs x0[cols[k]]
    ex[:, torch.arange(ns), cols[:ns]] = hx[:, :ns]
    X = [x0[:, None, :]] + ([x0[:, None, :] + ex, x0[:, None, :] - ex] if start else [])
    L = [lam[:, None, :]] + [lam[:, None, :].expand(B, ns, d)] * (2 if start else 0)
    if w:
        hl, el = _row_steps(lam, rows)
        X += [x0[:, None, :].expand(B, w, n)] * 2
        L += [lam[:, None, :] + el, lam[:, None, :] - el]
    xs, ls = torch.cat(X, dim=1), torch.cat(L, dim=1)  # (B, 1 + 2c + 2w, .)
    skip = base_J is not None and not start  # the base point's Jacobian is known: not evaluated again
    if skip:
        xs, ls = xs[:, 1:], ls[:, 1:]
    k = xs.shape[1]
    if k:
        ev = endpoint_jacobian(system, basis, xs.reshape(B * k, n), ls.reshape(B * k, d), T, integrator=integrator)
        y, J = ev.y.reshape(B, k, -1), ev.J.reshape(B, k, -1, d)
    if skip:
        r = base_J.shape[1]
        y0 = torch.full((B, 1, r), float("nan"), dtype=lam.dtype, device=lam.device)
        y = torch.cat([y0, y], dim=1) if k else y0
        J = torch.cat([base_J[:, None], J], dim=1) if k else base_J[:, None]
    plus, minus = slice(1, 1 + ns), slice(1 + ns, 1 + 2 * ns)
    out = dict(y=y[:, 0], J=J[:, 0], Jx=None)
    if start:
        out["Jx"] = Jx = torch.zeros(B, y.shape[-1], n, dtype=y.dtype, device=y.device)
        Jx[:, :, cols] = ((y[:, plus] - y[:, minus]) / (2 * hx[:, :, None])).transpose(1, 2)
        if pose is not None:
            dy_pose, dJ_heading = pose_derivatives(pose, x0, ev.x_T.reshape(B, k, n)[:, 0], J[:, 0])
            Jx[:, :, list(pose[0])] = dy_pose
    if second:
        nu = out["nu"] = nu(out["J"]) if callable(nu) else nu
        JTnu = (J * nu[:, None, :, None]).sum(dim=2)  # (B, k, d)
        if start:  # d(J^T nu)/dx0: translations 0, the heading's dJ/d heading0^T nu
            mixed = torch.zeros(B, n, d, dtype=y.dtype, device=y.device)
            mixed[:, cols] = (JTnu[:, plus] - JTnu[:, minus]) / (2 * hx[:, :, None])
            if pose is not None:
                mixed[:, pose[0][2]] = (dJ_heading * nu[:, :, None]).sum(dim=1)
            out["mixed"] = mixed[:, :, rows].transpose(1, 2)
        else:
            out["mixed"] = None
        if w:
            lp, lm = slice(1 + 2 * ns, 1 + 2 * ns + w), slice(1 + 2 * ns + w, 1 + 2 * ns + 2 * w)
            out["hess"] = (JTnu[:, lp] - JTnu[:, lm]) / (2 * hl[:, :, None])
        if directions is not None:
            out["V"] = V = directions(out["J"], nu)  # (B, q, d)
            q = V.shape[1]
            h = _direction_steps(lam, V)
            pts = (lam[:, None, :] + h[:, :, None] * V).reshape(B * q, d)
            xq = x0[:, None, :].expand(B, q, n).reshape(B * q, n)
            ev2 = endpoint_jacobian(system, basis, xq, pts, T, integrator=integrator)
            JTnu2 = (ev2.J.reshape(B, q, -1, d) * nu[:, None, :, None]).sum(dim=2)  # (B, q, d)
            out["hess_dir"] = (JTnu2 - JTnu[:, :1]) / h[:, :, None]
    if horizon:
        out["yT"], out["JT"] = horizon_derivatives(system, basis, x0, lam, T, integrator)
    q = 0 if directions is None or not second else out["V"].shape[1]
    out.update(route="forward", evaluations=k + q + 2 * horizon, reverse=0)
    return out


def _row_steps(lam, rows):
    """``(h (B, w), e (B, w, d))``: the central differences' steps along the coefficients ``rows``,
    ``eps^(1/3) max(|lam_j|, 1)``, and the displacements ``h_j e_j``."""
    w, (B, d) = rows.numel(), lam.shape
    h = float(torch.finfo(lam.dtype).eps) ** (1.0 / 3.0) * lam[:, rows].abs().clamp_min(1.0)
    e = torch.zeros(B, w, d, dtype=lam.dtype, device=lam.device)
    e[:, torch.arange(w), rows] = h
    return h, e


def _direction_steps(lam, V):
    """``(B, q)``: the forward differences' steps along the directions ``V (B, q, d)``, ``eps^(1/2)`` times the
    size of the coefficients each direction moves (not the held thrust's), at least 1."""
    return float(torch.finfo(lam.dtype).eps) ** 0.5 * (lam[:, None, :].abs() * (V != 0)).amax(dim=2).clamp_min(1.0)


def _reverse_derivatives(system, basis, x0, lam, T, integrator, J, nu, rows, start, directions, horizon, adjoint):
    """The ``"reverse"`` route of :func:`endpoint_derivatives` (its docstring); ``J (B, r, d)`` the plan's own."""
    B, n = x0.shape
    d, r = lam.shape[1], J.shape[1]
    out = dict(J=J, Jx=None, y=torch.full((B, r), float("nan"), dtype=lam.dtype, device=lam.device), route="reverse",
               evaluations=2 * horizon, reverse=0)
    second = nu is not None
    if second:
        nu = out["nu"] = nu(J) if callable(nu) else nu
    along = second and directions is not None
    outputs = start or (along and adjoint)  # the r output cotangents: dy/dx0
    cots = ([nu[:, None, :]] if along else []) + ([torch.eye(r, dtype=lam.dtype, device=lam.device).expand(B, r, r)]
                                                  if outputs else [])
    if cots:  # the base pass: nu (the forward differences' base) and the r output cotangents (dy/dx0)
        at = endpoint_vjp(system, basis, x0, lam, T, torch.cat(cots, dim=1), integrator=integrator)
        out["y"], out["reverse"] = at.y, 1
        out["Jx"] = at.x0[:, int(along):] if start else None
    if second and not along and rows.numel():  # rows of the whole Hessian: central differences at lam +- h e_j
        w = rows.numel()
        hl, el = _row_steps(lam, rows)
        pts = torch.cat([lam[:, None, :] + el, lam[:, None, :] - el], dim=1).reshape(B * 2 * w, d)
        vj = endpoint_vjp(system, basis, x0.repeat_interleave(2 * w, dim=0), pts, T,
                          nu.repeat_interleave(2 * w, dim=0)[:, None, :], integrator=integrator)
        gl, gx = vj.lam.reshape(B, 2, w, d), vj.x0.reshape(B, 2, w, n)
        out["hess"] = (gl[:, 0] - gl[:, 1]) / (2 * hl[:, :, None])
        out["mixed"] = (gx[:, 0] - gx[:, 1]) / (2 * hl[:, :, None]) if start else None
        out["reverse"] += 2 * w
    elif second:
        out["mixed"] = None
    if along:  # H V_k by forward differences along the directions, both ends from reverse passes
        out["V"] = V = directions(J, nu)  # (B, q, d)
        q = V.shape[1]
        h = _direction_steps(lam, V)
        pts = (lam[:, None, :] + h[:, :, None] * V).reshape(B * q, d)
        vj = endpoint_vjp(system, basis, x0.repeat_interleave(q, dim=0), pts, T,
                          nu.repeat_interleave(q, dim=0)[:, None, :], integrator=integrator)
        out["hess_dir"] = (vj.lam.reshape(B, q, d) - at.lam[:, :1]) / h[:, :, None]
        start_dir, start_base = vj.x0.reshape(B, q, n), at.x0[:, 0]
        if adjoint:
            out.update(start_dir=start_dir, start_base=start_base, Jx_reverse=at.x0[:, 1:], h_dir=h)
        if start:
            out["mixed_dir"] = (start_dir - start_base[:, None, :]) / h[:, :, None]
        out["reverse"] += q
    if horizon:
        out["yT"], out["JT"] = horizon_derivatives(system, basis, x0, lam, T, integrator)
    return out


def horizon_derivatives(system, basis, x0, lam, T, integrator: Integrator):
    """``(dy/dT (B, r), dJ/dT (B, r, d))`` at ``(x0 (B, n), lam (B, d))``: central differences of the end point
    and its Jacobian at ``T (1 +- eps^(1/3))`` on the same number of steps (a fixed-step grid scaled with
    ``T``; an adaptive method integrates to the other horizon).  Two batched evaluations of ``B`` samples."""
    h = float(torch.finfo(lam.dtype).eps) ** (1.0 / 3.0) * max(abs(float(T)), 1.0)
    integ = integrator.resolved(float(T))
    evs = []
    for Th in (float(T) + h, float(T) - h):
        g = integ.with_step(integ.method, float(integ.step_size) * Th / float(T)) if integ.fixed_step else integ
        evs.append(endpoint_jacobian(system, basis, x0, lam, Th, integrator=g))
    return (evs[0].y - evs[1].y) / (2 * h), (evs[0].J - evs[1].J) / (2 * h)


def pose_symmetry(system):
    """``((i_x, i_y, i_heading), rows)`` for a system with the planar rigid-motion symmetry
    (:attr:`~torchplan.systems.base.AffineSystem.planar_pose`) whose output selects state components
    (``rows``: the output's state index per row) and either both position components or neither; else ``None``."""
    pose = getattr(system, "planar_pose", None)
    rows = system.output_selection()
    if pose is None or rows is None or ((pose[0] in rows) != (pose[1] in rows)):
        return None
    return tuple(int(i) for i in pose), tuple(int(i) for i in rows)


def differenced(system) -> int:
    """How many of the start's components the derivatives difference: ``n``, less the three of the pose where
    :func:`pose_symmetry` gives them in closed form."""
    return system.n - (3 if pose_symmetry(system) is not None else 0)


def pose_derivatives(pose, x0, xT, J=None):
    """The end point's derivatives with respect to the start's pose ``(x, y, heading)`` in closed form:
    ``(dy (B, r, 3), dJ (B, r, d) or None)``, ``dJ = dJ/d heading0`` (``J (B, r, d)`` given; the translations leave
    ``J`` as it is).  ``pose``: :func:`pose_symmetry`; ``x0, xT (B, n)``: the start and the end state.

    Translating the start by ``t`` translates the end point by ``t``; turning its heading by ``delta`` rotates the
    whole solution about the start's position: ``dp_T/d delta = R' (p_T - p_0)``, ``d heading_T/d delta = 1``,
    ``dJ_p/d delta = R' J_p`` with ``R' = (0, -1; 1, 0)`` (``p`` the position rows; body-frame rows fixed)."""
    (ix, iy, ih), rows = pose
    B, r = x0.shape[0], len(rows)
    dy = torch.zeros(B, r, 3, dtype=x0.dtype, device=x0.device)
    dJ = None if J is None else torch.zeros_like(J)
    for row, j in enumerate(rows):
        if j == ix:
            dy[:, row, 0], dy[:, row, 2] = 1.0, -(xT[:, iy] - x0[:, iy])
            if dJ is not None:
                dJ[:, row] = -J[:, rows.index(iy)]
        elif j == iy:
            dy[:, row, 1], dy[:, row, 2] = 1.0, xT[:, ix] - x0[:, ix]
            if dJ is not None:
                dJ[:, row] = J[:, rows.index(ix)]
        elif j == ih:
            dy[:, row, 2] = 1.0
    return dy, dJ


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
    """``(Q (d, d), W (d,) bool, sigma)`` of the control-energy secondary recorded by the planner, or ``None``."""
    obj = res.info.get("secondary_objective")
    if not obj:
        return None
    Q = torch.as_tensor(obj["Q"], dtype=res.lam.dtype, device=res.lam.device)
    W = torch.as_tensor(obj["weighted"], dtype=torch.bool, device=res.lam.device)
    return Q, W, obj.get("sigma")


def plan_sensitivity(res, *, rcond: float = 1e-12, method: str = "differences", wrt=("target", "x0"),
                     hessian: bool = True, kkt: bool = False) -> Sensitivity:
    """``dlam*/d y_d`` and ``dlam*/d x0`` of every sample of the result ``res`` of
    :func:`~torchplan.planner.plan` (see the module docstring for which system is differentiated).

    Rows of samples that did not converge, whose hard constraints are active (a constraint within its planning
    margin, :data:`INACTIVE_SLACK`; inactive ones leave the tasks' optimality system as it is), whose secondary
    task is not the control energy, or whose optimality matrix is singular (reciprocal condition below ``rcond``)
    or not a minimum on the constraint's tangent space are NaN, with the reason in ``Sensitivity.reason``.
    ``method``: how the second derivatives are taken (:func:`endpoint_derivatives`: by reverse passes of the
    rollout where the generated reverse kernel runs, else by evaluations; ``Sensitivity.evaluations`` and
    ``Sensitivity.reverse`` say what it cost).  ``wrt``: ``"target"`` and any of ``"x0"`` (without it
    ``Sensitivity.x0`` is ``None``) and ``"T"`` (the horizon: 2 evaluations per sample, ``Sensitivity.T``).
    ``hessian``: in priority mode the whole Lagrangian Hessian (``Sensitivity.hessian``, central differences
    along the ``|W|`` weighted coefficients); ``False``: only its action on the null space of ``J_W``, by forward
    differences along its ``q = |W| - r`` directions (``Sensitivity.hessian`` is ``None``; the rows to about
    ``1e-8`` relative instead of ``1e-10``: what the layer's backward pass uses).  ``kkt``: also the priority
    samples' reduced optimality system (``Sensitivity.kkt``; with ``hessian=False`` on the reverse route also
    the start's gradients that :func:`torchplan.adjoint.plan_vjp` needs).  Only the target's sensitivity with
    ``hessian=False`` and without ``kkt`` takes ``H Z`` from ``q`` evaluations even where the reverse kernel runs:
    they are cheaper than the ``q + 1`` passes."""
    wrt = tuple(wrt)
    if "target" not in wrt or not set(wrt) <= {"target", "x0", "T"}:
        raise ValueError(f"wrt: expected 'target' and any of 'x0', 'T', e.g. ('target', 'x0'), got {wrt!r}")
    start, horizon = "x0" in wrt, "T" in wrt
    system, basis, x0, T = res.info["system"], res.info["basis"], res.info["x0"], float(res.info["T"])
    B, d, r, n = len(res), res.lam.shape[1], system.r, system.n
    dt, dev = res.lam.dtype, res.lam.device
    x0 = torch.as_tensor(x0, dtype=dt, device=dev).detach().expand(B, n)
    lam_all = res.lam.detach()  # a layer's output: the evaluations below stay on the kernel, off the graph
    S_t = torch.full((B, d, r), float("nan"), dtype=dt, device=dev)
    S_x = torch.full((B, d, n), float("nan"), dtype=dt, device=dev)
    S_T = torch.full((B, d), float("nan"), dtype=dt, device=dev)
    H_all = torch.full((B, d, d), float("nan"), dtype=dt, device=dev)
    parts = None
    reason: list = [None] * B
    secondary = res.info.get("secondary")
    secondary = (torch.zeros(B, dtype=torch.bool, device=dev) if not isinstance(secondary, torch.Tensor)
                 else secondary.to(dev))
    objective = _objective(res)
    labels = res.status_labels()
    ok = res.converged.clone()
    ok_list, sec_list = ok.tolist(), secondary.tolist()
    for i in range(B):
        if not ok_list[i]:
            reason[i] = f"status {labels[i]}: only a converged plan has a sensitivity"
        elif res.constraint_names and (why := _active_constraint(res, i)):
            reason[i] = why
        elif sec_list[i] and objective is None:
            reason[i] = (f"secondary task {res.task_names[1]!r}: the sensitivity needs the exact quadratic objective "
                         "of a ControlEnergyTask")
    ok &= torch.tensor([m is None for m in reason], device=dev)
    mode = ["priority" if s else "single" for s in sec_list]
    if horizon and objective is not None and objective[2] is None and any(sec_list):
        raise ValueError("wrt: 'T' needs the energy's sigma, which this result (saved by an older torchplan) does "
                         "not record; plan it again")
    evaluations = reverse = 0
    stored = res.info.get("jacobian")  # the planner's J at each plan: the base evaluation is not repeated
    stored = stored.detach().to(dt) if isinstance(stored, torch.Tensor) and method == "differences" else None
    for sel, integ in step_groups(res):
        sel = sel[ok[sel]]
        for prio in (False, True):
            part = sel[secondary[sel] == prio]
            if part.numel() == 0:
                continue
            lam = lam_all[part]
            base_J = stored[part] if stored is not None else None
            if base_J is not None and not bool(torch.isfinite(base_J).all()):
                base_J = None
            if not prio:
                ev = endpoint_derivatives(system, basis, x0[part], lam, T, integrator=integ, method=method,
                                          start=start, base_J=base_J, horizon=horizon)
                evaluations, reverse = max(evaluations, ev["evaluations"]), max(reverse, ev["reverse"])
                J, Jx = ev["J"], ev["Jx"]
                Minv = _step_metric_inverse(J, res.info.get("settings"))  # (b, d, d)
                gram = J @ Minv @ J.transpose(-1, -2)
                good = _well_conditioned(gram, rcond)
                eye = torch.eye(r, dtype=dt, device=dev).expand(part.numel(), r, r)  # (b, r, r): not a batch of vectors
                Jp = Minv @ J.transpose(-1, -2) @ torch.linalg.solve(_safe(gram, good), eye)
                st, sx = Jp, (-Jp @ Jx if start else None)
                sT = -(Jp @ ev["yT"].unsqueeze(-1)).squeeze(-1) if horizon else None
            else:
                st, sx, sT, good, why, hl, spent, ex = _priority(system, basis, x0[part], lam, T, integ, objective,
                                                                 rcond, method, start, hessian, base_J, horizon,
                                                                 adjoint=kkt)
                evaluations, reverse = max(evaluations, spent[0]), max(reverse, spent[1])
                if kkt:
                    parts = {} if parts is None else parts
                    for key, v in ex.items():
                        if key not in parts:
                            parts[key] = torch.full((B,) + tuple(v.shape[1:]), float("nan"), dtype=dt, device=dev)
                        parts[key][part[good]] = v[good]
            keep = part[good]
            S_t[keep] = st[good]
            if start:
                S_x[keep] = sx[good]
            if horizon:
                S_T[keep] = sT[good]
            if prio and hl is not None:
                H_all[keep] = hl[good]
            for k in torch.nonzero(~good).flatten().tolist():
                reason[int(part[k])] = why[k] if prio else "the end-point Jacobian J1 J1^T is singular"
    valid = torch.tensor([m is None for m in reason], device=dev)
    return Sensitivity(target=S_t, x0=S_x if start else None, mode=mode, valid=valid, reason=reason,
                       evaluations=evaluations, hessian=H_all if hessian else None, T=S_T if horizon else None,
                       kkt=parts if kkt else None, reverse=reverse)


#: a constraint counts as inactive at a plan when ``max_t g`` stays below ``-(1 + INACTIVE_SLACK) * margin``
#: (and below ``-1e-9`` for a zero margin) on its check grid
INACTIVE_SLACK = 1e-3


def _active_constraint(res, i: int) -> str | None:
    """Why sample ``i``'s hard constraints keep it from having a sensitivity, or ``None`` when every one is
    inactive: ``max_t g`` on its check grid (``res.constraint_violation``) below ``-margin`` by
    :data:`INACTIVE_SLACK` of the margin, so every planning row is zero around the plan and its optimality
    system is that of the tasks alone.  An active constraint's set is not differentiated."""
    margins = res.info.get("constraint_margins")
    if margins is None or res.constraint_violation is None:  # a result saved by an older torchplan
        return (f"hard constraints ({', '.join(res.constraint_names)}): their margins are not recorded; plan it "
                "again")
    for name, m, g in zip(res.constraint_names, margins, res.constraint_violation[i].tolist()):
        if not g < -(m + max(INACTIVE_SLACK * m, 1e-9)):
            return (f"hard constraint {name} active (max g = {g:.3g}, planning margin {m:g}): its active set is "
                    "not differentiated")
    return None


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


def _priority(system, basis, x0, lam, T, integ, objective, rcond, method, start=True, full=True, base_J=None,
              horizon=False, adjoint=False):
    """The KKT sensitivity of the priority plans ``lam (b, d)``: ``(S_target (b, d, r), S_x0 (b, d, n) or None,
    S_T (b, d) or None, good (b,), reasons, Lagrangian Hessian (b, d, d) or None, evaluations per sample,
    {Z (b, d, q), reduced (b, q, q), nu (b, r)})`` (the last: :attr:`Sensitivity.kkt`).

    Solved on the null space ``Z`` of ``J_W``: ``dlam = Y + Z p``, ``J_W Y = g`` (minimum norm), ``(Z^T H Z) p =
    Z^T f - (H Z)^T Y`` for the right-hand sides ``(f, g)`` of the KKT system, so only ``H Z`` is needed.
    ``full``: the whole Lagrangian Hessian, from central differences along every weighted coefficient
    (``2 |W|`` evaluations per sample; what Newton corrections and ``hessian0`` use); else ``H Z`` alone, by
    forward differences along the ``q = |W| - r`` null directions (``q`` evaluations: one on the ship)."""
    Q, W, sigma = objective
    b, d = lam.shape
    rows = torch.nonzero(W).flatten()
    w = rows.numel()
    g_W = (lam @ Q.T)[:, rows]  # grad phi = Q lam
    Q_WW = Q[rows][:, rows]

    def multipliers(J):  # least squares: J_W^T nu = -g_W
        J_W = J[:, :, rows]
        gram = J_W @ J_W.transpose(-1, -2)
        return -torch.linalg.solve(_safe(gram, _well_conditioned(gram, rcond)), J_W @ g_W.unsqueeze(-1)).squeeze(-1)

    def null_directions(J, nu):  # (b, q, d): the null space of J_W, embedded in the coefficients
        Zw = _null_space(J[:, :, rows])
        V = torch.zeros(b, Zw.shape[-1], d, dtype=lam.dtype, device=lam.device)
        V[:, :, rows] = Zw.transpose(-1, -2)
        return V

    ev = endpoint_derivatives(system, basis, x0, lam, T, integrator=integ, nu=multipliers, rows=rows, method=method,
                              start=start, directions=None if full else null_directions, base_J=base_J,
                              horizon=horizon, adjoint=adjoint)
    J_W = ev["J"][:, :, rows]  # (b, r, w)
    r = J_W.shape[1]
    gram = J_W @ J_W.transpose(-1, -2)
    g_ok = _well_conditioned(gram, rcond)
    if full:
        hess = Q_WW + ev["hess"][:, :, rows]  # (b, w, w): Hess_WW L
        hess = 0.5 * (hess + hess.transpose(-1, -2))
        Z = _null_space(J_W)
        HZ = hess @ Z
    else:
        Z = ev["V"][:, :, rows].transpose(-1, -2)  # (b, w, q)
        HZ = Q_WW @ Z + ev["hess_dir"][:, :, rows].transpose(-1, -2)
    reduced = Z.transpose(-1, -2) @ HZ
    reduced = torch.nan_to_num(0.5 * (reduced + reduced.transpose(-1, -2)), nan=0.0)
    q = Z.shape[-1]
    if q:  # a minimum: the Hessian positive definite (and not near singular) on the null space of J_W
        ev_red = eigh(reduced, eigenvectors=False)
        pd = ev_red[:, 0] > 0
        k_ok = ev_red[:, 0].abs() > rcond * ev_red.abs().amax(dim=1).clamp_min(1e-300)
    else:
        pd = k_ok = torch.ones(b, dtype=torch.bool, device=lam.device)
    good = g_ok & k_ok & pd
    eye = torch.eye(r, dtype=lam.dtype, device=lam.device).expand(b, r, r)
    f = torch.zeros(b, w, r, dtype=lam.dtype, device=lam.device)  # the right-hand sides; only Z^T f enters
    g = eye
    if start:
        # d(J_W^T nu)/dx0: its rows, or (the reverse route along the directions) Z times its projection Z^T (...),
        # which gives the same Z^T f (Z orthonormal)
        mixed = Z @ ev["mixed_dir"] if "mixed_dir" in ev else ev["mixed"]  # (b, w, n)
        f, g = torch.cat([f, -mixed], dim=2), torch.cat([g, -ev["Jx"]], dim=2)
    if horizon:  # d(grad_W L)/dT = (dQ/dT lam)_W + dJ_W/dT^T nu; d e1/dT = dy/dT
        hT = float(torch.finfo(lam.dtype).eps) ** (1.0 / 3.0) * max(abs(float(T)), 1.0)
        dQ = (basis.gram(sigma, float(T) + hT, dtype=lam.dtype, device=lam.device)
              - basis.gram(sigma, float(T) - hT, dtype=lam.dtype, device=lam.device)) / (2 * hT)
        fT = (lam @ dQ.T)[:, rows] + (ev["JT"][:, :, rows] * ev["nu"][:, :, None]).sum(dim=1)
        f, g = torch.cat([f, -fT[:, :, None]], dim=2), torch.cat([g, -ev["yT"][:, :, None]], dim=2)
    Y = J_W.transpose(-1, -2) @ torch.linalg.solve(_safe(gram, good), g)  # (b, w, k): J_W Y = g, minimum norm
    if q:
        eye_q = torch.eye(q, dtype=lam.dtype, device=lam.device).expand(b, q, q)
        p = torch.linalg.solve(torch.where(good[:, None, None], reduced, eye_q),
                               Z.transpose(-1, -2) @ f - HZ.transpose(-1, -2) @ Y)
        Y = Y + Z @ p
    S_t = torch.zeros(b, d, r, dtype=lam.dtype, device=lam.device)
    S_t[:, rows] = Y[:, :, :r]
    S_x = S_T = None
    n = x0.shape[1]
    if start:
        S_x = torch.zeros(b, d, n, dtype=lam.dtype, device=lam.device)
        S_x[:, rows] = Y[:, :, r:r + n]
    if horizon:
        S_T = torch.zeros(b, d, dtype=lam.dtype, device=lam.device)
        S_T[:, rows] = Y[:, :, -1]
    H_full = None
    if full:
        H_full = torch.zeros(b, d, d, dtype=lam.dtype, device=lam.device)
        H_full[:, rows[:, None], rows[None, :]] = hess
    g_l, k_l = g_ok.tolist(), k_ok.tolist()
    why = {k: ("J1 over the weighted coefficients is rank deficient" if not g_l[k] else
               "the KKT matrix is singular" if not k_l[k] else
               "not a minimum: the Lagrangian Hessian is not positive definite on the solution set")
           for k in torch.nonzero(~good).flatten().tolist()}
    Zd = torch.zeros(b, d, q, dtype=lam.dtype, device=lam.device)
    Zd[:, rows] = Z
    extras = dict(Z=Zd, reduced=reduced, nu=ev["nu"])
    if "start_dir" in ev:  # the reverse passes' start gradients (plan_vjp)
        extras.update({k: ev[k] for k in ("start_dir", "start_base", "Jx_reverse", "h_dir")})
    return S_t, S_x, S_T, good, why, H_full, (ev["evaluations"], ev["reverse"]), extras


def _null_space(A: torch.Tensor) -> torch.Tensor:
    """``(B, w, w - r)`` orthonormal bases of the null spaces of the full-row-rank ``A (B, r, w)``."""
    r, w = A.shape[-2:]
    finite = torch.where(torch.isfinite(A), A, torch.zeros_like(A))
    _, _, Vh = torch.linalg.svd(finite, full_matrices=True)
    return Vh[:, r:, :].transpose(-1, -2)
