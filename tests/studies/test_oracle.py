"""The CasADi model and the IPOPT oracle (``torchplan/studies/oracle.py``): the Hermite interpolation against
cubics, the CasADi route of a double integrator against its closed form, and the oracle on a 60 s ship case
against scipy's SLSQP on torchplan's own end-point map (minimum energy, an active rudder bound, minimax)."""
import numpy as np
import pytest
import torch
from numpy.polynomial import Polynomial
from scipy.optimize import minimize

import torchplan as tp
from torchplan.studies import constraint_cases as cc
from torchplan.studies.oracle import hermite_matrices
from tests.helpers import DoubleIntegrator


def test_hermite_interpolation_is_exact_for_cubics_on_uneven_steps():
    h = np.array([0.5, 1.25, 2.0, 0.75])
    t_nodes = np.r_[0.0, np.cumsum(h)]
    p = Polynomial([0.3, -1.0, 0.7, 0.25])  # a cubic
    A, B, s = hermite_matrices(h, 4)
    assert A.shape == B.shape == (5, 17) and s[-1] == t_nodes[-1]
    assert np.allclose(s[::4], t_nodes) and np.allclose(s[1:4], [0.125, 0.25, 0.375])
    P, Pd = p(t_nodes)[None, :], p.deriv()(t_nodes)[None, :]
    assert np.abs(P @ A + Pd @ B - p(s)).max() <= 1e-12



def test_casadi_route_of_a_double_integrator_is_its_closed_form():
    pytest.importorskip("casadi")
    from torchplan.studies.oracle import casadi_endpoint, casadi_route

    T, dt = 6.0, 0.5
    basis = tp.LegendreBasis(1, 2, T=T)
    lam = np.array([0.4, -0.3, 0.2])
    x0 = np.array([1.0, -0.5])
    tt = np.linspace(0.0, T, 7)
    u = Polynomial.fit(tt, basis.controls(torch.as_tensor(lam).view(1, -1), torch.as_tensor(tt))[0, :, 0].numpy(), 2)
    u = u.convert()
    v = u.integ(lbnd=0.0) + x0[1]
    p = v.integ(lbnd=0.0) + x0[0]
    sym, X, Xdot = casadi_route(DoubleIntegrator(), basis, x0, T, dt)
    import casadi as ca

    Xn, Xd = (np.asarray(a) for a in ca.Function("r", [sym], [X, Xdot])(lam))
    t_nodes = np.arange(0.0, T + 1e-9, dt)
    assert Xn.shape == (2, 13)
    assert np.abs(Xn[0] - p(t_nodes)).max() <= 1e-12 and np.abs(Xn[1] - v(t_nodes)).max() <= 1e-12
    assert np.abs(Xd[0] - v(t_nodes)).max() <= 1e-12 and np.abs(Xd[1] - u(t_nodes)).max() <= 1e-12
    endpoint, _ = casadi_endpoint(DoubleIntegrator(), basis, x0, T, dt)
    assert abs(float(endpoint(lam)) - p(T)) <= 1e-12


T_SHORT = 60.0
LAM_STAR = np.array([3e5, 0.02, 0.05, -0.03, 0.01])


@pytest.fixture(scope="module")
def short_case():
    """A 60 s son-nomoto case (paper basis, thrust fixed at 300 kN) whose target is the end point of LAM_STAR,
    the torch end-point map of its cases and its energy matrix."""
    base = cc.make_case("bound", thrust="fixed", T=T_SHORT)
    prob = cc.problem_of(base)
    x0 = torch.tensor([base["x0"]], dtype=torch.float64)

    def endpoint(lam):
        return tp.endpoint_map(prob.system, prob.basis, x0, torch.as_tensor(lam).view(1, -1), T_SHORT,
                               integrator=tp.Integrator(step_size=5.0))[0].numpy()

    case = dict(base, target=endpoint(LAM_STAR).tolist())
    return case, endpoint, prob.basis.gram((0.0, 1.0), T_SHORT).numpy()


def _slsqp(endpoint, target, Q, start, extra=(), objective=None):
    """scipy's SLSQP over the 4 rudder coefficients (thrust 300 kN) on torchplan's end-point map."""
    energy = objective or (lambda z: 0.5 * np.r_[0.0, 0.1 * z] @ Q @ np.r_[0.0, 0.1 * z])
    cons = [dict(type="eq", fun=lambda z: endpoint(np.r_[3e5, 0.1 * z[:4]]) - target)] + list(extra)
    res = minimize(energy, start, method="SLSQP", constraints=cons, options=dict(ftol=1e-14, maxiter=500))
    assert res.success, res.message
    return res


def test_oracle_min_energy_and_an_active_bound_against_slsqp(short_case):
    pytest.importorskip("casadi")
    from torchplan.studies.oracle import Oracle, ipopt_summary

    case, endpoint, Q = short_case
    target = np.asarray(case["target"])
    orc = Oracle("son-nomoto", "paper", "bound", dt=5.0, jit=False, T=T_SHORT)
    try:
        free = orc.solve(dict(case, bound=None), [("star", LAM_STAR), ("lam0", cc.lam0_of(case))])
        assert len(free["runs"]) == 2 and free["constraints"] == 61
        ref = _slsqp(endpoint, target, Q, LAM_STAR[1:] / 0.1)
        best = free["best"]
        assert best["feasible"] and best["thrust"] == 3e5
        assert abs(best["energy"] - ref.fun) <= 1e-7 * ref.fun and best["energy"] < 0.5 * LAM_STAR @ Q @ LAM_STAR
        b = 0.9 * best["max_abs_delta"]  # below the free optimum's peak: the bound binds
        bounded = orc.solve(dict(case, bound=b), [("free", best["lam"])])
        Phi = orc.Phi[:, 1:] * 0.1
        ref_b = _slsqp(endpoint, target, Q, np.asarray(best["lam"])[1:] / 0.1,
                       extra=[dict(type="ineq", fun=lambda z: b - Phi @ z), dict(type="ineq", fun=lambda z: b + Phi @ z)])
        bb = bounded["best"]
        assert bb["feasible"] and abs(bb["max_abs_delta"] - b) <= 1e-7
        assert abs(bb["energy"] - ref_b.fun) <= 1e-7 * ref_b.fun and bb["energy"] > best["energy"]
        summary = ipopt_summary(bounded, dict(case, bound=b))
        assert summary["verdict"] == "feasible" and summary["starts_feasible"] == 1
        assert summary["check"]["endpoint_error"] <= 1e-6 and abs(summary["check"]["energy"] - bb["energy"]) <= 1e-12
    finally:
        orc.close()


def test_minimax_oracle_against_slsqp_and_no_plan_below_it(short_case):
    pytest.importorskip("casadi")
    from torchplan.studies.oracle import Oracle

    case, endpoint, Q = short_case
    target = np.asarray(case["target"])
    mm = Oracle("son-nomoto", "paper", "minimax", dt=5.0, jit=False, T=T_SHORT)
    try:
        res = mm.solve(dict(case, bound=None, kind="minimax"), [("star", LAM_STAR)])
        best = res["best"]
        Phi = mm.Phi[:, 1:] * 0.1
        # SLSQP on min s + 1e-4 energy (the oracle's objective) over (z, s)
        ref = _slsqp(endpoint, target, Q, np.r_[LAM_STAR[1:] / 0.1, 0.1],
                     extra=[dict(type="ineq", fun=lambda w: w[4] - Phi @ w[:4]),
                            dict(type="ineq", fun=lambda w: w[4] + Phi @ w[:4])],
                     objective=lambda w: w[4] / 0.1 + 1e-4 * 0.5 * np.r_[0.0, 0.1 * w[:4]] @ Q @ np.r_[0.0, 0.1 * w[:4]])
        assert best["feasible"] and abs(best["max_abs_delta"] - ref.x[4]) <= 1e-6
    finally:
        mm.close()
    orc = Oracle("son-nomoto", "paper", "bound", dt=5.0, jit=False, T=T_SHORT)
    try:
        below = orc.solve(dict(case, bound=0.95 * best["max_abs_delta"]), [("minimax", best["lam"]), ("star", LAM_STAR)])
        assert below["best"] is None and not any(r["feasible"] for r in below["runs"])
    finally:
        orc.close()


def test_obstacle_oracle_routes_round_a_disc_on_the_route():
    """A 300 s case (target: LAM_STAR's end point) and a 5 m disc centred 1 m west of the free optimum's route at
    t = 150 s: IPOPT's plan reaches the target and keeps the disc on the Hermite route (to 1e-6 m, touching it);
    a torch rollout at dt = 1 s agrees on the clearance to 1e-3 m; the energy rises above the free optimum's."""
    pytest.importorskip("casadi")
    from torchplan.studies.oracle import Oracle

    T = 300.0
    base = cc.make_case("obstacle", thrust="fixed", T=T)
    prob = cc.problem_of(base)
    x0 = torch.tensor([base["x0"]], dtype=torch.float64)
    y = tp.endpoint_map(prob.system, prob.basis, x0, torch.as_tensor(LAM_STAR).view(1, -1), T,
                        integrator=tp.Integrator(step_size=5.0))[0]
    free_case = dict(base, target=y.tolist(), obstacle=dict(center=[-1e5, -1e5], radius=1.0, fraction=None))
    orc = Oracle("son-nomoto", "paper", "obstacle", dt=5.0, jit=False, T=T)
    try:
        free = orc.solve(free_case, [("star", LAM_STAR)])["best"]
        route = tp.rollout(prob.system, prob.basis, x0, torch.tensor([free["lam"]], dtype=torch.float64), T,
                           integrator=tp.Integrator(step_size=1.0), times=torch.arange(0.0, T + 0.5, 1.0,
                                                                                       dtype=torch.float64)).x[0, 150]
        case = dict(free_case, obstacle=dict(center=[float(route[0]), float(route[1]) - 1.0], radius=5.0, fraction=None))
        assert abs(orc.clearance(case, free["lam"]) + 4.0) <= 0.05  # the free optimum runs 1 m east of the centre
        best = orc.solve(case, [("free", free["lam"])])["best"]
        assert best["feasible"] and best["endpoint_error"] <= 1e-6 and -1e-6 <= best["min_clearance"] <= 1e-4
        assert best["energy"] > free["energy"]
        assert abs(cc.verify(case, best["lam"])["min_clearance"] - best["min_clearance"]) <= 1e-3
    finally:
        orc.close()
