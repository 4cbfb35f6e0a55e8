"""The small-batch path: the fixed and the adaptive rule for a few samples on the CPU, sample by sample.

At ``B = 1`` (the paper's single problem) one evaluation is a ~0.2 ms kernel rollout, and the batched
rules of :mod:`torchplan.planner.rules` spend several times that on the bookkeeping around it: some
hundreds of torch calls on ``(B,)``, ``(B, s, d)`` tensors per evaluation (gathers and scatters of the
active set, masks, where), each ~2 us whatever ``B``.  Here the same rules run per sample on Python
floats and NumPy arrays (a NumPy call on a 3 x 5 matrix is ~1 us, a float operation ~0.05 us), one
rollout of all active samples per pass, and the result is handed back as a
:class:`~torchplan.planner.loop.LoopState`, so everything after the rule (the refinement, the
constraint checks, the half-step check, the result) is the batched code.

The decisions are those of the batched rules, statement for statement (the comments name the
batched counterpart); the floating-point results agree with them to rounding, not to the bit
(NumPy's and torch's small matrix products, solves and eigen-decompositions round differently,
~1e-16 relative per operation; ``tests/planner/test_small.py`` holds the two paths to 1e-12 on
plans that converge, with the same statuses, counters and history).

:func:`small_batch_loop` serves batches of at most :data:`SMALL_BATCH` samples on the CPU in float64,
the built-in ``"fixed"`` and ``"adaptive"`` rules without a metric, the variational Jacobian, and the
tasks :class:`~torchplan.tasks.EndpointTask` (primary) and
:class:`~torchplan.tasks.ControlEnergyTask`; anything else (constraint rows, other tasks, a
progress bar) takes the batched path.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..integrate import PreparedRollout
from ..linalg import _verdicts_small, default_rcond, singular_gram
from ..result import Status
from ..tasks import ControlEnergyTask, EndpointTask
from .loop import RUNNING, LoopState
from .rules.adaptive import AdaptiveStep
from .rules.fixed import FixedStep
from . import small_priority
from .settings import IterationState

__all__ = ["SMALL_BATCH", "small_batch_loop", "eligible"]

#: batches of at most this many samples take the small-batch path (0: never).  Its cost per pass grows
#: with the active samples, the batched rules' hardly does: on the ship (one core) the fixed rule breaks
#: even near B = 16, the adaptive rule (whose slowest sample keeps a batch iterating) later still
SMALL_BATCH = 8

_CONVERGED, _MAX_ITER, _DIVERGED, _SINGULAR = (int(Status.CONVERGED), int(Status.MAX_ITER), int(Status.DIVERGED),
                                               int(Status.SINGULAR))
_TINY = float(torch.finfo(torch.float64).tiny)
_INF = float("inf")


def eligible(problem, rule, progress: bool = False) -> bool:
    """Whether :func:`small_batch_loop` serves this solve (module docstring)."""
    s = problem.settings
    tasks = problem.tasks
    return (0 < problem.B <= SMALL_BATCH and not progress
            and (type(rule) in (FixedStep, AdaptiveStep) or small_priority.serves(rule))
            and problem.x0.device.type == "cpu" and problem.x0.dtype == torch.float64
            and problem.lam0.dtype == torch.float64 and s.metric is None and s.jacobian == "variational"
            and type(tasks[0]) is EndpointTask and all(type(t) is ControlEnergyTask for t in tasks[1:])
            and not (problem.x0.requires_grad or problem.lam0.requires_grad))


def _norm(v) -> float:
    return math.sqrt(float(v @ v))


def _clamp_min(x: float, lo: float) -> float:
    """``torch.clamp_min`` on a float (NaN stays NaN)."""
    return lo if x < lo else x


def _clamp(x: float, lo: float, hi: float) -> float:
    """``torch.clamp`` on a float (NaN stays NaN)."""
    return lo if x < lo else (hi if x > hi else x)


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
                         first_conv=torch.tensor(self.first_conv, **long), ran=self.ran, history=hist)


# ---------------------------------------------------------------------- the fixed rule (rules/fixed.py)
def _priority_update(tasks, gains, damping, rcond):
    """:func:`~torchplan.planner.update.priority_update` of one sample: ``(step (d,), primary_singular)``."""
    step, P, primary_singular = None, None, False
    last = len(tasks) - 1
    for i, (_, e, J) in enumerate(tasks):
        Jp, singular = _pinv(J, damping, rcond)
        if i == 0:
            primary_singular = singular
        term = Jp @ e
        if P is not None:
            term = P @ term
        step = (np.zeros_like(term) if step is None else step) + gains[i] * term
        if i < last:
            Pi = np.eye(J.shape[1]) - Jp @ J
            P = Pi if P is None else P @ Pi
    return step, primary_singular


def _observe_fixed(st: _Small, b: int, z, ev: _Eval) -> bool:
    st.accept(b, z, ev)
    if not ev.finite:
        st.status[b] = _DIVERGED
    go = st.converge(b, ev.e1, ev.finite)
    if not go:
        return False
    step, singular = _priority_update(ev.tasks, st.gains[b], st.damping, st.rcond)
    st.trial[b] = st.lam[b] - step
    if singular:
        st.status[b] = _SINGULAR
        return False
    return True


# ---------------------------------------------------------------------- the adaptive rule (rules/adaptive.py)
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
        eig, V = np.linalg.eigh(Jt @ JtT)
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


# ---------------------------------------------------------------------- the loop (loop.run)
def small_batch_loop(problem, rule, *, callback=None) -> LoopState:
    """Run ``rule`` (:class:`FixedStep` or :class:`AdaptiveStep`, see :func:`eligible`) on ``problem``
    sample by sample; returns the :class:`LoopState` the batched loop would have left."""
    with np.errstate(all="ignore"):  # overflow to inf, 0 * inf: NaN and inf are judged as the batched rules do
        return _run(problem, rule, callback)


def _run(problem, rule, callback) -> LoopState:
    st = _Small(problem)
    prio = small_priority.SmallPriority(rule, st) if small_priority.serves(rule) else None
    if prio is not None:
        observe = prio.observe
    elif type(rule) is FixedStep:
        observe = lambda b, z, ev: _observe_fixed(st, b, z, ev)  # noqa: E731
    else:
        observe = _Adaptive(rule, st).observe
    record = st.history is not None
    active = list(range(st.B))
    for p in range(rule.max_passes(problem.settings)):
        if not active:
            break
        Z = st.trial[active]  # a copy: the rule writes the next trials into st.trial
        if callback is not None:
            callback(IterationState(iteration=p, index=torch.tensor(active, device="cpu"), lam=torch.from_numpy(Z.copy())))
        evs = st.evaluate(active, Z)
        running = []
        for k, b in enumerate(active):
            st.evaluations[b] += 1
            running.append(observe(b, Z[k], evs[k]))
        if record:
            st.record(active)
        active = [b for b, go in zip(active, running) if go]
    loop = st.loop_state()
    if prio is not None:
        loop.rule_state = prio.rule_state()
    return loop
