"""The priority rule: a per-sample prioritised SQP step for ``[primary, secondary]`` tasks.

Problem, per sample (``docs/step_rules.md``, section *Priority rule*)::

    min_lam  phi(lam)   s.t.   e1(lam) = 0

``phi`` the second task's objective (:meth:`~torchplan.tasks.Task.quadratic_model`; the control
energy ``1/2 lam^T Q lam`` is exact).  The coefficients split into ``W``, those the second task
weighs (:meth:`~torchplan.tasks.Task.weighted_coefficients`), and the *held* set ``H`` (the ship's
thrust with ``sigma = diag(0, 1)``).  A sample starts with ``H`` held: its primary step is the
paper's Euclidean minimum-norm Gauss-Newton step over ``W``.  Its held coefficients are *freed*
when the held search makes too little progress (``theta = ||R e1||`` not below ``progress`` times
its value ``window`` evaluations before, or ``||e1|| > tol`` after ``free_after`` evaluations; how
often that happens is measured in ``docs/step_rules.md``) or stalls (step length below
``alpha_min``): by default the sample then restarts from ``lam0`` with a primary metric in which a
held coefficient ``j`` is column-scaled (``free_weight * rms_W ||J1[:, W]|| / ||J1[:, j]||``), so it
moves as the primary task needs.
The secondary part never moves ``H`` (``secondary_free=False``): the plan is a constrained
stationary point of ``phi`` over ``W`` at its own held values.  With ``secondary_free=True`` it
moves the freed coefficients too, under ``phi + reg/2 sum_H ((lam_j - lam0_j) / lam0_j)^2``.

One step at the accepted ``lam``, in the coordinates ``u = lam / D`` (``D = 1`` on ``W``,
``|lam0_j|`` on ``H``):

* row weights ``R = 1 / ||J1[i, :]||`` at ``lam0`` (metres vs radians), ``theta = ||R e1||``;
* normal step, minimum norm in the primary metric ``m``: ``p_n = -m * (R J1 m)^+ R e1``;
* tangent step: ``Z`` an orthonormal basis of the null space of ``J1`` over the secondary's free
  coefficients, ``B`` a Powell-damped BFGS approximation of the Lagrangian Hessian (started at the
  Hessian of ``phi``; the update learns the constraint curvature from the change of ``J1^T y``,
  ``y`` the least-squares multipliers), ``p_t = -Z (Z^T B Z)^{-1} Z^T (g + B p_n)``;
* trial ``lam + alpha p_n + beta p_t``.  Far from the solution manifold (``theta > far``) it is
  accepted when the end point follows the linear model,
  ``||R(e1(z) - e1_lin)|| <= kappa ||R(e1_lin - e1)||``, so the primary error falls at every
  accepted step whatever the secondary part asks; near it, by an Armijo test on the merit
  ``phi + rho theta`` (``rho = 2 ||y||``) against the model's predicted decrease.  A rejected near
  trial with a tangent part first gets a second-order correction
  ``z - m * (R J1(z) m)^+ R e1(z)`` (one evaluation; against the Maratos effect); otherwise
  ``beta`` shrinks (``/4``, dropped below ``beta_min``) and, where the end point got worse,
  ``alpha`` halves.  After an accepted step ``alpha`` doubles (at most 1) and ``beta`` is
  multiplied by 4 (at most 1).

Options the study measured (``docs/step_rules.md``, *Priority rule, second round*), all off by
default: ``free_weight_start``/``free_growth`` (a freed coefficient's column weight starts small and
grows while the freed search is slow or stalls, Levenberg-style); ``levenberg`` (a damped normal step
``A^T (A A^T + mu I)^{-1}``, ``mu`` raised on a worse end point before ``alpha`` halves);
``tangent_radius`` (trust region on the tangent step, ``||p_t / D|| <= tangent_radius ||lam_W||``), ``tangent_far=False`` (no tangent step while
``theta > far``), ``alpha_far`` (a cap on ``alpha`` while ``theta > far``); ``flow_steps``/``flow_max``/
``flow_gain``/``flow_tangent`` (a held search that would be freed first takes up to ``flow_max``
phases of ``flow_steps`` fixed-gain steps ``flow_gain (p_n + flow_tangent p_t)``, accepted whatever the
end point does, as the paper's rule does; ``free_after`` then counts from the end of the last phase);
``secondary_always`` (the secondary part moves the held coefficients from the start, pulled back by
``reg``; the primary step still holds them until freed).

A freed search that stalls is not given up at once: ``fallback`` (default ``("continue", "merit")``)
lists its restarts, taken in turn: ``"continue"`` restarts the freed search from the point where
the held search was freed (not from ``lam0``), ``"merit"`` restarts it from ``lam0`` with the
Armijo merit test everywhere (no model-fidelity test far from the manifold).  Only a sample whose
restarts are spent ends ``max_iter`` (``result.info["fallbacks"]``: how many it took).

Converged means both levels: ``||e1|| <= tol`` and the first-order stationarity
``||Z^T g|| <= stationarity_tol ||g_S||`` (``g`` in ``u``, ``S`` the secondary's free set;
``result.info["stationarity"]``) at an accepted point.  A sample whose second gain is 0, or a
single-task solve, needs the primary only: no tangent step, no objective, and its merit is ``theta``
(``rho = 1``).  Samples whose budget runs out
(``max_evaluations`` evaluations, ``max_iter`` accepted updates) or whose freed search stalls end
``max_iter``, or ``secondary_unmet`` where their accepted point meets the end point (``||e1|| <= tol``)
but not the stationarity; a non-finite first evaluation ends ``diverged``.  ``result.info`` also holds
``freed (B,)``, ``freed_at (B,)`` (the evaluation count at freeing, -1: never), ``fallbacks (B,)`` and
``held_drift (B, |H|)`` (``lam - lam0`` of the held coefficients).

The rule's pieces: its state, field checks and linear algebra in ``planner/rules/priority_parts.py``,
the step at the accepted points (objective, metric, normal and tangent steps, trial points, BFGS
update) in ``planner/rules/priority_step.py``, the freeing and the restarts in
``planner/rules/priority_restarts.py``; here the rule's fields, its set-up and the judgement of each
evaluation (:meth:`PriorityStep.observe`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ...result import Status
from ..loop import RUNNING
from . import StepRule
from .priority_parts import State, check_fields, convexified, min_norm
from .priority_restarts import check_progress, stall
from .priority_step import bfgs_update, metric, model, objective, trial

__all__ = ["PriorityStep"]


@dataclass(frozen=True)
class PriorityStep(StepRule):
    """The prioritised SQP rule (module docstring); its fields are its tuning.

    stationarity_tol: the secondary level's tolerance on ``||Z^T g|| / ||g_S||``.
    max_evaluations: end-point evaluations per sample (restarts included).  kappa: model-fidelity
    test while ``theta > far`` (``None``: the merit test everywhere).  eta: Armijo fraction of the
    predicted merit decrease.  beta_min: secondary scale below which the tangent part is dropped.
    alpha_min: step length below which a search has stalled.  second_order_correction,
    quasi_newton: the correction step and the BFGS update (``False``: the Hessian of ``phi``).
    hold: start with the unweighted coefficients held.  free_after, window, progress: when a held
    search is judged too slow (module docstring).  restart_on_free: freeing restarts from ``lam0``
    (else from the current point).  free_weight: a freed coefficient's share of the column scaling.
    secondary_free, reg: the secondary part moves the freed coefficients, pulled back by ``reg``.
    free_weight_start, free_growth, levenberg, tangent_radius, tangent_far, alpha_far, flow_gain,
    flow_steps, flow_max, flow_tangent, secondary_always: the studied options (module docstring).
    fallback: the restarts of a stalled freed search, in turn (``"continue"``, ``"merit"``; ``()``: none).
    """

    name = "priority"
    label = "plan (priority)"

    stationarity_tol: float = 1e-6
    max_evaluations: int = 300
    kappa: float | None = 0.6
    far: float = 1e-2
    eta: float = 0.1
    beta_min: float = 1.0 / 64
    alpha_min: float = 1e-3
    second_order_correction: bool = True
    quasi_newton: bool = True
    hold: bool = True
    free_after: int = 60
    window: int = 11
    progress: float = 0.5
    restart_on_free: bool = True
    free_weight: float = 1.0
    secondary_free: bool = False
    reg: float = 0.0
    free_weight_start: float | None = None
    free_growth: float = 10.0
    alpha_far: float = 1.0
    secondary_always: bool = False
    tangent_radius: float | None = None
    tangent_far: bool = True
    levenberg: bool = False
    flow_gain: float = 0.1
    flow_steps: int = 0
    flow_max: int = 0
    flow_tangent: float = 1.0
    fallback: tuple = ("continue", "merit")

    def __post_init__(self):
        check_fields(self)

    def max_passes(self, settings) -> int:
        return self.max_evaluations + 1

    def progress_total(self, settings):
        return self.max_evaluations

    # ------------------------------------------------------------------ set-up
    def coefficient_sets(self, problem):
        """``(Wm (d,) bool, two)``: the coefficients the second task weighs (all without one) and whether
        there is a second task; ``ValueError`` where the rule cannot serve the tasks."""
        d, dev = problem.basis.d, problem.lam0.device
        if len(problem.tasks) > 2:
            raise ValueError("step='priority': handles a primary task and at most one secondary task; "
                             "use step='fixed' or 'adaptive' for more")
        two = len(problem.tasks) == 2
        Wm = problem.tasks[1].weighted_coefficients(d, dev) if two else torch.ones(d, dtype=torch.bool, device=dev)
        r = problem.sizes[0]
        own = getattr(problem.tasks[0], "primary", None)  # stacked constraint rows: zero where the constraint holds
        r_own = own.size(problem.system, problem.basis) if own is not None else r
        if two and int(Wm.sum()) <= r_own:
            raise ValueError(f"step='priority': the second task weighs {int(Wm.sum())} coefficients, not more than "
                             f"the primary task's {r_own} rows: no room for it in the primary's null space")
        return Wm, two

    def start(self, problem, loop):
        B, d = problem.B, problem.basis.d
        lam0 = problem.lam0
        dtype, dev = lam0.dtype, lam0.device
        Wm, two = self.coefficient_sets(problem)
        r = problem.sizes[0]

        def full(*shape, v=0.0):
            return torch.full(shape, v, dtype=dtype, device=dev)

        Hm = ~Wm
        D = torch.where(Hm[None, :] & (lam0.abs() > 0), lam0.abs(), torch.ones_like(lam0))
        secondary = (problem.gains[:, 1] > 0) if two else torch.zeros(B, dtype=torch.bool, device=dev)
        freed = torch.full((B,), not self.hold, dtype=torch.bool, device=dev)
        loop.rule_state = st = State(
            Wm=Wm, Hm=Hm, D=D, two=two, secondary=secondary, freed=freed,
            freed_at=torch.full((B,), -1, dtype=torch.long, device=dev),
            mu=full(B),
            flow=torch.zeros(B, dtype=torch.long, device=dev), flows=torch.zeros(B, dtype=torch.long, device=dev),
            t0=torch.zeros(B, dtype=torch.long, device=dev),
            fw=full(B, v=self.free_weight if self.free_weight_start is None or not self.hold
                    else self.free_weight_start),
            e=full(B, r), J=full(B, r, d), F=full(B), th=full(B), g=full(B, d),
            Bh=full(B, d, d), R=full(B, r, v=1.0), pn=full(B, d), pt=full(B, d), alpha=full(B, v=1.0),
            beta=full(B, v=1.0), rho=full(B), phi=full(B), pred=full(B), elin=full(B, r),
            stat=full(B, v=float("nan")), th_check=full(B, v=float("inf")),
            soc=torch.zeros(B, dtype=torch.bool, device=dev), need_hessian=torch.ones(B, dtype=torch.bool, device=dev),
            weights_set=torch.zeros(B, dtype=torch.bool, device=dev),
            fallbacks=torch.zeros(B, dtype=torch.long, device=dev), merit=torch.zeros(B, dtype=torch.bool, device=dev),
            lam_freed=lam0.clone())
        moves_held = self.secondary_free or self.secondary_always
        st.reg_on = Hm[None, :] & (freed[:, None] | self.secondary_always) & moves_held
        return torch.arange(B, device=dev)

    # ------------------------------------------------------------------ one pass
    def observe(self, problem, loop, active, z, ev):
        st, settings = loop.rule_state, problem.settings
        st.lam_now = loop.lam
        z = z.clone()  # z may be loop.trial itself, which this pass overwrites
        status = loop.status
        e, J = ev.tasks[0].error, ev.tasks[0].jacobian
        finite = ev.finite
        new = ~loop.started[active]
        is_soc = st.soc[active]
        if not bool(st.weights_set[active].all()):  # row weights at the first evaluation
            first = ~st.weights_set[active]
            rn = J.norm(dim=2)
            rn = torch.where(torch.isfinite(rn) & (rn > 0), rn, torch.ones_like(rn))
            st.R[active] = torch.where(first[:, None], 1.0 / rn, st.R[active])
            st.weights_set[active] = True
        F, g_u, H = objective(self, problem, st, active, z, ev.tasks)
        Ra = st.R[active]
        inf = torch.full_like(F, float("inf"))
        th = torch.where(finite, (Ra * e).norm(dim=1), inf)
        phi = torch.where(finite, F + st.rho[active] * th, inf)
        ok = finite & (st.phi[active] - phi >= self.eta * st.pred[active].clamp_min(0.0)) & (phi < st.phi[active])
        if self.kappa is not None:
            dev_ = (Ra * (e - st.elin[active])).norm(dim=1)
            lin = (Ra * (st.elin[active] - st.e[active])).norm(dim=1)
            far = (st.th[active] > self.far) & ~is_soc & ~st.merit[active]
            ok = torch.where(far, finite & (dev_ <= self.kappa * lin), ok)
        if self.flow_steps > 0:
            in_flow = (st.flow[active] > 0) & ~new
            ok = ok | in_flow
        accept = (new | ok) & finite
        status[active[new & ~finite]] = int(Status.DIVERGED)
        if self.flow_steps > 0:
            fl_i = active[in_flow]
            st.flow[fl_i] = torch.where(finite[in_flow], st.flow[fl_i] - 1, torch.zeros_like(st.flow[fl_i]))
            done = fl_i[st.flow[fl_i] == 0]  # the flow phase ends: the search resumes with full steps
            st.alpha[done], st.beta[done] = 1.0, 1.0
            st.th_check[done] = float("inf")
            st.t0[done] = loop.evaluations[done]

        # ---- accepted: BFGS update, new accepted point, convergence, next trial
        if accept.any():
            sel = torch.nonzero(accept).flatten()
            idx = active[sel]
            old = ~new[sel]
            if st.two and self.quasi_newton and old.any():
                bfgs_update(self, st, loop, sel[old], idx[old], z, J, g_u)
            loop.accept(active, accept, z, ev)
            st.lam_now = loop.lam
            st.e[idx], st.J[idx], st.F[idx], st.th[idx], st.g[idx] = e[sel], J[sel], F[sel], th[sel], g_u[sel]
            fresh = st.need_hessian[idx]
            if fresh.any():  # the Hessian of the objective in u at the first point (or the given hessian0)
                fi, fs = idx[fresh], sel[fresh]
                Dk = st.D[fi]
                Hf = H[fs]
                if problem.hessian0 is not None:  # made positive definite with the end-point rows at this point
                    H0 = convexified(problem.hessian0[fi], st.R[fi][:, :, None] * st.J[fi], st.Wm)
                    Hf = torch.where(torch.isfinite(H0).all(dim=-1).all(dim=-1)[:, None, None], H0, Hf)
                st.Bh[fi] = Dk[:, :, None] * Hf * Dk[:, None, :] \
                    + torch.diag_embed(self.reg * st.reg_on[fi].to(H.dtype))
                st.need_hessian[fi] = False
            st.alpha[idx] = torch.where(old, (2 * st.alpha[idx]).clamp(max=1.0), 1.0)
            if self.levenberg:
                mu_ = st.mu[idx] / 8
                st.mu[idx] = torch.where(old & (mu_ >= 1e-8), mu_, torch.zeros_like(mu_))
            st.beta[idx] = torch.where(old, (4 * st.beta[idx]).clamp(min=self.beta_min, max=1.0), 1.0)
            st.soc[idx] = False
            model(self, problem, st, idx)
            e_norm = ev.e1[sel]
            both = (e_norm <= settings.tol) & (~st.secondary[idx] | (st.stat[idx] <= self.stationarity_tol))
            status[idx[both]] = int(Status.CONVERGED)
            spent = ~both & (loop.iterations[idx] >= settings.max_iter)
            status[idx[spent]] = int(Status.MAX_ITER)
            go = idx[~both & ~spent]
            if go.numel():
                trial(self, problem, st, loop, go)

        # ---- rejected: second-order correction, else shrink beta / alpha; a stalled held search is freed
        rej = ~accept & ~(new & ~finite)
        if rej.any():
            sel = torch.nonzero(rej).flatten()
            idx = active[sel]
            try_soc = (self.second_order_correction & ~is_soc[sel] & finite[sel] & (st.beta[idx] > 0)
                       & (st.pt[idx].abs().amax(dim=1) > 0) & (st.th[idx] <= self.far))
            if try_soc.any():
                ss, si = sel[try_soc], idx[try_soc]
                m = metric(st, J[ss], si)
                loop.trial[si] = z[ss] - m * min_norm(st.R[si][:, :, None] * J[ss] * m[:, None, :], st.R[si] * e[ss])
                st.soc[si] = True
            plain = ~try_soc
            if plain.any():
                ps, pi = sel[plain], idx[plain]
                st.soc[pi] = False
                worse = ~finite[ps] | (th[ps] >= st.th[pi]) | is_soc[ps]
                b = st.beta[pi]
                st.beta[pi] = torch.where(b / 4 >= self.beta_min, b / 4, torch.zeros_like(b))
                halve = worse | (b == 0)
                if self.levenberg:  # a worse end point first raises the damping of the normal step
                    mu_ = st.mu[pi]
                    lm = halve & (mu_ < 1.0)
                    st.mu[pi] = torch.where(lm, (8 * mu_).clamp(min=1e-6), mu_)
                    halve = halve & ~lm
                    if lm.any():
                        model(self, problem, st, pi[lm])
                st.alpha[pi] = torch.where(halve, st.alpha[pi] * 0.5, st.alpha[pi])
                stalled = stall(self, problem, st, loop, pi, status)
                rest = pi[~stalled]
                if rest.numel():
                    trial(self, problem, st, loop, rest)

        # ---- progress of the held search, budgets
        check_progress(self, problem, st, loop, active, status)
        spent = active[(status[active] == RUNNING) & (loop.evaluations[active] >= self.max_evaluations)]
        status[spent] = int(Status.MAX_ITER)
        # a budget spent at an accepted point that meets the end point: its own status, never "converged"
        unmet = (status[active] == int(Status.MAX_ITER)) & loop.started[active] & st.secondary[active] \
            & (loop.error_norm[active] <= settings.tol)
        status[active[unmet]] = int(Status.SECONDARY_UNMET)
        return status[active] == RUNNING

    def info(self, problem, loop) -> dict:
        st = loop.rule_state
        return dict(stationarity=st.stat.clone(), freed=st.freed.clone(), freed_at=st.freed_at.clone(),
                    fallbacks=st.fallbacks.clone(),
                    held_drift=(loop.lam - problem.lam0)[:, st.Hm].clone())
