"""torchplan.studies.ship_tasks on the paper case at dt = 10 s (150 RK4 steps), a few updates each.

The first update is checked against the paper's formula ``lam1 = lam0 - gamma_1 J# e`` with ``J`` from central
differences of the end-point map and ``J#`` by NumPy (the Euclidean and the weighted ``W^-1 J^T (J W^-1 J^T)^-1``);
the control figures of every row against NumPy quadrature of ``delta(t)`` on fine grids.
"""
import numpy as np
import pytest
import torch

from torchplan.integrate import Integrator
from torchplan.jacobian import endpoint_map
from torchplan.ship.problem import PAPER, paper_problem
from torchplan.studies.ship_tasks import (DELTA_REF, GAMMA_REF, metric_rows, min_clearance, obstacle_study,
                                          rudder_bound_rows)

from ..helpers import central_fd_jacobian

torch.set_num_threads(1)
DT = 10.0
F64 = torch.float64


def _first_update(variant, metric=None):
    """``lam0 - 0.08 J# e`` of the single-task algorithm, ``J`` by central differences, ``J#`` in NumPy."""
    prob = paper_problem(variant)
    integ = Integrator(step_size=DT)
    lam0 = torch.tensor(PAPER["lam0"], dtype=F64)
    x0 = torch.tensor([PAPER["x0"]], dtype=F64)

    def y(pts):
        return endpoint_map(prob.system, prob.basis, x0.expand(pts.shape[0], -1), pts, prob.T, integrator=integ)

    J = central_fd_jacobian(y, lam0, rel=1e-6, abs_=1e-7).numpy()
    e = (y(lam0[None]) - torch.tensor(PAPER["target"], dtype=F64))[0].numpy()
    Winv = np.eye(5) if metric is None else np.linalg.inv(metric)
    return lam0.numpy() - 0.08 * Winv @ J.T @ np.linalg.solve(J @ Winv @ J.T, e)


def _rudder(variant, lam, samples):
    t = np.linspace(0.0, PAPER["T"], samples)
    u = paper_problem(variant).basis.controls(torch.tensor([lam], dtype=F64), torch.from_numpy(t))
    return t, u[0, :, 1].numpy()


def test_rudder_bound_rows_follow_the_paper_update_and_their_figures_are_the_quadratures():
    rows = list(rudder_bound_rows("son-nomoto", dt=DT, bound=0.06, max_iter=1, extra=0))
    assert [r["stack"] for r in rows] == ["single", "priority", "end>bound>energy (extra 0)"]
    assert all(r["iterations"] == 1 and r["status"] == "max_iter" and r["bound"] == 0.06 for r in rows)
    lam1 = _first_update("son-nomoto")
    np.testing.assert_allclose(rows[0]["lam"].numpy(), lam1, rtol=1e-5, atol=1e-6)
    for r in rows:
        t, delta = _rudder("son-nomoto", r["lam"].tolist(), 3001)
        assert r["bound_value"] == pytest.approx(np.trapezoid(np.maximum(np.abs(delta) - 0.06, 0.0) ** 2, t), rel=1e-9)
        t, delta = _rudder("son-nomoto", r["lam"].tolist(), 30001)
        assert r["energy"] == pytest.approx(0.5 * np.trapezoid(delta ** 2, t), rel=1e-6)
        assert r["max_abs_rudder"] == pytest.approx(np.abs(delta).max(), rel=1e-4)
        assert r["thrust"] == pytest.approx(float(r["lam"][0]), rel=1e-12)
    three = rows[2]
    assert three["first_converged_iteration"] is None and three["bound_at_first_convergence"] is None
    assert three["bound_history"].shape == three["error_history"].shape == (2,)
    assert float(three["bound_history"][-1]) == pytest.approx(three["bound_value"], rel=1e-12)


def test_metric_rows_take_the_weighted_pseudo_inverse_step():
    rows = metric_rows("paper", dt=DT, max_iter=1)
    assert [(r["mode"], r["metric"]) for r in rows] == [("single", "W=gram(R,T)"), ("priority", "W=gram(R,T)")]
    W = paper_problem("paper").basis.gram([1.0 / GAMMA_REF**2, 1.0 / DELTA_REF**2], PAPER["T"]).numpy()
    lam1 = _first_update("paper", metric=W)
    np.testing.assert_allclose(rows[0]["lam"].numpy(), lam1, rtol=1e-5, atol=1e-6)
    assert abs(lam1[0] - 3e5) > 1.0  # the metric moves the thrust (the Euclidean step does by ~1e-5 N)
    assert rows[0]["error_history"].shape == (2,)


def test_min_clearance_of_a_straight_route_past_two_discs():
    north = np.linspace(0.0, 1000.0, 1001)
    x = np.column_stack([north, np.zeros_like(north), np.ones_like(north)])  # due north along e = 0
    assert min_clearance(x, [(300.0, 50.0)], 20.0) == pytest.approx(30.0, abs=1e-12)
    assert min_clearance(x, [(300.0, 50.0), (500.0, -10.0)], 20.0) == pytest.approx(-10.0, abs=1e-12)


def test_obstacle_discs_sit_on_the_baseline_route():
    """Warm-started from a given baseline, the discs are centred on its route at the requested fractions of T, so
    the baseline's edge distance is minus the radius (its route passes through the centres)."""
    prob = paper_problem("son-nomoto")
    lam = list(PAPER["lam0"])
    out, routes = obstacle_study(baseline=dict(lam=lam, iterations=0, source="test"), dt=DT, radius=80.0,
                                 at=(0.5,), max_iter=0, extra=0, warm=True)
    t, x = routes["baseline"]
    np.testing.assert_allclose(out["centers"], [x[300, :2]], rtol=0, atol=0)  # t = 750 s of 601 points
    assert t[300] == pytest.approx(0.5 * prob.T, rel=1e-15)
    assert out["baseline"]["min_clearance"] == pytest.approx(-80.0, abs=1e-9)
    assert out["obstacle"]["iterations"] == 0 and out["warm"] is True
    np.testing.assert_allclose(out["obstacle"]["lam"].numpy(), lam, rtol=0, atol=0)  # warm: from the baseline plan
    # the disc's penetration integral at the start: K = int max(r + c - |p - c_1|, 0)^2 dt on the task's 151 times
    tt, xt = t[::4], x[::4, :2]  # every 4th of the route's 601 times: the task's grid, the RK4 nodes
    np.testing.assert_allclose(tt, np.arange(0.0, prob.T + 1e-9, DT), rtol=0, atol=1e-9)
    gap = np.maximum(80.0 + 20.0 - np.linalg.norm(xt - np.asarray(out["centers"][0]), axis=1), 0.0) ** 2
    assert out["obstacle"]["task_value"] == pytest.approx(np.trapezoid(gap, tt), rel=1e-9)
