"""Tasks: values, errors and Jacobians against closed forms and finite differences."""
import math

import pytest
import torch

import torchplan as tp

from .helpers import bind, central_fd_jacobian


def _ctx(system, basis, x0, lam, T, integ=tp.Integrator(step_size=0.05)):
    ep = tp.endpoint_jacobian(system, basis, x0, lam, T, integrator=integ)
    return tp.TaskContext(system=system, basis=basis, T=T, integrator=integ, index=torch.arange(lam.shape[0]), lam=lam,
                          x0=x0, y=ep.y, J_endpoint=ep.J, x_T=ep.x_T)


def test_endpoint_task_error_per_sample_targets():
    uni, basis = tp.Unicycle(), tp.FourierBasis(2, 1, omega=2 * math.pi)
    x0 = torch.zeros(3, 3, dtype=torch.float64)
    lam = torch.randn(3, 6, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    targets = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], dtype=torch.float64)
    ctx = _ctx(uni, basis, x0, lam, 1.0)
    task = bind(tp.EndpointTask(targets), ctx)
    ctx.index = torch.tensor([2, 0, 1])  # active samples in another order
    ev = task.evaluate(ctx)
    torch.testing.assert_close(ev.error, ctx.y - targets[[2, 0, 1]])


def test_control_energy_task_matches_fd():
    T = 1500.0
    basis = tp.ShipBasis.for_horizon(T)
    lam = torch.tensor([[3e5, 0.01, 0.1, -0.03, 0.02]], dtype=torch.float64)
    task = tp.ControlEnergyTask([0.0, 1.0])
    ctx = _ctx(tp.ContainerShip(), basis, torch.tensor([[0, 0, 0, 2.0, 0, 0]], dtype=torch.float64), lam, 10.0,
               tp.Integrator(step_size=5.0))
    ctx.T = T
    ev = bind(task, ctx).evaluate(ctx)
    # closed form over whole periods (omega = 2 pi / T): T * l2^2 + T/2 (l3^2 + l4^2 + l5^2), halved
    l2, l3, l4, l5 = lam[0, 1:].tolist()
    K = 0.5 * (T * l2**2 + T / 2 * (l3**2 + l4**2 + l5**2))
    assert ev.value.item() == pytest.approx(K, rel=1e-12)
    assert ev.error.item() == ev.value.item()
    fd = central_fd_jacobian(lambda L: task.energy(basis, L, T)[:, None], lam[0])
    torch.testing.assert_close(ev.jacobian[0], fd, rtol=1e-8, atol=1e-10)


def test_function_task_jacobian_matches_fd():
    """Generic task: mean squared distance of the sampled path from the origin."""
    uni, basis = tp.Unicycle(), tp.FourierBasis(2, 1, omega=2 * math.pi)
    times = torch.linspace(0, 1, 21, dtype=torch.float64)
    integ = tp.Integrator(step_size=0.05)

    def path_cost(lam, traj):
        return (traj.x[..., :2] ** 2).sum(-1).mean(-1, keepdim=True)

    x0 = torch.tensor([[0.2, -0.1, 0.4]], dtype=torch.float64)
    lam = torch.tensor([[1.0, 0.3, -0.2, 0.5, 0.1, 0.2]], dtype=torch.float64)
    ctx = _ctx(uni, basis, x0, lam, 1.0, integ)
    task = bind(tp.FunctionTask(path_cost, 1, times=times, name="path"), ctx)
    ev = task.evaluate(ctx)

    def value(L):
        tr = tp.rollout(uni, basis, x0.expand(L.shape[0], -1), L, 1.0, integrator=integ, times=times)
        return path_cost(L, tr)

    torch.testing.assert_close(ev.value, value(lam))
    torch.testing.assert_close(ev.jacobian[0], central_fd_jacobian(value, lam[0]), rtol=1e-7, atol=1e-9)
