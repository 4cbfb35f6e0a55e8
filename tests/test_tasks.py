"""Tasks: values, errors and Jacobians against closed forms and finite differences."""
import math

import pytest
import torch
import torchplan as tp
from torchplan.planner import priority_update
from torchplan.tasks import TaskContext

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


F64 = torch.float64


def central_fd(fun, lam, h):
    """Central differences of ``fun: (K, d) -> (K,)`` at ``lam (d,)`` with steps ``h (d,)``: ``(d,)``."""
    E = torch.diag(h)
    vals = fun(torch.cat([lam + E, lam - E]))
    d = lam.numel()
    return (vals[:d] - vals[d:]) / (2 * h)


def ctx_for(system, basis, x0, lam, T, integ):
    ep = tp.endpoint_jacobian(system, basis, x0, lam, T, integrator=integ)
    return TaskContext(system=system, basis=basis, T=T, integrator=integ, index=torch.arange(lam.shape[0]),
                       lam=lam, x0=x0, y=ep.y, J_endpoint=ep.J, x_T=ep.x_T)


# ---- ControlBoundTask --------------------------------------------------------

def test_bound_zero_inside_positive_outside():
    T = 1500.0
    b = tp.ShipBasis.for_horizon(T)
    task = tp.ControlBoundTask(1, -0.175, 0.175, samples=3001)
    inside = torch.tensor([[3e5, 0.05, 0.06, -0.04, 0.02]], dtype=F64)  # |delta| <= 0.17
    outside = torch.tensor([[3e5, 0.10, 0.20, 0.0, 0.0]], dtype=F64)  # delta up to 0.3
    assert task.value(b, inside, T).item() == 0.0
    # closed form of the excess integral for delta = 0.1 + 0.2 sin(w t): numeric reference by fine trapezoid
    t = torch.linspace(0, T, 200001, dtype=F64)
    dl = 0.1 + 0.2 * torch.sin(2 * math.pi / T * t)
    ref = torch.trapezoid(torch.clamp(dl - 0.175, min=0) ** 2, t)
    assert task.value(b, outside, T).item() == pytest.approx(ref.item(), rel=1e-5)
    low = tp.ControlBoundTask(1, lower=0.15)  # lower bound only: 0.1 - 0.2 < 0.15 too
    assert low.value(b, outside, T).item() > 0
    with pytest.raises(ValueError, match="lower/upper"):
        tp.ControlBoundTask(1, 0.2, 0.1)


def test_bound_jacobian_vs_central_differences():
    T = 10.0
    b = tp.FourierBasis.for_horizon(2, 2, T)
    task = tp.ControlBoundTask(0, -0.5, 0.8, samples=2001)
    g = torch.Generator().manual_seed(0)
    lam = torch.randn(1, b.d, dtype=F64, generator=g)
    lam[0, 0] = 0.3
    ctx = TaskContext(system=tp.Unicycle(), basis=b, T=T, integrator=tp.Integrator(step_size=0.1),
                      index=torch.arange(1), lam=lam, x0=torch.zeros(1, 3, dtype=F64), y=None, J_endpoint=None, x_T=None)
    ev = bind(task, ctx).evaluate(ctx)
    assert ev.value.item() > 0.1
    fd = central_fd(lambda L: task.value(b, L, T), lam[0], torch.full((b.d,), 1e-6, dtype=F64))
    assert (ev.jacobian[0, 0] - fd).abs().max() <= 1e-6 * fd.abs().max()


def test_satisfied_bound_is_skipped_by_the_planner():
    """K = 0 gives J = 0: the 3-task step equals the 2-task step exactly (J# = 0, P = I)."""
    T = 3.0
    b = tp.FourierBasis.for_horizon(2, 1, T)
    uni, integ = tp.Unicycle(), tp.Integrator(step_size=0.05)
    x0 = torch.zeros(2, 3, dtype=F64)
    lam = torch.tensor([[0.4, 0.1, 0.0, 0.2, 0.05, 0.0], [0.4, 0.1, 0.0, 0.2, 0.05, 0.0]], dtype=F64)
    ctx = ctx_for(uni, b, x0, lam, T, integ)
    end, en = bind(tp.EndpointTask([1.0, 0.5, 0.3]), ctx), bind(tp.ControlEnergyTask([1.0, 1.0]), ctx)
    loose = bind(tp.ControlBoundTask(0, -5.0, 5.0), ctx)
    tight = bind(tp.ControlBoundTask(0, -0.1, 0.1), ctx)
    e_end, e_en = end.evaluate(ctx), en.evaluate(ctx)
    ev_loose = loose.evaluate(ctx)
    assert ev_loose.value.abs().max() == 0 and ev_loose.jacobian.abs().max() == 0
    g3 = torch.tensor([[0.5, 0.3, 0.1]], dtype=F64).expand(2, 3)
    s3, _ = priority_update([e_end, ev_loose, e_en], g3)
    s2, _ = priority_update([e_end, e_en], g3[:, [0, 2]])
    assert torch.equal(s3, s2)
    s3t, _ = priority_update([e_end, tight.evaluate(ctx), e_en], g3)
    assert (s3t - s2).abs().max() > 1e-4  # an active bound changes the step


def test_bound_stack_plans_inside_the_bound():
    """Unicycle: end point > |omega| <= 0.4 > energy reaches the target and cuts the violation.

    Free (end point > energy) max |omega| is about 0.46.  With the bound task the
    violation integral drops by more than 10x, but not to zero: the energy term,
    projected by P_1 P_2 (the paper's product formula), still pushes against the
    bound, and the two settle at a residual that shrinks with gamma_3 / gamma_2
    (documented in docs/beyond_the_paper.md).
    """
    T = 3.0
    b = tp.FourierBasis.for_horizon(2, 1, T)
    integ = tp.Integrator(step_size=0.1)
    tgt = [1.2, 0.8, 1.0]
    lam0 = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]
    kw = dict(integrator=integ, max_iter=300, extra_iterations=100, step="fixed")
    free = tp.plan(tp.Unicycle(), b, [tp.EndpointTask(tgt), tp.ControlEnergyTask([1.0, 1.0])], [0.0] * 3, lam0, T,
                   gains=(0.5, 0.02), **kw)
    bound = tp.ControlBoundTask(1, -0.4, 0.4)
    res = tp.plan(tp.Unicycle(), b, [tp.EndpointTask(tgt), bound, tp.ControlEnergyTask([1.0, 1.0])], [0.0] * 3, lam0, T,
                  gains=(0.5, 0.5, 0.02), **kw)
    t = torch.linspace(0, T, 3001, dtype=F64)
    w_free = b.controls(free.lam, t)[0, :, 1].abs().max().item()
    w_bnd = b.controls(res.lam, t)[0, :, 1].abs().max().item()
    K_free = bound.value(b, free.lam, T).item()
    K_bnd = bound.value(b, res.lam, T).item()
    assert int(res.status[0]) == int(tp.Status.CONVERGED) and res.error_norm[0] <= 1e-6
    assert w_free > 0.44  # the bound is active without the task ...
    assert K_bnd < 0.1 * K_free and w_bnd < w_free - 0.02  # ... and mostly enforced with it


# ---- ObstacleTask ------------------------------------------------------------

def test_obstacle_value_and_jacobian_vs_central_differences():
    T = 2.0
    b = tp.FourierBasis.for_horizon(2, 1, T)
    hc, integ = tp.Hovercraft(), tp.Integrator(step_size=0.02)
    x0 = torch.tensor([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0]], dtype=F64)
    lam = torch.tensor([[0.2, 0.05, 0.0, 0.1, 0.0, 0.02]], dtype=F64)
    times = torch.linspace(0, T, 101, dtype=F64)
    tr = tp.rollout(hc, b, x0, lam, T, integrator=integ, times=times)
    mid = tr.x[0, 50, :2]
    obst = tp.ObstacleTask([mid.tolist(), [50.0, 50.0]], [0.2, 1.0], clearance=0.1, times=times)
    far = tp.ObstacleTask([[50.0, 50.0]], [1.0], clearance=0.1, times=times)
    ctx = ctx_for(hc, b, x0, lam, T, integ)
    ev = bind(obst, ctx).evaluate(ctx)
    assert ev.value.item() > 0
    ev_far = bind(far, ctx).evaluate(ctx)
    assert ev_far.value.item() == 0 and ev_far.jacobian.abs().max() == 0

    def value(L):
        trL = tp.rollout(hc, b, x0.expand(L.shape[0], -1), L, T, integrator=integ, times=times)
        return obst._penetration(L, trL)

    fd = central_fd(value, lam[0], torch.full((b.d,), 1e-6, dtype=F64))
    assert (ev.jacobian[0, 0] - fd).abs().max() <= 1e-5 * fd.abs().max()
    # value by hand: trapezoid of (r + c - dist)_+^2 over the sampled route
    dist = (tr.x[0, :, :2] - mid).norm(dim=1)
    ref = torch.trapezoid(torch.clamp(0.3 - dist, min=0) ** 2, tr.times)
    assert ev.value.item() == pytest.approx(ref.item(), rel=1e-10)


def test_obstacle_bad_arguments():
    with pytest.raises(ValueError, match="centers"):
        tp.ObstacleTask([[0.0, 0.0, 0.0]], [1.0], times=[0.0, 1.0])
    with pytest.raises(ValueError, match="radii"):
        tp.ObstacleTask([[0.0, 0.0], [1.0, 1.0]], [1.0, -1.0], times=[0.0, 1.0])
    with pytest.raises(ValueError, match="times"):
        tp.ObstacleTask([[0.0, 0.0]], [1.0])


def test_reused_energy_task_follows_the_basis_it_is_planned_with():
    """One ControlEnergyTask planned with omega = 2 pi, then with omega = pi, gives what a fresh
    task gives at omega = pi: nothing of the first basis (its Gram matrix) survives in the task.

    The first basis is freed before the second is built, so that CPython hands the second one the
    first one's address: a cache keyed by ``id(basis)`` would then return the old Gram matrix."""
    uni, T, integ = tp.Unicycle(), 1.0, tp.Integrator(step_size=0.05)
    x0 = torch.zeros(1, 3, dtype=torch.float64)
    target = torch.tensor([[1.0, 0.5, 0.3]], dtype=torch.float64)
    lam0 = torch.tensor([0.5, 0.0, 0.0, 0.1, 0.0, 0.0], dtype=torch.float64)
    kw = dict(gains=(0.3, 0.05), max_iter=300, integrator=integ)

    def energy(lam, omega):  # 1/2 lam^T Q lam from a Gram matrix built here
        Q = tp.FourierBasis(2, 1, omega=omega).gram([1.0, 1.0], T, dtype=torch.float64)
        return 0.5 * (lam @ Q * lam).sum().item()

    reused = tp.ControlEnergyTask([1.0, 1.0])
    basis = tp.FourierBasis(2, 1, omega=2 * math.pi)
    first = tp.plan(uni, basis, [tp.EndpointTask(target), reused], x0, lam0, T, **kw)
    del basis
    basis = tp.FourierBasis(2, 1, omega=math.pi)
    again = tp.plan(uni, basis, [tp.EndpointTask(target), reused], x0, lam0, T, **kw)
    fresh = tp.plan(uni, basis, [tp.EndpointTask(target), tp.ControlEnergyTask([1.0, 1.0])], x0, lam0, T, **kw)
    assert first.converged.all() and fresh.converged.all() and again.converged.all()
    assert again.iterations.tolist() == fresh.iterations.tolist()
    # same computation, same rounding: equal to 1e-12 (a stale Gram matrix moves lam by about 0.1)
    torch.testing.assert_close(again.lam, fresh.lam, rtol=0, atol=1e-12)
    assert energy(again.lam, math.pi) == pytest.approx(energy(fresh.lam, math.pi), rel=1e-12)
    # the two bases do lead to different plans (so the comparison above can tell them apart)
    assert (first.lam - fresh.lam).abs().max().item() > 1e-2
