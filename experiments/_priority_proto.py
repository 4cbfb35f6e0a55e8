"""PROTOTYPE of the priority rule (the "proto" rows of experiments/results/priority_rule_proto*.json; the rule itself is torchplan/planner/rules/priority.py): a prioritised SQP step rule for ``[end point, energy]`` task pairs.

Problem, per sample::

    min_lam  E(lam) = 1/2 lam^T Q lam   s.t.   e1(lam) = h(x(T; lam)) - y_d = 0

Coefficients split into ``W`` (rows of ``Q`` not zero: the energy weighs them) and ``H``
(the *held* set, zero rows of ``Q``: the ship's thrust with ``sigma = diag(0, 1)``).  A sample
starts with ``H`` held (the primary step is the paper's Euclidean minimum-norm step over ``W``).
Its held coefficients are *freed* when the held search makes too little progress (``||R e1||``
not halved over ``window`` evaluations, or not met after ``free_after``) or stalls (step length
below ``alpha_min``): by default it then restarts from ``lam0`` with a primary metric in which
a held coefficient ``j`` is column-scaled (``free_weight * rms_W ||J1[:, W]|| / ||J1[:, j]||``),
so it moves as the primary task needs.  The secondary part moves ``W`` only
(``secondary_free=False``: the plan is then a constrained stationary point of ``E`` over ``W``
at its own held values) or, with ``secondary_free=True``, ``W`` and the freed ``H`` under the
objective ``F = E + reg/2 sum_H ((lam_j - lam0_j) / lam0_j)^2`` (a freed coefficient is pulled
back towards the user's value).

One step at the accepted point ``lam``, in the coordinates ``u = lam / D`` (``D = 1`` on ``W``,
``|lam0_j|`` on ``H``):

* ``R`` row weights (``1 / ||J1[i, :]||`` at ``lam0``), infeasibility ``theta = ||R e1||``;
* normal (primary) step, minimum norm in the primary metric ``m``:
  ``p_n = -m * (R J1 m)^+ R e1``;
* tangent (secondary) step: ``Z`` an orthonormal basis of the null space of ``J1`` restricted to
  the secondary's free set ``S``, ``B`` a Powell-damped BFGS approximation of the Lagrangian
  Hessian (started at the exact Hessian of ``F``; ``E`` is quadratic, so the update learns the
  constraint curvature from the change of ``J1^T y``, ``y`` the least-squares multipliers),
  ``p_t = -Z (Z^T B Z)^{-1} Z^T (g + B p_n)``;
* trial ``lam + alpha p_n + beta p_t``.  Far from the manifold (``theta > far``) it is accepted
  when the end point follows the linear model (``||R(e1(z) - e1_lin)|| <= kappa ||R(e1_lin -
  e1)||``: the primary error falls at every accepted step whatever the secondary part does);
  near it, by an Armijo test on the merit ``phi = F + rho theta`` (``rho = 2 ||y||``) against
  the model's predicted decrease.  A rejected near trial with a tangent part first gets a
  second-order correction ``z - m * (R J1(z) m)^+ R e1(z)`` (one evaluation, against the
  Maratos effect); otherwise ``beta`` shrinks (``/4``, dropped below ``beta_min``) and, where
  the end point got worse, ``alpha`` halves.  After an accepted step ``alpha`` doubles (at
  most 1), ``beta`` is multiplied by 4 (at most 1).

Converged (both levels) at an accepted point with ``||e1|| <= tol`` and
``||Z^T g|| <= stationarity_tol ||g_S||``.  Status codes of :func:`solve`: 0 both levels,
1 the primary only (budget spent or stalled on the manifold), 2 the primary not met.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from torchplan.jacobian import endpoint_jacobian
from torchplan.tasks import ControlEnergyTask, TaskContext

CONVERGED, PRIMARY_ONLY, FAILED = 0, 1, 2


@dataclass(frozen=True)
class PriorityRule:
    tol: float = 1e-6
    stationarity_tol: float = 1e-6
    max_evaluations: int = 300
    kappa: float | None = 0.6  # model-fidelity test far from the manifold (None: the merit test everywhere)
    far: float = 1e-2  # theta above which a sample is "far" (row-equilibrated units)
    eta: float = 0.1  # Armijo fraction of the predicted merit decrease
    beta_min: float = 1.0 / 64
    alpha_min: float = 1e-3  # primary step length below which the search has stalled
    second_order_correction: bool = True
    quasi_newton: bool = True  # BFGS on the Lagrangian Hessian (False: the Hessian of F alone)
    hold: bool = True  # start with the coefficients the energy does not weigh held (False: freed)
    free_after: int = 40  # evaluations without ||e1|| <= tol after which a held sample is freed
    window: int = 8  # ... or every window evaluations theta has not fallen below progress x its value before
    progress: float = 0.5
    restart_on_free: bool = True  # freeing restarts from lam0 (False: from the current point)
    free_weight: float = 1.0  # a freed coefficient's share of the column scaling in the primary metric
    secondary_free: bool = False  # the secondary part moves freed coefficients too (objective F)
    reg: float = 0.0  # weight of the pull-back term of F (relative deviations)
    held_step: float | None = None  # relative change of a freed coefficient per step, at most (None: no limit)
    alpha_tangent: bool = False  # the tangent step follows the normal step's length (False: computed for alpha = 1)
    flow: float | None = None  # far from the manifold, the secondary part is flow x the paper's -P J2# e2 (None: Newton)
    tangent_ratio: float | None = None  # far from the manifold: ||beta p_t||_u <= this x ||alpha p_n||_u (None: no cap)


def _tpinv_apply(A, b, rcond=1e-12):
    """Minimum-norm least-squares ``A^+ b`` for ``A (n, s, d)``, ``b (n, s)`` (truncated eigen-pinv of ``A A^T``)."""
    G = A @ A.transpose(-1, -2)
    w, V = torch.linalg.eigh(G)
    cut = rcond * w.amax(dim=1, keepdim=True).clamp_min(1e-300)
    winv = torch.where(w > cut, 1.0 / w.clamp_min(1e-300), torch.zeros_like(w))
    c = (V.transpose(-1, -2) @ b.unsqueeze(-1)).squeeze(-1) * winv
    return (A.transpose(-1, -2) @ (V @ c.unsqueeze(-1))).squeeze(-1)


def solve(system, basis, tasks, x0, lam0, T, integrator, rule: PriorityRule = PriorityRule(), jacobian="variational",
          trace=None):
    """Run the prototype rule on a batch; returns a dict of per-sample tensors (see the module docstring)."""
    t_start = time.perf_counter()
    lam0 = torch.as_tensor(lam0, dtype=torch.float64)
    x0 = torch.as_tensor(x0, dtype=torch.float64)
    B_ = max(lam0.shape[0] if lam0.dim() == 2 else 1, x0.shape[0] if x0.dim() == 2 else 1)
    lam0 = lam0.expand(B_, -1).clone() if lam0.dim() == 1 else lam0.clone()
    x0 = x0.expand(B_, -1).clone() if x0.dim() == 1 else x0.clone()
    dtype = lam0.dtype
    tasks = [t.bind(system, basis, T, batch_size=B_, dtype=dtype, device=lam0.device) for t in tasks]
    if not isinstance(tasks[1], ControlEnergyTask):
        raise ValueError("the prototype needs [EndpointTask, ControlEnergyTask]")
    Q = tasks[1]._Q
    d, r = basis.d, system.r
    Wm = Q.abs().sum(dim=1) > 0  # (d,) weighted coefficients
    Hm = ~Wm
    Wi = torch.nonzero(Wm).flatten()
    kmax = d - r
    if int(Wm.sum()) <= r:
        raise ValueError("the energy must weigh more coefficients than the primary task has rows")
    D = torch.where(Hm[None, :] & (lam0.abs() > 0), lam0.abs(), torch.ones_like(lam0))  # (B, d) u = lam / D
    INF = torch.tensor(float("inf"), dtype=dtype)

    def full(*shape, v=0.0):
        return torch.full(shape, v, dtype=dtype)

    lam_b, e_b, J_b = lam0.clone(), full(B_, r), full(B_, r, d)
    F_b, E_b, th_b, phi_b = full(B_), full(B_), full(B_), full(B_)
    R = torch.ones(B_, r, dtype=dtype)
    pn, pt, pt1, pflow = full(B_, d), full(B_, d), full(B_, d), full(B_, d)
    alpha, beta, rho = full(B_, v=1.0), full(B_, v=1.0), full(B_)
    freed = torch.zeros(B_, dtype=torch.bool) | (not rule.hold)
    reg_on = Hm[None, :] & freed[:, None] & rule.secondary_free  # (B, d) coordinates under the pull-back term

    def hess0(idx):
        """Exact Hessian of ``F`` in ``u``: ``D Q D`` plus ``reg`` on the pulled-back coordinates."""
        Dk = D[idx]
        return Dk[:, :, None] * Q * Dk[:, None, :] + torch.diag_embed(rule.reg * reg_on[idx].to(dtype))

    Bh = hess0(torch.arange(B_))
    stat = full(B_, v=float("nan"))
    n_eval = torch.zeros(B_, dtype=torch.long)
    n_acc = torch.zeros(B_, dtype=torch.long)
    n_soc = torch.zeros(B_, dtype=torch.long)
    freed_at = torch.full((B_,), -1, dtype=torch.long)
    status = torch.full((B_,), -1, dtype=torch.long)  # -1 running
    new = torch.ones(B_, dtype=torch.bool)  # next evaluation is a base point (accepted unconditionally)
    soc = torch.zeros(B_, dtype=torch.bool)  # next evaluation is a second-order correction
    pred_t = full(B_)
    elin_t = full(B_, r)
    th_check = full(B_, v=float("inf"))
    z = lam0.clone()
    ran = set()

    def objective(lam, idx):
        """``(F, E, g_u)`` at ``lam`` for the samples ``idx``: ``g_u`` the gradient of ``F`` in ``u``."""
        Ql = lam @ Q
        E = 0.5 * (Ql * lam).sum(1)
        dev = torch.where(reg_on[idx], (lam - lam0[idx]) / D[idx], torch.zeros_like(lam))
        F = E + 0.5 * rule.reg * dev.pow(2).sum(1)
        return F, E, D[idx] * Ql + rule.reg * dev

    def secondary_set(idx):
        return Wm[None, :] | (Hm[None, :] & freed[idx, None] & rule.secondary_free)

    def metric(J, idx):
        """Column weights ``m (n, d)`` of the primary step (``J (n, r, d)`` at the samples ``idx``)."""
        cn = J.norm(dim=1)
        ref = cn[:, Wi].pow(2).mean(dim=1, keepdim=True).sqrt()
        w = torch.where(freed[idx], rule.free_weight, 0.0).to(dtype)
        live = cn > 1e-10 * cn.amax(dim=1, keepdim=True)  # a (numerically) zero column stays where it is
        return torch.where(Hm[None, :], torch.where(live, w[:, None] * ref / cn.clamp_min(1e-300), 0.0),
                           torch.ones_like(cn))

    def multipliers(J, g_u, idx):
        S = secondary_set(idx)
        Ju = R[idx][:, :, None] * J * D[idx][:, None, :] * S[:, None, :]
        return torch.linalg.lstsq(Ju.transpose(-1, -2), (g_u * S).unsqueeze(-1)).solution.squeeze(-1), Ju

    def model(idx):
        """Normal and tangent steps, stationarity and penalty at the bases ``idx``."""
        J, e, Rr, Dk = J_b[idx], e_b[idx], R[idx], D[idx]
        m = metric(J, idx)
        pn[idx] = -m * _tpinv_apply(Rr[:, :, None] * J * m[:, None, :], Rr * e)
        S = secondary_set(idx)
        _, _, g_u = objective(lam_b[idx], idx)
        y, Ju = multipliers(J, g_u, idx)
        rho[idx] = 2.0 * y.norm(dim=1) + 1e-12
        A = torch.cat([Ju, torch.diag_embed((~S).to(dtype))], dim=1)  # (n, r + d, d)
        Vh = torch.linalg.svd(A, full_matrices=True).Vh
        Z = Vh[:, r:, :].transpose(-1, -2)  # (n, d, kmax); the last k_s columns span the null space
        k_s = S.sum(1) - r
        valid = torch.arange(kmax)[None, :] >= (kmax - k_s)[:, None]
        Zg = (Z.transpose(-1, -2) @ g_u.unsqueeze(-1)).squeeze(-1) * valid
        stat[idx] = Zg.norm(dim=1) / (g_u * S).norm(dim=1).clamp_min(1e-300)
        Bk = Bh[idx]
        vm = valid.to(dtype)
        Hr = (Z.transpose(-1, -2) @ Bk @ Z) * vm[:, :, None] * vm[:, None, :] + torch.diag_embed(1.0 - vm)
        # the tangent step for the normal step alpha p_n is p_t0 + alpha p_t1 (Newton on F given the normal step)
        rhs = torch.stack([g_u, (Bk @ (pn[idx] / Dk).unsqueeze(-1)).squeeze(-1)], dim=-1)  # (n, d, 2)
        c = (Z.transpose(-1, -2) @ rhs) * vm[:, :, None]
        w = torch.linalg.solve(Hr, c)
        steps = -Dk[:, :, None] * (Z @ w)
        pt[idx], pt1[idx] = steps[..., 0], steps[..., 1]
        if not rule.alpha_tangent:
            pt[idx] = pt[idx] + pt1[idx]
            pt1[idx] = 0.0
        if rule.flow is not None:  # the paper's secondary direction -P J2# e2 = -(F / ||g||^2) Z Z^T g (in u)
            _, Fk = F_b[idx], F_b[idx]
            gS = g_u * S
            d2 = -(Fk / gS.pow(2).sum(1).clamp_min(1e-300))[:, None] * (Z @ Zg.unsqueeze(-1)).squeeze(-1)
            pflow[idx] = rule.flow * Dk * d2

    def make_trial(idx):
        """Trial points ``lam + alpha p_n + beta p_t``, their linearised error and predicted merit decrease."""
        a, b = alpha[idx], beta[idx]
        if rule.held_step is not None and bool(Hm.any()):  # a freed coefficient changes by at most held_step x itself
            lh, ph = lam_b[idx][:, Hm].abs(), pn[idx][:, Hm].abs()
            amax = (rule.held_step * lh / ph.clamp_min(1e-300)).amin(dim=1)
            a = torch.minimum(a, amax)
            alpha[idx] = a
        if rule.tangent_ratio is not None:
            Dk = D[idx]
            nt = (b[:, None] * (pt[idx] + a[:, None] * pt1[idx]) / Dk).norm(dim=1)
            cap = rule.tangent_ratio * (a[:, None] * pn[idx] / Dk).norm(dim=1)
            far_k = th_b[idx] > rule.far
            b = torch.where(far_k & (nt > cap), b * cap / nt.clamp_min(1e-300), b)
        p = a[:, None] * pn[idx] + b[:, None] * (pt[idx] + a[:, None] * pt1[idx])
        if rule.flow is not None:
            far_k = th_b[idx] > rule.far
            p = torch.where(far_k[:, None], a[:, None] * (pn[idx] + pflow[idx]), p)
        J, e, Rr = J_b[idx], e_b[idx], R[idx]
        elin_t[idx] = e + (J @ p.unsqueeze(-1)).squeeze(-1)
        dth = (th_b[idx] - (Rr * elin_t[idx]).norm(dim=1)).clamp_min(0.0)
        _, _, g_u = objective(lam_b[idx], idx)
        pu = p / D[idx]
        mF = (g_u * pu).sum(1) + 0.5 * (pu.unsqueeze(1) @ Bh[idx] @ pu.unsqueeze(-1)).flatten()
        pred_t[idx] = rho[idx] * dth - mF
        phi_b[idx] = F_b[idx] + rho[idx] * th_b[idx]
        z[idx] = lam_b[idx] + p

    def free(idx):
        """Free the held coefficients of the samples ``idx`` (restart from ``lam0`` or continue)."""
        freed[idx] = True
        freed_at[idx] = n_eval[idx]
        reg_on[idx] = Hm[None, :] & rule.secondary_free
        alpha[idx], beta[idx] = 1.0, 1.0
        th_check[idx] = float("inf")
        if rule.restart_on_free:
            Bh[idx] = hess0(idx)
            z[idx] = lam0[idx]
            new[idx] = True
            soc[idx] = False
        else:
            F_b[idx], E_b[idx], _ = objective(lam_b[idx], idx)
            model(idx)
            make_trial(idx)

    active = torch.arange(B_)
    while active.numel():
        za = z[active]
        ep = endpoint_jacobian(system, basis, x0[active], za, T, method=jacobian, integrator=integrator)
        ran.add(ep.trajectory.backend)
        ctx = TaskContext(system=system, basis=basis, T=T, integrator=integrator, index=active, lam=za,
                          x0=x0[active], y=ep.y, J_endpoint=ep.J, x_T=ep.x_T)
        ev1 = tasks[0].evaluate(ctx)
        e, J = ev1.error, ev1.jacobian
        n_eval[active] += 1
        F, E, g_u = objective(za, active)
        finite = torch.isfinite(e).all(1) & torch.isfinite(J).flatten(1).all(1) & torch.isfinite(za).all(1)
        is_new, is_soc = new[active], soc[active]
        first = is_new & (n_eval[active] == 1)
        rn = J.norm(dim=2)  # row norms (the held columns of the ship are ~1e-6 of the others: no effect there)
        rn = torch.where(rn > 0, rn, torch.ones_like(rn))
        R[active] = torch.where(first[:, None], 1.0 / rn, R[active])
        Ra = R[active]
        th = torch.where(finite, (Ra * e).norm(dim=1), INF)
        phi = torch.where(finite, F + rho[active] * th, INF)
        ok = finite & (phi_b[active] - phi >= rule.eta * pred_t[active].clamp_min(0.0)) & (phi < phi_b[active])
        if rule.kappa is not None:
            dev = (Ra * (e - elin_t[active])).norm(dim=1)
            lin = (Ra * (elin_t[active] - e_b[active])).norm(dim=1)
            far_now = (th_b[active] > rule.far) & ~is_soc
            ok = torch.where(far_now, finite & (dev <= rule.kappa * lin), ok)
        accept = (is_new & finite) | (~is_new & ok)

        # ---- accepted: BFGS update, new base, convergence test, next trial
        if accept.any():
            sel = torch.nonzero(accept).flatten()
            idx = active[sel]
            old = ~is_new[sel]
            if rule.quasi_newton and old.any():
                so, io = sel[old], idx[old]
                s = (za[so] - lam_b[io]) / D[io]
                _, _, g_old = objective(lam_b[io], io)
                y, Ju_new = multipliers(J[so], g_u[so], io)
                _, Ju_old = multipliers(J_b[io], g_old, io)
                v = (g_u[so] - g_old) - ((Ju_new - Ju_old).transpose(-1, -2) @ y.unsqueeze(-1)).squeeze(-1)
                Bk = Bh[io]
                Bs = (Bk @ s.unsqueeze(-1)).squeeze(-1)
                sBs, sv = (s * Bs).sum(1), (s * v).sum(1)
                th_d = torch.where(sv >= 0.2 * sBs, torch.ones_like(sv), 0.8 * sBs / (sBs - sv).clamp_min(1e-300))
                v = th_d[:, None] * v + (1 - th_d)[:, None] * Bs
                sv = (s * v).sum(1)
                good = (sBs > 1e-14 * s.pow(2).sum(1) * Bk.diagonal(dim1=-2, dim2=-1).abs().max(1).values) \
                    & (sv > 0) & torch.isfinite(sv)
                upd = Bk - Bs.unsqueeze(-1) * Bs.unsqueeze(1) / sBs.clamp_min(1e-300)[:, None, None] \
                    + v.unsqueeze(-1) * v.unsqueeze(1) / sv.clamp_min(1e-300)[:, None, None]
                Bh[io] = torch.where(good[:, None, None], 0.5 * (upd + upd.transpose(-1, -2)), Bk)
            lam_b[idx], e_b[idx], J_b[idx] = za[sel], e[sel], J[sel]
            F_b[idx], E_b[idx], th_b[idx] = F[sel], E[sel], th[sel]
            n_acc[idx] += old.long()
            n_soc[idx] += (is_soc[sel] & old).long()
            alpha[idx] = torch.where(old, (2 * alpha[idx]).clamp(max=1.0), torch.ones_like(alpha[idx]))
            beta[idx] = torch.where(old, (4 * beta[idx]).clamp(min=rule.beta_min, max=1.0), torch.ones_like(beta[idx]))
            new[idx] = False
            soc[idx] = False
            model(idx)
            conv = (e[sel].norm(dim=1) <= rule.tol) & (stat[idx] <= rule.stationarity_tol)
            status[idx[conv]] = CONVERGED
            go = idx[~conv]
            if go.numel():
                make_trial(go)

        # ---- rejected: second-order correction, else shrink beta / alpha
        status[active[is_new & ~finite]] = FAILED
        rej = ~accept & ~(is_new & ~finite)
        if rej.any():
            sel = torch.nonzero(rej).flatten()
            idx = active[sel]
            try_soc = (rule.second_order_correction & ~is_soc[sel] & finite[sel] & (beta[idx] > 0)
                       & (th_b[idx] <= rule.far))
            if try_soc.any():
                ss, si = sel[try_soc], idx[try_soc]
                m = metric(J[ss], si)
                z[si] = za[ss] - m * _tpinv_apply(R[si][:, :, None] * J[ss] * m[:, None, :], R[si] * e[ss])
                soc[si] = True
            plain = ~try_soc
            if plain.any():
                ps, pi = sel[plain], idx[plain]
                soc[pi] = False
                worse = ~finite[ps] | (th[ps] >= th_b[pi]) | is_soc[ps]
                b = beta[pi]
                beta[pi] = torch.where(b / 4 >= rule.beta_min, b / 4, torch.zeros_like(b))
                alpha[pi] = torch.where(worse | (b == 0), alpha[pi] * 0.5, alpha[pi])
                stalled = alpha[pi] < rule.alpha_min
                fr = stalled & ~freed[pi] & bool(Hm.any())
                fail = stalled & ~fr
                status[pi[fail]] = torch.where(e_b[pi[fail]].norm(dim=1) <= rule.tol, PRIMARY_ONLY, FAILED)
                if fr.any():
                    free(pi[fr])
                rest = pi[~stalled]
                if rest.numel():
                    make_trial(rest)

        # ---- progress check and budgets
        run = status[active] < 0
        slow = torch.zeros_like(run)
        if rule.window > 0:
            chk = run & (n_eval[active] % rule.window == 0)
            ci = active[chk]
            slow[chk] = th_b[ci] > rule.progress * th_check[ci]
            th_check[ci] = th_b[ci]
        late = active[run & ~freed[active] & ((n_eval[active] >= rule.free_after) | slow)
                      & (e_b[active].norm(dim=1) > rule.tol) & ~new[active] & ~soc[active]]
        if late.numel() and bool(Hm.any()):
            free(late)
        spent = active[(status[active] < 0) & (n_eval[active] >= rule.max_evaluations)]
        status[spent] = torch.where(e_b[spent].norm(dim=1) <= rule.tol, PRIMARY_ONLY, FAILED)
        if trace is not None:
            trace.append(dict(n_eval=n_eval.clone(), lam=lam_b.clone(), E=E_b.clone(), theta=th_b.clone(),
                              stat=stat.clone(), alpha=alpha.clone(), beta=beta.clone(), rho=rho.clone()))
        active = active[status[active] < 0]
    return dict(lam=lam_b, status=status, evaluations=n_eval, accepted=n_acc, soc=n_soc, error_norm=e_b.norm(dim=1),
                energy=E_b, objective=F_b, stationarity=stat, freed=freed, freed_at=freed_at, rho=rho,
                held_drift=(lam_b - lam0)[:, Hm], wall_time=time.perf_counter() - t_start, backend=sorted(ran))
