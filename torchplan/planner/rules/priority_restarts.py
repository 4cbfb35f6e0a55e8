"""The freeing and the restarts of the priority rule (:class:`~torchplan.planner.rules.priority.PriorityStep`).

A held search (the unweighted coefficients held at ``lam0``) that makes too little progress or stalls
has its held coefficients freed (:func:`free`: by default a restart from ``lam0``); a freed search that
stalls takes the next restart of ``fallback`` (:func:`fall_back`) or, with ``free_weight_start``, first
weighs the freed coefficients more (:func:`raise_weight`); with the flow options a slow or stalled held
search first runs a phase of fixed-gain steps (:func:`enter_flow`).  :func:`stall` decides among these
for a search whose step length fell below ``alpha_min``, :func:`check_progress` for a held search
judged too slow (``window``, ``progress``, ``free_after``); the module docstring of
:mod:`~torchplan.planner.rules.priority` states the rules.  Each function takes the rule, its
per-sample :class:`~torchplan.planner.rules.priority_parts.State` and the loop, and acts on the samples
``idx`` (indices into the batch).
"""
from __future__ import annotations

import torch

from ...result import Status
from ..loop import RUNNING
from .priority_step import model, trial

__all__ = ["free", "restart", "fall_back", "fresh", "enter_flow", "raise_weight", "stall", "check_progress"]


def free(rule, problem, st, loop, idx):
    """Free the held coefficients of the samples ``idx`` (restart from ``lam0``, or continue)."""
    st.freed[idx] = True
    st.freed_at[idx] = loop.evaluations[idx]
    st.lam_freed[idx] = loop.lam[idx]
    st.mu[idx] = 0.0
    st.reg_on[idx] = st.Hm[None, :] & (rule.secondary_free or rule.secondary_always)
    st.th_check[idx] = float("inf")
    if rule.restart_on_free:
        restart(st, loop, idx, problem.lam0[idx])
    else:
        fresh(rule, problem, st, loop, idx)


def restart(st, loop, idx, start):
    """The samples ``idx`` start a new search at ``start (k, d)``: its first point is accepted as it is, the
    step lengths are full and the Hessian is that of the objective there."""
    st.alpha[idx], st.beta[idx], st.mu[idx] = 1.0, 1.0, 0.0
    st.soc[idx] = False
    st.need_hessian[idx] = True
    st.th_check[idx] = float("inf")
    loop.started[idx] = False
    loop.lam[idx] = start
    loop.trial[idx] = start


def fall_back(rule, problem, st, loop, idx):
    """A freed search of the samples ``idx`` stalled: the next restart of ``fallback`` (``"continue"``: from the
    point where the held search was freed; ``"merit"``: from ``lam0`` with the merit test everywhere)."""
    k = st.fallbacks[idx]
    st.fallbacks[idx] += 1
    for i, kind in enumerate(rule.fallback):
        sub = idx[k == i]
        if sub.numel() == 0:
            continue
        st.merit[sub] = st.merit[sub] | (kind == "merit")
        restart(st, loop, sub, st.lam_freed[sub] if kind == "continue" else problem.lam0[sub])


def fresh(rule, problem, st, loop, idx):
    """A fresh step (full length) from the accepted points of the samples ``idx``."""
    st.alpha[idx], st.beta[idx] = 1.0, 1.0
    st.soc[idx] = False
    model(rule, problem, st, idx)
    trial(rule, problem, st, loop, idx)


def enter_flow(rule, problem, st, loop, idx):
    """Start a flow phase on the samples ``idx``: ``flow_steps`` steps ``flow_gain (p_n + p_t)``, all accepted."""
    st.flow[idx] = rule.flow_steps
    st.flows[idx] += 1
    st.mu[idx] = 0.0
    fresh(rule, problem, st, loop, idx)


def raise_weight(rule, problem, st, loop, idx):
    """A freed search of the samples ``idx`` still stalls / is slow: ``fw *= free_growth`` (at most
    ``free_weight``), continue from the accepted point with a fresh step length."""
    st.fw[idx] = (st.fw[idx] * rule.free_growth).clamp(max=rule.free_weight)
    st.th_check[idx] = float("inf")
    fresh(rule, problem, st, loop, idx)


def stall(rule, problem, st, loop, pi, status):
    """The samples ``pi`` whose trial was rejected (``st.alpha`` already shrunk): those whose step length fell
    below ``alpha_min`` enter a flow phase, are freed, weigh their freed coefficients more, fall back to their
    next restart or end ``max_iter`` (``status``, the loop's); returns the ``(len(pi),)`` bool of the stalled
    ones (the others take their next trial)."""
    stalled = st.alpha[pi] < rule.alpha_min
    if rule.flow_steps > 0:
        go_fl = stalled & ~st.freed[pi] & (st.flows[pi] < rule.flow_max)
        if go_fl.any():
            enter_flow(rule, problem, st, loop, pi[go_fl])
        stalled = stalled & ~go_fl
    fr = stalled & ~st.freed[pi] & bool(st.Hm.any())
    grow = stalled & st.freed[pi] & (st.fw[pi] < rule.free_weight) & bool(st.Hm.any())
    out = stalled & ~fr & ~grow
    if out.any():
        oi = pi[out]
        left = st.fallbacks[oi] < len(rule.fallback)
        status[oi[~left]] = int(Status.MAX_ITER)
        if left.any():
            fall_back(rule, problem, st, loop, oi[left])
    if fr.any():
        free(rule, problem, st, loop, pi[fr])
    if grow.any():
        raise_weight(rule, problem, st, loop, pi[grow])
    return stalled


def check_progress(rule, problem, st, loop, active, status):
    """The progress of the searches of the samples ``active`` after a pass: a running search that is slow
    (``theta`` not below ``progress`` times its value ``window`` evaluations before) or late (``free_after``
    evaluations since its start or its last flow phase) while the end point is not met first enters a flow
    phase (the flow options), else has its held coefficients freed; a freed one still slow weighs its freed
    coefficients more (``free_weight_start``)."""
    settings = problem.settings
    run_ = status[active] == RUNNING
    if rule.window > 0 or rule.free_after > 0:
        chk = run_ & (loop.evaluations[active] % max(rule.window, 1) == 0) if rule.window > 0 else torch.zeros_like(run_)
        slow = torch.zeros_like(run_)
        ci = active[chk]
        slow[chk] = st.th[ci] > rule.progress * st.th_check[ci]
        st.th_check[ci] = st.th[ci]
        late = ((loop.evaluations[active] - st.t0[active]) >= rule.free_after) if rule.free_after > 0 \
            else torch.zeros_like(run_)
        want = run_ & (late | slow) & loop.started[active] & ~st.soc[active] \
            & (loop.error_norm[active] > settings.tol) & (st.flow[active] == 0)
        if rule.flow_steps > 0:  # a slow held search first follows the fixed-gain flow for flow_steps evaluations
            go_fl = want & ~st.freed[active] & (st.flows[active] < rule.flow_max)
            if go_fl.any():
                enter_flow(rule, problem, st, loop, active[go_fl])
            want = want & ~go_fl
        if want.any() and bool(st.Hm.any()):
            fr_ = want & ~st.freed[active]
            if fr_.any():
                free(rule, problem, st, loop, active[fr_])
            if rule.free_weight_start is not None:  # a freed search still slow: the freed coefficients weigh more
                gr_ = want & ~fr_ & st.freed[active] & slow & (st.fw[active] < rule.free_weight)
                if gr_.any():
                    raise_weight(rule, problem, st, loop, active[gr_])
