"""The backward pass of a plan: the vector-Jacobian products of its sensitivity (the adjoint form).

A layer's backward pass (:mod:`torchplan.planner.layer`) needs, per sample, only ``g^T dlam*/d y_d`` and
``g^T dlam*/d x0`` for the incoming gradient ``g = dL/dlam* (B, d)``, not the whole ``dlam*/d x0 (B, d, n)``,
whose columns cost two evaluations each (:func:`~torchplan.sensitivity.plan_sensitivity`).  With the
optimality system of the plan (``docs/sensitivity.md``):

* **priority mode**: ``K (dlam_W, dnu) = (f, h)`` with the symmetric KKT matrix
  ``K = (Hess_WW L, J_W^T; J_W, 0)``, so ``g^T dlam_W = (a, b)^T (f, h)`` for the adjoint ``(a, b) = K^{-1}
  (g_W, 0)``: ``a = Z (Z^T Hess L Z)^{-1} Z^T g_W`` (``Z`` the null space of ``J_W``) and ``b = S_target^T g``
  (the target's gradient itself: ``S_target`` is ``K^{-1}``'s off-diagonal block).  The start's right-hand
  side is ``f = -d(J_W^T nu)/d x0``, ``h = -dy/dx0``, so ``g^T dlam*/d x0 = -grad_x0 psi`` with the scalar
  ``psi(x0') = nu^T J_W(lam*, x0') a + b^T y(lam*, x0')`` at the plan's ``lam*`` and ``nu`` held fixed;
* **single task**: ``S_x0 = -J1^#_M dy/dx0`` and ``S_target = J1^#_M``, so ``g^T dlam*/d x0 = -grad_x0
  (b^T y(lam*, x0'))`` with the same ``b = S_target^T g``.

``grad_x0 psi`` is ``n`` directional derivatives of one scalar; two routes take them.

* **Reverse passes** (the default where the generated reverse kernel runs: fixed-step ``rk4``/``dop853``,
  a pointwise system, float64, CPU or CUDA; :func:`~torchplan.jacobian.endpoint_vjp`).  ``a = Z w`` lies in the null
  directions ``Z_k`` along which the sensitivity takes ``H Z`` by forward differences of ``J^T nu``, and the
  reverse pass that gives ``J^T nu`` at ``lam + h_k Z_k`` gives the start's gradient of ``nu^T y`` there too.
  So ``grad_x0 nu^T J a = sum_k w_k (grad_x0 nu^T y(lam + h_k Z_k) - grad_x0 nu^T y(lam)) / h_k``, and the
  base point's pass, with the ``r`` output cotangents besides ``nu``, gives ``dy/dx0`` for ``b^T dy/dx0``:
  ``q + 1`` reverse passes per sample in all, the Hessian's included, no evaluation.  In single mode one
  reverse pass with the cotangent ``b``.
* **Differences** (elsewhere: no compiler, other backends, adaptive methods).  For a system with the planar rigid-motion
  symmetry (:attr:`~torchplan.systems.base.AffineSystem.planar_pose`) the three of the start's pose are known
  in closed form (:func:`~torchplan.sensitivity.pose_derivatives`); the other ``c`` come in priority mode from
  forward differences of exact Jacobians at ``x0`` and ``x0 + h e_j`` (``c + 1`` evaluations per sample; none
  for ``c = 0``), in single mode from central differences of end points alone (``2 c`` state-only rollouts,
  no Jacobian).

On the ship (``n = 6``, ``c = 3``, ``q = |W| - r = 1``) the backward pass with the start costs 2 reverse
passes per sample in priority mode and one in single mode, against ``q + c + 1 = 5`` evaluations and 6
state-only rollouts by differences (measured: ``experiments/results/sensitivity_cost.json``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .integrate.reverse import reverse_kernel_available
from .jacobian import endpoint_jacobian, endpoint_map, endpoint_vjp
from .sensitivity import plan_sensitivity, pose_derivatives, pose_symmetry, step_groups

__all__ = ["PlanVJP", "plan_vjp"]


@dataclass
class PlanVJP:
    """``g^T dlam*/dp`` for every sample of a batch, for an incoming gradient ``g (B, d)``.

    target ``(B, r)``: ``S_target^T g``; x0 ``(B, n)``: ``S_x0^T g`` (``None`` when not asked for).  valid
    ``(B,)`` bool and reason (per sample ``None`` or why its rows are NaN): those of the plan's sensitivity.
    evaluations: end-point evaluations with a Jacobian per sample (the sensitivity's and the start's);
    rollouts: state-only rollouts per sample (the single-task samples' start); reverse: reverse passes of the
    rollout per sample (:func:`~torchplan.jacobian.endpoint_vjp`: the generated reverse kernel, where it runs).
    """

    target: torch.Tensor
    x0: torch.Tensor | None
    valid: torch.Tensor
    reason: list = field(default_factory=list)
    evaluations: int = 0
    rollouts: int = 0
    reverse: int = 0


def plan_vjp(res, grad: torch.Tensor, *, start: bool = True, rcond: float = 1e-12) -> PlanVJP:
    """The vector-Jacobian products ``S_target^T g`` and ``S_x0^T g`` of the plans of ``res`` (a
    :class:`~torchplan.result.PlanResult`) for ``grad (B, d)`` (the module docstring's adjoint form); ``start``:
    also the start's.  Rows of samples whose sensitivity is NaN (not converged, hard constraints, a singular or
    indefinite optimality system: :func:`~torchplan.sensitivity.plan_sensitivity`) are NaN."""
    B, d = res.lam.shape
    grad = torch.as_tensor(grad, dtype=res.lam.dtype, device=res.lam.device)
    if grad.shape != (B, d):
        raise ValueError(f"grad: expected ({B}, {d}), one row per plan, got {tuple(grad.shape)}")
    sens = plan_sensitivity(res, rcond=rcond, wrt=("target",), hessian=False, kkt=start)
    b = (sens.target.transpose(1, 2) @ grad.unsqueeze(-1)).squeeze(-1)  # (B, r): S_target^T g, NaN where invalid
    out = PlanVJP(target=b, x0=None, valid=sens.valid, reason=sens.reason, evaluations=sens.evaluations,
                  reverse=sens.reverse)
    if not start:
        return out
    system, basis, T = res.info["system"], res.info["basis"], float(res.info["T"])
    n = system.n
    x0 = torch.as_tensor(res.info["x0"], dtype=res.lam.dtype, device=res.lam.device).detach().expand(B, n)
    lam = res.lam.detach()
    gx = torch.full((B, n), float("nan"), dtype=lam.dtype, device=lam.device)
    prio = torch.tensor([m == "priority" for m in sens.mode], device=lam.device)
    kkt = sens.kkt
    pose = pose_symmetry(system)
    cols = [j for j in range(n) if pose is None or j not in pose[0]]  # the start's components to difference
    diff = torch.tensor(cols, dtype=torch.long, device=lam.device)
    rigid = None if pose is None else torch.tensor(pose[0], dtype=torch.long, device=lam.device)
    evaluations = rollouts = reverse = 0
    for sel, integ in step_groups(res):
        sel = sel[sens.valid[sel]]
        for is_prio in (False, True):
            part = sel[prio[sel] == is_prio]
            if part.numel() == 0:
                continue
            if is_prio:
                Z, red, nu = kkt["Z"][part], kkt["reduced"][part], kkt["nu"][part]
                wts = torch.linalg.solve(red, Z.transpose(1, 2) @ grad[part].unsqueeze(-1))  # (k, q, 1)
                # the sensitivity's reverse passes (its reverse route) hold the start's whole gradient
                if "start_dir" in kkt and bool(torch.isfinite(kkt["start_dir"][part]).all()):
                    coef = wts.squeeze(-1) / kkt["h_dir"][part]  # (k, q)
                    dmix = kkt["start_dir"][part] - kkt["start_base"][part][:, None, :]  # (k, q, n)
                    gx[part] = -((coef[:, :, None] * dmix).sum(dim=1)
                                 + (kkt["Jx_reverse"][part].transpose(1, 2) @ b[part].unsqueeze(-1)).squeeze(-1))
                    reverse = max(reverse, sens.reverse)
                    continue
                reverse = max(reverse, sens.reverse)
                if cols:  # a = Z (Z^T H Z)^{-1} Z^T g (zero off W: Z's rows there are zero)
                    a = (Z @ wts).squeeze(-1)
                    gx[part[:, None], diff] = -_psi_gradient(system, basis, x0[part], lam[part], T, integ, nu, a,
                                                             b[part], cols)
                    evaluations = max(evaluations, sens.evaluations + len(cols) + 1)
            elif reverse_kernel_available(system, basis, x0[part], lam[part], T, integrator=integ) is None:
                vj = endpoint_vjp(system, basis, x0[part], lam[part], T, b[part][:, None, :], integrator=integ)
                gx[part] = -vj.x0[:, 0]
                reverse = max(reverse, 1)
                continue
            elif cols:
                gx[part[:, None], diff] = -_output_gradient(system, basis, x0[part], lam[part], T, integ, b[part], cols)
                rollouts = 2 * len(cols)
            if pose is not None:  # the start's pose: the end point moves rigidly with it
                gx[part[:, None], rigid] = -_pose_gradient(pose, x0[part], res.x_T[part].to(lam.dtype), b[part])
    out.x0, out.evaluations, out.rollouts, out.reverse = gx, max(evaluations, sens.evaluations), rollouts, reverse
    return out


def _pose_gradient(pose, x0, xT, b):
    """``(k, 3)``: ``grad psi`` with respect to the start's pose ``(x, y, heading)``, ``b^T dy/d pose`` in closed
    form (:func:`~torchplan.sensitivity.pose_derivatives`).  Priority mode's term ``nu^T (dJ/d pose) a`` vanishes:
    the translations leave ``J`` as it is, and the heading's ``dJ/d heading0 a = R' J a = 0`` for ``a`` in the null
    space of ``J_W``."""
    dy, _ = pose_derivatives(pose, x0, xT)
    return torch.einsum("kr,krp->kp", b, dy)


def _psi_gradient(system, basis, x0, lam, T, integ, nu, a, b, cols):
    """``(k, c)``: ``grad psi`` along the start's components ``cols`` (``c`` of them), ``psi = nu^T J(lam, x0) a +
    b^T y(lam, x0)``, by forward differences of exact Jacobians at ``x0`` and ``x0 + h_j e_j``: one batched
    evaluation of ``k (c + 1)`` samples.  The base point is evaluated in the same batch, not taken from the plan's
    own ``y_T``, which can come from another batch of the loop and differ in its last bits.
    ``h_j = eps^0.6 max(|x0_j|, 1)`` (``4e-10`` in float64), below the textbook ``eps^(1/2)``: the start's
    components have their own scales (the ship's yaw rate lives near ``1e-2`` rad/s, not 1), so truncation,
    not rounding, dominated the error at ``eps^(1/2)`` on the ship; the kernel's exact Jacobians keep the
    rounding term small (the error reached: ``experiments/results/sensitivity_cost.json``)."""
    k, n = x0.shape
    c = len(cols)
    idx = torch.tensor(cols, dtype=torch.long, device=x0.device)
    h = float(torch.finfo(lam.dtype).eps) ** 0.6 * x0[:, idx].abs().clamp_min(1.0)  # (k, c)
    e = torch.zeros(k, c, n, dtype=x0.dtype, device=x0.device)
    e[:, torch.arange(c), idx] = h
    xs = torch.cat([x0[:, None, :], x0[:, None, :] + e], dim=1)  # (k, 1 + c, n)
    ev = endpoint_jacobian(system, basis, xs.reshape(k * (c + 1), n), lam.repeat_interleave(c + 1, dim=0), T,
                           integrator=integ)
    y, J = ev.y.reshape(k, c + 1, -1), ev.J.reshape(k, c + 1, -1, lam.shape[1])
    psi = torch.einsum("kr,kjrd,kd->kj", nu, J, a) + torch.einsum("kr,kjr->kj", b, y)  # (k, 1 + c)
    return (psi[:, 1:] - psi[:, :1]) / h


def _output_gradient(system, basis, x0, lam, T, integ, b, cols):
    """``(k, c)``: ``grad (b^T y(lam, x0))`` along the start's components ``cols``, by central differences of end
    points at ``x0 +- h_j e_j``, ``h_j = eps^(1/3) max(|x0_j|, 1)`` (one batched state-only rollout of ``2 k c``
    samples)."""
    k, n = x0.shape
    c = len(cols)
    idx = torch.tensor(cols, dtype=torch.long, device=x0.device)
    h = float(torch.finfo(lam.dtype).eps) ** (1.0 / 3.0) * x0[:, idx].abs().clamp_min(1.0)  # (k, c)
    e = torch.zeros(k, c, n, dtype=x0.dtype, device=x0.device)
    e[:, torch.arange(c), idx] = h
    xs = torch.cat([x0[:, None, :] + e, x0[:, None, :] - e], dim=1).reshape(2 * k * c, n)
    y = endpoint_map(system, basis, xs, lam.repeat_interleave(2 * c, dim=0), T, integrator=integ).reshape(k, 2, c, -1)
    return ((y[:, 0] - y[:, 1]) * b[:, None, :]).sum(-1) / (2 * h)
