"""Fault injection: poisoned samples end `diverged`, all others end as in a clean run (torchdiffeq: bit-identical; default kernel backend, adaptive rule: lam to 1e-12)."""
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
    kw = dict(gains=(0.3, 0.05), integrator=tp.Integrator(method="rk4", step_size=0.05, backend="torchdiffeq"),
              max_iter=40, jacobian=jacobian, step="fixed", discretisation_tol=float("inf"))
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


def _kernel_available():
    import shutil

    from torchplan.integrate.kernel.build import compiler

    try:
        return shutil.which(compiler()) is not None
    except Exception:  # no compiler configured
        return False


@pytest.mark.slow
@pytest.mark.skipif(not _kernel_available(), reason="no C++ compiler: the default backend would be torchdiffeq")
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_ship_faults_isolated_on_the_default_backend_with_the_adaptive_rule(value):
    """The default backend (``Integrator(compile=True)``: the generated C++ kernel) and ``step="adaptive"``: the
    poisoned samples (NaN or inf in y and J from iteration 2 on, OutputFaultInjection keeps the kernel) end
    ``diverged``; every other sample ends as in a clean run, with the same status, counters, and lam to 1e-12
    relative (observed: bit-identical; the tolerance allows the kernel's vector and remainder lanes to round
    differently when the batch shrinks)."""
    from torchplan.testing.faults import OutputFaultInjection

    B = 6
    prob = paper_problem("son-nomoto", T=600.0, target=[[1150.0 + 15 * k, 60.0 - 20 * k, 0.05 * (k - 2)] for k in range(B)],
                         x0=[[0, 0, 0, 2.0, 0, 0]] * B, lam0=[[3e5, 0.0, 0.01 * k, 0, 0] for k in range(B)])
    kw = dict(gains=(0.08, 0.04), step="adaptive", max_iter=100, integrator=tp.Integrator(compile=True))
    tasks = prob.tasks("priority")
    clean = tp.plan(prob.system, prob.basis, tasks, prob.x0, prob.lam0, prob.T, **kw)
    fs = OutputFaultInjection(prob.system, samples=[1, 4], after_iteration=2, value=value)
    faulty = tp.plan(fs, prob.basis, tasks, prob.x0, prob.lam0, prob.T, callback=fs.callback, **kw)
    assert clean.backend == faulty.backend == "kernel", (clean.backend, faulty.backend, faulty.fallback)
    labels = faulty.status_labels()
    assert labels[1] == labels[4] == "diverged", labels
    assert fs.injected >= 2
    keep = [0, 2, 3, 5]
    assert [labels[k] for k in keep] == [clean.status_labels()[k] for k in keep] == ["converged"] * 4
    assert torch.equal(faulty.iterations[keep], clean.iterations[keep])
    assert torch.equal(faulty.evaluations[keep], clean.evaluations[keep])
    scale = clean.lam[keep].abs().amax(dim=0)
    assert ((faulty.lam[keep] - clean.lam[keep]).abs() / scale).max().item() <= 1e-12
