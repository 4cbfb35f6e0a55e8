"""The minimum-energy comparison (``torchplan/studies/optimality_gap.py``): IPOPT on a two-coefficient linear
problem against its closed-form optimum (thrust free and fixed), the random problems' targets against scipy's
integration of the ship, the held-out problems against the sampler, and the gap summary against numpy."""
import numpy as np
import pytest
import torch
from scipy.integrate import quad, solve_ivp

import torchplan as tp
from torchplan.studies import optimality_gap as og
from torchplan.studies.sampling import SamplerConfig, sample_problems
from tests.helpers import DoubleIntegrator



def test_ipopt_min_energy_is_the_closed_form_optimum():
    """u = c . psi(t), psi the Legendre polynomials of degree 0 and 1 on [0, T]: p(T) = p0 + v0 T + m . c with
    m_k = int (T - t) psi_k dt and energy 1/2 c^T Q c, Q_jk = int psi_j psi_k dt (both by ``quad``), so the
    optimum is c = Q^-1 m b / (m^T Q^-1 m) (b = y - p0 - v0 T); with c_0 fixed, c_1 = (b - m_0 c_0) / m_1.
    RK4 is exact for this system (p is a cubic)."""
    pytest.importorskip("casadi")
    T, dt = 4.0, 0.5
    basis = tp.LegendreBasis(1, 1, T=T)

    def psi(t):
        return basis.psi(torch.tensor([t], dtype=torch.float64))[0, 0].numpy()

    m = np.array([quad(lambda t: (T - t) * psi(t)[k], 0.0, T)[0] for k in range(2)])
    Q = np.array([[quad(lambda t: psi(t)[j] * psi(t)[k], 0.0, T)[0] for k in range(2)] for j in range(2)])
    x0, y = [1.0, 0.5], [4.0]
    b = y[0] - x0[0] - x0[1] * T
    scale = np.array([1.0, 2.0])
    out = og.ipopt_min_energy(DoubleIntegrator(), basis, x0, T, dt, y, Q, [np.zeros(2), np.array([3.0, -1.0])], scale)
    Qm = np.linalg.solve(Q, m)
    c = Qm * b / (m @ Qm)
    best = out["best"]
    assert len(out["runs"]) == 2 and all(r["success"] for r in out["runs"])
    assert np.abs(np.asarray(best["lam"]) - c).max() <= 1e-8 and abs(best["energy"] - 0.5 * b * b / (m @ Qm)) <= 1e-10
    assert best["viol"] <= 1e-9 and best["start"] in ([0.0, 0.0], [3.0, -1.0])
    fixed = og.ipopt_min_energy(DoubleIntegrator(), basis, x0, T, dt, y, Q, [np.zeros(2)], scale, fix_thrust=0.2)["best"]
    cf = np.array([0.2, (b - m[0] * 0.2) / m[1]])
    assert fixed["start"] == [0.2, 0.0] and np.abs(np.asarray(fixed["lam"]) - cf).max() <= 1e-8
    assert abs(fixed["energy"] - 0.5 * cf @ Q @ cf) <= 1e-10


def test_random_problems_have_targets_at_the_end_points_of_their_controls():
    """The targets are RK4 (dt = 10 s) end points of lam*: DOP853 on the continuous ship agrees to RK4's error."""
    variant, T, dt, ship, basis, n, lam_star, x0, integ, y, lam0 = og.random_problems(n=2, T=600.0, dt=10.0)
    assert (variant, T, dt, n) == ("son-nomoto", 600.0, 10.0, 2) and lam_star.shape == (2, 5) and y.shape == (2, 3)
    assert torch.equal(lam0, torch.tensor([3e5, 0.0, 0.1, 0.0, 0.0], dtype=torch.float64))
    for i in range(n):
        L = lam_star[i].view(1, -1)

        def f(t, x):
            return ship.dynamics(torch.as_tensor(x).view(1, -1), basis.controls(L, torch.tensor([t], dtype=torch.float64))[0])[0].numpy()

        sol = solve_ivp(f, (0.0, T), x0.numpy(), method="DOP853", rtol=1e-10, atol=1e-8)
        assert np.abs(sol.y[:3, -1] - y[i].numpy()).max() <= 1e-2


def test_sampler_problems_are_the_held_out_monte_carlo_problems():
    out = og.sampler_problems(ids="1000:1003", dt=5.0)
    ps = sample_problems(SamplerConfig(), 2026, np.arange(1000, 1003))
    variant, T, dt, ship, basis, n, lam_star, x0, integ, y, lam0 = out
    assert n == 3 and T == float(ps.T[0]) and np.allclose(x0.numpy(), ps.x0) and np.allclose(y.numpy(), ps.target)
    assert torch.equal(lam_star, lam0) and np.allclose(lam0.numpy(), ps.lam0) and integ.step_size == 5.0


def test_summarize_planner_gaps_against_numpy():
    gaps = [0.0, 0.005, 0.02, None, 0.3]
    statuses = ["converged", "converged", "converged", "converged", "converged", "max_iter"]
    rows = [dict(plans=dict(a=dict(status=s, gap_fixed=g, evaluations=10 * (k + 1))))
            for k, (s, g) in enumerate(zip(statuses, gaps + [0.9]))]
    out = og.summarize_planner_gaps(rows)["a"]
    g = np.array([0.0, 0.005, 0.02, 0.3])
    assert (out["n"], out["converged"], out["with_gap"]) == (6, 5, 4)
    assert out["evaluations_median"] == 30.0 and out["share_gap_le_1pct"] == 0.5
    for q, v in out["gap_quantiles"].items():
        assert abs(v - np.quantile(g, float(q))) <= 1e-15
