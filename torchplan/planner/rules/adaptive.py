"""The adaptive rule: a globalised (restricted-step) Gauss-Newton iteration on the primary task, per sample.

At the accepted ``lam``, with ``M`` the column scaling ``diag(1 / ||J1[:, j]||)`` (so the step
does not depend on the units of ``lam``; ``L^{-T}`` with a metric ``W = L L^T``, the identity with
``column_scaling=False``) and ``R`` row weights that equilibrate the rows of ``J1 M`` at ``lam0``
(metres vs radians; fixed per sample, so the merit ``||R e1||`` is one norm for the whole search),
the primary direction is the Levenberg-Marquardt step
``d1(mu) = -M Jt^T (Jt Jt^T + mu I)^{-1} R e1``, ``Jt = R J1 M`` (``mu = 0``: the Newton step,
whose linearised error vanishes), and ``d2`` the lower-priority part
(``-sum_{i>=2} gamma_i (P_1 ... P_{i-1}) J_i# e_i``, in the null space of ``J1``).  The trial
point is ``lam + alpha d1(mu) + beta d2``; the linear model predicts ``e1_lin = e1 + alpha J1 d1(mu)``,
and the trial is accepted when the end point follows it,
``||R (e1(trial) - e1_lin)|| <= kappa ||R (e1_lin - e1)||`` (``kappa_primary`` for a pure primary
step, ``kappa_combined`` while a secondary part is in the step).  An accepted step therefore
lowers the row-weighted merit ``||R e1||`` (not necessarily the plain ``||e1||``), whatever the
secondary tasks ask.

On rejection the secondary part is shrunk first (``beta /= 4``, dropped below ``beta_min``), then
``alpha`` (by ``0.8 kappa / rho``, clamped to ``[0.1, 0.5]``, ``rho`` the observed deviation
ratio) while it stays ``>= alpha_switch``, then the damping ``mu`` is raised (doubling factors:
``mu <- max(mu, mu_floor) nu``, ``nu <- 2 nu``), which turns the step towards the gradient of the
merit where ``J1`` is nearly rank deficient and the Newton step crawls.  After an accepted trial
``alpha`` grows by ``min(4, 0.8 kappa / rho)`` (at most 1), ``mu`` shrinks by Nielsen's factor
``max(mu_shrink, 1 - (2 r - 1)^3)`` (``r`` the ratio of actual to predicted decrease of the merit)
and ``beta = min(1, max(2 beta, beta_min))``.  Near a regular solution ``alpha = 1, mu = 0``
passes the test and the iteration converges quadratically.

Fallback: a column-scaled search that fails (``alpha < alpha_min`` or ``mu > mu_max``) or has not
converged after ``fallback_evals`` evaluations restarts from its ``lam0`` with ``M = I`` (the
Euclidean step, which keeps weakly acting coefficients such as the ship's thrust near their
start); the ``max_iter`` budget counts the updates of both runs.  A sample whose search fails
ends ``singular`` where ``J1``'s Gram matrix is singular, else ``max_iter``.  History rows: one
per batched evaluation, holding the values at each sample's accepted iterate.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ...linalg import eigh, pinv, projector
from ...result import Status
from ..loop import RUNNING
from ..update import priority_update
from . import StepRule

__all__ = ["AdaptiveStep", "TESTS"]

#: acceptance tests of :class:`AdaptiveStep`
TESTS = ("deviation", "ratio")


@dataclass(frozen=True)
class AdaptiveStep(StepRule):
    """The restricted-step Gauss-Newton rule (module docstring); its fields are its tuning.

    mu0: initial Levenberg-Marquardt damping, relative to the equilibrated Gram (eigenvalues ~ 1).
    mu_floor: damping raised from at least this on a rejection.  mu_max: damping above which the
    search has failed (a stationary point of the merit).  mu_shrink: smallest factor applied to
    ``mu`` after an accepted step (Nielsen's rule).  test: acceptance, ``"deviation"`` (model
    fidelity, ``kappa_*``) or ``"ratio"`` (actual / predicted merit decrease, ``eta_*``).
    eta_primary, eta_combined: the ratio test's thresholds for a pure primary step and while a
    secondary part is in the step.  kappa_primary, kappa_combined: the deviation test's, as
    ``||R(e1(z) - e1_lin)|| / ||R(e1_lin - e1)||``.  alpha_switch: on a rejection ``alpha``
    shrinks while it stays ``>=`` this, else the damping is raised.  alpha_min: step length below
    which the search has failed.  row_weights: merit ``||R e1||^2`` with the rows of ``J1 M``
    equilibrated at ``lam0`` (``False``: ``R = I``).  beta_min: secondary scale below which the
    secondary part is dropped.  fallback_evals: column-scaled evaluations after which a sample
    restarts from ``lam0`` with ``M = I`` (0: never).
    """

    name = "adaptive"
    refinable = True
    label = "plan (adaptive)"

    mu0: float = 0.0
    mu_floor: float = 1e-8
    mu_max: float = 1e10
    mu_shrink: float = 1.0 / 3.0
    test: str = "deviation"
    eta_primary: float = 1e-3
    eta_combined: float = 0.25
    kappa_primary: float = 0.5
    kappa_combined: float = 0.25
    alpha_switch: float = 0.01
    alpha_min: float = 1e-10
    row_weights: bool = True
    beta_min: float = 1.0 / 64
    fallback_evals: int = 150

    def __post_init__(self):
        if self.test not in TESTS:
            raise ValueError(f"AdaptiveStep.test: expected one of {TESTS}, got {self.test!r}")
        for name in ("mu_floor", "mu_max", "mu_shrink", "kappa_primary", "kappa_combined", "beta_min"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"AdaptiveStep.{name}: must be positive, got {v!r}")
        if isinstance(self.fallback_evals, bool) or not isinstance(self.fallback_evals, int) or self.fallback_evals < 0:
            raise ValueError(f"AdaptiveStep.fallback_evals: must be a non-negative integer, got {self.fallback_evals!r}")

    def max_passes(self, settings) -> int:
        return 64 * (settings.max_iter + 1)  # safety net; the search ends far earlier

    def start(self, problem, loop):
        B, d, s = problem.B, problem.basis.d, problem.sizes[0]
        dtype, device = problem.lam0.dtype, problem.lam0.device

        def full(*shape, value=0.0):
            return torch.full(shape, value, dtype=dtype, device=device)

        g2 = problem.gains.clone()
        g2[:, 0] = 0.0
        st = problem.settings
        loop.rule_state = _State(
            A=full(B, d, s), V=torch.eye(s, dtype=dtype, device=device).repeat(B, 1, 1), Vte=full(B, s),
            eig=full(B, s, value=1.0), R=full(B, s, value=1.0), d2=full(B, d), mu=full(B), nu=full(B, value=2.0),
            alpha=full(B, value=1.0), beta=full(B, value=1.0), f_acc=full(B),
            singular=torch.zeros(B, dtype=torch.bool, device=device),
            euclid=torch.zeros(B, dtype=torch.bool, device=device), g_secondary=g2,
            can_fall_back=st.column_scaling and st.metric is None and self.fallback_evals > 0)
        return torch.arange(B, device=device)

    def observe(self, problem, loop, active, z, ev):
        S, st, r, settings = Status, loop.rule_state, self, problem.settings
        tiny = torch.finfo(z.dtype).tiny
        has_secondary = len(problem.tasks) > 1
        status = loop.status
        new = ~loop.started[active]
        finite, e1 = ev.finite, ev.e1
        if new.any() and r.row_weights:  # row weights of the merit: equilibrate the rows of J1 M at lam0
            J0 = ev.tasks[0].jacobian[new]
            rn = (J0 @ column_transform(J0, settings, st.euclid[active[new]])).norm(dim=2)
            st.R[active[new]] = torch.where(torch.isfinite(rn) & (rn > 0), 1.0 / rn, torch.ones_like(rn))

        # ---- acceptance: the end point against the linear model R e1_lin = V (Vte (1 - alpha q))
        a, eig, Vte = st.alpha[active], st.eig[active], st.Vte[active]
        q = eig / (eig + st.mu[active][:, None]).clamp_min(tiny)  # share of each eigencomponent a full step removes
        Re = st.R[active] * ev.tasks[0].error
        f_new = Re.pow(2).sum(dim=1)
        f0 = st.f_acc[active]
        lin = Vte * (1.0 - a[:, None] * q)
        change = (a[:, None] * q * Vte).norm(dim=1)  # ||R (e1_lin - e1)||
        dev = (Re - (st.V[active] @ lin.unsqueeze(-1)).squeeze(-1)).norm(dim=1)
        rho = torch.where(finite, dev / change.clamp_min(tiny), torch.full_like(f0, float("inf")))
        pred = (f0 - lin.pow(2).sum(dim=1)).clamp_min(0.0)
        ratio = torch.where(finite & (pred > 0), (f0 - f_new) / pred.clamp_min(tiny), torch.full_like(f0, -float("inf")))
        combined = (st.beta[active] > 0) & (st.d2[active].norm(dim=1) > 0)
        kappa = torch.where(combined, torch.full_like(f0, r.kappa_combined), torch.full_like(f0, r.kappa_primary))
        eta = torch.where(combined, torch.full_like(f0, r.eta_combined), torch.full_like(f0, r.eta_primary))
        good = (rho <= kappa) if r.test == "deviation" else (ratio >= eta)
        accept = new | (finite & good)
        status[active[new & ~finite]] = int(S.DIVERGED)
        accept &= finite

        acc = loop.accept(active, accept, z, ev)
        st.f_acc[acc] = f_new[accept]

        # ---- accepted samples: convergence, budget, next model
        go = loop.converge(acc, e1[accept], torch.ones_like(acc, dtype=torch.bool), settings)
        if go.any():
            sel = torch.nonzero(accept).flatten()[go]
            idx = acc[go]
            st.A[idx], st.V[idx], st.Vte[idx], st.eig[idx], step2, st.singular[idx] = adaptive_directions(
                [t.select(sel) for t in ev.tasks], st.g_secondary[idx], settings, st.R[idx], st.euclid[idx])
            if has_secondary:
                st.d2[idx] = step2
            first = new[accept][go]
            # grow alpha where the model was good (the deviation grows ~ alpha^2); Nielsen's update of mu
            k_acc, r_acc, rt_acc = kappa[accept][go], rho[accept][go], ratio[accept][go]
            grow = (0.8 * k_acc / r_acc.clamp_min(1e-300)).clamp(min=1.0, max=4.0)
            st.alpha[idx] = torch.where(first, torch.ones_like(k_acc), (grow * st.alpha[idx]).clamp(max=1.0))
            shrink = torch.where(torch.isfinite(rt_acc),
                                 (1.0 - (2.0 * rt_acc - 1.0) ** 3).clamp(min=r.mu_shrink, max=2.0),
                                 torch.ones_like(rt_acc))
            st.mu[idx] = torch.where(first, torch.full_like(k_acc, r.mu0), st.mu[idx] * shrink)
            st.mu[idx] = torch.where(st.singular[idx], st.mu[idx].clamp_min(r.mu_floor), st.mu[idx])
            st.nu[idx] = 2.0
            st.beta[idx] = torch.where(first, torch.ones_like(k_acc),
                                       (2.0 * st.beta[idx]).clamp(min=r.beta_min, max=1.0))

        # ---- rejected samples: shrink the secondary part first, then alpha, then raise the damping
        rej = ~accept & ~new
        if rej.any():
            ri = active[rej]
            b, a_r = st.beta[ri], st.alpha[ri]
            shrink_beta = has_secondary & (b > 0) & (st.d2[ri].norm(dim=1) > 0)
            st.beta[ri] = torch.where(shrink_beta, torch.where(b / 4 >= r.beta_min, b / 4, torch.zeros_like(b)),
                                      torch.zeros_like(b))
            r_rej = rho[rej]
            factor = torch.where(torch.isfinite(r_rej), 0.8 * kappa[rej] / r_rej.clamp_min(1e-300),
                                 torch.zeros_like(a_r))
            a_next = a_r * factor.clamp(min=0.1, max=0.5)
            by_alpha = ~shrink_beta & (a_next >= r.alpha_switch)
            by_mu = ~shrink_beta & ~by_alpha
            st.alpha[ri] = torch.where(by_alpha, a_next, a_r)
            raised = st.mu[ri].clamp_min(r.mu_floor) * st.nu[ri]
            st.mu[ri] = torch.where(by_mu, raised, st.mu[ri])
            st.nu[ri] = torch.where(by_mu, 2.0 * st.nu[ri], st.nu[ri])
            fail = (by_mu & (raised > r.mu_max)) | (by_alpha & (a_next < r.alpha_min))
            status[ri[fail & st.singular[ri]]] = int(S.SINGULAR)
            status[ri[fail & ~st.singular[ri]]] = int(S.MAX_ITER)

        # ---- fallback: a column-scaled search that failed or stalls restarts from lam0 with the Euclidean step
        if st.can_fall_back:
            sa = status[active]
            back = active[~st.euclid[active] & ((sa == int(S.SINGULAR)) | (sa == int(S.MAX_ITER))
                                                | ((sa == RUNNING) & (loop.evaluations[active] >= r.fallback_evals)))]
            back = back[loop.iterations[back] < settings.max_iter]
            if back.numel():
                st.euclid[back] = True
                status[back] = RUNNING
                loop.started[back] = False
                loop.lam[back] = problem.lam0[back]
                st.alpha[back], st.beta[back], st.mu[back], st.nu[back] = 1.0, 1.0, 0.0, 2.0
                loop.first_conv[back] = -1

        running = status[active] == RUNNING
        self._trials(loop, active[running])
        return running

    @staticmethod
    def _trials(loop, idx):
        """The next trial points ``lam + alpha d1(mu) + beta d2`` of the samples ``idx`` (``lam`` itself
        where the sample's first point is still to be evaluated)."""
        if idx.numel() == 0:
            return
        st = loop.rule_state
        tiny = torch.finfo(loop.lam.dtype).tiny
        m = st.mu[idx]
        w = st.Vte[idx] / (st.eig[idx] + m[:, None]).clamp_min(tiny)
        step1 = -(st.A[idx] @ w.unsqueeze(-1)).squeeze(-1)
        new = ~loop.started[idx]
        loop.trial[idx] = loop.lam[idx] + torch.where(new[:, None], torch.zeros_like(step1),
                                                      st.alpha[idx, None] * step1 + st.beta[idx, None] * st.d2[idx])


@dataclass
class _State:
    """Per-sample state of :class:`AdaptiveStep` (batch first): the primary model at the accepted
    ``lam`` (``A (B, d, s)``, ``V (B, s, s)``, ``Vte (B, s)``, ``eig (B, s)``: eigenvalues of
    ``Jt Jt^T``), the merit's row weights ``R (B, s)``, the secondary part ``d2 (B, d)``, the step
    controls ``mu, nu, alpha, beta (B,)``, the accepted merit ``f_acc (B,)``, whether the primary Gram
    was singular there, whether the sample restarted with the Euclidean step (``euclid``)."""

    A: torch.Tensor
    V: torch.Tensor
    Vte: torch.Tensor
    eig: torch.Tensor
    R: torch.Tensor
    d2: torch.Tensor
    mu: torch.Tensor
    nu: torch.Tensor
    alpha: torch.Tensor
    beta: torch.Tensor
    f_acc: torch.Tensor
    singular: torch.Tensor
    euclid: torch.Tensor
    g_secondary: torch.Tensor
    can_fall_back: bool


def column_transform(J1, settings, euclid=None):
    """``M (B, d, d)`` with ``lam = M lam_s``: the variables in which the primary step is a minimum-norm step.

    ``diag(1 / ||J1[:, j]||)`` (column scaling), ``L^{-T}`` with ``settings.metric = W = L L^T``, or the
    identity (``column_scaling=False``, or the samples ``euclid (B,)`` that fell back).
    """
    B, _, d = J1.shape
    if settings.metric is not None:
        W = torch.as_tensor(settings.metric, dtype=J1.dtype, device=J1.device)
        return torch.linalg.inv(torch.linalg.cholesky(0.5 * (W + W.T))).T.expand(B, d, d)
    cn = J1.norm(dim=1)  # (B, d) column norms
    C = torch.where(cn > 0, 1.0 / cn, torch.ones_like(cn)) if settings.column_scaling else torch.ones_like(cn)
    if euclid is not None:
        C = torch.where(euclid[:, None], torch.ones_like(C), C)
    return torch.diag_embed(C)


def adaptive_directions(evals, gains, settings, R, euclid=None):
    """The primary Gauss-Newton model and the secondary direction at the accepted point.

    ``R (B, s)``: fixed row weights of the merit ``||R e1||^2``.  The primary model uses
    ``Jt = R J1 M`` (:func:`column_transform`): ``Jt Jt^T = V diag(eig) V^T``.  The damped step is
    ``d1(mu) = -M Jt^T (Jt Jt^T + mu I)^{-1} R e1 = -A (Vte / (eig + mu))`` with ``A = M Jt^T V`` and
    ``Vte = V^T R e1``.

    Returns ``(A (B, d, s), V (B, s, s), Vte (B, s), eig (B, s), d2 (B, d) or None,
    primary_singular (B,))``; ``d2 = -sum_{i>=2} gamma_i (P_1 ... P_{i-1}) J_i# e_i``
    (in the null space of ``J1``; zero where the undamped Gram is singular).
    """
    kw = dict(damping=settings.damping, rcond=settings.rcond)
    J1, e1 = evals[0].jacobian, evals[0].error
    B, s, d = J1.shape
    M = column_transform(J1, settings, euclid)
    Jt = R[:, :, None] * (J1 @ M)
    eig, V = eigh(Jt @ Jt.transpose(-1, -2))
    eig = eig.clamp_min(0.0)
    A = M @ Jt.transpose(-1, -2) @ V
    Vte = (V.transpose(-1, -2) @ (R * e1).unsqueeze(-1)).squeeze(-1)
    Jp_s, singular = pinv(J1 @ M, rows=evals[0].active, **kw)
    if len(evals) == 1:
        return A, V, Vte, eig, None, singular
    if settings.metric is not None:
        step2, _ = priority_update(evals, gains, metric=settings.metric, **kw)
        return A, V, Vte, eig, -torch.where(singular[:, None], torch.zeros_like(step2), step2), singular
    Jp1 = M @ Jp_s  # (B, d, s): a right inverse of J1
    P = projector(J1, Jp1)
    step2 = torch.zeros(B, d, dtype=J1.dtype, device=J1.device)
    for i, ev in enumerate(evals[1:], start=1):
        Jp, _ = pinv(ev.jacobian, **kw)
        term = (P @ (Jp @ ev.error.unsqueeze(-1))).squeeze(-1)
        step2 = step2 + gains[:, i : i + 1] * term
        if i < len(evals) - 1:
            P = P @ projector(ev.jacobian, Jp)
    return A, V, Vte, eig, -torch.where(singular[:, None], torch.zeros_like(step2), step2), singular
