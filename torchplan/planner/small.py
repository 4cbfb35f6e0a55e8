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

The pieces: the per-sample state and the helpers the rules share in ``planner/small_state.py``, the
adaptive rule in ``planner/small_adaptive.py``, the priority rule in ``planner/small_priority.py``;
here the fixed rule, what the path serves (:func:`eligible`) and its loop.
"""
from __future__ import annotations

import numpy as np
import torch

from ..tasks import ControlEnergyTask, EndpointTask
from . import small_priority
from .loop import LoopState
from .rules.adaptive import AdaptiveStep
from .rules.fixed import FixedStep
from .settings import IterationState
from .small_adaptive import _Adaptive
from .small_state import _DIVERGED, _SINGULAR, _Eval, _pinv, _Small

__all__ = ["SMALL_BATCH", "small_batch_loop", "eligible"]

#: batches of at most this many samples take the small-batch path (0: never).  Its cost per pass grows
#: with the active samples, the batched rules' hardly does: on the ship (one core) the fixed rule breaks
#: even near B = 16, the adaptive rule (whose slowest sample keeps a batch iterating) later still
SMALL_BATCH = 8


def eligible(problem, rule, progress: bool = False) -> bool:
    """Whether :func:`small_batch_loop` serves this solve (module docstring)."""
    s = problem.settings
    tasks = problem.tasks
    return (0 < problem.B <= SMALL_BATCH and not progress
            and (type(rule) in (FixedStep, AdaptiveStep) or small_priority.serves(rule))
            and problem.x0.device.type == "cpu" and problem.x0.dtype == torch.float64
            and problem.lam0.dtype == torch.float64 and s.metric is None and s.jacobian == "variational"
            and type(tasks[0]) is EndpointTask and all(type(t) is ControlEnergyTask for t in tasks[1:])
            and not (problem.x0.requires_grad or problem.lam0.requires_grad) and problem.hessian0 is None)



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
