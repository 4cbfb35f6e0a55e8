"""torchplan.studies.hovercraft against scipy's DOP853, closed forms of the Fourier basis and of the hovercraft's
free drift, and the single-task update by central differences."""
import numpy as np
import pytest
import torch

from torchplan.basis import FourierBasis
from torchplan.integrate import Integrator
from torchplan.jacobian import endpoint_map
from torchplan.studies.continuous import continuous_endpoints
from torchplan.studies.hovercraft import (BASES, bases_study, bases_targets, contraction_rates, energy, mc_problems,
                                          monte_carlo, obstacle_study)
from torchplan.systems.hovercraft import Hovercraft

from ..helpers import central_fd_jacobian

torch.set_num_threads(1)
F64 = torch.float64


def test_the_monte_carlo_targets_are_end_points_of_their_controls_by_scipy():
    system, basis, integrator, x0, lam_star, y = mc_problems(3, 5.0, 0.1)
    assert basis.d == 6 and integrator.step_size == 0.1 and x0[:, 3].tolist() == [0.5] * 3
    x_T = continuous_endpoints(system, basis, x0.numpy(), lam_star.numpy(), 5.0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(y.numpy(), x_T[:, :3], rtol=0, atol=2e-6)  # RK4 at 0.1 s (error ~5e-7) vs DOP853
    _, _, _, _, again, y_pos = mc_problems(3, 5.0, 0.1, output="position")
    assert torch.equal(again, lam_star) and torch.equal(y_pos, y[:, :2])  # the same seed, the position output


def test_energy_of_a_fourier_plan_is_the_closed_form():
    """``u_i = c + s sin wt + k cos wt`` over one period: ``int u_i^2 = T (c^2 + (s^2 + k^2) / 2)``."""
    T = 5.0
    basis = FourierBasis.for_horizon(2, 1, T)
    lam = torch.tensor([[0.3, -0.2, 0.5, 0.1, 0.7, -0.4], [1.0, 0.0, 0.0, 0.0, 0.0, 2.0]], dtype=F64)

    def closed(c, s, k):
        return T * (c**2 + (s**2 + k**2) / 2)

    want = [0.5 * (closed(*row[:3]) + 2.0 * closed(*row[3:])) for row in lam.tolist()]
    np.testing.assert_allclose(energy(basis, lam, T, sigma=(1.0, 2.0)).numpy(), want, rtol=1e-13)


def test_contraction_rates_of_geometric_histories():
    H = torch.full((11, 4), float("nan"), dtype=F64)
    H[:, 0] = 0.5 ** torch.arange(11, dtype=F64)  # 10 iterations at 0.5 per iteration
    H[:4, 1] = torch.tensor([8.0, 4.0, 1.0, 0.125])  # (0.125 / 8)^(1/3) = 0.25
    H[:2, 2] = torch.tensor([1.0, 0.1])  # two errors only: no rate
    rates = contraction_rates(H, [10, 3, 1, 10], [True, True, True, False])
    assert rates == pytest.approx([0.5, 0.25], rel=1e-14)


def test_the_single_task_step_of_the_monte_carlo_from_lam0_zero():
    """One update: the single-task plan is ``-0.5 J^+ e`` at ``lam = 0`` (J by central differences), so its energy is
    ``energy(-0.5 J^+ e)``; the energy task's plan differs only by the projected energy step."""
    out, H = monte_carlo(N=2, max_iter=1)
    system, basis, integrator, x0, lam_star, y = mc_problems(2, 5.0, 0.1)
    assert H.shape == (2, 4) and out["N"] == 2 and list(out["modes"]) == ["single", "priority"]
    np.testing.assert_allclose(out["energy_star"].numpy(), energy(basis, lam_star, 5.0).numpy(), rtol=1e-15)
    for b in range(2):
        def ymap(pts, b=b):
            return endpoint_map(system, basis, x0[b:b + 1].expand(pts.shape[0], -1), pts, 5.0, integrator=integrator)

        lam0 = torch.zeros(basis.d, dtype=F64)
        J = central_fd_jacobian(ymap, lam0, rel=0.0, abs_=1e-6).numpy()
        e = (ymap(lam0[None])[0] - y[b]).numpy()
        lam1 = -0.5 * np.linalg.pinv(J) @ e
        single = out["modes"]["single"]
        assert single["status"][b] == "max_iter" and int(single["iterations"][b]) == 1
        assert float(single["energy"][b]) == pytest.approx(float(energy(basis, torch.from_numpy(lam1)[None], 5.0)),
                                                           rel=1e-6)
        assert float(H[0, b]) == pytest.approx(float(np.linalg.norm(e)), rel=1e-12)


def test_the_obstacle_sits_on_the_free_drift():
    """With no update (``max_iter = 0``) the baseline is ``lam0 = 0``: the free drift along x,
    ``x(t) = 2.5 (1 - exp(-0.2 t))`` (``u' = -d11 u``, u(0) = 0.5); the disc is centred on it at 0.45 T and its
    penetration integral ``int max(0.5 - |p - c|, 0)^2 dt`` is the trapezoid rule of that closed form on the task's
    101 times."""
    out, routes = obstacle_study(max_iter=0, extra=0)
    x = lambda t: 2.5 * (1 - np.exp(-0.2 * t))  # noqa: E731
    np.testing.assert_allclose(out["center"], [x(4.5), 0.0], rtol=0, atol=1e-8)  # RK4 at 0.1 s
    np.testing.assert_allclose(routes["baseline"][::5, 0], x(np.linspace(0, 10, 101)), rtol=0, atol=1e-8)  # nodes
    assert np.abs(routes["baseline"][:, 1:3]).max() == 0.0  # no sway, no turn
    assert out["baseline"]["min_clearance"] == pytest.approx(-0.4, abs=1e-12) and out["baseline"]["energy"] == 0.0
    t = np.linspace(0, 10, 101)
    K = np.trapezoid(np.maximum(0.5 - np.abs(x(t) - x(4.5)), 0.0) ** 2, t)
    assert out["obstacle"]["task_value"] == pytest.approx(K, rel=1e-6)
    assert out["d"] == 14 and out["obstacle"]["status"] == "max_iter"


def test_bases_targets_and_one_row_of_the_bases_study():
    system = Hovercraft()
    x0, y = bases_targets(system, 2, 6.0, 0.1, amp_scale=0.5)
    g = torch.Generator().manual_seed(5)
    ref = FourierBasis.for_horizon(2, 3, 6.0)
    lam = torch.randn(2, ref.d, dtype=F64, generator=g) * 0.5 * torch.tensor(
        [0.3 if o == 0 else 0.06 for o in ref.owner], dtype=F64)
    x_T = continuous_endpoints(system, ref, x0.numpy(), lam.numpy(), 6.0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(y.numpy(), x_T[:, :3], rtol=0, atol=2e-6)
    assert [(k, s) for k, s, _ in BASES][:3] == [("fourier", 1), ("fourier", 2), ("fourier", 4)] and len(BASES) == 9
    [(row, median)] = list(bases_study(N=2, max_iter=2, bases=BASES[3:4]))
    basis = BASES[3][2](6.0)
    assert (row["basis"], row["size"], row["d"], row["N"], len(row["status"])) == ("legendre", 2, basis.d, 2, 2)
    x0, y = bases_targets(system, 2, 6.0, 0.1)  # amplitude 1, the study's default
    e0 = endpoint_map(system, basis, x0, torch.zeros(2, basis.d, dtype=F64), 6.0, integrator=Integrator(step_size=0.1))
    assert median.shape == (3,) and median[0] == pytest.approx(float((e0 - y).norm(dim=1).median()), rel=1e-12)
