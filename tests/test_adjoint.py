"""The plan's vector-Jacobian products, the layer's backward pass (``torchplan/adjoint.py``), against the explicit
sensitivity contracted with the same gradient (all its start columns from central differences of exact
Jacobians, the pose symmetry switched off; held to re-solved plans in ``tests/test_sensitivity.py``)."""
from __future__ import annotations

import pytest
import torch

import torchplan as tp
from torchplan.adjoint import plan_vjp
from tests.test_sensitivity import _uni_plan, _uni_problem

f64 = torch.float64


def _rows_rel(a, b):
    """``(B,)``: per-sample relative differences."""
    return (a - b).norm(dim=1) / b.norm(dim=1)


def _contracted(S, g):
    return ((S.target.transpose(1, 2) @ g[..., None]).squeeze(-1), (S.x0.transpose(1, 2) @ g[..., None]).squeeze(-1))


def _ship_batch(variant, mode):
    """Three ship plans: the paper's case and two other targets (one batch)."""
    tgt = torch.tensor([[2000.0, 3500.0, -2.0943951], [1500.0, 2500.0, -1.5], [2500.0, 3000.0, -2.5]], dtype=f64)
    return tp.ShipProblem(variant=variant, target=tgt).solve(mode)


def _without_reverse_kernel(m):
    """Make the sensitivity and the backward pass take their difference routes (no reverse kernel)."""
    import torchplan.adjoint
    import torchplan.sensitivity

    for mod in (torchplan.adjoint, torchplan.sensitivity):
        m.setattr(mod, "reverse_kernel_available", lambda *a, **k: "switched off by the test")


@pytest.mark.parametrize("route", ["reverse", "differences"])
@pytest.mark.parametrize("case", ["unicycle", "paper", "son-nomoto", "son-nomoto without the symmetry"])
@pytest.mark.parametrize("mode", ["priority", "single"])
def test_the_vector_jacobian_products_match_the_contracted_sensitivity(case, mode, route, monkeypatch):
    """``S_target^T g`` and ``S_x0^T g`` for a random ``g``, against the whole sensitivity contracted with it:
    single mode to 1e-8 (the same ``J1^#``; the start's gradient from central differences of end points),
    priority mode to 1e-5 (the reduced Hessian along ``Z`` by forward differences, 1e-9 to 1e-6 here; the
    start's gradient by forward differences of exact Jacobians, 1e-8 to 3e-6 here).  The start's pose comes in
    closed form from the planar symmetry (``planar_pose``): the unicycle's start is all pose, the ship's
    velocities are differenced; without the symmetry every component is.  What it cost per sample, route
    ``"differences"``: in priority mode the sensitivity's ``q = |W| - r`` evaluations, and ``c + 1`` for the
    ``c`` differenced components (none without any); in single mode ``2 c`` state-only rollouts; against the
    whole ``S_x0``'s ``1 + 2 c (+ q)`` (the same symmetry).  Route ``"reverse"`` (the generated reverse kernel,
    the default where it runs): no evaluation, ``q + 1`` reverse passes in priority mode (the whole start's
    gradient, pose included, from them), one in single mode."""
    if route == "differences":
        _without_reverse_kernel(monkeypatch)
    if case == "unicycle":
        basis, x0, target, lam0 = _uni_problem()
        res = _uni_plan(basis, x0, target, lam0, mode)
    else:
        if case.endswith("without the symmetry"):
            monkeypatch.setattr(tp.ContainerShip, "planar_pose", None)
        res = _ship_batch(case.split()[0], mode)
    assert res.converged.all(), res.status_labels()
    S = res.sensitivity(hessian=False)
    with monkeypatch.context() as m:  # the reference: every start column by central differences of evaluations
        m.setattr(type(res.info["system"]), "planar_pose", None)
        _without_reverse_kernel(m)
        ref = res.sensitivity(hessian=False)
    g = torch.randn(res.lam.shape, dtype=f64, generator=torch.Generator().manual_seed(3))
    ref_t, ref_x = _contracted(ref, g)
    vjp = plan_vjp(res, g)
    assert vjp.valid.all() and vjp.reason == S.reason
    n = res.x_T.shape[1]
    c = n if "without" in case else n - 3
    # the route's whole S_x0 (the closed form of the pose, or reverse passes) against differences
    assert float(_rows_rel(_contracted(S, g)[1], ref_x).max()) <= (1e-8 if route == "differences" else 1e-6)
    # single mode, route "reverse": the reverse pass is exact to rounding (tests/integrate/test_reverse.py); the
    # reference's central differences are not (the ship's yaw-rate column: 1e-8 to 3e-7 here)
    tol = 1e-5 if mode == "priority" else 1e-8 if route == "differences" else 1e-6
    # the same sensitivity; priority mode's reverse route takes H Z's forward differences from reverse passes
    # (the same steps, other rounding: 1e-8 to 2e-7 here)
    tol_t = 1e-5 if mode == "priority" and route == "reverse" else 1e-12
    assert float(_rows_rel(vjp.target, ref_t).max()) <= tol_t
    assert float(_rows_rel(vjp.x0, ref_x).max()) <= tol
    rev = route == "reverse"
    if mode == "priority":
        q = int(torch.as_tensor(res.info["secondary_objective"]["weighted"]).sum()) - res.y_T.shape[1]
        if rev:
            assert (vjp.evaluations, vjp.rollouts, vjp.reverse) == (0, 0, q + 1)
        else:
            assert (vjp.evaluations, vjp.rollouts, vjp.reverse) == (q + (c + 1 if c else 0), 0, 0)
        assert (S.evaluations, S.reverse) == ((0, 1 + q) if rev else (1 + 2 * c + q, 0))  # the whole S_x0
    else:
        assert (vjp.evaluations, vjp.rollouts, vjp.reverse) == ((0, 0, 1) if rev else (0, 2 * c, 0))
        assert (S.evaluations, S.reverse) == ((0, 1) if rev else (1 + 2 * c, 0))
    alone = res.vjp(g, start=False)  # the PlanResult method: the same function
    assert alone.x0 is None and torch.equal(alone.target, plan_vjp(res, g, start=False).target)
    # without the start, H Z by one evaluation (cheaper than q + 1 reverse passes): the same rows to tol_t
    assert float(_rows_rel(alone.target, vjp.target).max()) <= tol_t


def test_the_layer_backward_is_the_vector_jacobian_product():
    """``loss(plan(target, x0)).backward()`` gives ``plan_vjp``'s rows (the ship, priority mode, per-sample
    ``x0`` and targets)."""
    tgt = torch.tensor([[2000.0, 3500.0, -2.0943951], [1500.0, 2500.0, -1.5]], dtype=f64)
    x0 = torch.tensor([[0.0, 0.0, 0.0, 2.0, 0.0, 0.0], [10.0, -5.0, 0.1, 2.0, 0.0, 0.0]], dtype=f64)
    prob = tp.ShipProblem(variant="son-nomoto", target=tgt.clone().requires_grad_(True),
                          x0=x0.clone().requires_grad_(True))
    res = prob.solve("priority")
    assert res.converged.all() and res.lam.grad_fn is not None
    w = torch.tensor([[1.0, -2.0, 3.0, 0.5, -1.0], [0.0, 1.0, 0.0, 2.0, 1.0]], dtype=f64)
    (res.lam * w).sum().backward()
    vjp = plan_vjp(res, w)
    assert torch.equal(prob.target.grad, vjp.target) and torch.equal(prob.x0.grad, vjp.x0)


def test_a_sample_without_a_plan_gets_nan_rows_and_a_bad_gradient_is_refused():
    """A sample stopped by its budget: NaN rows, the sensitivity's reason; the others finite.  A gradient of the
    wrong shape: a ValueError naming ``grad``."""
    basis, x0, target, lam0 = _uni_problem()
    start = _uni_plan(basis, x0, target, lam0, "single").lam
    start[1] = lam0 + 3.0
    res = _uni_plan(basis, x0, target, start, "single", max_iter=2)
    conv = res.converged
    assert conv.any() and not conv.all(), res.status_labels()
    vjp = plan_vjp(res, torch.ones_like(res.lam))
    assert torch.equal(vjp.valid, conv)
    for b in range(len(res)):
        finite = bool(torch.isfinite(vjp.target[b]).all() and torch.isfinite(vjp.x0[b]).all())
        assert finite == bool(conv[b])
        assert (vjp.reason[b] is None) == bool(conv[b])
    with pytest.raises(ValueError, match=r"grad: expected \(3, \d+\)"):
        plan_vjp(res, torch.ones(2, res.lam.shape[1], dtype=f64))
