"""Manifold refinement (``PlannerSettings.refine``): lower the energy on the solution set ``e1 = 0``."""

import numpy as np
import pytest
import torch
import torchplan as tp
import torchplan.planner as planner

from .test_planner import UNI_INTEG, UNI_T, uni_plan, uni_setup


def _energy(lam, Q):
    return 0.5 * ((lam @ Q) * lam).sum(dim=1)


def test_refinement_reaches_the_constrained_minimum_of_scipy():
    """Unicycle, Q positive definite (every coefficient free): the refined plan is the local minimum of
    1/2 lam^T Q lam s.t. x_T(lam) = target that SLSQP finds from the unrefined plan (same discretised map)."""
    from scipy.optimize import minimize

    basis, x0, target, lam0 = uni_setup(4, seed=21)
    kw = dict(gains=(0.3, 0.05), step="adaptive", column_scaling=False)
    plain = uni_plan(basis, x0, target, lam0, **kw)
    ref = uni_plan(basis, x0, target, lam0, refine=40, **kw)
    assert plain.converged.all() and ref.converged.all(), (plain.status_labels(), ref.status_labels())
    assert (ref.error_norm <= 1e-6).all()
    Q = tp.ControlEnergyTask([1.0, 1.0]).gram(basis, UNI_T, dtype=torch.float64, device="cpu")
    E_plain, E_ref = _energy(plain.lam, Q), _energy(ref.lam, Q)
    assert (E_ref < E_plain).all()  # the refinement did something on every sample
    assert (ref.info["stationarity"] <= 1e-6).all(), ref.info["stationarity"]
    for k in range(4):
        def endpoint(lam):
            lt = torch.tensor(lam, dtype=torch.float64)[None]
            return (tp.rollout(tp.Unicycle(), basis, x0[k:k + 1], lt, UNI_T, integrator=UNI_INTEG).x_T[0]
                    - target[k]).numpy()

        def endpoint_jac(lam):
            lt = torch.tensor(lam, dtype=torch.float64)[None]
            return tp.endpoint_jacobian(tp.Unicycle(), basis, x0[k:k + 1], lt, UNI_T, integrator=UNI_INTEG).J[0].numpy()

        Qn = Q.numpy()
        sol = minimize(lambda v: 0.5 * v @ Qn @ v, plain.lam[k].numpy(), jac=lambda v: Qn @ v, method="SLSQP",
                       constraints=[dict(type="eq", fun=endpoint, jac=endpoint_jac)], options=dict(ftol=1e-14, maxiter=500))
        assert sol.success and np.abs(endpoint(sol.x)).max() <= 1e-7, sol.message
        # same local minimum: energies to 1e-5 relative (both meet the end point only to ~1e-6 m, times
        # multipliers of order 1), coefficients to 1e-4
        assert abs(E_ref[k].item() - sol.fun) <= 1e-5 * sol.fun, (k, E_ref[k].item(), sol.fun)
        np.testing.assert_allclose(ref.lam[k].numpy(), sol.x, rtol=0, atol=1e-4)


def test_refined_plan_satisfies_the_kkt_condition():
    """First-order condition, checked independently of the planner's null-space basis: Q lam = J1^T y."""
    basis, x0, target, lam0 = uni_setup(3, seed=22)
    ref = uni_plan(basis, x0, target, lam0, gains=(0.3, 0.05), step="adaptive", column_scaling=False, refine=40)
    assert ref.converged.all()
    Q = tp.ControlEnergyTask([1.0, 1.0]).gram(basis, UNI_T, dtype=torch.float64, device="cpu")
    J = tp.endpoint_jacobian(tp.Unicycle(), basis, x0, ref.lam, UNI_T, integrator=UNI_INTEG).J  # (B, 3, d)
    g = ref.lam @ Q
    y = torch.linalg.lstsq(J.transpose(1, 2), g.unsqueeze(-1)).solution
    resid = (J.transpose(1, 2) @ y).squeeze(-1) - g
    assert (resid.norm(dim=1) <= 1e-5 * g.norm(dim=1)).all(), resid.norm(dim=1) / g.norm(dim=1)


def test_refinement_counts_its_evaluations_and_spares_single_task_samples():
    basis, x0, target, lam0 = uni_setup(4, seed=23)
    seen = torch.zeros(4, dtype=torch.long)

    def count(state):
        seen[state.index] += 1

    gains = torch.tensor([[0.3, 0.05], [0.3, 0.0], [0.3, 0.05], [0.3, 0.0]], dtype=torch.float64)
    kw = dict(gains=gains, step="adaptive", column_scaling=False)
    plain = uni_plan(basis, x0, target, lam0, **kw)
    ref = uni_plan(basis, x0, target, lam0, refine=10, callback=count, **kw)
    assert ref.evaluations.tolist() == seen.tolist()
    assert (ref.evaluations[[0, 2]] > plain.evaluations[[0, 2]]).all()
    # zero second gain: not refined (same plan, same count, stationarity NaN)
    assert ref.evaluations[[1, 3]].tolist() == plain.evaluations[[1, 3]].tolist()
    torch.testing.assert_close(ref.lam[[1, 3]], plain.lam[[1, 3]], rtol=0, atol=0)
    assert torch.isnan(ref.info["stationarity"][[1, 3]]).all()
    assert (ref.info["refine_steps"][[0, 2]] >= 1).all()


def test_refinement_keeps_coefficients_the_energy_does_not_weigh():
    """sigma = diag(0, 1): the first control's coefficients have no energy; the refinement leaves them."""
    basis, x0, target, lam0 = uni_setup(3, seed=24)
    tasks = [tp.EndpointTask(target), tp.ControlEnergyTask([0.0, 1.0])]
    kw = dict(gains=(0.3, 0.05), step="adaptive", column_scaling=False, integrator=UNI_INTEG, max_iter=300)
    plain = tp.plan(tp.Unicycle(), basis, tasks, x0, lam0, UNI_T, **kw)
    ref = tp.plan(tp.Unicycle(), basis, tasks, x0, lam0, UNI_T, refine=40, **kw)
    assert plain.converged.all() and ref.converged.all()
    frozen = torch.tensor(basis.owner) == 0
    torch.testing.assert_close(ref.lam[:, frozen], plain.lam[:, frozen], rtol=0, atol=0)
    assert (ref.task_values[1] <= plain.task_values[1]).all()


def test_refine_validated():
    with pytest.raises(ValueError, match="refine: the manifold refinement runs after the adaptive rule"):
        tp.PlannerSettings(step="fixed", refine=5)
    with pytest.raises(ValueError, match="refine: must be a non-negative integer"):
        tp.PlannerSettings(step="adaptive", refine=-1)
