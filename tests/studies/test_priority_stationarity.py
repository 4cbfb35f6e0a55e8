"""torchplan.studies.priority_systems: the stationarity against central differences and scipy's null space, the
summary counted by hand, the refusals, and one small case planned with the priority rule."""
import numpy as np
import pytest
import scipy.linalg
import torch

import torchplan as tp
from torchplan.studies.priority_systems import STAT_TOL, hovercraft_case, refusals, run_case, stationarity, summary
from torchplan.testing.problems import UNICYCLE_LAM0, reachable_unicycle

from ..helpers import central_fd_jacobian

torch.set_num_threads(1)
F64 = torch.float64
T, INTEG = 1.0, tp.Integrator(step_size=0.05)


def _fd_stationarity(system, basis, x0, lam, Q, weighted):
    """``||Z^T g|| / ||g_W||`` with ``J`` by central differences and ``Z = scipy.linalg.null_space(J[:, W])``."""
    out = []
    for b in range(lam.shape[0]):
        def y(pts, b=b):
            return tp.endpoint_map(system, basis, x0[b:b + 1].expand(pts.shape[0], -1), pts, T, integrator=INTEG)

        J = central_fd_jacobian(y, lam[b], rel=1e-6, abs_=1e-6).numpy()[:, weighted.numpy()]
        g = (Q @ lam[b]).numpy()[weighted.numpy()]
        Z = scipy.linalg.null_space(J, rcond=1e-8)
        out.append(np.linalg.norm(Z.T @ g) / np.linalg.norm(g))
    return np.array(out)


@pytest.mark.parametrize("sigma", [(1.0, 1.0), (0.0, 1.0)])
def test_stationarity_against_central_differences_and_scipy(sigma):
    """At random plans of the unicycle (d = 6, r = 3), with the energy on both controls and on the turn rate only (the
    speed's three coefficients held: a 3-column Jacobian of rank 3 has no null space, so stationarity is 0)."""
    basis, x0, lam, _ = reachable_unicycle(3, 4, T=T, integrator=INTEG)
    Q = basis.gram(list(sigma), T)
    weighted = Q.abs().sum(1) > 0
    got = stationarity(tp.Unicycle(), basis, x0, lam, T, INTEG, Q, weighted).numpy()
    want = _fd_stationarity(tp.Unicycle(), basis, x0, lam, Q, weighted)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-9)
    if sigma == (1.0, 1.0):
        assert (got > 1e-2).all()  # random plans are far from stationary
    else:
        assert (got <= 1e-12).all()


def test_summary_by_hand():
    run = dict(status=["converged", "converged", "max_iter", "converged"], stationarity=[1e-8, 5e-6, 1e-9, 2e-7],
               evaluations=[10, 30, 300, 20], energy=[1.0, 4.0, 9.0, 3.0], energy_star=[2.0, 2.0, 1.0, 1.0],
               wall_time=1.5, rule_info=dict(freed=[False, True, False, True]))
    s = summary(run)
    assert (s["N"], s["converged"], s["both"], s["freed"], s["wall"]) == (4, 3, 2, 2, 1.5)
    assert s["statuses"] == {"converged": 3, "max_iter": 1}
    assert s["ev_median"] == 20.0 and s["ev_p90"] == pytest.approx(28.0)  # numpy's linear p90 of (10, 20, 30)
    assert s["stat_median"] == 2e-7 and s["stat_max"] == 5e-6 and STAT_TOL == 1e-6
    assert s["energy_ratio"] == 2.0  # median of (0.5, 2, 3)
    assert summary(dict(run, rule_info={}))["freed"] is None


def test_refusals_of_the_priority_rule_on_the_hovercraft():
    out = refusals()
    assert [(r["output"], r["sigma"], r["refused"]) for r in out] == [
        ("pose", [1.0, 0.0], True), ("pose", [0.0, 1.0], True), ("position", [0.0, 1.0], False)]
    assert "not more than the primary task's 3 rows" in out[0]["error"] and len(out[2]["statuses"]) == 2


def test_a_small_case_with_the_priority_rule_is_checked_independently():
    basis, x0, lam_star, target = reachable_unicycle(3, 7, T=T, integrator=INTEG)
    case = dict(system=tp.Unicycle(), basis=basis, integrator=INTEG, T=T, x0=x0, target=target, lam_star=lam_star,
                lam0=torch.tensor(UNICYCLE_LAM0, dtype=F64).expand(3, -1).clone(), gains=(0.3, 0.05), sigma=(1.0, 1.0))
    run = run_case(case, "priority")
    assert run["status"] == ["converged"] * 3 and run["held"] == 0
    x_T = tp.rollout(tp.Unicycle(), basis, x0, run["lam"], T, integrator=INTEG).x_T
    np.testing.assert_allclose(run["endpoint_error"].numpy(), (x_T - target).norm(dim=1).numpy(), rtol=1e-12)
    assert (run["endpoint_error"] <= 1e-6).all()

    def closed(c, s, k):  # int_0^T (c + s sin wt + k cos wt)^2 dt over one period
        return T * (c**2 + (s**2 + k**2) / 2)

    for key, lam in (("energy", run["lam"]), ("energy_star", lam_star)):
        want = [0.5 * (closed(*row[:3]) + closed(*row[3:])) for row in lam.tolist()]
        np.testing.assert_allclose(run[key].numpy(), want, rtol=1e-12)
    Q = basis.gram([1.0, 1.0], T)
    fd = _fd_stationarity(tp.Unicycle(), basis, x0, run["lam"], Q, torch.ones(6, dtype=torch.bool))
    np.testing.assert_allclose(run["stationarity"].numpy(), fd, rtol=0, atol=1e-6)
    assert summary(run)["both"] == 3
    assert hovercraft_case(N=2)["x0"].shape == (2, 6)
