"""A plan as a torch layer and replanning (``torchplan/planner/layer.py``)."""
from __future__ import annotations

import pathlib
import re
import subprocess
import sys

import pytest
import torch

import torchplan as tp
from torchplan.planner.rules.priority import PriorityStep
from torchplan.testing.problems import UNICYCLE_LAM0, reachable_unicycle

f64 = torch.float64
T = 4.0
INTEG = tp.Integrator(method="dop853", step_size=0.1)
DOC = pathlib.Path(__file__).resolve().parents[2] / "docs" / "sensitivity.md"


def _problem():
    basis, x0, _, target = reachable_unicycle(2, 5, T=T, integrator=INTEG)
    return basis, x0, target


def _plan(basis, x0, target, lam0, **kw):
    kw.setdefault("step", PriorityStep(stationarity_tol=1e-10))
    return tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(target), tp.ControlEnergyTask((1.0, 1.0))], x0, lam0, T,
                   integrator=INTEG, tol=kw.pop("tol", 1e-12), discretisation_tol=float("inf"), **kw)


def test_plan_returns_a_lam_with_a_grad_fn_only_when_an_input_requires_grad():
    basis, x0, target = _problem()
    lam0 = torch.tensor(UNICYCLE_LAM0, dtype=f64)
    plain = _plan(basis, x0, target, lam0)
    assert plain.lam.grad_fn is None
    res = _plan(basis, x0, target.clone().requires_grad_(True), lam0)
    assert res.lam.grad_fn is not None and torch.equal(res.lam.detach(), plain.lam)
    with torch.no_grad():
        assert _plan(basis, x0, target.clone().requires_grad_(True), lam0).lam.grad_fn is None


def test_gradcheck_through_the_plan_in_priority_mode():
    """``torch.autograd.gradcheck`` on ``(target, x0) -> lam*`` (B = 2, both inputs): the backward pass (the
    KKT sensitivity) against gradcheck's own central differences of re-solved plans (eps 1e-4, every solve
    from the same nearby start, tol 1e-12)."""
    basis, x0, target = _problem()
    start = _plan(basis, x0, target, torch.tensor(UNICYCLE_LAM0, dtype=f64)).lam

    def fn(t, x):
        return _plan(basis, x, t, start).lam

    assert torch.autograd.gradcheck(fn, (target.clone().requires_grad_(True), x0.clone().requires_grad_(True)),
                                    eps=1e-4, atol=1e-6, rtol=1e-4)


def test_a_shared_target_gets_the_batch_sum_and_a_failed_sample_poisons_only_its_own_gradient():
    basis, x0, target = _problem()
    lam0 = torch.tensor(UNICYCLE_LAM0, dtype=f64)
    t = target[0].clone().requires_grad_(True)  # (r,): one target for both samples
    res = _plan(basis, x0, t, lam0)
    g = torch.randn(2, basis.d, generator=torch.Generator().manual_seed(0), dtype=f64)
    (res.lam * g).sum().backward()
    S = res.sensitivity(wrt=("target",), hessian=False)  # what the backward pass computes: the target's alone
    assert torch.allclose(t.grad, sum(g[b] @ S.target[b] for b in range(2)), rtol=1e-10, atol=0)
    full = res.sensitivity()  # the whole Hessian by central differences: the same to the forward differences'
    ref = sum(g[b] @ full.target[b] for b in range(2))  # truncation (1.3e-6 relative here)
    assert float((t.grad - ref).norm()) <= 1e-5 * float(ref.norm())
    start = torch.stack([_plan(basis, x0, target, lam0).lam[0], lam0 + 9.0])  # sample 1 far, one iteration
    tb = target.clone().requires_grad_(True)
    bad = _plan(basis, x0, tb, start, max_iter=1)
    assert bad.converged.tolist() == [True, False], bad.status_labels()
    (bad.lam * g).sum().backward()
    assert torch.isfinite(tb.grad[0]).all() and torch.isnan(tb.grad[1]).all()


def test_replan_from_a_converged_plan_reaches_the_cold_start_plan_in_few_evaluations():
    """A target moved by 0.05, the default priority rule (stationarity 1e-6), tol 1e-10: the first-order
    prediction, one KKT Newton step and the priority rule's corrections need fewer evaluations than a cold start
    on every sample (17 and 4 against 29 and 9 here) and end at the cold start's KKT point (1e-5 relative, the
    stationarity tolerance's reach)."""
    basis, x0, target = _problem()
    lam0 = torch.tensor(UNICYCLE_LAM0, dtype=f64)
    res = _plan(basis, x0, target, lam0, step="priority", tol=1e-10)
    new = target + 0.05
    tasks = [tp.EndpointTask(new), tp.ControlEnergyTask((1.0, 1.0))]
    again = tp.replan(res, tasks)
    cold = _plan(basis, x0, new, lam0, step="priority", tol=1e-10)
    assert again.converged.all() and cold.converged.all()
    assert (again.evaluations < cold.evaluations).all(), (again.evaluations, cold.evaluations)
    assert float((again.lam - cold.lam).norm() / cold.lam.norm()) < 1e-5
    # reverse passes: the start's base pass and the whole Hessian's 2 d rows; no evaluation
    assert (again.info["sensitivity_evaluations"], again.info["sensitivity_reverse"]) == (0, 1 + 2 * basis.d)


def test_the_training_example_of_docs_sensitivity_runs():
    """docs/sensitivity.md's example: a target optimised by gradient descent through the plan."""
    (code,) = re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)[:1]
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    first, last = [float(v) for v in re.findall(r"loss ([0-9.e+-]+)", p.stdout)[::len(re.findall("loss", p.stdout)) - 1]]
    assert last < 0.01 * first, p.stdout
