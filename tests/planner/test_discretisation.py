"""The automatic discretisation (``torchplan/planner/discretisation.py``): the chosen method and step, the
per-sample refinement, the limit, and plans judged on the continuous system by scipy's DOP853."""
import math

import numpy as np
import pytest
import torch
import torchplan as tp
from torchplan.planner import discretisation as disc
from torchplan.studies.continuous import continuous_misses

from .test_check import T, TARGET, Crane


def _crane(targets, **kw):
    basis = tp.FourierBasis(1, 4, omega=2 * math.pi / T)
    kw = dict(dict(step="adaptive", gains=(1.0,), max_iter=200), **kw)
    res = tp.plan(Crane(), basis, [tp.EndpointTask(targets)], [0.0] * 4, [0.0] * basis.d, T, **kw)
    return basis, res


def _ship(variant, target, **kw):
    prob = tp.ShipProblem(variant=variant, target=target)
    res = prob.solve("priority", **kw)
    return prob, res


def test_the_default_is_automatic_and_the_crane_lands_within_tol_on_the_continuous_system():
    """A user's short-horizon system (the crane, T = 6 s) with the defaults: dop853 at a step the planner
    chose, converged, and scipy's integration of the plan within tol of the target (tol 1e-6)."""
    assert tp.PlannerSettings().integrator.method == "auto"
    basis, res = _crane(TARGET)
    assert res.status_labels() == ["converged"], res.message
    assert res.info["method"] == "dop853"
    h = float(res.info["step_size"][0])
    assert res.info["settings"].integrator.method == "dop853" and 0 < h <= T / disc.AUTO_STEPS
    assert res.info["settings"].tol == 1e-6  # the user's tolerance is what the result reports
    assert res.error_norm.item() <= 0.5e-6  # the grid's half of the split tolerance
    miss = continuous_misses(Crane(), basis, [[0.0] * 4], res.lam.numpy(), [TARGET], T)[0]
    assert miss <= 1e-6, miss


def test_the_step_follows_the_probe_error_with_the_methods_order():
    """choose_integrator: N = N0 (est / (SAFETY tol))^(1/8) steps, N >= N0: a tighter tolerance gives more
    steps by the 8th root of the ratio (one sample: its estimate is the batch's quantile)."""
    basis = tp.FourierBasis(1, 4, omega=2 * math.pi / T)
    x0 = torch.zeros(1, 4, dtype=torch.float64)
    lam = torch.tensor([[0.3, -0.2, 0.1, 0.05, -0.1, 0.2, 0.0, 0.1, -0.05]], dtype=torch.float64)[:, :basis.d]
    steps = {}
    for tol in (1e-6, 1e-14):
        integ, info = disc.choose_integrator(Crane(), basis, x0, lam, T, tp.Integrator(method="auto"), tol)
        steps[tol] = round(T / integ.step_size)
        est = float(info["probe_error"][0])
        n0 = disc.AUTO_STEPS
        assert steps[tol] == max(n0, math.ceil(n0 * (est / (disc.SAFETY * tol)) ** 0.125)), (tol, est, steps)
    assert steps[1e-14] > steps[1e-6]
    # the chosen grid meets SAFETY * tol on the probe's own plan (independent check: scipy)
    integ, _ = disc.choose_integrator(Crane(), basis, x0, lam, T, tp.Integrator(method="auto"), 1e-14)
    y = tp.rollout(Crane(), basis, x0, lam, T, integrator=integ).x_T[0].numpy()
    ref = tp.rollout(Crane(), basis, x0, lam, T, integrator=integ.with_step("dop853", integ.step_size / 4)).x_T[0]
    assert np.linalg.norm(y - ref.numpy()) <= disc.SAFETY * 1e-14 * 10


def test_a_plan_that_fails_the_check_goes_on_at_a_finer_step_and_only_it(monkeypatch):
    """Two crane transfers, the grid forced coarse (AUTO_STEPS = 10: 0.6 s steps): the 2 m transfer fails the
    half-step check (estimate ~2e-5 m) and is refined (a finer step, converged), the 1 mm one passes at the
    first grid (~1e-8 m) and keeps it; both land within tol on the continuous system."""
    monkeypatch.setattr(disc, "AUTO_STEPS", 10)
    targets = torch.tensor([TARGET, [1e-3, 0.0, 0.0, 0.0]], dtype=torch.float64)
    basis, res = _crane(targets)
    assert res.status_labels() == ["converged", "converged"], res.message
    h = res.info["step_size"].tolist()
    assert h[1] == pytest.approx(T / 10) and h[0] <= T / 20, h
    assert res.info["discretisation_levels"].tolist()[0] >= 1 and res.info["discretisation_levels"].tolist()[1] == 0
    assert (res.info["discretisation_error"] <= 0.5e-6).all()
    miss = continuous_misses(Crane(), basis, np.zeros((2, 4)), res.lam.numpy(), targets.numpy(), T)
    assert (miss <= 1e-6).all(), miss


def test_the_refinement_stops_at_its_limit_with_a_status_that_names_it(monkeypatch):
    """No refinement allowed (MAX_REFINEMENTS = 0) on the coarse grid: the plan ends ``discretisation`` and the
    message names the limit instead of suggesting a smaller step."""
    monkeypatch.setattr(disc, "AUTO_STEPS", 10)
    monkeypatch.setattr(disc, "MAX_REFINEMENTS", 0)
    _, res = _crane(TARGET)
    assert res.status_labels() == ["discretisation"], res.message
    assert "MAX_REFINEMENTS" in res.message[0]
    monkeypatch.setattr(disc, "MAX_REFINEMENTS", 4)
    monkeypatch.setattr(disc, "MAX_STEPS", 12)
    _, res = _crane(TARGET)
    assert res.status_labels() == ["discretisation"] and "MAX_STEPS" in res.message[0], res.message


def test_an_explicit_step_is_checked_but_not_refined():
    """``Integrator(method="rk4", step_size=2.0)`` stays what it says: the coarse crane plan ends
    ``discretisation`` (no refinement, no per-sample step info)."""
    _, res = _crane(TARGET, integrator=tp.Integrator(method="rk4", step_size=2.0))
    assert res.status_labels() == ["discretisation"] and "step_size" not in res.info
    assert res.info["settings"].integrator.step_size == 2.0


def test_a_piecewise_constant_basis_gets_rk4_on_its_breakpoints():
    """Not smooth: rk4, with a number of steps that is a multiple of the pieces."""
    basis = tp.PiecewiseConstantBasis(1, 6, T=T)
    res = tp.plan(Crane(), basis, [tp.EndpointTask(TARGET)], [0.0] * 4, [0.0] * basis.d, T, step="adaptive",
                  gains=(1.0,), max_iter=200)
    assert res.info["method"] == "rk4"
    steps = T / res.info["step_size"]
    assert torch.allclose(steps, steps.round()) and (steps.round() % 6 == 0).all(), steps


@pytest.mark.parametrize("variant", ["son-nomoto", "paper"])
def test_ship_plans_with_the_defaults_land_within_tol_on_the_continuous_system(variant):
    """Four ship targets in priority mode with the defaults (the paper variant's large rudder angles need a
    finer step than son-nomoto's): all converged, each within 1e-6 m of its target in scipy's DOP853."""
    targets = torch.tensor([[2000.0, 3500.0, -2 * math.pi / 3], [-3000.0, 1500.0, 2.0], [3500.0, -2500.0, 0.5],
                            [1000.0, -4000.0, -2.5]], dtype=torch.float64)
    prob, res = _ship(variant, targets)
    assert res.status_labels() == ["converged"] * 4, res.message
    miss = continuous_misses(prob.system, prob.basis, torch.tensor([prob.x0] * 4).numpy(), res.lam.numpy(),
                             targets.numpy(), prob.T)
    assert (miss <= 1e-6).all(), miss


def test_the_tolerance_is_split_between_the_grid_and_its_error():
    """discretisation_tol=None: the grid's end point to tol / 2 and the grid's error to tol / 2.  The fixed rule
    with gain 0.5 halves ||e1|| per iteration, so it stops in [tol / 4, tol / 2) with the split (it would
    stop in [tol / 2, tol) without); an explicit discretisation_tol keeps tol for the grid."""
    shown, inner = disc.split_tolerance(tp.PlannerSettings(tol=1e-6))
    assert (shown.tol, inner.tol, inner.discretisation_tol) == (1e-6, 0.5e-6, 0.5e-6)
    _, res = _crane(TARGET, step="fixed", gains=(0.5,), max_iter=500, tol=1e-3)
    assert res.status_labels() == ["converged"] and res.info["settings"].tol == 1e-3
    assert 0.25e-3 <= res.error_norm.item() < 0.5e-3, res.error_norm
    _, res = _crane(TARGET, step="fixed", gains=(0.5,), max_iter=500, tol=1e-3, discretisation_tol=1e-3)
    assert 0.5e-3 <= res.error_norm.item() < 1e-3, res.error_norm


def test_one_wild_lam0_does_not_set_the_step_of_the_batch():
    """Nine quiet samples and one wild lam0 (ten times the control): the step follows the batch's 90th
    percentile of the probe's estimate (the lower one: here a quiet sample's), not the wild sample."""
    basis = tp.FourierBasis(1, 4, omega=2 * math.pi / T)
    x0 = torch.zeros(10, 4, dtype=torch.float64)
    lam = torch.full((10, basis.d), 0.05, dtype=torch.float64)
    lam[3] *= 200.0
    auto = tp.Integrator(method="auto")
    batch, info = disc.choose_integrator(Crane(), basis, x0, lam, T, auto, 1e-6)
    wild, _ = disc.choose_integrator(Crane(), basis, x0[3:4], lam[3:4], T, auto, 1e-6)
    quiet, _ = disc.choose_integrator(Crane(), basis, x0[:1], lam[:1], T, auto, 1e-6)
    assert float(info["probe_error"][3]) > 1e3 * float(info["probe_error"][0])
    assert wild.step_size < batch.step_size == quiet.step_size, (wild.step_size, batch.step_size, quiet.step_size)
