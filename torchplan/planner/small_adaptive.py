"""The adaptive rule on the small-batch path: :class:`~torchplan.planner.rules.adaptive.AdaptiveStep` per sample.

``_Adaptive`` takes the decisions of the batched rule (``torchplan/planner/rules/adaptive.py``: its
``observe``, ``_trials``, ``column_transform`` and ``adaptive_directions``), statement for statement,
for one sample of the small-batch state (``planner/small_state.py``) at a time, without a metric: the
acceptance of a trial against the linear model, the step controls ``alpha``, ``mu``, ``beta`` on an
accepted or a rejected trial, the Euclidean fallback of a column-scaled search, and the next trial.
"""
from __future__ import annotations

import math

import numpy as np

from .loop import RUNNING
from .rules.adaptive import AdaptiveStep
from .small_state import (_DIVERGED, _INF, _MAX_ITER, _SINGULAR, _TINY, _Eval, _Small, _clamp, _clamp_min, _eigh, _norm,
                          _pinv)

__all__: list[str] = []


class _Adaptive:
    """:class:`~torchplan.planner.rules.adaptive.AdaptiveStep` per sample (its ``observe``, ``_trials``,
    ``column_transform`` and ``adaptive_directions`` for one sample; metric ``None``)."""

    def __init__(self, rule: AdaptiveStep, st: _Small):
        self.r, self.st = rule, st
        p, s = st.problem, st.problem.settings
        B, d, k = st.B, st.d, st.sizes[0]
        self.A = np.zeros((B, d, k))
        self.V = np.broadcast_to(np.eye(k), (B, k, k)).copy()
        self.Vte = np.zeros((B, k))
        self.eig = np.ones((B, k))
        self.R = np.ones((B, k))
        self.d2 = np.zeros((B, d))
        self.mu, self.nu, self.alpha, self.beta, self.f_acc = [0.0] * B, [2.0] * B, [1.0] * B, [1.0] * B, [0.0] * B
        self.singular, self.euclid = [False] * B, [False] * B
        g2 = st.gains.copy()
        g2[:, 0] = 0.0
        self.g_secondary = g2
        self.column_scaling = s.column_scaling
        self.can_fall_back = s.column_scaling and s.metric is None and rule.fallback_evals > 0
        self.has_secondary = len(p.tasks) > 1
        self.eye_d, self.ones_d = np.eye(d), np.ones(d)

    def columns(self, J1: np.ndarray, euclid: bool) -> np.ndarray:
        """The diagonal of :func:`~torchplan.planner.rules.adaptive.column_transform`'s ``M``."""
        if not self.column_scaling or euclid:
            return self.ones_d
        cn = np.sqrt((J1 * J1).sum(axis=0))
        pos = cn > 0  # False for NaN too
        if pos.all():
            return 1.0 / cn
        return np.where(pos, 1.0 / np.where(pos, cn, 1.0), 1.0)

    def directions(self, b: int, tasks):
        """:func:`~torchplan.planner.rules.adaptive.adaptive_directions` of sample ``b``."""
        st = self.st
        _, e1, J1 = tasks[0]
        R = self.R[b]
        C = self.columns(J1, self.euclid[b])
        JM = J1 * C  # J1 M, M = diag(C)
        Jt = R[:, None] * JM
        JtT = Jt.T
        eig, V = _eigh(Jt @ JtT)
        eig = np.maximum(eig, 0.0)
        A = (C[:, None] * JtT) @ V
        Vte = (R * e1) @ V  # V^T (R e1)
        Jp_s, singular = _pinv(JM, st.damping, st.rcond)
        if len(tasks) == 1:
            return A, V, Vte, eig, None, singular
        # the projector onto the null space of J1 with the right inverse M Jp_s
        P = self.eye_d - (C[:, None] * Jp_s) @ J1
        step2 = None
        g = self.g_secondary[b]
        last = len(tasks) - 1
        for i in range(1, len(tasks)):
            _, e, J = tasks[i]
            Jp, _ = _pinv(J, st.damping, st.rcond)
            term = g[i] * (P @ (Jp @ e))
            step2 = (np.zeros_like(term) if step2 is None else step2) + term
            if i < last:
                P = P @ (self.eye_d - Jp @ J)
        return A, V, Vte, eig, -(np.zeros_like(step2) if singular else step2), singular

    def observe(self, b: int, z, ev: _Eval) -> bool:
        st, r = self.st, self.r
        new = not st.started[b]
        finite, e1 = ev.finite, ev.e1
        err1 = ev.tasks[0][1]
        if new and r.row_weights:  # row weights of the merit: equilibrate the rows of J1 M at lam0
            J0 = ev.tasks[0][2]
            rn = np.sqrt(((J0 * self.columns(J0, self.euclid[b])) ** 2).sum(axis=1))
            ok = np.isfinite(rn) & (rn > 0)
            self.R[b] = np.where(ok, 1.0 / np.where(ok, rn, 1.0), 1.0)

        # ---- acceptance: the end point against the linear model R e1_lin = V (Vte (1 - alpha q))
        a, eig, Vte, mu = self.alpha[b], self.eig[b], self.Vte[b], self.mu[b]
        q = eig / np.maximum(eig + mu, _TINY)
        Re = self.R[b] * err1
        f_new = float(Re @ Re)
        f0 = self.f_acc[b]
        lin = Vte * (1.0 - a * q)
        change = _norm(a * q * Vte)
        dev = _norm(Re - self.V[b] @ lin)
        rho = dev / _clamp_min(change, _TINY) if finite else _INF
        pred = _clamp_min(f0 - float(lin @ lin), 0.0)
        ratio = (f0 - f_new) / _clamp_min(pred, _TINY) if finite and pred > 0 else -_INF
        combined = self.beta[b] > 0 and _norm(self.d2[b]) > 0
        kappa = r.kappa_combined if combined else r.kappa_primary
        eta = r.eta_combined if combined else r.eta_primary
        good = (rho <= kappa) if r.test == "deviation" else (ratio >= eta)
        accept = (new or (finite and good)) and finite
        if new and not finite:
            st.status[b] = _DIVERGED

        if accept:
            st.accept(b, z, ev)
            self.f_acc[b] = f_new
            # ---- accepted: convergence, budget, next model
            if st.converge(b, e1, True):
                self.A[b], self.V[b], self.Vte[b], self.eig[b], step2, self.singular[b] = self.directions(b, ev.tasks)
                if self.has_secondary:
                    self.d2[b] = step2
                if new:
                    self.alpha[b], self.mu[b], self.beta[b] = 1.0, r.mu0, 1.0
                else:
                    grow = _clamp(0.8 * kappa / _clamp_min(rho, 1e-300), 1.0, 4.0)
                    self.alpha[b] = min(grow * self.alpha[b], 1.0)  # NaN stays NaN, as torch's clamp
                    u = 2.0 * ratio - 1.0  # torch's x ** 3 is x * x * x
                    shrink = _clamp(1.0 - u * u * u, r.mu_shrink, 2.0) if math.isfinite(ratio) else 1.0
                    self.mu[b] = self.mu[b] * shrink
                    self.beta[b] = _clamp(2.0 * self.beta[b], r.beta_min, 1.0)
                if self.singular[b]:
                    self.mu[b] = _clamp_min(self.mu[b], r.mu_floor)
                self.nu[b] = 2.0
        elif not new:
            # ---- rejected: shrink the secondary part first, then alpha, then raise the damping
            bt, a_r = self.beta[b], self.alpha[b]
            shrink_beta = self.has_secondary and bt > 0 and _norm(self.d2[b]) > 0
            self.beta[b] = (bt / 4 if bt / 4 >= r.beta_min else 0.0) if shrink_beta else 0.0
            factor = 0.8 * kappa / _clamp_min(rho, 1e-300) if math.isfinite(rho) else 0.0
            a_next = a_r * _clamp(factor, 0.1, 0.5)
            by_alpha = not shrink_beta and a_next >= r.alpha_switch
            by_mu = not shrink_beta and not by_alpha
            if by_alpha:
                self.alpha[b] = a_next
            raised = _clamp_min(self.mu[b], r.mu_floor) * self.nu[b]
            if by_mu:
                self.mu[b] = raised
                self.nu[b] = 2.0 * self.nu[b]
            if (by_mu and raised > r.mu_max) or (by_alpha and a_next < r.alpha_min):
                st.status[b] = _SINGULAR if self.singular[b] else _MAX_ITER

        # ---- fallback: a column-scaled search that failed or stalls restarts from lam0 with the Euclidean step
        if self.can_fall_back and not self.euclid[b]:
            sb = st.status[b]
            if (sb in (_SINGULAR, _MAX_ITER) or (sb == RUNNING and st.evaluations[b] >= r.fallback_evals)) \
                    and st.iterations[b] < st.max_iter:
                self.euclid[b] = True
                st.status[b] = RUNNING
                st.started[b] = False
                st.lam[b] = st.lam0[b]
                self.alpha[b], self.beta[b], self.mu[b], self.nu[b] = 1.0, 1.0, 0.0, 2.0
                st.first_conv[b] = -1

        if st.status[b] != RUNNING:
            return False
        # ---- the next trial point lam + alpha d1(mu) + beta d2 (lam itself before the first evaluation)
        if not st.started[b]:
            st.trial[b] = st.lam[b] + 0.0
        else:
            w = self.Vte[b] / np.maximum(self.eig[b] + self.mu[b], _TINY)
            step1 = -(self.A[b] @ w)
            st.trial[b] = st.lam[b] + (self.alpha[b] * step1 + self.beta[b] * self.d2[b])
        return True
