"""The generated C++ kernel's ``method="dop853"`` (torchplan/integrate/kernel/codegen_erk.py) on the CPU.

References: :func:`torchplan.integrate.rhs.erk_step` with the DOP853 tableau on
``variational_rhs``/``state_rhs`` (the same operations in the same order as the kernel: 1e-12
relative, measured ~1e-14; fused multiply-adds, the kernel's SIMD sin/cos and the stage times
``t0 + dt`` against ``t1`` round differently), ``torchdiffeq``'s adaptive ``dopri8`` at
rtol = atol = 1e-13 (the order), central finite differences (the sensitivity).  Batch-size
independence is exact (bit for bit), as for RK4 (tests/integrate/test_kernel.py).
"""
import math

import pytest
import torch

from torchplan import ContainerShip, FourierBasis, Integrator, LegendreBasis, PiecewiseConstantBasis, ShipBasis, Unicycle
from torchplan.integrate import rollout
from torchplan.integrate.backend import RolloutRequest
from torchplan.integrate.kernel import cpu
from torchplan.integrate.kernel.codegen import cpp_source
from torchplan.integrate.kernel.codegen_erk import kernel_source
from torchplan.integrate.rhs import erk_step, state_rhs, variational_rhs
from torchplan.integrate.settings import output_grid, time_grid, union_grid
from torchplan.integrate.tableau import tableau
from torchplan.systems.hovercraft import Hovercraft
from torchplan.systems.symbolic import trace

from ..helpers import central_fd_jacobian, perturbed_ship_batch, rel

f64 = torch.float64
TOL = 1e-12
TAB = tableau("dop853")


def dop(step):
    return Integrator(method="dop853", step_size=step, backend="kernel")


def kernel(system, basis, x0, lam, T, step, *, times=None, sensitivity=True):
    """The kernel backend called directly (no dependence on the dispatcher's method list)."""
    req = RolloutRequest(system=system, basis=basis, x0=x0, lam=lam, T=float(T), integrator=dop(step),
                         times=times, sensitivity=sensitivity)
    assert cpu.KernelBackend().unsupported(req) is None
    return cpu.KernelBackend().run(req)


def erk_reference(system, basis, x0, lam, grid, sensitivity=True):
    """``(x (B, K, n) at every node of grid, xi_T (B, n, d) or None)``: erk_step of DOP853 on ``grid``."""
    mask = basis.mask(dtype=f64)
    B, n = x0.shape
    if sensitivity:
        rhs, y = variational_rhs(system, basis, mask, lam), (x0, torch.zeros(B, n, lam.shape[1], dtype=f64))
    else:
        rhs, y = state_rhs(system, basis, mask, lam), x0
    xs = [x0]
    for k in range(grid.numel() - 1):
        y = erk_step(rhs, TAB, grid[k], grid[k + 1] - grid[k], y)
        xs.append(y[0] if sensitivity else y)
    return torch.stack(xs, 1), (y[1] if sensitivity else None)


def ship_case(B, variant="paper", T=1500.0, seed=0):
    x0, lam = perturbed_ship_batch(B, seed=seed)
    return ContainerShip(variant), ShipBasis.for_horizon(T), x0, lam, T


CASES = {
    # the paper case at the 15 s step: 100 steps
    "ship-paper": lambda B: (*ship_case(B), 15.0),
    # a last step clamped (20 / 0.3: 66 steps and one of 0.2), a constant G times a feature
    "hovercraft-fourier": lambda B: (Hovercraft(), FourierBasis(2, (1, 2), omega=2 * math.pi / 20.0),
                                     torch.tensor([[0.0, 0.0, 0.1, 0.5, 0.1, 0.05]] * B, dtype=f64),
                                     0.3 * torch.randn(B, 8, generator=torch.Generator().manual_seed(4), dtype=f64),
                                     20.0, 0.3),
    # a basis without a symbolic form: its features at the twelve stage times of every step
    "unicycle-piecewise": lambda B: (Unicycle(), PiecewiseConstantBasis(2, 4, T=8.0), torch.zeros(B, 3, dtype=f64),
                                     torch.randn(B, 8, generator=torch.Generator().manual_seed(5), dtype=f64), 8.0,
                                     0.5),
}


@pytest.mark.parametrize("B", [1, 3, 17])
@pytest.mark.parametrize("case", sorted(CASES))
def test_kernel_dop853_matches_erk_step(case, B):
    """End point and xi_T of the sensitivity kernel, the end point of the state kernel, against erk_step on
    time_grid; B = 1 (the one-lane block), 3 (a partial rest), 17 (two SIMD blocks and a rest)."""
    system, basis, x0, lam, T, step = CASES[case](B)
    X, xi = erk_reference(system, basis, x0, lam, time_grid(T, step))
    out = kernel(system, basis, x0, lam, T, step)
    assert out.backend == "kernel" and out.xi_T.shape == xi.shape
    assert rel(out.x_T, X[:, -1]) < TOL, rel(out.x_T, X[:, -1])
    assert rel(out.xi_T, xi) < TOL, rel(out.xi_T, xi)
    assert xi.abs().max() > 1e-2  # the sensitivity is not trivially small
    state = kernel(system, basis, x0, lam, T, step, sensitivity=False)
    Xs, _ = erk_reference(system, basis, x0, lam, time_grid(T, step), sensitivity=False)
    assert state.xi_T is None and rel(state.x_T, Xs[:, -1]) < TOL


def test_kernel_dop853_is_eighth_order_against_dopri8():
    """The paper case (B = 1): at 15 s the end point agrees with torchdiffeq's dopri8 at rtol = atol = 1e-13
    (position within 1e-9 m, heading within 1e-10 rad; measured 3e-10 m, 2e-12 rad: the reference's own
    error in the position), and halving the step from 30 s to 15 s divides the error of the heading and
    the velocities by more than 100 (2^8 = 256; measured 250-700; the positions are below the
    reference's accuracy at 15 s)."""
    from torchdiffeq import odeint

    from torchplan.ship.problem import paper_problem

    pp = paper_problem()
    x0, lam = torch.tensor([pp.x0], dtype=f64), torch.tensor([pp.lam0], dtype=f64)
    ref = odeint(state_rhs(pp.system, pp.basis, pp.basis.mask(dtype=f64), lam), x0,
                 torch.tensor([0.0, pp.T], dtype=f64), method="dopri8", rtol=1e-13, atol=1e-13)[-1]
    err = {h: (kernel(pp.system, pp.basis, x0, lam, pp.T, h, sensitivity=False).x_T - ref).abs()[0]
           for h in (30.0, 15.0)}
    assert err[15.0][:2].max() < 1e-9 and err[15.0][2] < 1e-10, err[15.0]
    ratio = err[30.0][2:] / err[15.0][2:]
    assert (ratio > 100).all(), ratio
    assert err[30.0][2] > 1e-10  # the 30 s error is well above the reference's


@pytest.mark.parametrize("case", ["ship-son-nomoto", "ship-legendre", "hovercraft-fourier", "unicycle-piecewise"])
def test_kernel_dop853_batch_size_independent_bit_for_bit(case):
    """A sample gives the same bits alone (B = 1, the one-lane block, with its columns side by side) and at
    every position of B = 19 (two SIMD blocks and a rest of 3), and in a shuffled batch."""
    if case == "ship-son-nomoto":
        system, basis, x0, lam, T, step = *ship_case(19, "son-nomoto", T=300.0, seed=8), 15.0
    elif case == "ship-legendre":
        x0 = perturbed_ship_batch(19, seed=2)[0]
        lam = torch.tensor([[3e5, 1e4, 0.1, -0.05, 0.02, 0.01]] * 19, dtype=f64) * (
            1 + 0.01 * torch.randn(19, 6, generator=torch.Generator().manual_seed(3), dtype=f64))
        system, basis, T, step = ContainerShip("son-nomoto"), LegendreBasis(2, (1, 3), T=150.0), 150.0, 15.0
    else:
        system, basis, x0, lam, T, step = CASES[case](19)
        g = torch.Generator().manual_seed(1)
        x0 = x0 * (1 + 1e-3 * torch.randn(x0.shape, generator=g, dtype=f64))
        lam = lam * (1 + 1e-2 * torch.randn(lam.shape, generator=g, dtype=f64))
    for sens in (True, False):
        big = kernel(system, basis, x0, lam, T, step, sensitivity=sens)
        for i in range(19):
            one = kernel(system, basis, x0[i:i + 1], lam[i:i + 1], T, step, sensitivity=sens)
            assert torch.equal(one.x_T[0], big.x_T[i]), (i, sens)
            assert not sens or torch.equal(one.xi_T[0], big.xi_T[i]), i
        perm = torch.randperm(19, generator=torch.Generator().manual_seed(0))
        shuf = kernel(system, basis, x0[perm], lam[perm], T, step, sensitivity=sens)
        assert torch.equal(shuf.x_T, big.x_T[perm]) and (not sens or torch.equal(shuf.xi_T, big.xi_T[perm]))


def test_union_grid():
    grid = time_grid(60.0, 15.0)
    times = output_grid(torch.tensor([1.0, 15.0 + 1e-12, 22.5, 30.0, 59.9999999999999], dtype=f64), 60.0)
    u = union_grid(grid, times, 60.0)
    # the grid node 15 is within 1e-12 T (6e-11) of the output time 15 + 1e-12: merged onto it; the nodes 0, 30
    # and 60 are output times; output times are all kept (60 - 1e-13 and 60: a step of 1e-13)
    assert u.tolist() == [0.0, 1.0, 15.0 + 1e-12, 22.5, 30.0, 45.0, 59.9999999999999, 60.0]
    assert torch.equal(union_grid(grid, output_grid(torch.tensor([15.0, 45.0], dtype=f64), 60.0), 60.0), grid)


@pytest.mark.parametrize("sens", [False, True])
def test_kernel_dop853_trajectory_on_a_1s_grid(sens):
    """A trajectory on a 1 s grid with a 15 s step (the paper case, 300 s): every output time is a step node
    (:func:`torchplan.integrate.union_grid`), so the trajectory is the eager erk_step on that union grid at the output
    times, to 1e-12 (no linear interpolation: a 15 s chord would be off by metres); a time off the 1 s
    grid (0.3 s) and ones near the step nodes too."""
    system, basis, x0, lam, T = ship_case(3, T=300.0, seed=4)
    times = torch.cat([torch.arange(1.0, 300.0, 1.0, dtype=f64), torch.tensor([0.3, 44.99999999999999], dtype=f64)])
    times = times.sort().values
    out = kernel(system, basis, x0, lam, T, 15.0, times=times, sensitivity=sens)
    full = output_grid(times, T)
    assert torch.equal(out.times, full) and out.x.shape == (3, full.numel(), 6)
    union = union_grid(time_grid(T, 15.0), full, T)
    X, xi = erk_reference(system, basis, x0, lam, union, sensitivity=sens)
    at = torch.searchsorted(union, full)
    assert torch.equal(union[at], full)  # every output time is a node
    assert rel(out.x, X[:, at]) < TOL, rel(out.x, X[:, at])
    assert rel(out.x_T, X[:, -1]) < TOL
    if sens:
        assert rel(out.xi_T, xi) < TOL


def test_kernel_dop853_sensitivity_matches_finite_differences():
    """xi_T against central differences of the kernel's end point in lam (the paper case, 15 s), four columns
    (both controls) and the whole matrix, to 1e-7 relative (measured 4e-11 to 3e-10): the derivative of the
    discrete end-point map."""
    from torchplan.ship.problem import paper_problem

    pp = paper_problem()
    x0, lam = torch.tensor([pp.x0], dtype=f64), torch.tensor([pp.lam0], dtype=f64)
    out = kernel(pp.system, pp.basis, x0, lam, pp.T, 15.0)

    def end(L):
        return kernel(pp.system, pp.basis, x0.expand(L.shape[0], -1).contiguous(), L.contiguous(), pp.T, 15.0,
                      sensitivity=False).x_T

    fd = central_fd_jacobian(end, lam[0], rel=1e-6, abs_=1e-6)  # (n, d)
    xi = out.xi_T[0]
    for j in (0, 1, 2, 4):
        col_err = (xi[:, j] - fd[:, j]).abs().max() / fd[:, j].abs().max()
        assert col_err < 1e-7, (j, col_err.item())
    assert rel(xi, fd) < 1e-7


def test_rollout_dop853_on_the_kernel_end_to_end():
    """``rollout(..., Integrator(method="dop853", backend="kernel"))`` (needs "dop853" among the fixed-step
    methods of torchplan.integrate.settings): the very bits of the backend's run, and the prepared call."""
    system, basis, x0, lam, T = ship_case(5, T=300.0, seed=6)
    integ = dop(15.0)
    tr = rollout(system, basis, x0, lam, T, integrator=integ, sensitivity=True)
    assert tr.backend == "kernel" and tr.fallback is None
    ref = kernel(system, basis, x0, lam, T, 15.0)
    assert torch.equal(tr.x_T, ref.x_T) and torch.equal(tr.xi_T, ref.xi_T)
    req = RolloutRequest(system=system, basis=basis, x0=x0, lam=lam, T=T, integrator=integ, times=None,
                         sensitivity=True)
    prep = cpu.KernelBackend().prepare(req)(x0, lam)
    assert torch.equal(prep.x_T, ref.x_T) and torch.equal(prep.xi_T, ref.xi_T)
    traj = rollout(system, basis, x0, lam, T, integrator=integ, times=torch.arange(1.0, T, 1.0, dtype=f64))
    assert traj.backend == "kernel" and traj.x.shape == (5, 301, 6) and torch.equal(traj.x[:, -1], traj.x_T)


def test_settings_sources_and_tables():
    """The kernel takes rk4 and dop853 (no options); kernel_source(method="rk4") is the RK4 text; the dop853
    source differs and its feature table has the twelve stage times (t0 and t1 exactly at c = 0, 1)."""
    k = cpu.KernelBackend()
    assert k.check_settings(Integrator(method="dop853", step_size=15.0)) is None
    assert "implements method='rk4' only" in k.check_settings(Integrator(method="dopri5"))
    assert "options" in k.check_settings(Integrator(method="dop853", step_size=1.0, options=dict(perturb=True)))
    model, owner = trace(Unicycle()), (0, 0, 1)
    rk4 = cpp_source(model, owner)
    assert kernel_source(model, owner, method="rk4") == rk4
    src = kernel_source(model, owner, method="dop853")
    assert src != rk4 and "S = 12" in src and "method=dop853" in src and "dt3" not in src
    with pytest.raises(ValueError, match="tableau"):
        kernel_source(model, owner, method="dopri5")
    basis = FourierBasis(2, 1, omega=1.0)
    grid = torch.tensor([0.0, 0.1, 0.3, 0.7, 2.9, 3.0, 7.1], dtype=f64)  # 0.7 + (2.9 - 0.7) is not 2.9
    phi = cpu.stage_features(basis, grid, "dop853")
    assert phi.shape == (grid.numel() - 1, 12, basis.d)
    assert torch.equal(phi[:, 0], basis.features(grid[:-1])) and torch.equal(phi[:, -1], basis.features(grid[1:]))
    assert torch.equal(phi[:, 6], basis.features(grid[:-1] + (grid[1:] - grid[:-1]) * TAB.c[6]))
    assert torch.equal(cpu.stage_features(basis, grid), cpu.stage_features(basis, grid, "rk4"))
    a = cpu.step_tables(basis, 3.0, 0.7, f64, torch.device("cpu"))
    b = cpu.step_tables(basis, 3.0, 0.7, f64, torch.device("cpu"), "dop853")
    assert a[1].shape[1] == 4 and b[1].shape[1] == 12 and torch.equal(a[0], b[0])
    assert cpu.kernel_library(Unicycle(), owner) != cpu.kernel_library(Unicycle(), owner, "dop853")
