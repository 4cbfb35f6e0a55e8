"""The priority rule on the small-batch path: :class:`~torchplan.planner.rules.priority.PriorityStep` per sample.

The same decisions as the batched rule (``torchplan/planner/rules/priority.py``), statement for
statement (the names follow the batched pieces in ``priority_step.py`` and ``priority_restarts.py``), on
NumPy arrays of one sample: the
primary metric and its minimum-norm normal step, the least-squares multipliers (LAPACK ``gelsd``, as
the batched rule on the CPU), the null space of the active rows from an SVD, the tangent step, the
damped BFGS update, the acceptance tests, the second-order correction, the freeing of the held
coefficients and the restarts.  The results agree with the batched rule to rounding (~1e-16 per
operation; ``tests/planner/test_small.py`` holds them to 1e-12 with the same statuses and counters).

Served (:func:`serves`): the default tuning of the studied options (``free_weight_start``,
``levenberg``, ``tangent_radius``, ``alpha_far``, the flow, ``secondary_free``/``secondary_always``
off), any ``hold``, ``restart_on_free``, ``kappa``, ``second_order_correction``,
``quasi_newton``, ``fallback`` and budgets; the tasks of the small path (an end point, at most one
control energy).  Anything else takes the batched rule.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import torch

from ..result import Status
from .loop import RUNNING
from .rules.priority import PriorityStep
from .small_state import _eigh

__all__ = ["serves", "SmallPriority"]

_CONVERGED, _MAX_ITER, _DIVERGED, _UNMET = (int(Status.CONVERGED), int(Status.MAX_ITER), int(Status.DIVERGED),
                                            int(Status.SECONDARY_UNMET))
_INF = float("inf")

#: the studied options the per-sample port leaves out, at their default values (off)
_OFF = dict(free_weight_start=None, levenberg=False, tangent_radius=None, tangent_far=True, alpha_far=1.0,
            flow_steps=0, secondary_free=False, secondary_always=False)


def serves(rule) -> bool:
    """Whether :class:`SmallPriority` implements ``rule`` (an exact :class:`PriorityStep` with the
    studied options off)."""
    return type(rule) is PriorityStep and all(getattr(rule, k) == v for k, v in _OFF.items())


def _norm(v) -> float:
    return math.sqrt(float(v @ v))


def _min_norm(A: np.ndarray, b: np.ndarray, rcond: float = 1e-12) -> np.ndarray:
    """:func:`~torchplan.planner.rules.priority_parts.min_norm` of one ``A (s, d)``, ``b (s,)`` (no damping)."""
    w, V = _eigh(A @ A.T)
    wmax = max(float(w.max()), 1e-300)
    winv = np.where(w > rcond * wmax, 1.0 / np.maximum(w, 1e-300), 0.0)
    return A.T @ (V @ ((V.T @ b) * winv))


def _damped_bfgs(Bk: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """:func:`~torchplan.planner.rules.priority_parts.damped_bfgs` of one ``Bk (k, k)``."""
    Bs = Bk @ s
    sBs, sv = float(s @ Bs), float(s @ v)
    th = 1.0 if sv >= 0.2 * sBs else 0.8 * sBs / max(sBs - sv, 1e-300)
    v = th * v + (1 - th) * Bs
    sv = float(s @ v)
    scale = float(np.abs(np.diagonal(Bk)).max())
    if not (sBs > 1e-14 * float(s @ s) * scale and sv > 0 and math.isfinite(sv)):
        return Bk
    upd = Bk - np.outer(Bs, Bs) / max(sBs, 1e-300) + np.outer(v, v) / max(sv, 1e-300)
    return 0.5 * (upd + upd.T)


class SmallPriority:
    """:class:`PriorityStep` per sample on the small-batch state ``st`` (a ``planner.small._Small``)."""

    def __init__(self, rule: PriorityStep, st):
        self.r, self.st = rule, st
        p = st.problem
        B, d, r = st.B, st.d, st.sizes[0]
        Wm, self.two = rule.coefficient_sets(p)
        self.Wm = Wm.cpu().numpy()
        self.Hm = ~self.Wm
        self.any_held = bool(self.Hm.any())
        self.D = np.where(self.Hm[None, :] & (np.abs(st.lam0) > 0), np.abs(st.lam0), 1.0)
        self.secondary = (st.gains[:, 1] > 0).tolist() if self.two else [False] * B
        self.freed = [not rule.hold] * B
        self.freed_at = [-1] * B
        self.fallbacks = [0] * B
        self.merit = [False] * B
        self.lam_freed = st.lam0.copy()
        self.e, self.J = np.zeros((B, r)), np.zeros((B, r, d))
        self.F, self.th, self.g = [0.0] * B, [0.0] * B, np.zeros((B, d))
        self.Bh = np.zeros((B, d, d))
        self.R = np.ones((B, r))
        self.pn, self.pt, self.elin = np.zeros((B, d)), np.zeros((B, d)), np.zeros((B, r))
        self.alpha, self.beta, self.rho, self.phi, self.pred = [1.0] * B, [1.0] * B, [0.0] * B, [0.0] * B, [0.0] * B
        self.stat = [float("nan")] * B
        self.th_check = [_INF] * B
        self.soc, self.need_hessian, self.weights_set = [False] * B, [True] * B, [False] * B
        self.Q = st.Q[0] if self.two else None
        self.S = self.Wm  # the secondary's free set (secondary_free off)
        self.n_S = int(self.S.sum())
        self.notS = np.diag((~self.S).astype(float))
        self.free_weight = rule.free_weight

    # ------------------------------------------------------------------ pieces (the batched rule's names)
    def _metric(self, b: int, J: np.ndarray) -> np.ndarray:
        cn = np.sqrt((J * J).sum(axis=0))
        ref = math.sqrt(float((cn[self.Wm] ** 2).mean()))
        w = self.free_weight if self.freed[b] else 0.0
        live = cn > 1e-10 * cn.max()
        return np.where(self.Hm, np.where(live, w * ref / np.maximum(cn, 1e-300), 0.0), 1.0)

    def _weighted(self, b: int, J: np.ndarray) -> np.ndarray:
        """``R J D`` on the secondary's free columns (the rows of the multipliers' least squares)."""
        return self.R[b][:, None] * J * self.D[b][None, :] * self.S[None, :]

    def _multipliers(self, b: int, J: np.ndarray, g_u: np.ndarray):
        Ju = self._weighted(b, J)
        y = np.linalg.lstsq(Ju.T, g_u * self.S, rcond=None)[0]  # gelsd, rcond eps * max(m, n): torch's on the CPU
        return y, Ju

    def _model(self, b: int, multipliers=None) -> None:
        """``multipliers``: :meth:`_multipliers` at the accepted point where the BFGS update has them already."""
        J, e, R, D = self.J[b], self.e[b], self.R[b], self.D[b]
        m = self._metric(b, J)
        self.pn[b] = -m * _min_norm(R[:, None] * J * m[None, :], R * e)
        if not self.secondary[b]:
            self.pt[b] = 0.0
            self.rho[b] = 1.0  # the primary only: the merit is theta
            return
        g_u = self.g[b]
        y, Ju = self._multipliers(b, J, g_u) if multipliers is None else multipliers
        self.rho[b] = 2.0 * _norm(y) + 1e-12
        d = J.shape[1]
        Z = np.linalg.svd(np.concatenate([Ju, self.notS]), full_matrices=True)[2].T
        k_s = max(self.n_S - int((np.abs(Ju).max(axis=1) > 0).sum()), 0)
        Zk = Z[:, d - k_s:]  # the null space of the active rows
        gS = g_u * self.S
        self.stat[b] = _norm(Zk.T @ g_u) / max(_norm(gS), 1e-300)
        Bk = self.Bh[b]
        Hr = Zk.T @ Bk @ Zk
        c = Zk.T @ (g_u + Bk @ (self.pn[b] / D))
        w = np.linalg.solve(Hr, c) if k_s else c
        self.pt[b] = -D * (Zk @ w)

    def _trial(self, b: int) -> None:
        st = self.st
        p = self.alpha[b] * self.pn[b] + self.beta[b] * self.pt[b]
        self.elin[b] = elin = self.e[b] + self.J[b] @ p
        dth = max(self.th[b] - _norm(self.R[b] * elin), 0.0)
        pu = p / self.D[b]
        mF = float(self.g[b] @ pu) + 0.5 * float(pu @ self.Bh[b] @ pu)
        self.pred[b] = self.rho[b] * dth - mF
        self.phi[b] = self.F[b] + self.rho[b] * self.th[b]
        st.trial[b] = st.lam[b] + p

    def _restart(self, b: int, start: np.ndarray) -> None:
        st = self.st
        self.alpha[b], self.beta[b] = 1.0, 1.0
        self.soc[b] = False
        self.need_hessian[b] = True
        self.th_check[b] = _INF
        st.started[b] = False
        st.lam[b] = start
        st.trial[b] = start

    def _free(self, b: int) -> None:
        st = self.st
        self.freed[b] = True
        self.freed_at[b] = st.evaluations[b]
        self.lam_freed[b] = st.lam[b]
        self.th_check[b] = _INF
        if self.r.restart_on_free:
            self._restart(b, st.lam0[b].copy())
        else:
            self._fresh(b)

    def _fall_back(self, b: int) -> None:
        kind = self.r.fallback[self.fallbacks[b]]
        self.fallbacks[b] += 1
        self.merit[b] = self.merit[b] or kind == "merit"
        self._restart(b, (self.lam_freed[b] if kind == "continue" else self.st.lam0[b]).copy())

    def _fresh(self, b: int) -> None:
        self.alpha[b], self.beta[b] = 1.0, 1.0
        self.soc[b] = False
        self._model(b)
        self._trial(b)

    def _bfgs(self, b: int, z: np.ndarray, J: np.ndarray, g_u: np.ndarray):
        """The update along the accepted step to ``z``; returns the multipliers there (for :meth:`_model`)."""
        st = self.st
        s = (z - st.lam[b]) / self.D[b]
        g_old = self.g[b]
        y, Ju_new = new = self._multipliers(b, J, g_u)
        Ju_old = self._weighted(b, self.J[b])
        v = (g_u - g_old) - (Ju_new - Ju_old).T @ y
        self.Bh[b] = _damped_bfgs(self.Bh[b], s, v)
        return new

    # ------------------------------------------------------------------ one evaluation of sample b
    def observe(self, b: int, z: np.ndarray, ev) -> bool:
        r, st = self.r, self.st
        settings = st.problem.settings
        _, e, J = ev.tasks[0]
        finite = ev.finite
        new = not st.started[b]
        is_soc = self.soc[b]
        if not self.weights_set[b]:  # row weights at the first evaluation
            rn = np.sqrt((J * J).sum(axis=1))
            self.R[b] = 1.0 / np.where(np.isfinite(rn) & (rn > 0), rn, 1.0)
            self.weights_set[b] = True
        if self.secondary[b]:  # the control energy: phi = K, g = Q lam (in u: D g), H = Q
            F, g_u = float(ev.tasks[1][0][0]), self.D[b] * ev.tasks[1][2][0]
        else:
            F, g_u = 0.0, np.zeros(st.d)
        R = self.R[b]
        th = _norm(R * e) if finite else _INF
        phi = F + self.rho[b] * th if finite else _INF
        ok = finite and (self.phi[b] - phi >= r.eta * max(self.pred[b], 0.0)) and phi < self.phi[b]
        if r.kappa is not None and self.th[b] > r.far and not is_soc and not self.merit[b]:
            dev = _norm(R * (e - self.elin[b]))
            lin = _norm(R * (self.elin[b] - self.e[b]))
            ok = finite and dev <= r.kappa * lin
        accept = (new or ok) and finite
        if new and not finite:
            st.status[b] = _DIVERGED

        if accept:
            mult = None
            if self.two and r.quasi_newton and not new:
                mult = self._bfgs(b, z, J, g_u)
            st.accept(b, z, ev)
            self.e[b], self.J[b], self.F[b], self.th[b], self.g[b] = e, J, F, th, g_u
            if self.need_hessian[b]:  # the Hessian of the objective in u at the first point
                D = self.D[b]
                self.Bh[b] = D[:, None] * (self.Q if self.secondary[b] else 0.0) * D[None, :]
                self.need_hessian[b] = False
            self.alpha[b] = 1.0 if new else min(2 * self.alpha[b], 1.0)
            self.beta[b] = 1.0 if new else min(max(4 * self.beta[b], r.beta_min), 1.0)
            self.soc[b] = False
            self._model(b, mult)
            if ev.e1 <= settings.tol and (not self.secondary[b] or self.stat[b] <= r.stationarity_tol):
                st.status[b] = _CONVERGED
            elif st.iterations[b] >= settings.max_iter:
                st.status[b] = _MAX_ITER
            else:
                self._trial(b)
        elif not (new and not finite):
            # ---- rejected: second-order correction, else shrink beta / alpha; a stalled held search is freed
            if (r.second_order_correction and not is_soc and finite and self.beta[b] > 0
                    and float(np.abs(self.pt[b]).max()) > 0 and self.th[b] <= r.far):
                m = self._metric(b, J)
                st.trial[b] = z - m * _min_norm(R[:, None] * J * m[None, :], R * e)
                self.soc[b] = True
            else:
                self.soc[b] = False
                worse = not finite or th >= self.th[b] or is_soc
                bt = self.beta[b]
                self.beta[b] = bt / 4 if bt / 4 >= r.beta_min else 0.0
                if worse or bt == 0:
                    self.alpha[b] *= 0.5
                if self.alpha[b] < r.alpha_min:  # stalled
                    if not self.freed[b] and self.any_held:
                        self._free(b)
                    elif self.fallbacks[b] < len(r.fallback):
                        self._fall_back(b)
                    else:
                        st.status[b] = _MAX_ITER
                else:
                    self._trial(b)

        # ---- progress of the held search, budgets
        evals = st.evaluations[b]
        if st.status[b] == RUNNING and (r.window > 0 or r.free_after > 0):
            slow = False
            if r.window > 0 and evals % r.window == 0:
                slow = self.th[b] > r.progress * self.th_check[b]
                self.th_check[b] = self.th[b]
            late = r.free_after > 0 and evals >= r.free_after
            if ((late or slow) and st.started[b] and not self.soc[b] and st.error_norm[b] > settings.tol
                    and self.any_held and not self.freed[b]):
                self._free(b)
        if st.status[b] == RUNNING and evals >= r.max_evaluations:
            st.status[b] = _MAX_ITER
        if st.status[b] == _MAX_ITER and st.started[b] and self.secondary[b] and st.error_norm[b] <= settings.tol:
            st.status[b] = _UNMET
        return st.status[b] == RUNNING

    def rule_state(self) -> SimpleNamespace:
        """The fields :meth:`PriorityStep.info` reads from ``loop.rule_state``, as tensors."""
        long = dict(dtype=torch.long, device="cpu")
        return SimpleNamespace(stat=torch.tensor(self.stat, dtype=torch.float64, device="cpu"),
                     freed=torch.tensor(self.freed, dtype=torch.bool, device="cpu"),
                     freed_at=torch.tensor(self.freed_at, **long), fallbacks=torch.tensor(self.fallbacks, **long),
                     Hm=torch.from_numpy(self.Hm))
