"""Fault injection: poisoned samples end `diverged`, all others are bit-identical to a clean run."""
import math

import pytest
import torch
import torchplan as tp
from torchplan.ship.problem import paper_problem
from torchplan.testing.faults import FaultInjection


def _uni_problem(B, seed):
    gen = torch.Generator().manual_seed(seed)
    basis = tp.FourierBasis(2, 1, omega=2 * math.pi)
    x0 = 0.1 * torch.randn(B, 3, generator=gen, dtype=torch.float64)
    target = tp.rollout(tp.Unicycle(), basis, x0, torch.randn(B, basis.d, generator=gen, dtype=torch.float64), 1.0,
                        integrator=tp.Integrator(step_size=0.05)).x_T
    return basis, x0, target


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
@pytest.mark.parametrize("jacobian", ["variational", "autograd"])
def test_unicycle_faults_isolated(value, jacobian):
    basis, x0, target = _uni_problem(10, seed=0)
    # one backend for both runs (the wrapper is not pointwise, so the generated kernel declines it)
    kw = dict(gains=(0.3, 0.05), integrator=tp.Integrator(step_size=0.05, backend="torchdiffeq"), max_iter=200,
              jacobian=jacobian, step="fixed")
    tasks = [tp.EndpointTask(target), tp.ControlEnergyTask([1.0, 1.0])]
    lam0 = [0.5, 0, 0, 0.1, 0, 0]
    clean = tp.plan(tp.Unicycle(), basis, tasks, x0, lam0, 1.0, **kw)
    faulty_sys = FaultInjection(tp.Unicycle(), samples=[2, 7], after_iteration=4, value=value)
    faulty = tp.plan(faulty_sys, basis, tasks, x0, lam0, 1.0, callback=faulty_sys.callback, **kw)
    labels = faulty.status_labels()
    assert labels[2] == labels[7] == "diverged"
    assert faulty.iterations[2] == faulty.iterations[7] == 4
    assert faulty_sys.injected == 2
    others = [k for k in range(10) if k not in (2, 7)]
    assert [labels[k] for k in others] == [clean.status_labels()[k] for k in others]
    assert torch.equal(faulty.lam[others], clean.lam[others])  # bit-identical
    assert torch.equal(faulty.iterations[others], clean.iterations[others])
    assert torch.equal(faulty.error_norm[others], clean.error_norm[others])


@pytest.mark.slow
def test_ship_fault_isolated():
    prob = paper_problem("son-nomoto", T=300.0, target=[991.5, 20.0, 0.02],
                                     x0=[[0, 0, 0, 2.0, 0, 0]] * 4,
                                     lam0=[[3e5, 0, 0.02 * k, 0, 0] for k in range(4)])
    kw = dict(gains=(0.5,), max_iter=40, integrator=tp.Integrator(step_size=5.0, backend="torchdiffeq"))  # one backend
    clean = tp.plan(prob.system, prob.basis, prob.tasks("single"), prob.x0, prob.lam0, prob.T, **kw)
    fs = FaultInjection(prob.system, samples=[1], after_iteration=2)
    faulty = tp.plan(fs, prob.basis, prob.tasks("single"), prob.x0, prob.lam0, prob.T, callback=fs.callback, **kw)
    assert faulty.status_labels()[1] == "diverged"
    keep = [0, 2, 3]
    assert torch.equal(faulty.lam[keep], clean.lam[keep])
    assert torch.equal(faulty.status[keep], clean.status[keep])
