"""The a-posteriori discretisation check: a plan that the continuous system misses is never a silent
"converged" (``torchplan/planner/check.py``)."""
import math

import numpy as np
import pytest
import torch
import torchplan as tp


class Crane(tp.AffineSystem):
    """Gantry crane written as a new user would: cart position and speed, pendulum angle and rate; control:
    cart acceleration; output the whole state (rest-to-rest transfer)."""

    n, m, r = 4, 1, 4
    g, ell = 9.81, 1.0

    def rhs(self, x, u, ops):
        _, v, th, om = x
        (a,) = u
        return (v, a, om, -(self.g * ops.sin(th) + a * ops.cos(th)) / self.ell)

    def h(self, x):
        return x

    def output_jacobian(self, x):
        return torch.eye(4, dtype=x.dtype, device=x.device).expand(x.shape[0], 4, 4).clone()


T = 6.0
TARGET = [2.0, 0.0, 0.0, 0.0]


def _crane_plan(integrator):
    basis = tp.FourierBasis(1, 4, omega=2 * math.pi / T)
    return basis, tp.plan(Crane(), basis, [tp.EndpointTask(TARGET)], [0.0] * 4, [0.0] * basis.d, T,
                          step="adaptive", gains=(1.0,), integrator=integrator, max_iter=200)


def _scipy_end_point(basis, lam):
    from scipy.integrate import solve_ivp

    def f(t, x):
        a = float(basis.controls(lam[None], torch.tensor([t], dtype=torch.float64))[0, 0, 0])
        _, v, th, om = x
        return [v, a, om, -(Crane.g * math.sin(th) + a * math.cos(th)) / Crane.ell]

    return solve_ivp(f, (0.0, T), [0.0] * 4, method="DOP853", rtol=1e-11, atol=1e-12).y[:, -1]


def test_a_coarse_grid_plan_is_flagged_with_the_error_the_continuous_system_shows():
    """On 3 RK4 steps (dt = 2 s, the former generic default) the plan meets tol on the grid but scipy lands
    ~0.4 m short: the status says so, and the half-step estimate is of the true error's size."""
    basis, res = _crane_plan(tp.Integrator(step_size=2.0))
    assert res.error_norm.item() <= 1e-6 and res.status_labels() == ["discretisation"], res.message
    assert "Integrator(step_size" in res.message[0]
    miss = np.linalg.norm(_scipy_end_point(basis, res.lam[0]) - TARGET)
    est = res.info["discretisation_error"].item()
    assert miss > 0.1 and 0.2 * miss <= est <= 5 * miss, (miss, est)


def test_the_default_step_follows_the_horizon_and_passes_the_check():
    """``Integrator()`` takes T / DEFAULT_STEPS (not a ship constant): the crane plan converges and lands on
    the target in scipy's integration to 1e-6."""
    basis, res = _crane_plan(tp.Integrator())
    assert res.status_labels() == ["converged"], res.message
    assert res.info["settings"].integrator.step_size == pytest.approx(T / tp.integrate.DEFAULT_STEPS)
    assert res.info["discretisation_error"].item() <= 1e-6
    assert np.linalg.norm(_scipy_end_point(basis, res.lam[0]) - TARGET) <= 1e-6


def test_the_check_is_batched_per_sample_and_can_be_loosened():
    """Two samples on one grid (dt = 0.1 s), a 2 m and a 1 mm transfer: only the large one moves by more than
    tol at half the step, and only it is flagged; ``discretisation_tol`` moves the verdict, ``inf`` switches the
    check off (estimate NaN)."""
    basis = tp.FourierBasis(1, 4, omega=2 * math.pi / T)
    kw = dict(step="adaptive", gains=(1.0,), integrator=tp.Integrator(step_size=0.1), max_iter=200)
    targets = torch.tensor([TARGET, [1e-3, 0.0, 0.0, 0.0]], dtype=torch.float64)
    res = tp.plan(Crane(), basis, [tp.EndpointTask(targets)], [0.0] * 4, [0.0] * basis.d, T, **kw)
    est = res.info["discretisation_error"]
    assert (res.error_norm <= 1e-6).all() and est[0] > 1e-6 > est[1] > 0, est
    assert res.status_labels() == ["discretisation", "converged"]
    loose = tp.plan(Crane(), basis, [tp.EndpointTask(targets)], [0.0] * 4, [0.0] * basis.d, T,
                    discretisation_tol=float(est.max()) * 1.01, **kw)
    assert loose.status_labels() == ["converged"] * 2
    off = tp.plan(Crane(), basis, [tp.EndpointTask(targets)], [0.0] * 4, [0.0] * basis.d, T,
                  discretisation_tol=float("inf"), **kw)
    assert off.status_labels() == ["converged"] * 2 and torch.isnan(off.info["discretisation_error"]).all()
