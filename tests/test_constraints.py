"""Hard constraints: residual rows, their Jacobians, the fine-grid check and the planner's verdicts."""
import math

import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import torchplan as tp
from torchplan.constraints import ControlBound, ObstacleAvoidance, stack_constraints
from torchplan.integrate import Integrator, rollout
from torchplan.result import Status
from torchplan.tasks import TaskContext

from .helpers import central_fd_jacobian, rel

T = 4.0
INTEG = Integrator(step_size=0.05)


def uni_basis():
    return tp.FourierBasis(2, 2, omega=2 * math.pi / T)


def uni_lam0(basis, B=1):
    lam0 = torch.zeros(B, basis.d, dtype=torch.float64)
    lam0[:, 0] = 1.0
    lam0[:, basis.owner.index(1) + 1] = 0.3
    return lam0


def ctx_of(system, basis, x0, lam, constraint):
    c = constraint.bind(system, basis, T, batch_size=lam.shape[0], dtype=lam.dtype, device=lam.device)
    ep = tp.endpoint_jacobian(system, basis, x0, lam, T, integrator=INTEG)
    ctx = TaskContext(system=system, basis=basis, T=T, integrator=INTEG, index=torch.arange(lam.shape[0]), lam=lam,
                      x0=x0, y=ep.y, J_endpoint=ep.J, x_T=ep.x_T)
    return c, ctx


def test_control_bound_rows_are_sqrt_of_the_penalty_with_fd_jacobian():
    """rho = sqrt(int max(|omega| - (b - margin), 0)^2 dt) (trapezoid on the planning grid), zero
    and inactive inside the band; its Jacobian matches central differences (1e-6 relative)."""
    system, basis = tp.Unicycle(), uni_basis()
    lam = uni_lam0(basis, 2)
    lam[1, basis.owner.index(1) + 1] = 0.05  # max |omega| = 0.05: inside the band
    bound = ControlBound("omega", -0.2, 0.2, margin=0.01, samples=4001)
    c, ctx = ctx_of(system, basis, torch.zeros(2, 3, dtype=torch.float64), lam, bound)
    ev = c.residual(ctx)
    t = torch.linspace(0, T, 200001, dtype=torch.float64)
    w = basis.controls(lam[:1], t)[0, :, 1]
    exc = torch.clamp(w.abs() - 0.19, min=0.0) ** 2
    K_ref = (exc[1:] + exc[:-1]).sum() * 0.5 * (t[1] - t[0])
    assert abs(ev.value[0, 0].item() - math.sqrt(K_ref.item())) <= 1e-4 * math.sqrt(K_ref.item())
    assert ev.active.tolist() == [[True], [False]] and ev.value[1, 0].item() == 0.0
    assert ev.jacobian[1].abs().max().item() == 0.0

    def rho(pts):
        cc, cx = ctx_of(system, basis, torch.zeros(pts.shape[0], 3, dtype=torch.float64), pts, bound)
        return cc.residual(cx).value

    J_fd = central_fd_jacobian(rho, lam[0], rel=1e-6, abs_=1e-7)
    assert rel(ev.jacobian[0], J_fd) <= 1e-6


def test_obstacle_rows_differences_match_autograd():
    """The default central-difference Jacobian of the obstacle rows equals the exact autograd one
    (1e-6 relative), one row per disc, a disc the route misses inactive."""
    system, basis = tp.Unicycle(), uni_basis()
    lam = uni_lam0(basis)
    x0 = torch.zeros(1, 3, dtype=torch.float64)
    kw = dict(centers=[[2.0, 0.3], [2.0, 5.0]], radii=[0.5, 0.5], clearance=0.05)
    c1, ctx = ctx_of(system, basis, x0, lam, ObstacleAvoidance(**kw))
    c2, _ = ctx_of(system, basis, x0, lam, ObstacleAvoidance(**kw, jacobian="autograd"))
    ev1, ev2 = c1.residual(ctx), c2.residual(ctx)
    assert ev1.active.tolist() == [[True, False]]
    torch.testing.assert_close(ev1.value, ev2.value, rtol=1e-14, atol=0)
    assert rel(ev1.jacobian, ev2.jacobian) <= 1e-6
    assert ev1.jacobian[0, 1].abs().max().item() == 0.0


def test_obstacle_violation_is_the_largest_gap_on_the_check_grid():
    system, basis = tp.Unicycle(), uni_basis()
    lam = uni_lam0(basis)
    x0 = torch.zeros(1, 3, dtype=torch.float64)
    ob = ObstacleAvoidance([[2.0, 0.3]], [0.5], check_spacing=0.01)
    g = ob.violation(system, basis, x0, lam, T, INTEG)
    tr = rollout(system, basis, x0, lam, T, integrator=Integrator(step_size=0.05, backend="torchdiffeq"),
                 times=torch.linspace(0, T, 401, dtype=torch.float64))
    ref = 0.5 - torch.sqrt(((tr.x[0, :, :2] - torch.tensor([2.0, 0.3], dtype=torch.float64)) ** 2).sum(-1)).min()
    assert abs(g.item() - ref.item()) <= 1e-9


def test_pinv_rows_is_the_pinv_of_the_active_rows():
    """pinv(J, rows=mask) equals, per sample, the pseudo-inverse of the active rows alone (its other
    columns zero); the singularity test ignores inactive rows."""
    g = torch.Generator().manual_seed(3)
    J = torch.randn(4, 5, 7, generator=g, dtype=torch.float64)
    rows = torch.tensor([[1, 1, 0, 1, 0], [1, 0, 0, 0, 0], [1, 1, 1, 1, 1], [1, 0, 1, 1, 1]], dtype=torch.bool)
    J[1, 1:] = 0.0  # zero (inactive) rows: singular without the mask
    Jp, singular = tp.pinv(J, rows=rows)
    assert not singular.any()
    for b in range(4):
        a = rows[b]
        ref = torch.linalg.pinv(J[b][a])
        torch.testing.assert_close(Jp[b][:, a], ref, rtol=1e-10, atol=1e-12)
        assert Jp[b][:, ~a].abs().max().item() == 0.0 if (~a).any() else True
    _, sing = tp.pinv(J)
    assert bool(sing[1])


def test_stack_constraints_keeps_primary_rows_active():
    B, d = 2, 3
    prim = tp.TaskEval(value=torch.ones(B, 2), error=torch.ones(B, 2), jacobian=torch.ones(B, 2, d))
    row = tp.TaskEval(value=torch.zeros(B, 1), error=torch.zeros(B, 1), jacobian=torch.zeros(B, 1, d),
                      active=torch.tensor([[False], [True]]))
    st = stack_constraints(prim, [row])
    assert st.error.shape == (B, 3) and st.jacobian.shape == (B, 3, d)
    assert st.active.tolist() == [[True, True, False], [True, True, True]]


@pytest.mark.parametrize("step", ["adaptive", "fixed"])
def test_unicycle_plans_around_an_obstacle_within_a_rudder_like_bound(step):
    """Start (0, 0, 0), target (4, 0, 0), a disc of radius 0.5 on the straight line and |omega| <= 1.2:
    the plan converges, keeps the clearance on a 0.01 s check grid and the bound on a 0.001 s grid,
    checked here again independently (torchdiffeq on a 0.005 grid, dense control samples)."""
    system, basis = tp.Unicycle(), uni_basis()
    lam0 = uni_lam0(basis)
    cons = [ObstacleAvoidance([2.0, 0.0], 0.5, clearance=0.05, check_spacing=0.01),
            ControlBound("omega", -1.2, 1.2, check_spacing=0.001)]
    res = tp.plan(system, basis, [tp.EndpointTask([4.0, 0.0, 0.0])], torch.zeros(3, dtype=torch.float64), lam0, T,
                  integrator=INTEG, step=step, gains=(0.3,), max_iter=300, constraints=cons, column_scaling=False)
    assert res.status_labels() == ["converged"], res.message
    assert res.constraint_names == ["obstacle", "bound[omega]"]
    assert bool((res.constraint_violation <= 1e-9).all())
    tr = rollout(system, basis, torch.zeros(1, 3, dtype=torch.float64), res.lam, T,
                 integrator=Integrator(step_size=0.05, backend="torchdiffeq"),
                 times=torch.linspace(0, T, 801, dtype=torch.float64))
    dist = torch.sqrt(((tr.x[0, :, :2] - torch.tensor([2.0, 0.0], dtype=torch.float64)) ** 2).sum(-1))
    assert dist.min().item() >= 0.5
    w = basis.controls(res.lam, torch.linspace(0, T, 40001, dtype=torch.float64))[0, :, 1]
    assert w.abs().max().item() <= 1.2 + 1e-9
    assert (res.y_T - torch.tensor([[4.0, 0.0, 0.0]], dtype=torch.float64)).norm().item() <= 1e-6


def test_never_converged_on_a_plan_that_violates_a_hard_constraint():
    """A bound planned on a 3-point grid is met there but not in between: the fine check must turn
    every such sample into constraint_violated (never converged), and the violation it reports is
    the one found independently on a dense grid; samples within the bound stay converged."""
    system, basis = tp.Unicycle(), uni_basis()
    B = 6
    lam0 = uni_lam0(basis, B)
    g = torch.Generator().manual_seed(0)
    targets = torch.tensor([4.0, 0.0, 0.0], dtype=torch.float64) + 0.3 * torch.randn(B, 3, generator=g,
                                                                                      dtype=torch.float64)
    bound = ControlBound("omega", -0.3, 0.3, margin=0.0, samples=3, check_spacing=0.001)
    res = tp.plan(system, basis, [tp.EndpointTask(targets)], torch.zeros(B, 3, dtype=torch.float64), lam0, T,
                  integrator=INTEG, step="adaptive", gains=(1.0,), max_iter=200, constraints=[bound],
                  column_scaling=False)
    w = basis.controls(res.lam, torch.linspace(0, T, 40001, dtype=torch.float64))[..., 1]
    dense = (w.abs().amax(dim=1) - 0.3)
    met = res.error_norm <= 1e-6
    assert bool(met.any())
    for b in range(B):
        if not bool(met[b]):
            continue
        if dense[b].item() > 1e-9:
            assert res.status[b].item() == Status.CONSTRAINT_VIOLATED, (b, dense[b].item(), res.message[b])
            assert abs(res.constraint_violation[b, 0].item() - dense[b].item()) <= 1e-6
        else:
            assert res.status[b].item() == Status.CONVERGED
    assert (res.status == Status.CONSTRAINT_VIOLATED).any() and (res.status == Status.CONVERGED).any(), \
        "the case must exercise both verdicts"
    assert "constraint_violated" in " ".join(res.message) and "bound[omega] by" in " ".join(res.message)


def _fourier_omega_numpy(basis, lam, t):
    """The unicycle's second control (omega) of a :class:`~torchplan.FourierBasis` plan, written out in NumPy
    from the documented coefficient order ``(c, s_1, c_1, ..., s_k, c_k)`` (not through the basis code)."""
    import numpy as np

    lam = np.asarray(lam, float)
    off = 1 + 2 * basis.harmonics[0]  # the first control's coefficients come first
    c = lam[:, off:]
    w = basis.omega
    u = c[:, :1] + 0.0 * t[None, :]
    for j in range(1, basis.harmonics[1] + 1):
        u = u + c[:, 2 * j - 1:2 * j] * np.sin(j * w * t)[None, :] + c[:, 2 * j:2 * j + 1] * np.cos(j * w * t)[None, :]
    # |u''| <= sum_j (|s_j| + |c_j|) (j w)^2: bounds how far u can rise between two grid points
    curv = sum((np.abs(c[:, 2 * j - 1]) + np.abs(c[:, 2 * j])) * (j * w) ** 2 for j in range(1, basis.harmonics[1] + 1))
    return u, curv


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(bound=st.floats(min_value=0.15, max_value=0.8), samples=st.integers(min_value=2, max_value=40),
       margin=st.sampled_from([0.0, 1e-4, 0.02]), seed=st.integers(min_value=0, max_value=2**16),
       spread=st.floats(min_value=0.05, max_value=1.0), step=st.sampled_from(["adaptive", "fixed"]))
def test_constraint_verdicts_agree_with_an_independent_fine_grid(bound, samples, margin, seed, spread, step):
    """Property: for random bounds |omega| <= b, planning grids (2..40 points, too coarse to hold the bound between
    them), margins, targets and step rules on the unicycle, the verdicts agree with an independent evaluation of
    the returned controls in NumPy on a 1e-4 s grid (every check-grid point included):

    * a sample whose plan exceeds the bound there by more than the tolerance (1e-9) plus what a smooth control
      can rise between two check points (h^2/8 max|u''|, h = 1e-3 s) ends ``constraint_violated``, never
      ``converged``;
    * a ``converged`` sample respects the bound there to that tolerance, and meets the end point to 1e-6;
    * a ``constraint_violated`` sample met the end point, and its reported violation is the independent one on
      the check grid to 1e-9."""
    import numpy as np

    system, basis = tp.Unicycle(), uni_basis()
    B = 4
    lam0 = uni_lam0(basis, B)
    g = torch.Generator().manual_seed(seed)
    targets = torch.tensor([4.0, 0.0, 0.0], dtype=torch.float64) + spread * torch.randn(B, 3, generator=g,
                                                                                         dtype=torch.float64)
    h, tol = 0.001, 1e-9
    con = ControlBound("omega", -bound, bound, margin=margin, samples=samples, check_spacing=h, tolerance=tol)
    res = tp.plan(system, basis, [tp.EndpointTask(targets)], torch.zeros(B, 3, dtype=torch.float64), lam0, T,
                  integrator=INTEG, step=step, gains=(1.0,) if step == "adaptive" else (0.3,), max_iter=200,
                  constraints=[con], column_scaling=False)
    fine = np.linspace(0.0, T, 40001)
    u, curv = _fourier_omega_numpy(basis, res.lam.numpy(), fine)
    excess_fine = np.abs(u).max(axis=1) - bound
    slack = h * h / 8 * curv
    u_check, _ = _fourier_omega_numpy(basis, res.lam.numpy(), fine[::10])  # the check grid 0, h, ..., T
    excess_check = np.abs(u_check).max(axis=1) - bound
    labels = res.status_labels()
    met = (res.error_norm <= 1e-6).numpy()
    for b in range(B):
        event(labels[b])
        if met[b]:
            assert labels[b] in ("converged", "constraint_violated"), (b, labels[b])
            if excess_fine[b] > tol + slack[b]:
                assert labels[b] == "constraint_violated", (b, excess_fine[b], res.message[b])
        if labels[b] == "converged":
            assert met[b] and excess_fine[b] <= tol + slack[b], (b, excess_fine[b], slack[b])
        if labels[b] == "constraint_violated":
            assert met[b] and excess_check[b] > tol
            assert abs(res.constraint_violation[b, 0].item() - excess_check[b]) <= 1e-9, b


def test_constraints_input_errors():
    with pytest.raises(ValueError, match="constraints: expected a list"):
        tp.plan(tp.Unicycle(), uni_basis(), [tp.EndpointTask([1.0, 0.0, 0.0])], torch.zeros(3, dtype=torch.float64), uni_lam0(uni_basis())[0],
                T, gains=(0.1,), constraints=[tp.EndpointTask([0.0, 0.0, 0.0])])
    with pytest.raises(ValueError, match="control: unknown control 'delta'"):
        tp.plan(tp.Unicycle(), uni_basis(), [tp.EndpointTask([1.0, 0.0, 0.0])], torch.zeros(3, dtype=torch.float64), uni_lam0(uni_basis())[0],
                T, gains=(0.1,), constraints=[ControlBound("delta", -1, 1)])
    with pytest.raises(ValueError, match="radii: expected 1 positive radii"):
        ObstacleAvoidance([0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match="margin"):
        ControlBound(0, -1.0, 1.0, margin=2.0)


def test_per_sample_obstacles_batch_equals_single_solves():
    """Per-sample discs (B, J, 2): the batched plan equals each sample planned alone with its disc
    (same statuses, lam to 1e-9 relative)."""
    system, basis = tp.Unicycle(), uni_basis()
    centers = torch.tensor([[[2.0, 0.0]], [[2.0, 0.4]], [[2.5, -0.3]]], dtype=torch.float64)
    radii = torch.tensor([[0.5], [0.4], [0.4]], dtype=torch.float64)
    kw = dict(integrator=INTEG, step="adaptive", gains=(1.0,), max_iter=100, column_scaling=False)
    lam0 = uni_lam0(basis, 3)
    batch = tp.plan(system, basis, [tp.EndpointTask([4.0, 0.0, 0.0])], torch.zeros(3, 3, dtype=torch.float64), lam0, T,
                    constraints=[ObstacleAvoidance(centers, radii, clearance=0.05)], **kw)
    assert batch.status_labels() == ["converged"] * 3, batch.message
    for b in range(3):
        one = tp.plan(system, basis, [tp.EndpointTask([4.0, 0.0, 0.0])], torch.zeros(1, 3, dtype=torch.float64),
                      lam0[b:b + 1], T, constraints=[ObstacleAvoidance(centers[b], radii[b], clearance=0.05)], **kw)
        assert one.status_labels() == ["converged"]
        assert rel(batch.lam[b:b + 1], one.lam) <= 1e-9
        torch.testing.assert_close(batch.constraint_violation[b:b + 1], one.constraint_violation, rtol=1e-8, atol=1e-9)
    with pytest.raises(ValueError, match="centers: per-sample obstacles for 3 samples, the batch has 2"):
        tp.plan(system, basis, [tp.EndpointTask([4.0, 0.0, 0.0])], torch.zeros(2, 3, dtype=torch.float64), lam0[:2], T,
                constraints=[ObstacleAvoidance(centers, radii)], **kw)


@pytest.mark.parametrize("phase", ["after", "always"])
def test_constraint_phases_reach_the_same_kind_of_plan_and_count_both_phases(phase):
    """Both phases end converged with the clearance kept; "after" first converges on the end point
    alone (its history holds phase 1's rows then phase 2's, and the counters add up), "always"
    stacks the rows from the start."""
    system, basis = tp.Unicycle(), uni_basis()
    kw = dict(integrator=INTEG, step="adaptive", gains=(1.0,), max_iter=100, column_scaling=False, history=True)
    cons = [ObstacleAvoidance([[2.0, 0.0]], [0.5], clearance=0.05)]
    free = tp.plan(system, basis, [tp.EndpointTask([4.0, 0.0, 0.0])], torch.zeros(2, 3, dtype=torch.float64),
                   uni_lam0(basis, 2), T, **kw)
    res = tp.plan(system, basis, [tp.EndpointTask([4.0, 0.0, 0.0])], torch.zeros(2, 3, dtype=torch.float64),
                  uni_lam0(basis, 2), T, constraints=cons, constraint_phase=phase, **kw)
    assert res.status_labels() == ["converged"] * 2, res.message
    assert bool((res.constraint_violation <= -0.04).all())  # 5 cm clearance, 1 cm lost between nodes at most
    if phase == "after":
        # phase 2 is the stacked plan from phase 1's result: the counters are the sums, lam the same
        second = tp.plan(system, basis, [tp.EndpointTask([4.0, 0.0, 0.0])], torch.zeros(2, 3, dtype=torch.float64),
                         free.lam, T, constraints=cons, constraint_phase="always", **kw)
        assert torch.equal(res.iterations, free.iterations + second.iterations)
        assert torch.equal(res.evaluations, free.evaluations + second.evaluations)
        assert rel(res.lam, second.lam) <= 1e-12
        assert bool((second.iterations > 0).all())  # the free route crosses the disc
        n1 = free.history.error_norm.shape[0]
        torch.testing.assert_close(res.history.error_norm[:n1], free.history.error_norm, equal_nan=True)
        assert res.history.error_norm.shape[0] > n1
    with pytest.raises(ValueError, match="constraint_phase: expected one of"):
        tp.plan(system, basis, [tp.EndpointTask([4.0, 0.0, 0.0])], torch.zeros(3, dtype=torch.float64),
                uni_lam0(basis)[0], T, constraints=cons, constraint_phase="first", **kw)
