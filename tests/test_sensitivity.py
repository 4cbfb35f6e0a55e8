"""The sensitivity of a converged plan (``torchplan/sensitivity.py``) against closed forms, finite
differences of re-solved plans and reverse-mode autograd."""
from __future__ import annotations

import dataclasses
import math

import pytest
import torch

import torchplan as tp
import torchplan.sensitivity
from torchplan.planner.rules.priority import PriorityStep
from torchplan.sensitivity import differenced, endpoint_derivatives
from torchplan.testing.problems import reachable_unicycle
from tests.planner.test_priority_rule import Linear

f64 = torch.float64

#: the two routes of the derivatives (endpoint_derivatives): reverse passes (the default where the generated
#: reverse kernel runs) and evaluations (elsewhere: the reverse kernel switched off here)
ROUTES = ["reverse", "forward"]


def _route(monkeypatch, route):
    if route == "forward":
        monkeypatch.setattr(torchplan.sensitivity, "reverse_kernel_available", lambda *a, **k: "switched off")


def _rel(a, b):
    return float((a - b).norm() / b.norm())


# --- a linear-quadratic problem: the closed form -------------------------------------------------------------

LQ_T = 2.0
LQ_BASIS = tp.FourierBasis(2, 2, omega=2 * math.pi / LQ_T)
LQ_INTEG = tp.Integrator(step_size=0.05)
LQ_SIGMA = (0.0, 1.0)  # u1's coefficients held, u2's weighed


def _lq_plan(x0, target, mode):
    tasks = [tp.EndpointTask(target)] + ([tp.ControlEnergyTask(LQ_SIGMA)] if mode == "priority" else [])
    lam0 = torch.tensor([0.2, 0.1, -0.3, 0.05, 0.0] + [0.0] * 5, dtype=f64)
    return tp.plan(Linear(a=1.0, c=0.5, k=1.5, z=0.2), LQ_BASIS, tasks, x0, lam0, LQ_T, integrator=LQ_INTEG,
                   tol=1e-11, discretisation_tol=float("inf"),
                   **({"gains": (1.0,), "column_scaling": False} if mode == "single" else {}))


@pytest.mark.parametrize("route", ROUTES)
@pytest.mark.parametrize("mode", ["priority", "single"])
def test_linear_quadratic_sensitivity_is_the_closed_form(mode, route, monkeypatch):
    """The discrete end point is ``y = y0 + Phi x0 + A lam`` exactly.  Priority: ``lam_W* = Q_WW^-1 A_W^T
    (A_W Q_WW^-1 A_W^T)^-1 (y_d - Phi x0 - A_H lam_H)``, so ``dlam_W/dy_d = Q_WW^-1 A_W^T (...)^-1``,
    ``dlam_W/dx0 = -dlam_W/dy_d Phi``, ``dlam_H = 0``.  Single: the Moore-Penrose ``A^+`` and ``-A^+ Phi``.
    Single mode without column scaling (Euclidean metric).  Tolerance 1e-8 relative (differences of an affine
    map: rounding only).  Both routes; what each costs per sample."""
    _route(monkeypatch, route)
    system = Linear(a=1.0, c=0.5, k=1.5, z=0.2)
    x0 = torch.tensor([[0.3, -0.2], [0.0, 0.1]], dtype=f64)
    target = torch.tensor([[1.0, 0.5], [-0.4, 1.2]], dtype=f64)
    res = _lq_plan(x0, target, mode)
    assert res.converged.all(), res.status_labels()
    S = res.sensitivity()
    assert S.valid.all() and S.mode == [mode] * 2 and S.reason == [None, None]
    zero = torch.zeros(1, LQ_BASIS.d, dtype=f64)
    ep = lambda x: tp.endpoint_jacobian(system, LQ_BASIS, x, zero, LQ_T, integrator=LQ_INTEG)  # noqa: E731
    A = ep(torch.zeros(1, 2, dtype=f64)).J[0]
    Phi = torch.stack([ep(torch.eye(2, dtype=f64)[j:j + 1]).y[0] - ep(torch.zeros(1, 2, dtype=f64)).y[0]
                       for j in range(2)], dim=1)
    if mode == "priority":
        Q = LQ_BASIS.gram(LQ_SIGMA, LQ_T)
        W = Q.abs().sum(1) > 0
        Qi_AT = torch.linalg.solve(Q[W][:, W], A[:, W].T)
        dW = Qi_AT @ torch.linalg.inv(A[:, W] @ Qi_AT)
        d_target = torch.zeros(LQ_BASIS.d, 2, dtype=f64)
        d_target[W] = dW
    else:
        d_target = torch.linalg.pinv(A)
    for b in range(2):
        assert _rel(S.target[b], d_target) < 1e-8
        assert _rel(S.x0[b], -d_target @ Phi) < 1e-8
    rev = route == "reverse"
    w = int(W.sum()) if mode == "priority" else 0
    assert (S.evaluations, S.reverse) == ((0, 1 + 2 * w) if rev else (1 + 2 * 2 + 2 * w, 0))
    if mode == "priority":  # the null-space path: H Z by forward differences along the q = |W| - r directions
        N = res.sensitivity(hessian=False)
        assert N.hessian is None
        assert (N.evaluations, N.reverse) == ((0, 1 + w - 2) if rev else (1 + 2 * 2 + (w - 2), 0))
        for b in range(2):
            assert _rel(N.target[b], d_target) < 1e-8 and _rel(N.x0[b], -d_target @ Phi) < 1e-8
        K = tp.plan_sensitivity(res, hessian=False, kkt=True)
        assert ("Jx_reverse" in K.kkt) == rev
        if rev:  # the whole dy/dx0 (C = I) from the base's pass
            assert _rel(K.kkt["Jx_reverse"][0], Phi) < 1e-12


# --- nonlinear systems: central differences of plans re-solved from the converged plan -----------------------

UNI_T = 4.0
UNI_INTEG = tp.Integrator(method="dop853", step_size=0.1)


def _uni_problem():
    basis, x0, lam_star, target = reachable_unicycle(3, 5, T=UNI_T, integrator=UNI_INTEG)
    return basis, x0, target, torch.tensor(tp.testing.problems.UNICYCLE_LAM0, dtype=f64)


def _uni_plan(basis, x0, target, lam0, mode, **kw):
    tasks = [tp.EndpointTask(target)] + ([tp.ControlEnergyTask((1.0, 1.0))] if mode == "priority" else [])
    return tp.plan(tp.Unicycle(), basis, tasks, x0, lam0, UNI_T, integrator=UNI_INTEG, tol=1e-11,
                   discretisation_tol=float("inf"),
                   **({"step": PriorityStep(stationarity_tol=1e-9)} if mode == "priority" else {"gains": (1.0,)}),
                   **kw)


def _solved(res) -> bool:
    """Every sample meets the end point, and the stationarity to 1e-8 where one is measured (a priority
    re-solve from a nearby plan can stall just above its 1e-9: ``secondary_unmet``)."""
    st = res.info.get("stationarity")
    ok = res.error_norm <= 1e-10
    return bool((ok if st is None else ok & (st <= 1e-8)).all())


def _central(solve, p, h, k):
    """``(plan(p + h e_k) - plan(p - h e_k)) / 2h`` per sample (``p (B, s)``)."""
    e = torch.zeros_like(p)
    e[:, k] = h
    plus, minus = solve(p + e), solve(p - e)
    assert _solved(plus) and _solved(minus), (plus.status_labels(), minus.status_labels())
    return (plus.lam - minus.lam) / (2 * h)


@pytest.mark.parametrize("route", ROUTES)
@pytest.mark.parametrize("mode", ["priority", "single"])
def test_unicycle_sensitivity_matches_differences_of_re_solved_plans(mode, route, monkeypatch):
    """Both modes, both routes, the target's and the start's three directions, three samples: <= 1e-5 relative
    against central differences (h = 1e-3) of plans re-solved from the converged plan at tol 1e-11
    (stationarity 1e-9)."""
    _route(monkeypatch, route)
    basis, x0, target, lam0 = _uni_problem()
    res = _uni_plan(basis, x0, target, lam0, mode)
    assert res.converged.all(), res.status_labels()
    S = res.sensitivity()
    assert S.valid.all() and set(S.mode) == {mode}
    for k in range(3):
        fd_t = _central(lambda t: _uni_plan(basis, x0, t, res.lam, mode), target, 1e-3, k)
        fd_x = _central(lambda x: _uni_plan(basis, x, target, res.lam, mode), x0, 1e-3, k)
        for b in range(3):
            errs = (_rel(S.target[b, :, k], fd_t[b]), _rel(S.x0[b, :, k], fd_x[b]))
            assert max(errs) < 1e-5, (k, b, errs)


@pytest.mark.parametrize("route", ROUTES)
@pytest.mark.parametrize("variant", ["unicycle", "paper", "son-nomoto"])
def test_the_null_space_path_matches_the_whole_hessian(variant, route, monkeypatch):
    """Priority mode, ``hessian=False`` (``H Z`` by forward differences along the null directions of ``J_W``):
    both sensitivities within 1e-6 relative of the whole-Hessian path (forward differences: 3e-7 on the unicycle, 2e-9 to 3e-8 on the ship), at
    ``q`` instead of ``2 |W|`` evaluations for the Hessian (the ship: 1 instead of 8), or on the reverse route
    ``q + 1`` reverse passes instead of ``2 |W|``; the other route's rows within 1e-6 too."""
    _route(monkeypatch, route)
    if variant == "unicycle":
        basis, x0, target, lam0 = _uni_problem()
        res = _uni_plan(basis, x0, target, lam0, "priority")
    else:
        res = tp.paper_problem(variant).solve("priority")
    assert res.converged.all()
    full, cheap = res.sensitivity(), res.sensitivity(hessian=False)
    r = res.y_T.shape[1]
    w = int(torch.as_tensor(res.info["secondary_objective"]["weighted"]).sum())
    assert cheap.valid.all() and cheap.hessian is None
    c = differenced(res.info["system"])  # the start's components differenced: n less the pose (planar_pose)
    assert c == (0 if variant == "unicycle" else 3)
    alone = res.sensitivity(hessian=False, wrt=("target",))  # the plan's own J (info["jacobian"]) serves
    if route == "forward":
        assert full.evaluations == 1 + 2 * c + 2 * w and cheap.evaluations == 1 + 2 * c + (w - r)
        assert (alone.evaluations, alone.reverse) == (w - r, 0)
    else:  # the start's columns from the base pass; the rows' passes give the mixed term too
        assert (full.evaluations, full.reverse) == (0, 1 + 2 * w) and (cheap.evaluations, cheap.reverse) == (0, 1 + w - r)
        # the target alone along the directions: q evaluations, cheaper than q + 1 passes (kkt=True takes the passes)
        assert (alone.evaluations, alone.reverse) == (w - r, 0)
        adj = tp.plan_sensitivity(res, hessian=False, wrt=("target",), kkt=True)
        assert (adj.evaluations, adj.reverse) == (0, 1 + w - r) and _rel(adj.target, alone.target) < 1e-6
    assert _rel(cheap.target, full.target) < 1e-6 and _rel(cheap.x0, full.x0) < 1e-6
    assert _rel(alone.target, full.target) < 1e-6 and _rel(alone.target, cheap.target) < 1e-6
    if route == "reverse":  # the other route: the same rows
        with pytest.MonkeyPatch.context() as m:
            _route(m, "forward")
            other = res.sensitivity()
    else:
        monkeypatch.undo()
        other = res.sensitivity()
        assert other.reverse > 0
    assert _rel(other.target, full.target) < 1e-6 and _rel(other.x0, full.x0) < 1e-6


@pytest.mark.parametrize("mode", ["priority", "single"])
def test_the_target_alone_skips_the_starts_evaluations_and_gives_the_same_rows(mode):
    """``wrt=("target",)``: the same ``dlam/d y_d`` to rounding (another batch of the same kernel, the planner's
    own Jacobian at the plan), ``x0`` None, ``2 n + 1`` fewer evaluations per sample; a prediction that asks for
    a start's move is refused."""
    basis, x0, target, lam0 = _uni_problem()
    res = _uni_plan(basis, x0, target, lam0, mode)
    full, alone = res.sensitivity(), res.sensitivity(wrt=("target",))
    assert alone.x0 is None and alone.valid.all()
    # the start's base pass (the reverse route: the plan's own Jacobian, info["jacobian"], serves the rest)
    assert (full.evaluations, full.reverse) == (alone.evaluations, alone.reverse + 1) == (0, alone.reverse + 1)
    assert _rel(alone.target, full.target) <= 1e-12
    if mode == "priority":
        assert _rel(alone.hessian, full.hessian) <= 1e-12
    with pytest.raises(ValueError, match=r"d_x0: this sensitivity was computed with wrt=\('target',\)"):
        alone.predict(res.lam, d_x0=torch.zeros(x0.shape[1], dtype=f64))
    with pytest.raises(ValueError, match="wrt: expected"):
        res.sensitivity(wrt=("x0",))


@pytest.mark.parametrize("symmetry", [True, False])
def test_differences_of_exact_jacobians_match_reverse_mode_autograd(symmetry, monkeypatch):
    """The default second derivatives (central differences of kernel Jacobians) against autograd through an
    eager rollout, on the unicycle: J, dy/dx0, the Lagrangian Hessian rows and the mixed terms to 1e-7; the
    start's columns in closed form from the planar symmetry (the unicycle's start is all pose), and without it
    by differences."""
    if not symmetry:
        monkeypatch.setattr(tp.Unicycle, "planar_pose", None)
    basis, x0, target, lam0 = _uni_problem()
    lam = lam0 + 0.3 * torch.randn(3, basis.d, generator=torch.Generator().manual_seed(1), dtype=f64)
    nu = torch.tensor([[1.0, -2.0, 0.5], [0.3, 0.2, -1.0], [2.0, 0.0, 1.0]], dtype=f64)
    rows = torch.tensor([0, 2, 3, 5])
    kw = dict(integrator=tp.Integrator(method="dop853", step_size=0.4), nu=nu, rows=rows)
    a = endpoint_derivatives(tp.Unicycle(), basis, x0, lam, UNI_T, method="differences", **kw)
    b = endpoint_derivatives(tp.Unicycle(), basis, x0, lam, UNI_T, method="autograd", **kw)
    assert a["route"] == "forward"  # no known Jacobian: evaluations
    for key in ("y", "J", "Jx", "hess", "mixed"):
        assert _rel(a[key], b[key]) < 1e-7, key
    # the reverse route (a known Jacobian): reverse passes, dy/dx0 exact to rounding, the rest to 1e-7
    c = endpoint_derivatives(tp.Unicycle(), basis, x0, lam, UNI_T, method="differences", base_J=b["J"], **kw)
    assert c["route"] == "reverse" and (c["evaluations"], c["reverse"]) == (0, 1 + 2 * rows.numel())
    assert _rel(c["Jx"], b["Jx"]) < 1e-12
    for key in ("y", "hess", "mixed"):
        assert _rel(c[key], b[key]) < 1e-7, key


SHIP_INTEG = tp.Integrator(method="dop853", step_size=15.0)


@pytest.mark.parametrize("variant", ["paper", "son-nomoto"])
def test_ship_priority_sensitivity_matches_differences_of_re_solved_plans(variant):
    """The paper's problem (priority mode, thrust held): the target's three directions and the start's heading,
    surge and yaw rate, <= 1e-5 relative against central differences of plans re-solved from the plan (tol
    1e-11, the plan's own step); the held thrust coefficient's row is exactly 0."""
    ship = tp.paper_problem(variant=variant)
    solve = lambda q: q.solve(tol=1e-11, integrator=SHIP_INTEG, discretisation_tol=float("inf"))  # noqa: E731
    res = solve(ship)
    assert res.converged.all(), res.status_labels()
    S = res.sensitivity()
    assert S.valid.all() and S.mode == ["priority"]
    assert (S.target[0, 0] == 0).all() and (S.x0[0, 0] == 0).all()
    lam = tuple(res.lam[0].tolist())
    tgt = torch.tensor([ship.target], dtype=f64)
    x0 = torch.tensor([ship.x0], dtype=f64)
    for k, h in ((0, 0.5), (1, 0.5), (2, 1e-4)):
        fd = _central(lambda t: solve(dataclasses.replace(ship, target=tuple(t[0].tolist()), lam0=lam)), tgt, h, k)
        assert _rel(S.target[0, :, k], fd[0]) < 1e-5, k
    for k, h in ((2, 1e-4), (3, 1e-3), (5, 1e-6)):
        fd = _central(lambda x: solve(dataclasses.replace(ship, x0=tuple(x[0].tolist()), lam0=lam)), x0, h, k)
        assert _rel(S.x0[0, :, k], fd[0]) < 1e-5, k


def test_samples_without_a_plan_get_nan_and_a_reason():
    """A sample stopped by its budget: NaN rows and a reason naming its status; the others unaffected."""
    basis, x0, target, lam0 = _uni_problem()
    start = _uni_plan(basis, x0, target, lam0, "single").lam  # samples 0 and 2 start at their plans
    start[1] = lam0 + 3.0  # far: not converged in 2 iterations
    res = _uni_plan(basis, x0, target, start, "single", max_iter=2)
    conv = res.converged
    assert conv.any() and not conv.all(), res.status_labels()
    S = res.sensitivity()
    for b in range(3):
        if conv[b]:
            assert S.valid[b] and S.reason[b] is None and torch.isfinite(S.target[b]).all()
        else:
            assert not S.valid[b] and "only a converged plan" in S.reason[b] and torch.isnan(S.target[b]).all()


HC_T = 20.0
HC_BASIS = tp.FourierBasis(2, (1, 2), omega=2 * math.pi / HC_T)
HC_INTEG = tp.Integrator(method="dop853", step_size=0.5)


def _hc_plan(x0, target, lam0, mode):
    tasks = [tp.EndpointTask(target)] + ([tp.ControlEnergyTask((1.0, 1.0))] if mode == "priority" else [])
    return tp.plan(tp.Hovercraft(), HC_BASIS, tasks, x0, lam0, HC_T, integrator=HC_INTEG, tol=1e-11,
                   discretisation_tol=float("inf"),
                   **({"step": PriorityStep(stationarity_tol=1e-9)} if mode == "priority" else {"gains": (1.0,)}))


@pytest.mark.parametrize("route", ROUTES)
@pytest.mark.parametrize("mode", ["priority", "single"])
def test_hovercraft_sensitivity_matches_differences_of_re_solved_plans(mode, route, monkeypatch):
    """The hovercraft (pose output, two samples): the target's three directions and the start's surge, <= 1e-5
    relative against Richardson-extrapolated central differences (h = 2e-3 and 1e-3: truncation O(h^4); a
    plain h = 1e-3 difference is off by 3e-5 on the surge, O(h^2)) of plans re-solved from the converged plan.
    Both routes."""
    _route(monkeypatch, route)
    gen = torch.Generator().manual_seed(4)
    x0 = torch.tensor([[0.0, 0.0, 0.1, 0.5, 0.1, 0.05], [0.2, -0.1, 0.0, 0.3, 0.0, 0.0]], dtype=f64)
    lam_true = 0.3 * torch.randn(2, HC_BASIS.d, generator=gen, dtype=f64)
    target = tp.endpoint_map(tp.Hovercraft(), HC_BASIS, x0, lam_true, HC_T, integrator=HC_INTEG)
    res = _hc_plan(x0, target, lam_true + 0.05 * torch.randn(2, HC_BASIS.d, generator=gen, dtype=f64), mode)
    assert res.converged.all(), res.status_labels()
    S = res.sensitivity()
    assert S.valid.all() and set(S.mode) == {mode}
    def richardson(solve, p, k):
        return (4 * _central(solve, p, 1e-3, k) - _central(solve, p, 2e-3, k)) / 3

    for k in range(3):
        fd = richardson(lambda t: _hc_plan(x0, t, res.lam, mode), target, k)
        for b in range(2):
            assert _rel(S.target[b, :, k], fd[b]) < 1e-5, (k, b)
    fd = richardson(lambda x: _hc_plan(x, target, res.lam, mode), x0, 3)
    for b in range(2):
        assert _rel(S.x0[b, :, 3], fd[b]) < 1e-5, b


@pytest.mark.parametrize("case", ["unicycle-single", "unicycle-priority", "ship-priority"])
def test_horizon_sensitivity_matches_differences_of_re_solved_plans(case):
    """``wrt=("target", "T")``: ``dlam*/dT`` against Richardson-extrapolated central differences (h = 2.5e-4 T and
    h / 2) of plans re-solved at ``T +- h`` on the same number of steps, from the converged plan: <= 1e-5
    relative.  A plain central difference is off by its h^2 truncation (falling as h^2: on the ship 1.9e-4,
    4.7e-5, 1.2e-5 at h = 2e-3, 1e-3, 5e-4 T; in single mode 6e-4 at h = 2.5e-4 T).  The basis is held (a Fourier
    basis keeps its ``omega``); 2 more evaluations per sample."""
    if case.startswith("unicycle"):
        mode = case.split("-")[1]
        basis, x0, target, lam0 = _uni_problem()
        res = _uni_plan(basis, x0, target, lam0, mode)
        T, steps = UNI_T, round(UNI_T / 0.1)

        def solve(Th):
            tasks = [tp.EndpointTask(target)] + ([tp.ControlEnergyTask((1.0, 1.0))] if mode == "priority" else [])
            return tp.plan(tp.Unicycle(), basis, tasks, x0, res.lam, Th, settings=res.info["settings"].replace(
                integrator=tp.Integrator(method="dop853", step_size=Th / steps)))
    else:
        ship = tp.paper_problem("paper")
        res = ship.solve("priority", step=PriorityStep(stationarity_tol=1e-9), tol=1e-10,
                         discretisation_tol=float("inf"), integrator=tp.Integrator(method="dop853", step_size=15.0))
        T, steps = ship.T, 100

        def solve(Th):
            return tp.plan(ship.system, ship.basis, ship.tasks("priority"), torch.tensor(ship.x0, dtype=f64), res.lam, Th,
                           settings=res.info["settings"].replace(integrator=tp.Integrator(method="dop853",
                                                                                         step_size=Th / steps)))
    assert res.converged.all()
    S = res.sensitivity(wrt=("target", "T"))
    plain = res.sensitivity(wrt=("target",))
    assert S.valid.all() and S.x0 is None and S.evaluations == plain.evaluations + 2
    def central(h):
        plus, minus = solve(T + h), solve(T - h)
        assert _solved(plus) and _solved(minus), (plus.status_labels(), minus.status_labels())
        return (plus.lam - minus.lam) / (2 * h)

    h = 2.5e-4 * T  # smaller steps meet the re-solves' stationarity tolerance / h
    fd = (4 * central(h / 2) - central(h)) / 3  # Richardson: the h^2 truncation cancels
    for b in range(len(res)):
        assert _rel(S.T[b], fd[b]) < 1e-5, (b, _rel(S.T[b], fd[b]))
    assert torch.allclose(S.predict(res.lam, d_T=h), res.lam + h * S.T)
    with pytest.raises(ValueError, match="d_T: this sensitivity was computed without the horizon"):
        plain.predict(res.lam, d_T=1.0)


def _ship_free_point():
    """The paper's son-nomoto plan (priority mode) and its position at t = 750 s."""
    free = tp.paper_problem("son-nomoto").solve("priority")
    p = free.trajectory(torch.tensor([750.0], dtype=f64)).x[0, 1, :2].tolist()
    return free, p


def test_a_plan_whose_hard_constraints_are_inactive_has_the_sensitivity_of_the_plan_without_them():
    """The paper's son-nomoto case, priority mode.  A loose rudder bound (0.5 rad; the plan's rudder stays near
    0.075) and a disc 120 m beside the free route (radius 100, clearance 5): both inactive, the sensitivity that
    of the plan without them within 1e-9 (target and start).  A bound of 0.06 rad (the plan rides its margin) and a
    disc 60 m beside the route (radius 50: inside the clearance): NaN rows naming the active constraint.  A result
    without the recorded margins (an older file): NaN, with the fix."""
    free, p = _ship_free_point()
    S_free = free.sensitivity()
    loose = tp.paper_problem("son-nomoto", rudder_bound=0.5, bound_method="constraint",
                             obstacles=[(p[0] + 120.0, p[1], 100.0)]).solve("priority")
    assert loose.converged.all() and loose.constraint_names == ["bound[delta]", "obstacle"]
    assert loose.info["constraint_margins"] == [1e-4, 5.0]
    S = loose.sensitivity()
    assert S.valid.all() and S.reason == [None]
    assert _rel(S.target, S_free.target) < 1e-9 and _rel(S.x0, S_free.x0) < 1e-9
    for changes, name in ((dict(rudder_bound=0.06, bound_method="constraint"), "bound[delta]"),
                          (dict(obstacles=[(p[0] + 60.0, p[1], 50.0)]), "obstacle")):
        res = tp.paper_problem("son-nomoto", **changes).solve("priority")
        assert res.converged.all(), res.status_labels()
        S = res.sensitivity()
        assert not S.valid.any() and torch.isnan(S.target).all()
        assert S.reason[0].startswith(f"hard constraint {name} active"), S.reason
    del loose.info["constraint_margins"]
    assert "not recorded; plan it again" in loose.sensitivity().reason[0]
