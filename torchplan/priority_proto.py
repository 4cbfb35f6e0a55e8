"""PROTOTYPE (not exported): a prioritised SQP step rule for ``[end point, energy]`` task pairs.

Problem, per sample::

    min_lam  E(lam) = 1/2 lam^T Q lam   s.t.   e1(lam) = h(x(T; lam)) - y_d = 0

Coefficients split into ``W`` (rows of ``Q`` not zero: the energy weighs them) and ``H``
(the *held* set, zero rows of ``Q``: the ship's thrust with ``sigma = diag(0, 1)``).  By
default a sample moves only ``W``; its held coefficients are *freed* for the primary step
only when the primary search stalls (step length below ``alpha_min``, or ``free_after``
evaluations without ``||e1|| <= tol``).  The secondary part never moves ``H``, so a freed
coefficient moves only through minimum-norm primary corrections, and the plan is a
constrained stationary point of ``E`` over ``W`` at its own held values.

Step, at the accepted point ``lam`` (null-space form of one SQP step):

* row weights ``R`` (fixed per sample at ``lam0``: ``1 / ||J1[i, W]||``) define the
  infeasibility ``theta = ||R e1||``;
* normal (primary) step, minimum norm over the primary-free coefficients in the metric
  ``m`` (``1`` on ``W``; a freed held coefficient ``j`` is scaled by
  ``rms_W(||J1[:, W]||) / ||J1[:, j]||`` so that newtons do not weigh like radians):
  ``p_n = -m * (R J1 m)^+ R e1``;
* tangent (secondary) step, Newton on ``E`` in the null space of ``J1[:, W]`` (held
  coefficients fixed): ``Z`` an orthonormal basis, ``B`` a Powell-damped BFGS approximation
  of the Lagrangian Hessian over ``W`` started at ``Q_WW`` (``E`` is quadratic, so the
  update learns the constraint curvature ``-sum_i y_i nabla^2 e1_i`` from the change of
  ``J1^T y``), ``p_t = -Z (Z^T B Z)^{-1} Z^T (g_W + B p_n)``;
* trial ``lam + alpha p_n + beta p_t``, accepted by an Armijo test on the merit
  ``phi = E + rho theta`` against the model's predicted decrease
  ``pred = rho (theta - theta_lin) - (g.p + 1/2 p^T B p)``, ``rho`` raised so that
  ``pred >= sigma rho (theta - theta_lin)`` (the primary part dominates the merit while
  the end point is far);
* a rejected trial that held a tangent part first gets a second-order correction
  ``z - m * (R J1(z) m)^+ R e1(z)`` (one evaluation; against the Maratos effect near the
  solution manifold), then ``beta`` shrinks (``/4``, dropped below ``beta_min``) and, where
  the end point itself got worse, ``alpha`` halves; after an accepted step ``alpha``
  doubles (at most 1) and ``beta`` is multiplied by 4 (at most 1).

Converged (both levels) at an accepted point with ``||e1|| <= tol`` and
``||Z^T g_W|| <= stationarity_tol ||g_W||``.  Status codes of :func:`solve`: 0 both levels,
1 the primary only (budget spent), 2 the primary not met.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from .jacobian import endpoint_jacobian
from .tasks import ControlEnergyTask, TaskContext

CONVERGED, PRIMARY_ONLY, FAILED = 0, 1, 2


@dataclass(frozen=True)
class PriorityRule:
    tol: float = 1e-6
    stationarity_tol: float = 1e-6
    max_evaluations: int = 300
    free_after: int = 40  # evaluations without ||e1|| <= tol after which held coefficients are freed
    window: int = 8  # ... or, every window evaluations, theta has not fallen below progress x its value a window ago
    progress: float = 0.5
    alpha_min: float = 1e-3  # primary step length below which the search has stalled
    eta: float = 0.1  # Armijo fraction of the predicted merit decrease
    sigma: float = 0.5  # penalty: pred >= sigma rho (theta - theta_lin)
    beta_min: float = 1.0 / 64
    second_order_correction: bool = True
    quasi_newton: bool = True  # BFGS on the Lagrangian Hessian (False: B = Q_WW)
    hold: bool = True  # hold the coefficients the energy does not weigh (False: free from the start)
    restart_on_free: bool = True  # freeing restarts from lam0 (False: from the stalled point)
    kappa: float | None = 0.5  # far from the manifold also ask ||R(e1(z) - e1_lin)|| <= kappa ||R(e1_lin - e1)||
    far: float = 1e-2  # ... while theta > far (row-equilibrated units)
    kappa_alpha: float = 0.0  # ... and while alpha > kappa_alpha (below: the merit test alone)
    alpha_paper: float = 0.0  # trials with alpha <= this are pure primary steps accepted without the merit test
    penalty: str = "multiplier"  # rho = 2 ||y|| at each base ("multiplier") or raised from the model ("pred")
    far_test: str = "kappa"  # far from the manifold: the fidelity test alone ("kappa") or with the merit ("both")
    free_weight: float = 1.0  # weight of a freed held coefficient's column scaling in the primary metric
    soft_weight: float = 0.0  # before freeing, held coefficients move with this fraction of the column scaling (0: held)
    rehold: float | None = None  # a freed sample holds its held coefficients again once theta <= rehold
    rehold_weight: float = 0.0  # ... i.e. their metric weight is multiplied by this (0: held exactly)
    forced_beta: float = 1.0  # secondary fraction of a forced trial, relative to its alpha
    watchdog: float = 3.0  # ... as long as theta(trial) <= watchdog * (smallest accepted theta)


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
    dtype, dev = lam0.dtype, lam0.device
    tasks = [t.bind(system, basis, T, batch_size=B_, dtype=dtype, device=dev) for t in tasks]
    assert isinstance(tasks[1], ControlEnergyTask)
    Q = tasks[1]._Q
    d = basis.d
    Wm = Q.abs().sum(dim=1) > 0  # (d,) weighted coefficients
    Hm = ~Wm
    Wi = torch.nonzero(Wm).flatten()
    dW = int(Wm.sum())
    r = system.r
    k = dW - r
    assert k >= 1, "the energy must weigh more coefficients than the primary task has rows"
    QW = Q[Wi][:, Wi]
    BIG = torch.tensor(float("inf"), dtype=dtype)

    def full(*shape, v=0.0):
        return torch.full(shape, v, dtype=dtype, device=dev)

    # per-sample state
    lam_b, e_b, J_b = lam0.clone(), full(B_, r), full(B_, r, d)
    E_b, th_b, phi_b = full(B_), full(B_), full(B_)
    R = torch.ones(B_, r, dtype=dtype)
    pn, pt = full(B_, d), full(B_, d)
    alpha, beta, rho = full(B_, v=1.0), full(B_, v=1.0), full(B_, v=0.0)
    Bh = QW.expand(B_, dW, dW).clone()
    Zb = full(B_, dW, k)
    stat = full(B_, v=float("nan"))
    freed = torch.zeros(B_, dtype=torch.bool) | (not rule.hold)
    n_eval = torch.zeros(B_, dtype=torch.long)
    n_acc = torch.zeros(B_, dtype=torch.long)
    n_soc = torch.zeros(B_, dtype=torch.long)
    freed_at = torch.full((B_,), -1, dtype=torch.long)
    status = torch.full((B_,), -1, dtype=torch.long)  # -1 running
    new = torch.ones(B_, dtype=torch.bool)  # next evaluation is a base point (accepted unconditionally)
    soc = torch.zeros(B_, dtype=torch.bool)  # next evaluation is a second-order correction
    pred_t = full(B_)  # predicted merit decrease of the pending trial
    elin_t = full(B_, r)  # linearised end-point error of the pending trial
    trial_full = full(B_, d)  # the trial before its correction
    z = lam0.clone()
    th_best = full(B_, v=float("inf"))
    th_check = full(B_, v=float("inf"))
    ran = set()

    rho_mult = full(B_)
    hard = torch.zeros(B_, dtype=torch.bool)  # freed for good (a re-held search stalled)

    def freeing(idx):
        """Samples ``idx`` whose primary step moves the held coefficients now."""
        if rule.rehold is None:
            return freed[idx]
        return freed[idx] & (hard[idx] | (th_b[idx] > rule.rehold))

    def held_weight(idx):
        """Weight of the column-scaled held coefficients in the primary metric of the samples ``idx``."""
        w = torch.where(freed[idx], rule.free_weight, rule.soft_weight).to(dtype)
        if rule.rehold is not None:
            w = torch.where(~hard[idx] & (th_b[idx] <= rule.rehold), w * rule.rehold_weight, w)
        return w

    def metric(idx):
        """Column weights ``m (n, d)`` of the primary step at the bases ``idx``."""
        J = J_b[idx]
        cn = J.norm(dim=1)  # (n, d)
        ref = cn[:, Wi].pow(2).mean(dim=1, keepdim=True).sqrt()
        m = torch.where(Wm[None, :], torch.ones_like(cn), torch.zeros_like(cn))
        return torch.where(Hm[None, :], held_weight(idx)[:, None] * ref / cn.clamp_min(1e-300), m)

    def model(idx):
        """Normal and tangent steps, stationarity and reduced basis at the bases ``idx``."""
        J, e = J_b[idx], e_b[idx]
        m = metric(idx)
        Rr = R[idx]
        Jc = Rr[:, :, None] * J * m[:, None, :]
        pn[idx] = -m * _tpinv_apply(Jc, Rr * e)
        JW = J[:, :, Wi]
        Vh = torch.linalg.svd(JW, full_matrices=True).Vh
        Z = Vh[:, r:, :].transpose(-1, -2)  # (n, dW, k)
        Zb[idx] = Z
        gW = (lam_b[idx] @ Q)[:, Wi]
        stat[idx] = (Z.transpose(-1, -2) @ gW.unsqueeze(-1)).squeeze(-1).norm(dim=1) / gW.norm(dim=1).clamp_min(1e-300)
        Jc_W = (Rr[:, :, None] * J)[:, :, Wi]
        y_c = torch.linalg.lstsq(Jc_W.transpose(-1, -2), gW.unsqueeze(-1)).solution.squeeze(-1)
        rho_mult[idx] = 2.0 * y_c.norm(dim=1) + 1e-12
        Bk = Bh[idx]
        rhs = gW + (Bk @ pn[idx][:, Wi].unsqueeze(-1)).squeeze(-1)
        Hr = Z.transpose(-1, -2) @ Bk @ Z
        w = torch.linalg.solve(Hr, (Z.transpose(-1, -2) @ rhs.unsqueeze(-1))).squeeze(-1)
        step = torch.zeros(idx.numel(), d, dtype=dtype)
        step[:, Wi] = -(Z @ w.unsqueeze(-1)).squeeze(-1)
        pt[idx] = step

    def make_trial(idx):
        """Trial points ``lam + alpha p_n + beta p_t`` and their predicted merit decrease (raises ``rho``)."""
        a, b = alpha[idx], beta[idx]
        b = torch.where(a <= rule.alpha_paper, a * rule.forced_beta, b)
        p = a[:, None] * pn[idx] + b[:, None] * pt[idx]
        J, e, Rr = J_b[idx], e_b[idx], R[idx]
        elin_t[idx] = e + (J @ p.unsqueeze(-1)).squeeze(-1)
        th_lin = (Rr * elin_t[idx]).norm(dim=1)
        dth = (th_b[idx] - th_lin).clamp_min(0.0)
        gW = (lam_b[idx] @ Q)[:, Wi]
        pW = p[:, Wi]
        mE = (gW * pW).sum(1) + 0.5 * (pW.unsqueeze(1) @ Bh[idx] @ pW.unsqueeze(-1)).flatten()
        need = torch.where((mE > 0) & (dth > 0), mE / ((1 - rule.sigma) * dth.clamp_min(1e-300)), torch.zeros_like(mE))
        if rule.penalty == "multiplier":
            rho[idx] = rho_mult[idx]
        else:
            rho[idx] = torch.maximum(rho[idx], need)
        pred_t[idx] = rho[idx] * dth - mE
        phi_b[idx] = E_b[idx] + rho[idx] * th_b[idx]
        z[idx] = lam_b[idx] + p

    it = 0
    active = torch.arange(B_)
    while active.numel():
        it += 1
        za = z[active]
        ep = endpoint_jacobian(system, basis, x0[active], za, T, method=jacobian, integrator=integrator)
        ran.add(ep.trajectory.backend)
        ctx = TaskContext(system=system, basis=basis, T=T, integrator=integrator, index=active, lam=za,
                          x0=x0[active], y=ep.y, J_endpoint=ep.J, x_T=ep.x_T)
        ev1 = tasks[0].evaluate(ctx)
        e, J = ev1.error, ev1.jacobian
        n_eval[active] += 1
        E = 0.5 * ((za @ Q) * za).sum(1)
        finite = torch.isfinite(e).all(1) & torch.isfinite(J).flatten(1).all(1) & torch.isfinite(za).all(1)
        first = new[active] & (n_eval[active] == 1)
        Ra = torch.where(first[:, None], 1.0 / J[:, :, Wi].norm(dim=2).clamp_min(1e-300), R[active])
        R[active] = Ra
        th = torch.where(finite, (Ra * e).norm(dim=1), BIG)
        phi = torch.where(finite, E + rho[active] * th, BIG)
        is_new, is_soc = new[active], soc[active]
        if rule.penalty == "multiplier":
            ok = finite & (phi_b[active] - phi >= rule.eta * pred_t[active].clamp_min(0.0)) & (phi < phi_b[active])
        else:
            ok = finite & (phi_b[active] - phi >= rule.eta * pred_t[active]) & (pred_t[active] > 0)
            # near-exact feasibility and no predicted decrease left: accept a non-increase of the merit
            ok |= finite & (pred_t[active] <= 0) & (phi <= phi_b[active])
        if rule.kappa is not None:
            Rb = R[active]
            dev = (Rb * (e - elin_t[active])).norm(dim=1)
            lin = (Rb * (elin_t[active] - e_b[active])).norm(dim=1)
            fid = (dev <= rule.kappa * lin) | (alpha[active] <= rule.kappa_alpha)
            far_now = (th_b[active] > rule.far) & ~is_soc
            if rule.far_test == "kappa":
                ok = torch.where(far_now, finite & fid, ok)
            else:
                ok &= ~far_now | fid
        forced = ~is_soc & (alpha[active] <= rule.alpha_paper) & (alpha[active] >= rule.alpha_min) & finite \
            & (th <= rule.watchdog * th_best[active])
        ok |= forced
        accept = (is_new & finite) | (~is_new & ok)

        # ---- accepted: new base, BFGS update, convergence test, next trial
        if accept.any():
            sel = torch.nonzero(accept).flatten()
            idx = active[sel]
            old = ~is_new[sel]
            if rule.quasi_newton and old.any():
                so, io = sel[old], idx[old]
                s = (za[so] - lam_b[io])[:, Wi]
                Jc_new, Jc_old = (R[io, :, None] * J[so])[:, :, Wi], (R[io, :, None] * J_b[io])[:, :, Wi]
                gW = (za[so] @ Q)[:, Wi]
                y_mult = torch.linalg.lstsq(Jc_new.transpose(-1, -2), gW.unsqueeze(-1)).solution.squeeze(-1)
                v = (s @ QW) - ((Jc_new - Jc_old).transpose(-1, -2) @ y_mult.unsqueeze(-1)).squeeze(-1)
                Bk = Bh[io]
                Bs = (Bk @ s.unsqueeze(-1)).squeeze(-1)
                sBs = (s * Bs).sum(1)
                sv = (s * v).sum(1)
                th_d = torch.where(sv >= 0.2 * sBs, torch.ones_like(sv), 0.8 * sBs / (sBs - sv).clamp_min(1e-300))
                v = th_d[:, None] * v + (1 - th_d)[:, None] * Bs
                sv = (s * v).sum(1)
                good = (sBs > 1e-14 * s.norm(dim=1).pow(2) * QW.norm()) & (sv > 0) & torch.isfinite(sv)
                upd = Bk - Bs.unsqueeze(-1) * Bs.unsqueeze(1) / sBs.clamp_min(1e-300)[:, None, None] \
                    + v.unsqueeze(-1) * v.unsqueeze(1) / sv.clamp_min(1e-300)[:, None, None]
                Bh[io] = torch.where(good[:, None, None], 0.5 * (upd + upd.transpose(-1, -2)), Bk)
            lam_b[idx], e_b[idx], J_b[idx] = za[sel], e[sel], J[sel]
            E_b[idx], th_b[idx] = E[sel], th[sel]
            th_best[idx] = torch.minimum(th_best[idx], th[sel])
            n_acc[idx] += old.long()
            n_soc[idx] += (is_soc[sel] & old).long()
            a_prev = alpha[idx]
            was_forced = forced[sel] & ~(phi_b[idx] - phi[sel] >= rule.eta * pred_t[idx])
            alpha[idx] = torch.where(old & ~was_forced, (2 * a_prev).clamp(max=1.0),
                                     torch.where(old, a_prev, torch.ones_like(a_prev)))
            b_prev = beta[idx]
            beta[idx] = torch.where(old, (4 * b_prev).clamp(min=rule.beta_min, max=1.0), torch.ones_like(b_prev))
            new[idx] = False
            soc[idx] = False
            model(idx)
            e_norm = e[sel].norm(dim=1)
            conv = (e_norm <= rule.tol) & (stat[idx] <= rule.stationarity_tol)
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
            try_soc = (rule.second_order_correction & ~is_soc[sel] & ~is_new[sel] & finite[sel]
                       & (beta[idx] > 0) & (th_b[idx] <= rule.far))
            if try_soc.any():
                ss, si = sel[try_soc], idx[try_soc]
                m = torch.where(Wm[None, :], 1.0, 0.0).to(dtype).expand(si.numel(), d).clone()
                cn = J[ss].norm(dim=1)
                ref = cn[:, Wi].pow(2).mean(dim=1, keepdim=True).sqrt()
                m = torch.where(Hm[None, :], held_weight(si)[:, None] * ref / cn.clamp_min(1e-300), m)
                Jc = R[si, :, None] * J[ss] * m[:, None, :]
                trial_full[si] = za[ss]
                z[si] = za[ss] - m * _tpinv_apply(Jc, R[si] * e[ss])
                soc[si] = True
            plain = ~try_soc
            if plain.any():
                ps, pi = sel[plain], idx[plain]
                soc[pi] = False
                # the end point got worse than at the base (or the trial is not finite): shorten the primary step too
                worse = ~finite[ps] | (th[ps] >= th_b[pi]) | is_soc[ps]
                b = beta[pi]
                had_b = b > 0
                beta[pi] = torch.where(b / 4 >= rule.beta_min, b / 4, torch.zeros_like(b))
                cut_a = worse | ~had_b
                alpha[pi] = torch.where(cut_a, alpha[pi] * 0.5, alpha[pi])
                stalled = alpha[pi] < rule.alpha_min
                # stalled and held: free the held coefficients (fallback); stalled and freed: failure
                fr = stalled & ~freed[pi] & Hm.any()
                if fr.any():
                    fi = pi[fr]
                    freed[fi] = True
                    freed_at[fi] = n_eval[fi]
                    alpha[fi], beta[fi] = 1.0, 1.0
                    if rule.restart_on_free:
                        z[fi] = lam0[fi]
                        new[fi] = True
                        pred_t[fi] = 0.0
                    else:
                        model(fi)
                rh = stalled & freed[pi] & ~hard[pi] & (th_b[pi] <= (rule.rehold or 0.0)) & Hm.any()
                if rh.any():
                    hi_ = pi[rh]
                    hard[hi_] = True
                    alpha[hi_], beta[hi_] = 1.0, 1.0
                    model(hi_)
                fr = fr | rh
                fail = stalled & ~fr
                status[pi[fail]] = torch.where(e_b[pi[fail]].norm(dim=1) <= rule.tol, PRIMARY_ONLY, FAILED)
                rest = pi[~stalled | (fr & ~torch.tensor(rule.restart_on_free)) | rh]
                rest = rest[status[rest] < 0]
                if rest.numel():
                    make_trial(rest)
        # ---- budgets: free after free_after evaluations without the primary, stop at max_evaluations
        chk = (n_eval[active] % rule.window == 0) & (status[active] < 0)
        slow = torch.zeros_like(chk)
        if rule.window > 0:
            ci = active[chk]
            slow[chk] = th_b[ci] > rule.progress * th_check[ci]
            th_check[ci] = th_b[ci]
        late = active[(status[active] < 0) & ~freed[active] & ((n_eval[active] >= rule.free_after) | slow)
                      & (e_b[active].norm(dim=1) > rule.tol) & ~new[active] & ~soc[active]]
        if late.numel() and bool(Hm.any()):
            freed[late] = True
            freed_at[late] = n_eval[late]
            alpha[late], beta[late] = 1.0, 1.0
            if rule.restart_on_free:
                z[late] = lam0[late]
                new[late] = True
                pred_t[late] = 0.0
            else:
                model(late)
                make_trial(late)
        spent = active[(status[active] < 0) & (n_eval[active] >= rule.max_evaluations)]
        status[spent] = torch.where(e_b[spent].norm(dim=1) <= rule.tol, PRIMARY_ONLY, FAILED)
        if trace is not None:
            trace.append(dict(n_eval=n_eval.clone(), lam=lam_b.clone(), E=E_b.clone(), theta=th_b.clone(),
                              stat=stat.clone(), alpha=alpha.clone(), beta=beta.clone(), rho=rho.clone()))
        active = active[status[active] < 0]
    return dict(lam=lam_b, status=status, evaluations=n_eval, accepted=n_acc, soc=n_soc, error_norm=e_b.norm(dim=1),
                energy=E_b, stationarity=stat, freed=freed, freed_at=freed_at, rho=rho,
                held_drift=(lam_b - lam0)[:, Hm], wall_time=time.perf_counter() - t_start, backend=sorted(ran))
