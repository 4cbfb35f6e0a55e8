"""The per-sample state of a small-batch solve (:mod:`~torchplan.planner.small`) and the helpers its rules share.

``_Small`` holds one solve's samples as NumPy arrays ``(B, ...)`` and Python lists: its evaluation of the
active samples (one prepared rollout, then the end point, its Jacobian and the energy tasks per sample:
``Problem.evaluate``), the bookkeeping of an accepted point, of convergence and of the history rows
(``LoopState.accept`` / ``converge``, the loop's history) and the finished search handed back as the
batched :class:`~torchplan.planner.loop.LoopState`; ``_Eval`` is one sample's evaluation.  The helpers
are the batched code's operations on one sample: ``torch.clamp`` on floats (NaN stays NaN), the
singular-Gram verdict of :func:`~torchplan.linalg.singular_gram` and the pseudo-inverse of
:func:`~torchplan.linalg.pinv`, for the fixed rule (``planner/small.py``), the adaptive rule
(``planner/small_adaptive.py``) and the priority rule (``planner/small_priority.py``).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..integrate import PreparedRollout
from ..linalg import _verdicts_small, default_rcond, singular_gram
from ..result import Status
from .loop import RUNNING, LoopState

__all__: list[str] = []

_CONVERGED, _MAX_ITER, _DIVERGED, _SINGULAR = (int(Status.CONVERGED), int(Status.MAX_ITER), int(Status.DIVERGED),
                                               int(Status.SINGULAR))
_TINY = float(torch.finfo(torch.float64).tiny)
_INF = float("inf")


def _norm(v) -> float:
    return math.sqrt(float(v @ v))


def _clamp_min(x: float, lo: float) -> float:
    """``torch.clamp_min`` on a float (NaN stays NaN)."""
    return lo if x < lo else x


def _clamp(x: float, lo: float, hi: float) -> float:
    """``torch.clamp`` on a float (NaN stays NaN)."""
    return lo if x < lo else (hi if x > hi else x)


def _eigh(G: np.ndarray):
    """``np.linalg.eigh(G)`` of one sample, NaN where LAPACK's iteration fails (:func:`torchplan.linalg.eigh`)."""
    try:
        return np.linalg.eigh(G)
    except np.linalg.LinAlgError:
        return np.full(G.shape[0], np.nan), np.full(G.shape, np.nan)


def _singular(gram: np.ndarray, rcond: float) -> bool:
    """:func:`~torchplan.linalg.singular_gram` of one Gram matrix (the same rules, on floats)."""
    if gram.shape[0] == 1:  # G = [[1]] once equilibrated: singular where not finite and positive, or rcond >= 1
        g = float(gram[0, 0])
        return not (0.0 < g < _INF) or rcond >= 1
    if rcond > 0:
        v = _verdicts_small([gram.tolist()], rcond)[0]
        if v is not None:
            return v
    return bool(singular_gram(torch.from_numpy(gram)[None], rcond)[0])


def _pinv(J: np.ndarray, damping: float, rcond: float):
    """:func:`~torchplan.linalg.pinv` of one ``J (s, d)`` (Euclidean, all rows active): ``(J# (d, s), singular)``."""
    gram = J @ J.T
    if damping > 0:
        singular = not np.isfinite(gram).all()
        safe = gram + (damping ** 2) * np.eye(gram.shape[0])
    else:
        singular = _singular(gram, rcond)
        safe = gram
    if singular:
        return np.zeros((J.shape[1], J.shape[0])), True
    if gram.shape[0] == 1:
        return (J * (1.0 / safe[0, 0])).T, False
    return np.linalg.solve(safe, J).T, False


class _Eval:
    """One sample's evaluation: ``y``, ``x_T``, per task ``(value, error, jacobian)``, ``e1``, ``finite``."""

    __slots__ = ("y", "x_T", "tasks", "e1", "finite")


class _Small:
    """The per-sample state of one small-batch solve (arrays ``(B, ...)``, counters as Python lists)."""

    def __init__(self, problem):
        self.problem = p = problem
        s = p.settings
        B, d = p.B, p.basis.d
        self.B, self.d = B, d
        self.x0 = p.x0.numpy()
        self.lam0 = p.lam0.numpy().copy()
        self.lam = self.lam0.copy()
        self.trial = self.lam0.copy()
        self.gains = p.gains.numpy()
        tgt = p.tasks[0]._target.numpy()
        self.target = np.broadcast_to(tgt, (B, tgt.shape[-1]))
        self.Q = [t._Q.numpy() for t in p.tasks[1:]]
        self.sizes = p.sizes
        self.status = [RUNNING] * B
        self.iterations = [0] * B
        self.evaluations = [0] * B
        self.started = [False] * B
        self.first_conv = [-1] * B
        nan = float("nan")
        self.error_norm = [nan] * B
        self.values = [np.full((B, k), nan) for k in self.sizes]
        self.y_T = np.full((B, p.system.r), nan)
        self.J1 = np.full((B, p.system.r, p.basis.d), nan)  # the primary's Jacobian at the accepted point
        self.x_T = np.full((B, p.system.n), nan)
        self.ran: dict = {}
        self.history = dict(error=[], values=[[] for _ in p.tasks], lam=[]) if (s.history or s.history_lam) else None
        self.tol, self.max_iter, self.extra = s.tol, s.max_iter, s.extra_iterations
        self.damping = s.damping
        self.rcond = default_rcond(torch.float64) if s.rcond is None else s.rcond
        self.roll = PreparedRollout(p.system, p.basis, p.T, integrator=s.integrator, sensitivity=True)
        sel = p.system.output_selection()
        self.selection = None if sel is None else list(sel)

    # ------------------------------------------------------------------ evaluation (Problem.evaluate)
    def evaluate(self, active: list, Z: np.ndarray) -> list:
        """The evaluations of the samples ``active`` at the rows of ``Z (B_a, d)``."""
        system, n_a = self.problem.system, len(active)
        x0 = self.x0 if n_a == self.B else self.x0[active]
        tr = self.roll(torch.from_numpy(x0), torch.from_numpy(Z))
        self.ran.setdefault((tr.backend, tr.compiled, tr.fallback), None)
        xT, xi = tr.x_T.numpy(), tr.xi_T.numpy()
        if self.selection is not None:  # h(x) = x[:, idx]: C xi is the selection of rows of xi
            sel = self.selection
            Y, J = xT[:, sel], xi[:, sel, :]
            checked = [xi.reshape(n_a, -1)]  # the batched path's C @ xi (0 * inf = NaN) is finite where all of xi is
        else:
            Y = system.h(tr.x_T).numpy()
            J = (system.output_jacobian(tr.x_T) @ tr.xi_T).numpy()
            checked = [J.reshape(n_a, -1)]
        E = Y - (self.target if n_a == self.B else self.target[active])
        e1 = np.sqrt((E * E).sum(axis=1))
        checked += [e1[:, None], Z, Y]
        energy = []
        for Q in self.Q:  # ControlEnergyTask: K = 1/2 lam^T Q lam, J = (Q lam)^T
            Ql = Z @ Q
            K = 0.5 * (Ql * Z).sum(axis=1, keepdims=True)
            energy.append((K, Ql))
            checked += [K, Ql]
        finite = np.isfinite(np.concatenate(checked, axis=1)).all(axis=1).tolist()
        e1 = e1.tolist()
        out = []
        for k in range(n_a):
            ev = _Eval()
            ev.y, ev.x_T, ev.e1, ev.finite = Y[k], xT[k], e1[k], finite[k]
            ev.tasks = [(Y[k], E[k], J[k])] + [(K[k], K[k], Ql[k:k + 1]) for K, Ql in energy]
            out.append(ev)
        return out

    # ------------------------------------------------------------------ bookkeeping (LoopState.accept / converge)
    def accept(self, b: int, z: np.ndarray, ev: _Eval, count: bool = True) -> None:
        self.lam[b] = z
        self.error_norm[b] = ev.e1
        self.y_T[b], self.x_T[b] = ev.y, ev.x_T
        self.J1[b] = ev.tasks[0][2]
        for v, (val, _, _) in zip(self.values, ev.tasks):
            v[b] = val
        if count:
            if self.started[b]:
                self.iterations[b] += 1
            self.started[b] = True

    def converge(self, b: int, e1: float, ok: bool) -> bool:
        met = ok and e1 <= self.tol
        it = self.iterations[b]
        conv = False
        if met:
            if self.first_conv[b] < 0:
                self.first_conv[b] = it
            conv = it - self.first_conv[b] >= self.extra
        spent = ok and not conv and it >= self.max_iter
        if conv or (spent and met):
            self.status[b] = _CONVERGED
        elif spent:
            self.status[b] = _MAX_ITER
        return ok and not conv and not spent

    def record(self, active: list) -> None:
        h, nan = self.history, float("nan")
        row = np.full(self.B, nan)
        row[active] = np.asarray(self.error_norm)[active]
        h["error"].append(row)
        for hv, v in zip(h["values"], self.values):
            r = np.full_like(v, nan)
            r[active] = v[active]
            hv.append(r)
        r = np.full_like(self.lam, nan)
        r[active] = self.lam[active]
        h["lam"].append(r)

    def loop_state(self) -> LoopState:
        """The batched :class:`LoopState` of the finished search."""
        t = torch.from_numpy
        long = dict(dtype=torch.long, device="cpu")  # the small path serves CPU inputs only (not the default device)
        hist = self.history
        if hist is not None:
            hist = dict(error=[t(r) for r in hist["error"]], values=[[t(r) for r in hv] for hv in hist["values"]],
                        lam=[t(r) for r in hist["lam"]])
        return LoopState(lam=t(self.lam), trial=t(self.trial), status=torch.tensor(self.status, **long),
                         iterations=torch.tensor(self.iterations, **long),
                         evaluations=torch.tensor(self.evaluations, **long),
                         error_norm=torch.tensor(self.error_norm, dtype=torch.float64, device="cpu"),
                         values=[t(v) for v in self.values], y_T=t(self.y_T), x_T=t(self.x_T),
                         started=torch.tensor(self.started, dtype=torch.bool, device="cpu"),
                         first_conv=torch.tensor(self.first_conv, **long), ran=self.ran, history=hist,
                         J1=t(self.J1))
