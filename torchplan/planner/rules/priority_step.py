"""The step of the priority rule (:class:`~torchplan.planner.rules.priority.PriorityStep`) at its accepted points.

What the rule's ``observe`` asks for once it has judged an evaluation (the method is in the module
docstring of :mod:`~torchplan.planner.rules.priority`): the secondary objective in the scaled
coordinates ``u = lam / D`` (:func:`objective`), the secondary's free set, the primary metric with its
column weights of the freed coefficients (:func:`metric`), the least-squares multipliers, the normal
and tangent steps with the stationarity and the penalty (:func:`model`), the trial point with its
linearised error and predicted merit decrease (:func:`trial`) and the damped BFGS update of the
Lagrangian Hessian (:func:`bfgs_update`).  Each takes the rule (its fields are the tuning) and its
per-sample :class:`~torchplan.planner.rules.priority_parts.State`, and works on the samples ``idx``;
the small-batch port (``planner/small_priority.py``) has them as methods of one sample (``_metric``,
``_multipliers``, ``_model``, ``_trial``, ``_bfgs``).
"""
from __future__ import annotations

import torch

from ...linalg import right_singular_vectors
from .priority_parts import damped_bfgs, min_norm

__all__ = ["objective", "secondary_set", "metric", "multipliers", "model", "trial", "bfgs_update"]


def objective(rule, problem, st, idx, lam, ev_tasks):
    """``(F, g_u, H)``: the secondary objective, its gradient in ``u`` and its Hessian in ``lam``."""
    n, d = lam.shape
    if not st.two:
        z = torch.zeros(n, dtype=lam.dtype, device=lam.device)
        return z, torch.zeros_like(lam), torch.zeros(n, d, d, dtype=lam.dtype, device=lam.device)
    phi, g, H = problem.tasks[1].quadratic_model(ev_tasks[1])
    dev_ = torch.where(st.reg_on[idx], (lam - problem.lam0[idx]) / st.D[idx], torch.zeros_like(lam))
    F, g_u = phi + 0.5 * rule.reg * dev_.pow(2).sum(1), st.D[idx] * g + rule.reg * dev_
    sec = st.secondary[idx]
    if not bool(sec.all()):  # a sample that asks the primary only has no objective: its merit is theta
        F, g_u, H = torch.where(sec, F, 0.0), torch.where(sec[:, None], g_u, 0.0), torch.where(sec[:, None, None], H, 0.0)
    return F, g_u, H


def secondary_set(rule, st, idx):
    """``(n, d)`` bool: the coefficients the secondary part may move (``W``; the freed ones with
    ``secondary_free``, all with ``secondary_always``)."""
    if rule.secondary_always:
        return (st.Wm | st.Hm)[None, :].expand(idx.numel(), -1)
    return st.Wm[None, :] | (st.Hm[None, :] & st.freed[idx, None] & rule.secondary_free)


def metric(st, J, idx):
    """Column weights ``m (n, d)`` of the primary step."""
    cn = J.norm(dim=1)
    Wi = st.Wm
    ref = cn[:, Wi].pow(2).mean(dim=1, keepdim=True).sqrt()
    w = torch.where(st.freed[idx], st.fw[idx], 0.0).to(J.dtype)
    live = cn > 1e-10 * cn.amax(dim=1, keepdim=True)  # a (numerically) zero column stays where it is
    return torch.where(st.Hm[None, :], torch.where(live, w[:, None] * ref / cn.clamp_min(1e-300), 0.0),
                       torch.ones_like(cn))


def multipliers(rule, st, J, g_u, idx):
    """``(y, Ju)``: the least-squares multipliers of the objective's gradient ``g_u`` on the row-weighted,
    scaled primary Jacobian ``Ju`` over the secondary set."""
    S = secondary_set(rule, st, idx)
    Ju = st.R[idx][:, :, None] * J * st.D[idx][:, None, :] * S[:, None, :]
    # on the CPU the driver "gelsd" (SVD): the default "gelsy" gives run-to-run different last bits on
    # identical inputs (CUDA has "gels" only)
    driver = "gelsd" if Ju.device.type == "cpu" else None
    y = torch.linalg.lstsq(Ju.transpose(-1, -2), (g_u * S).unsqueeze(-1), driver=driver).solution.squeeze(-1)
    return y, Ju


def model(rule, problem, st, idx):
    """Normal and tangent steps, stationarity and penalty at the accepted points of ``idx``."""
    J, e, Rr, Dk = st.J[idx], st.e[idx], st.R[idx], st.D[idx]
    d, r = J.shape[2], J.shape[1]
    m = metric(st, J, idx)
    st.pn[idx] = -m * min_norm(Rr[:, :, None] * J * m[:, None, :], Rr * e, mu=st.mu[idx] if rule.levenberg else None)
    sec = st.secondary[idx]
    if not st.two or not bool(sec.any()):
        st.pt[idx] = 0.0
        st.rho[idx] = 1.0  # the primary only: the merit is theta
        return
    S = secondary_set(rule, st, idx)
    g_u = st.g[idx]
    y, Ju = multipliers(rule, st, J, g_u, idx)
    st.rho[idx] = torch.where(sec, 2.0 * y.norm(dim=1) + 1e-12, 1.0)  # per sample, whatever its batch mates
    A = torch.cat([Ju, torch.diag_embed((~S).to(J.dtype))], dim=1)  # (n, r + d, d)
    # the null space of the active rows: a set-based constraint row is zero where it holds, and then
    # leaves its dimension to the secondary task (the last k_s right singular vectors of A span it)
    Z = right_singular_vectors(A).transpose(-1, -2)  # (n, d, d); NaN for a sample whose SVD fails
    r_act = (Ju.abs().amax(dim=2) > 0).sum(1)
    k_s = (S.sum(1) - r_act).clamp_min(0)
    vm = (torch.arange(d, device=J.device)[None, :] >= (d - k_s)[:, None]).to(J.dtype)
    Zg = (Z.transpose(-1, -2) @ g_u.unsqueeze(-1)).squeeze(-1) * vm
    st.stat[idx] = torch.where(sec, Zg.norm(dim=1) / (g_u * S).norm(dim=1).clamp_min(1e-300), torch.nan)
    Bk = st.Bh[idx]
    Hr = (Z.transpose(-1, -2) @ Bk @ Z) * vm[:, :, None] * vm[:, None, :] + torch.diag_embed(1.0 - vm)
    if not bool(sec.all()):  # a sample asking the primary only has no Hessian (its tangent step is dropped below)
        Hr = torch.where(sec[:, None, None], Hr, torch.eye(d, dtype=Hr.dtype, device=Hr.device))
    rhs = g_u + (Bk @ (st.pn[idx] / Dk).unsqueeze(-1)).squeeze(-1)
    c = (Z.transpose(-1, -2) @ rhs.unsqueeze(-1)).squeeze(-1) * vm
    w, info = torch.linalg.solve_ex(Hr, c.unsqueeze(-1))  # info != 0: singular, that sample's step NaN
    w = torch.where((info == 0)[:, None], w.squeeze(-1), torch.nan)
    pt = -Dk * (Z @ w.unsqueeze(-1)).squeeze(-1)
    if rule.tangent_radius is not None:  # a trust region on the tangent step: ||p_t / D|| <= radius ||lam_W||
        lam_u = (st.lam_now[idx] * st.Wm).norm(dim=1).clamp_min(1e-12)
        pn_ = (pt / Dk).norm(dim=1)
        pt = pt * (rule.tangent_radius * lam_u / pn_.clamp_min(1e-300)).clamp(max=1.0)[:, None]
    if not rule.tangent_far:
        pt = torch.where((st.th[idx] > rule.far)[:, None], 0.0, pt)
    st.pt[idx] = torch.where(sec[:, None], pt, 0.0)


def trial(rule, problem, st, loop, idx):
    """Trial points ``lam + alpha p_n + beta p_t``, their linearised error and predicted merit decrease."""
    a, b = st.alpha[idx], st.beta[idx]
    if rule.alpha_far < 1:  # far from the manifold the normal step is at most alpha_far (a flow-like approach)
        a = torch.where(st.th[idx] > rule.far, a.clamp(max=rule.alpha_far), a)
        st.alpha[idx] = a
    p = a[:, None] * st.pn[idx] + b[:, None] * st.pt[idx]
    if rule.flow_steps > 0:  # a flow phase: the paper's fixed-gain step, accepted whatever the end point does
        fl = st.flow[idx] > 0
        p = torch.where(fl[:, None], rule.flow_gain * (st.pn[idx] + rule.flow_tangent * st.pt[idx]), p)
    st.elin[idx] = st.e[idx] + (st.J[idx] @ p.unsqueeze(-1)).squeeze(-1)
    dth = (st.th[idx] - (st.R[idx] * st.elin[idx]).norm(dim=1)).clamp_min(0.0)
    pu = p / st.D[idx]
    mF = (st.g[idx] * pu).sum(1) + 0.5 * (pu.unsqueeze(1) @ st.Bh[idx] @ pu.unsqueeze(-1)).flatten()
    st.pred[idx] = st.rho[idx] * dth - mF
    st.phi[idx] = st.F[idx] + st.rho[idx] * st.th[idx]
    loop.trial[idx] = loop.lam[idx] + p



def bfgs_update(rule, st, loop, so, io, z, J, g_u):
    """Powell-damped BFGS update of the Lagrangian Hessian (in ``u``) along the accepted steps
    (called before ``loop.lam`` takes the new points)."""
    s = (z[so] - loop.lam[io]) / st.D[io]
    g_old = st.g[io]
    y, Ju_new = multipliers(rule, st, J[so], g_u[so], io)
    _, Ju_old = multipliers(rule, st, st.J[io], g_old, io)
    v = (g_u[so] - g_old) - ((Ju_new - Ju_old).transpose(-1, -2) @ y.unsqueeze(-1)).squeeze(-1)
    st.Bh[io] = damped_bfgs(st.Bh[io], s, v)
