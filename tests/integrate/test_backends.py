"""The fused and compiled RK4 backends (torchplan/integrate/) against torchdiffeq's rk4; backend selection.

Tolerances: end points and sensitivities 1e-10 relative (measured ~1e-15;
the schemes are the same, only the operation order differs), planner lam
1e-9 relative (the brief's bar for results of the default path).
"""
import math

import pytest
import torch

import torchplan as tp
from torchdiffeq import odeint
from torchplan import (
    ContainerShip,
    FourierBasis,
    Integrator,
    ShipBasis,
    Unicycle,
    endpoint_jacobian,
    rollout,
)
from torchplan.integrate import time_grid
from torchplan.ship.problem import paper_problem
from torchplan.systems.base import linearize_autograd

from ..helpers import perturbed_ship_batch as ship_batch, rel

f64 = torch.float64
TDQ = Integrator(backend="torchdiffeq")
FUSED = Integrator(backend="fused")




@pytest.mark.parametrize("variant", ["paper", "son-nomoto"])
@pytest.mark.parametrize("T", [200.0, 201.0])  # 201: the last step is 1 s (clamped grid)
def test_fused_matches_torchdiffeq_ship(variant, T):
    ship, basis = ContainerShip(variant), ShipBasis.for_horizon(T)
    x0, lam = ship_batch()
    ref = rollout(ship, basis, x0, lam, T, integrator=TDQ, sensitivity=True)
    out = rollout(ship, basis, x0, lam, T, integrator=FUSED, sensitivity=True)
    assert rel(out.x_T, ref.x_T) < 1e-10
    assert rel(out.xi_T, ref.xi_T) < 1e-10
    # the sensitivity is not trivially small: it moves the end point by metres
    assert out.xi_T.abs().max() > 1.0


def test_fused_matches_torchdiffeq_unicycle_generic_path():
    sys_, basis = Unicycle(), FourierBasis(2, 1, omega=2 * math.pi / 10.0)
    x0 = torch.zeros(4, 3, dtype=f64)
    lam = torch.randn(4, basis.d, generator=torch.Generator().manual_seed(1), dtype=f64)
    ref = rollout(sys_, basis, x0, lam, 10.0, integrator=Integrator(step_size=0.1, backend="torchdiffeq"), sensitivity=True)
    out = rollout(sys_, basis, x0, lam, 10.0, integrator=Integrator(step_size=0.1, backend="fused"), sensitivity=True)
    assert rel(out.x_T, ref.x_T) < 1e-10 and rel(out.xi_T, ref.xi_T) < 1e-10


def test_fused_state_rollout_and_autograd_jacobian():
    """RK4 at 5 s (dop853 through the fused backend: tests/integrate/test_tableau.py)."""
    ship, basis = ContainerShip(), ShipBasis.for_horizon(100.0)
    x0, lam = ship_batch(2, seed=3)
    tdq, fused = (Integrator(method="rk4", step_size=5.0, backend=b) for b in ("torchdiffeq", "fused"))
    ref = rollout(ship, basis, x0, lam, 100.0, integrator=tdq)
    out = rollout(ship, basis, x0, lam, 100.0, integrator=fused)
    assert out.backend == "fused" and rel(out.x_T, ref.x_T) < 1e-10
    ja = endpoint_jacobian(ship, basis, x0, lam, 100.0, method="autograd", integrator=fused)
    jv = endpoint_jacobian(ship, basis, x0, lam, 100.0, method="variational", integrator=tdq)
    assert rel(ja.J, jv.J) < 1e-10


def test_time_grid_is_torchdiffeqs():
    g = time_grid(1500.0, 2.0)
    assert g.numel() == 751 and g[-1].item() == 1500.0 and torch.all(g[1:] - g[:-1] == 2.0)
    g = time_grid(201.0, 2.0)
    assert g.numel() == 102 and g[-1].item() == 201.0 and (g[-1] - g[-2]).item() == 1.0
    # torchdiffeq visits exactly these points: count the rhs calls of its rk4 (4 per step)
    calls = []
    odeint(lambda t, y: (calls.append(float(t)), -y)[1], torch.ones(1, dtype=f64), torch.tensor([0.0, 201.0], dtype=f64),
           method="rk4", options=dict(step_size=2.0))
    assert len(calls) == 4 * (g.numel() - 1) and calls[-1] == 201.0


def test_ship_pointwise_matches_linearize_and_autograd():
    ship = ContainerShip("son-nomoto")
    g = torch.Generator().manual_seed(5)
    B, d = 7, 5
    x = torch.randn(B, 6, generator=g, dtype=f64)
    x[:, 3] += 3.0
    u = torch.randn(B, 2, generator=g, dtype=f64) * torch.tensor([1e5, 0.1], dtype=f64)
    xi = torch.randn(B, 6, d, generator=g, dtype=f64)
    psi = torch.randn(2, d, generator=g, dtype=f64)
    F_ad, A_ad, G_ad = linearize_autograd(ship, x, u)  # autograd reference
    want = A_ad @ xi + G_ad @ psi
    # batch-last layout of the fused backend
    F, dxi = ship.variational_pointwise(tuple(x.T[i:i + 1] for i in range(6)), tuple(xi[:, i, :].T for i in range(6)),
                                        tuple(u.T[k:k + 1] for k in range(2)), tuple(psi[k].unsqueeze(1) for k in range(2)))
    assert rel(torch.cat(F, 0).T, F_ad) < 1e-13
    assert rel(torch.stack(dxi, 0).permute(2, 0, 1), want) < 1e-13


def test_backend_selection_is_recorded():
    """Every trajectory names the backend that ran; auto falls back explicitly, explicit names refuse."""
    uni, basis = tp.Unicycle(), tp.FourierBasis(2, 1, omega=1.0)
    x0, lam = torch.zeros(2, 3, dtype=f64), torch.ones(2, basis.d, dtype=f64)

    def run(integ, **kw):
        return tp.rollout(uni, basis, x0, lam, 1.0, integrator=integ, **kw)

    step = dict(step_size=0.1)
    assert run(Integrator(**step)).backend == "kernel"  # the generated kernel by default (tests/integrate/test_kernel.py)
    lam = lam.clone().requires_grad_(True)  # below: requests the kernel declines (autograd), to see the rest of the order
    tr = run(Integrator(backend="fused", **step), sensitivity=True)
    assert (tr.backend, tr.compiled, tr.fallback) == ("fused", False, None)
    tr = run(Integrator(compile=True, **step))  # state-only: not compiled, said so
    assert tr.backend == "fused" and not tr.compiled and "compiled: compiles sensitivity rollouts only" in tr.fallback
    tr = run(Integrator(compile=True, **step), times=[0.5])  # time grid: the reference backend
    assert tr.backend == "torchdiffeq" and "fused: returns end points only" in tr.fallback
    with pytest.raises(ValueError, match="'fused' returns end points only"):
        run(Integrator(backend="fused", **step), times=[0.5])
    for kw, word in [(dict(backend="jax"), "backend"), (dict(method="dopri5", backend="fused"), "backend"),
                     (dict(unroll=0), "unroll"), (dict(backend="fused", options={"perturb": False}), "backend")]:
        with pytest.raises(ValueError, match=word):
            Integrator(**kw)


def test_compile_failure_falls_back_once_and_is_recorded(monkeypatch):
    """A failing torch.compile: one warning, the eager fused backend runs, every result says why."""
    from torchplan.integrate import get_backend

    backend = get_backend("compiled")
    backend.reset()

    def broken(*args, **kwargs):
        raise OSError("no C++ compiler found")

    monkeypatch.setattr(backend, "_run", broken)
    uni, basis = tp.Unicycle(), tp.FourierBasis(2, 1, omega=1.0)
    x0, lam = torch.zeros(1, 3, dtype=f64), torch.ones(1, basis.d, dtype=f64).requires_grad_(True)  # not the kernel
    integ = Integrator(step_size=0.1, compile=True)
    try:
        with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler"):
            first = tp.rollout(uni, basis, x0, lam, 1.0, integrator=integ, sensitivity=True)
        second = tp.rollout(uni, basis, x0, lam, 1.0, integrator=integ, sensitivity=True)  # no second warning needed
        ref = tp.rollout(uni, basis, x0, lam, 1.0, integrator=Integrator(step_size=0.1, backend="fused"), sensitivity=True)
    finally:
        backend.reset()
    for tr in (first, second):
        assert tr.backend == "fused" and not tr.compiled and "no C++ compiler" in tr.fallback
        assert torch.equal(tr.xi_T, ref.xi_T)


def test_planner_fused_matches_torchdiffeq_lam():
    """Both modes in one batch (per-sample gains), paper case, 4 updates of the paper's rule on RK4 at 10 s (the
    same discretisation on both backends)."""
    pp = paper_problem()
    tasks = pp.tasks("priority")
    from torchplan import plan

    gains = torch.tensor([[0.08, 0.0], [0.08, 0.04]], dtype=f64)
    kw = dict(gains=gains, max_iter=4, step="fixed", discretisation_tol=float("inf"))
    a = plan(pp.system, pp.basis, tasks, pp.x0, pp.lam0, pp.T,
             integrator=Integrator(method="rk4", step_size=10.0, backend="fused"), **kw)
    b = plan(pp.system, pp.basis, tasks, pp.x0, pp.lam0, pp.T,
             integrator=Integrator(method="rk4", step_size=10.0, backend="torchdiffeq"), **kw)
    assert int(a.iterations.min()) == 4
    lam0 = torch.tensor(pp.lam0, dtype=f64)
    assert ((a.lam - lam0).abs().max(dim=1).values > 1e-3).all()  # it moved
    assert ((a.lam - b.lam).abs() / b.lam.abs().clamp_min(1e-12)).max() < 1e-9


@pytest.mark.slow
def test_compiled_fused_tiny():
    """torch.compile path (first call compiles, ~15-60 s); unroll 3 over 10 steps leaves an eager remainder."""
    pytest.importorskip("torch._inductor")
    ship, basis = ContainerShip(), ShipBasis.for_horizon(20.0)
    x0, lam = ship_batch(3, seed=7)
    ref = rollout(ship, basis, x0, lam, 20.0, integrator=TDQ, sensitivity=True)
    out = rollout(ship, basis, x0, lam, 20.0, integrator=Integrator(backend="fused", compile=True, unroll=3),
                  sensitivity=True)
    assert rel(out.x_T, ref.x_T) < 1e-10 and rel(out.xi_T, ref.xi_T) < 1e-10


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_fused_cuda_matches_cpu():
    ship, basis = ContainerShip(), ShipBasis.for_horizon(50.0)
    x0, lam = ship_batch(4)
    ref = rollout(ship, basis, x0, lam, 50.0, integrator=TDQ, sensitivity=True)
    out = rollout(ship, basis, x0.cuda(), lam.cuda(), 50.0, integrator=FUSED, sensitivity=True)
    assert rel(out.x_T.cpu(), ref.x_T) < 1e-10 and rel(out.xi_T.cpu(), ref.xi_T) < 1e-10


@pytest.mark.slow
def test_compiled_fused_generic_matrix_layout():
    """Systems without variational_pointwise compile the matrix-layout step (unicycle)."""
    sys_, basis = Unicycle(), FourierBasis(2, 1, omega=2 * math.pi / 2.0)
    x0 = torch.zeros(3, 3, dtype=f64)
    lam = torch.randn(3, basis.d, generator=torch.Generator().manual_seed(2), dtype=f64)
    ref = rollout(sys_, basis, x0, lam, 2.0, integrator=Integrator(step_size=0.5, backend="torchdiffeq"), sensitivity=True)
    out = rollout(sys_, basis, x0, lam, 2.0, integrator=Integrator(step_size=0.5, compile=True), sensitivity=True)
    assert rel(out.x_T, ref.x_T) < 1e-10 and rel(out.xi_T, ref.xi_T) < 1e-10
