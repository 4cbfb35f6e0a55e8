"""The generated-kernel backend (torchplan/integrate/kernel/) against torchdiffeq.odeint(method="rk4").

Tolerances: 1e-12 relative (max abs difference over the max abs reference
value) for end points, sensitivities and trajectories; measured 1e-16 to
1e-15 (the scheme and the step grid are torchdiffeq's; only rounding of fused
multiply-adds and SIMD sin/cos differ).  Batch-size independence is exact
(bit for bit).
"""
import math

import pytest
import torch
from torchdiffeq import odeint

import torchplan as tp
from torchplan import ContainerShip, FourierBasis, Integrator, LegendreBasis, PiecewiseConstantBasis, ShipBasis, Unicycle
from torchplan.integrate import get_backend, rollout
from torchplan.integrate.kernel import build, cpu
from torchplan.integrate.kernel.codegen import output_table
from torchplan.systems.base import AffineSystem
from torchplan.systems.hovercraft import Hovercraft

from ..helpers import perturbed_ship_batch, rel

f64 = torch.float64
KERNEL = Integrator(backend="kernel")
TOL = 1e-12


def odeint_reference(system, basis, x0, lam, T, dt, times=None):
    """``(x (K, B, n), xi_T (B, n, d))`` straight from torchdiffeq.odeint(method="rk4") on (x, vec xi)."""
    B, n = x0.shape
    d = lam.shape[1]
    mask = basis.mask(dtype=f64)

    def rhs(t, z):
        P = basis.features(t) * mask
        u = (lam.unsqueeze(1) * P).sum(-1)
        F, A, Gx = system.linearize(z[:, :n], u)
        return torch.cat([F, (A @ z[:, n:].view(B, n, d) + Gx @ P).flatten(1)], dim=1)

    t = torch.tensor([0.0, T], dtype=f64) if times is None else times
    Z = odeint(rhs, torch.cat([x0, torch.zeros(B, n * d, dtype=f64)], 1), t, method="rk4", options=dict(step_size=dt))
    return Z[..., :n], Z[-1, :, n:].view(B, n, d)


CASES = {
    "ship-paper": lambda: (ContainerShip("paper"), ShipBasis.for_horizon(201.0), *perturbed_ship_batch(5), 201.0, 2.0),
    "ship-son-nomoto": lambda: (ContainerShip("son-nomoto"), ShipBasis.for_horizon(201.0), *perturbed_ship_batch(5, 1), 201.0, 2.0),
    "ship-legendre": lambda: (ContainerShip("son-nomoto"), LegendreBasis(2, (1, 3), T=150.0),
                              perturbed_ship_batch(3, 2)[0], torch.tensor([[3e5, 1e4, 0.1, -0.05, 0.02, 0.01]] * 3, dtype=f64)
                              + 0.01 * torch.randn(3, 6, generator=torch.Generator().manual_seed(3), dtype=f64), 150.0, 2.0),
    "hovercraft-fourier": lambda: (Hovercraft(), FourierBasis(2, (1, 2), omega=2 * math.pi / 20.0),
                                   torch.tensor([[0.0, 0.0, 0.1, 0.5, 0.1, 0.05]] * 4, dtype=f64),
                                   0.3 * torch.randn(4, 8, generator=torch.Generator().manual_seed(4), dtype=f64), 20.0, 0.1),
    "unicycle-piecewise": lambda: (Unicycle(), PiecewiseConstantBasis(2, 4, T=8.0), torch.zeros(6, 3, dtype=f64),
                                   torch.randn(6, 8, generator=torch.Generator().manual_seed(5), dtype=f64), 8.0, 0.25),
    "unicycle-fourier-clamped": lambda: (Unicycle(), FourierBasis(2, 1, omega=1.0), torch.zeros(9, 3, dtype=f64),
                                         torch.randn(9, 6, generator=torch.Generator().manual_seed(6), dtype=f64), 3.05, 0.1),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_kernel_matches_odeint_rk4_endpoint_and_sensitivity(case):
    system, basis, x0, lam, T, dt = CASES[case]()
    integ = Integrator(step_size=dt, backend="kernel")
    out = rollout(system, basis, x0, lam, T, integrator=integ, sensitivity=True)
    X, xi = odeint_reference(system, basis, x0, lam, T, dt)
    assert out.backend == "kernel" and out.fallback is None
    assert rel(out.x_T, X[-1]) < TOL
    assert rel(out.xi_T, xi) < TOL
    assert xi.abs().max() > 1e-2  # the sensitivity is not trivially small
    state = rollout(system, basis, x0, lam, T, integrator=integ)  # state only
    assert state.xi_T is None and rel(state.x_T, X[-1]) < TOL


@pytest.mark.parametrize("case", ["ship-paper", "hovercraft-fourier", "unicycle-piecewise"])
def test_kernel_trajectory_on_a_grid_matches_odeint(case):
    """Off-grid times (linear interpolation), times on the step grid, and T itself."""
    system, basis, x0, lam, T, dt = CASES[case]()
    times = torch.tensor([0.0, 0.3 * dt, dt, 2.5 * dt, T / 3, T - 0.5 * dt, T], dtype=f64)
    integ = Integrator(step_size=dt, backend="kernel")
    X, xi = odeint_reference(system, basis, x0, lam, T, dt, times)
    for sens in (False, True):
        out = rollout(system, basis, x0, lam, T, integrator=integ, times=times[1:-1], sensitivity=sens)
        assert torch.equal(out.times, times)
        assert out.x.shape == (x0.shape[0], times.numel(), system.n)
        assert rel(out.x, X.transpose(0, 1)) < TOL
        assert rel(out.x_T, X[-1]) < TOL
        if sens:
            assert rel(out.xi_T, xi) < TOL


def test_output_table_follows_torchdiffeq():
    first, mode, slope = output_table([0.0, 2.0, 4.0, 5.0], [0.0, 1.0, 2.0, 2.0, 4.5, 5.0])
    # output 0 is x0; after step 0 (0 -> 2): t=1 (interpolated), t=2 twice (its end); step 1: none; step 2: 4.5, 5
    assert first == [1, 4, 4, 6]
    assert mode == [0, 2, 1, 1, 2, 1] and slope[1] == 0.5 and slope[4] == 0.5


def test_kernel_batch_size_independent_bit_for_bit():
    """A sample gives the same bits alone (B=1, the one-lane path) and at every position in B=37 (SIMD blocks)."""
    ship, basis = ContainerShip("son-nomoto"), ShipBasis.for_horizon(100.0)
    x0, lam = perturbed_ship_batch(37, seed=8)
    big = rollout(ship, basis, x0, lam, 100.0, integrator=KERNEL, sensitivity=True)
    for i in (0, 5, 8, 31, 32, 36):  # first block, block interior, rest (32..36)
        one = rollout(ship, basis, x0[i:i + 1], lam[i:i + 1], 100.0, integrator=KERNEL, sensitivity=True)
        assert torch.equal(one.x_T[0], big.x_T[i]) and torch.equal(one.xi_T[0], big.xi_T[i]), i
    # a different neighbourhood (shuffled batch) does not change a sample either
    perm = torch.randperm(37, generator=torch.Generator().manual_seed(0))
    shuf = rollout(ship, basis, x0[perm], lam[perm], 100.0, integrator=KERNEL, sensitivity=True)
    assert torch.equal(shuf.x_T, big.x_T[perm]) and torch.equal(shuf.xi_T, big.xi_T[perm])


@pytest.mark.parametrize("case", ["ship-legendre", "hovercraft-fourier", "unicycle-piecewise"])
def test_kernel_batch_size_independent_bit_for_bit_other_systems(case):
    """The same for other systems and bases (a constant G times a feature: hovercraft-fourier, ship-legendre;
    several coefficients per control: the one-lane kernel's columns side by side): every sample of B = 19
    (two SIMD blocks and a rest of 3) alone gives the same bits."""
    system, basis, x0, lam, T, dt = CASES[case]()
    g = torch.Generator().manual_seed(1)
    idx = torch.randint(0, x0.shape[0], (19,), generator=g)
    x0 = x0[idx] * (1 + 1e-3 * torch.randn(19, x0.shape[1], generator=g, dtype=f64))
    lam = lam[idx] * (1 + 1e-2 * torch.randn(19, lam.shape[1], generator=g, dtype=f64))
    integ = Integrator(step_size=dt, backend="kernel")
    big = rollout(system, basis, x0, lam, T, integrator=integ, sensitivity=True)
    assert big.backend == "kernel"
    for i in range(19):
        one = rollout(system, basis, x0[i:i + 1], lam[i:i + 1], T, integrator=integ, sensitivity=True)
        assert torch.equal(one.x_T[0], big.x_T[i]) and torch.equal(one.xi_T[0], big.xi_T[i]), i


def test_kernel_threads_give_the_same_bits():
    ship, basis = ContainerShip(), ShipBasis.for_horizon(60.0)
    x0, lam = perturbed_ship_batch(40, seed=9)
    old = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        a = rollout(ship, basis, x0, lam, 60.0, integrator=KERNEL, sensitivity=True)
        torch.set_num_threads(2)
        b = rollout(ship, basis, x0, lam, 60.0, integrator=KERNEL, sensitivity=True)
    finally:
        torch.set_num_threads(old)
    assert torch.equal(a.xi_T, b.xi_T) and torch.equal(a.x_T, b.x_T)


def test_auto_picks_the_kernel_and_declines_what_it_cannot_serve():
    uni, basis = Unicycle(), FourierBasis(2, 1, omega=1.0)
    x0, lam = torch.zeros(2, 3, dtype=f64), torch.ones(2, basis.d, dtype=f64)
    step = dict(step_size=0.1)
    for compile_ in (False, True):
        tr = rollout(uni, basis, x0, lam, 1.0, integrator=Integrator(compile=compile_, **step), sensitivity=True)
        assert (tr.backend, tr.fallback) == ("kernel", None)
    tr = rollout(uni, basis, x0, lam.clone().requires_grad_(True), 1.0, integrator=Integrator(**step))
    assert tr.backend == "torchdiffeq" and "kernel: is not differentiable" in tr.fallback and tr.x_T.requires_grad
    tr = rollout(uni, basis, x0, lam, 1.0, integrator=Integrator(method="dopri5"))
    assert tr.backend == "torchdiffeq" and "kernel: implements method='rk4' only" in tr.fallback
    tr = rollout(uni, basis, x0.float(), lam.float(), 1.0, integrator=Integrator(**step))
    assert tr.backend == "torchdiffeq" and "float64 only" in tr.fallback

    class Batched(AffineSystem):  # f and G only: not pointwise
        n, m, r = 3, 2, 3

        def f(self, x):
            return torch.zeros_like(x)

        def G(self, x):
            return Unicycle().G(x)

        def h(self, x):
            return x

    tr = rollout(Batched(), basis, x0, lam, 1.0, integrator=Integrator(**step))
    assert tr.backend == "torchdiffeq" and "pointwise" in tr.fallback

    class Patched(Unicycle):  # rhs plus an overridden linearize: the kernel would ignore the override
        def linearize(self, x, u):
            F, A, G = super().linearize(x, u)
            return 2 * F, A, G

    tr = rollout(Patched(), basis, x0, lam, 1.0, integrator=Integrator(**step), sensitivity=True)
    assert tr.backend == "torchdiffeq" and "overrides linearize" in tr.fallback
    with pytest.raises(ValueError, match="'kernel' needs a pointwise system"):
        rollout(Batched(), basis, x0, lam, 1.0, integrator=Integrator(backend="kernel", **step))
    with pytest.raises(ValueError, match="backend"):
        Integrator(backend="kernel", method="dopri5")


def test_library_cache_hit_does_not_call_the_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHPLAN_CACHE_DIR", str(tmp_path))
    src = cpu.cpp_source(tp.systems.symbolic.trace(Unicycle()), (0, 0, 1))
    calls = []
    real = build._compile
    monkeypatch.setattr(build, "_compile", lambda *a, **k: (calls.append(a), real(*a, **k))[1])
    first = build.build(src)
    assert not first.cached and first.seconds > 0 and len(calls) >= 1
    assert first.path.startswith(str(tmp_path)) and len(list(tmp_path.glob("kernel-*.so"))) == 1
    assert not list(tmp_path.glob("*.cpp"))  # the temporary source was removed
    build.forget_loaded()  # a new process: only the disk cache is left
    n = len(calls)
    second = build.build(src)
    assert second.cached and second.path == first.path and len(calls) == n
    other = build.build(src + "\n// another source\n")  # a different source is a different library
    assert not other.cached and other.path != first.path and len(calls) == n + 1


def test_no_compiler_warns_once_and_falls_back(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHPLAN_CACHE_DIR", str(tmp_path))  # nothing cached there
    monkeypatch.setenv("TORCHPLAN_CXX", str(tmp_path / "no-such-c++"))
    backend = get_backend("kernel")
    backend.reset()
    ship, basis = ContainerShip(), ShipBasis.for_horizon(50.0)
    x0, lam = perturbed_ship_batch(3, seed=10)
    ref = rollout(ship, basis, x0, lam, 50.0, integrator=Integrator(backend="torchdiffeq"), sensitivity=True)
    try:
        with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler.*no-such-c\\+\\+"):
            first = rollout(ship, basis, x0, lam, 50.0, sensitivity=True)
        second = rollout(ship, basis, x0, lam, 50.0, sensitivity=True)
    finally:
        backend.reset()
    for tr in (first, second):
        assert tr.backend == "torchdiffeq" and "kernel: no C++ compiler" in tr.fallback
        assert torch.equal(tr.x_T, ref.x_T) and torch.equal(tr.xi_T, ref.xi_T)


def test_compile_error_is_backend_unavailable(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHPLAN_CACHE_DIR", str(tmp_path))
    with pytest.raises(tp.integrate.BackendUnavailable, match="compile with .* failed: .*error"):
        build.build("this is not C++;\n")
    assert not list(tmp_path.glob("kernel-*"))  # no half-built file left behind


def test_custom_op_fake_and_opcheck():
    """The custom op has a fake implementation (shapes without running) and passes torch.library.opcheck."""
    ship, basis = ContainerShip(), ShipBasis.for_horizon(10.0)
    x0, lam = perturbed_ship_batch(3, seed=11)
    lib = cpu.kernel_library(ship, basis.owner)
    grid, phi, dts = cpu.step_tables(basis, 10.0, 2.0, f64, torch.device("cpu"))
    e = torch.empty(0, dtype=torch.int64)
    args = (lib, x0, lam, phi, dts, e, e, torch.empty(0, dtype=f64), True, 1)
    from torch._subclasses.fake_tensor import FakeTensorMode

    with FakeTensorMode() as mode:
        fx = [mode.from_tensor(a) if isinstance(a, torch.Tensor) else a for a in args]
        xT, xiT, traj = cpu.kernel_rollout(*fx)
    assert xT.shape == (3, 6) and xiT.shape == (3, 6, 5) and traj.numel() == 0
    torch.library.opcheck(cpu.kernel_rollout, args, test_utils=("test_schema", "test_faketensor"))


def test_planner_on_kernel_matches_torchdiffeq_lam():
    """Paper case, both modes in one batch, 4 updates of the paper's rule on RK4 at 10 s: the planner's lam on the
    kernel equals the reference's."""
    from torchplan import plan
    from torchplan.ship.problem import paper_problem

    pp = paper_problem()
    gains = torch.tensor([[0.08, 0.0], [0.08, 0.04]], dtype=f64)
    kw = dict(gains=gains, max_iter=4, step="fixed", discretisation_tol=float("inf"))
    a = plan(pp.system, pp.basis, pp.tasks("priority"), pp.x0, pp.lam0, pp.T,
             integrator=Integrator(method="rk4", step_size=10.0), **kw)
    assert a.backend == "kernel"
    b = plan(pp.system, pp.basis, pp.tasks("priority"), pp.x0, pp.lam0, pp.T,
             integrator=Integrator(method="rk4", step_size=10.0, backend="torchdiffeq"), **kw)
    assert int(a.iterations.min()) == 4
    assert ((a.lam - b.lam).abs() / b.lam.abs().clamp_min(1e-12)).max() < 1e-9


_TRITON_CHECK = """
import json, torch
from torchplan import ContainerShip, Integrator, ShipBasis, FourierBasis, Unicycle, rollout
from torchplan.integrate.kernel import cpu, triton as tk
from torchplan.integrate.kernel.codegen import output_table
f64 = torch.float64
g = torch.Generator().manual_seed(12)
out = {}
for name, system, basis, T, dt, B in [("ship", ContainerShip("son-nomoto"), ShipBasis.for_horizon(20.0), 20.0, 2.0, 70),
                                      ("unicycle", Unicycle(), FourierBasis(2, 1, omega=1.0), 3.0, 0.25, 5)]:
    x0 = torch.zeros(B, system.n, dtype=f64)
    if name == "ship":
        x0[:, 3] = 2.0 + 0.1 * torch.rand(B, generator=g, dtype=f64)
        lam = torch.tensor([3e5, 0.0, 0.1, 0.0, 0.0], dtype=f64) + torch.randn(B, 5, generator=g, dtype=f64) * torch.tensor(
            [2e4, 0.05, 0.05, 0.05, 0.05], dtype=f64)
    else:
        lam = torch.randn(B, basis.d, generator=g, dtype=f64)
    times = torch.tensor([0.3 * dt, 2 * dt, T / 2], dtype=f64)
    ref = rollout(system, basis, x0, lam, T, integrator=Integrator(step_size=dt, backend="kernel"), sensitivity=True,
                  times=times)
    grid, phi, dts = cpu.step_tables(basis, T, dt, f64, torch.device("cpu"))
    first, mode, slope = output_table(grid.tolist(), ref.times.tolist())
    args = (torch.tensor(first), torch.tensor(mode), torch.tensor(slope, dtype=f64))
    xT, xiT, traj = tk.triton_rollout(system, basis.owner, x0, lam, phi, dts, *args, True)
    xT2, _, _ = tk.triton_rollout(system, basis.owner, x0, lam, phi, dts, *[a[:0] for a in args], False)
    rel = lambda a, b: ((a - b).abs().max() / b.abs().max()).item()
    out[name] = [rel(xT, ref.x_T), rel(xiT, ref.xi_T), rel(traj, ref.x), rel(xT2, ref.x_T)]
print(json.dumps(out))
"""


def test_triton_interpreter_matches_cpu_kernel():
    """The Triton kernel under TRITON_INTERPRET=1 (CPU tensors, a subprocess) against the C++ kernel.

    Ship with B = 70 (two programs of 64, the second partly masked) and the unicycle; end point,
    sensitivity, trajectory (sensitivity kernel) and the state-only kernel.
    """
    import json
    import os
    import subprocess
    import sys

    from torchplan.integrate.kernel import triton as tk

    if not tk.triton_importable():
        pytest.skip("triton is not installed")
    env = dict(os.environ, TRITON_INTERPRET="1", PYTHONPATH=os.pathsep.join(sys.path))
    p = subprocess.run([sys.executable, "-c", _TRITON_CHECK], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    errs = json.loads(p.stdout.strip().splitlines()[-1])
    assert set(errs) == {"ship", "unicycle"}
    for name, e in errs.items():
        assert max(e) < TOL, (name, e)


_TRITON_PLAN = """
import json, os, time, torch
from torchplan import Integrator, plan
from torchplan.integrate.kernel import cpu, triton as tk
from torchplan.ship.problem import paper_problem
f64 = torch.float64
calls = {"triton": 0, "cpp": 0}
_tr, _cpp = tk.triton_rollout, cpu._kernel_rollout_impl  # counted: which kernel really ran


def tr(*a, **k):
    calls["triton"] += 1
    return _tr(*a, **k)


def cpp(*a, **k):
    calls["cpp"] += 1
    return _cpp(*a, **k)


tk.triton_rollout, cpu._kernel_rollout_impl = tr, cpp
cpu.KernelBackend.prepare = lambda self, req: None  # no prepared library call: every C++ rollout is counted
pp = paper_problem()
I = Integrator(method="rk4", step_size=30.0, backend="kernel")
x0 = torch.tensor(pp.x0, dtype=f64)
gains = torch.tensor([[0.08, 0.0], [0.08, 0.04]], dtype=f64)  # "single" and "priority" in one batch
os.environ["TORCHPLAN_KERNEL_TRITON"] = "0"
warm = plan(pp.system, pp.basis, pp.tasks("priority"), x0, pp.initial_lam(), pp.T, integrator=I, history_lam=True)
err = warm.history.error_norm[:, 0]
lam_w = warm.history.lam[int(torch.nonzero(err < 1.0)[0]), 0]  # the first accepted point within 1 m
cases = dict(fixed=dict(lam0=pp.initial_lam(), step="fixed", max_iter=3),
             adaptive=dict(lam0=lam_w, step="adaptive", discretisation_tol=100.0))
out = {}
for name, kw in cases.items():
    for route in ("0", "1"):
        os.environ["TORCHPLAN_KERNEL_TRITON"] = route
        calls.update(triton=0, cpp=0)
        t = time.perf_counter()
        r = plan(pp.system, pp.basis, pp.tasks("priority"), x0, T=pp.T, integrator=I, gains=gains, **kw)
        out[name + route] = dict(lam=r.lam.tolist(), status=r.status.tolist(), evaluations=r.evaluations.tolist(),
                                 iterations=r.iterations.tolist(), backend=r.backend, calls=dict(calls),
                                 disc=r.info["discretisation_error"].nan_to_num(-1.0).tolist(),
                                 seconds=time.perf_counter() - t)
print(json.dumps(out))
"""


@pytest.mark.slow
def test_planner_on_triton_interpreter_matches_cpu_kernel():
    """A planner solve through the Triton kernel (the CUDA path) under TRITON_INTERPRET=1, against the C++ kernel.

    The paper case (both modes in one batch) on a 30 s RK4 step (the interpreter takes ~40 ms per
    step of the sensitivity kernel: ~30 s for one rollout at the paper's 2 s step): the fixed rule for
    3 iterations from the paper's guess, and the adaptive rule to convergence (half-step check
    included, so the state-only kernel runs too) from the first point within 1 m of the C++ solve.
    ``TORCHPLAN_KERNEL_TRITON=1`` routes the CPU tensors of the ``"kernel"`` backend to the Triton
    kernel; the counters show which kernel ran.  lam to 1e-12 relative (measured <= 7e-14), status,
    iterations and evaluations equal.  ~25 s of CPU.
    """
    import json
    import os
    import subprocess
    import sys

    from torchplan.integrate.kernel import triton as tk

    if not tk.triton_importable():
        pytest.skip("triton is not installed")
    env = dict(os.environ, TRITON_INTERPRET="1", PYTHONPATH=os.pathsep.join(sys.path), OMP_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-c", _TRITON_PLAN], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    for name in ("fixed", "adaptive"):
        a, b = out[name + "1"], out[name + "0"]  # Triton, C++
        assert b["calls"]["triton"] == 0 and b["calls"]["cpp"] > 0, (name, b["calls"])
        assert a["calls"] == {"triton": b["calls"]["cpp"], "cpp": 0}, (name, a["calls"], b["calls"])
        assert a["backend"] == b["backend"] == "kernel"
        for key in ("status", "evaluations", "iterations"):
            assert a[key] == b[key], (name, key, a[key], b[key])
        la, lb = torch.tensor(a["lam"], dtype=f64), torch.tensor(b["lam"], dtype=f64)
        assert ((la - lb).abs() <= 1e-12 * lb.abs()).all(), (name, ((la - lb).abs() / lb.abs()).max().item())
        da, db = torch.tensor(a["disc"], dtype=f64), torch.tensor(b["disc"], dtype=f64)
        assert ((da - db).abs() <= 1e-9 * db.abs()).all(), (name, a["disc"], b["disc"])
    assert out["fixed0"]["status"] == [1, 1] and out["fixed0"]["iterations"] == [3, 3]  # max_iter
    assert out["adaptive0"]["status"] == [0, 0] and max(out["adaptive0"]["evaluations"]) >= 4  # converged
    assert min(out["adaptive0"]["disc"]) > 0  # the half-step check ran (on the state-only kernel)


def test_triton_route_flag_is_checked(monkeypatch):
    """``TORCHPLAN_KERNEL_TRITON``: 0/unset keeps the C++ kernel; other values, or 1 without the interpreter, raise."""
    ship, basis = ContainerShip(), ShipBasis.for_horizon(20.0)
    x0, lam = perturbed_ship_batch(2, seed=3)
    I = Integrator(step_size=2.0, backend="kernel")
    monkeypatch.setenv("TORCHPLAN_KERNEL_TRITON", "0")
    assert not cpu.triton_on_cpu()
    assert rollout(ship, basis, x0, lam, 20.0, integrator=I).backend == "kernel"
    monkeypatch.setenv("TORCHPLAN_KERNEL_TRITON", "yes")
    with pytest.raises(ValueError, match="expected 0 or 1"):
        rollout(ship, basis, x0, lam, 20.0, integrator=I)
    monkeypatch.setenv("TORCHPLAN_KERNEL_TRITON", "1")
    monkeypatch.delenv("TRITON_INTERPRET", raising=False)
    with pytest.raises(ValueError, match="TRITON_INTERPRET=1"):
        rollout(ship, basis, x0, lam, 20.0, integrator=I)


def test_cpu_kernel_refuses_other_devices():
    """The C++ entry point checks that every tensor is on the CPU (a device pointer would crash the process)."""
    ship, basis = ContainerShip(), ShipBasis.for_horizon(20.0)
    x0, lam = perturbed_ship_batch(2, seed=3)
    lib = cpu.kernel_library(ship, basis.owner)
    grid, phi, dts = cpu.step_tables(basis, 20.0, 2.0, f64, torch.device("cpu"))
    e, s = torch.empty(0, dtype=torch.int64), torch.empty(0, dtype=f64)
    xT, _, _ = cpu._kernel_rollout_impl(lib, x0, lam, phi, dts, e, e, s, False, 1)
    assert rel(xT, rollout(ship, basis, x0, lam, 20.0, integrator=Integrator(step_size=2.0)).x_T) == 0
    with pytest.raises(ValueError, match="CPU tensors only"):
        cpu._kernel_rollout_impl(lib, x0, lam, phi.to("meta"), dts, e, e, s, False, 1)
    with torch.device("meta"):  # outputs follow x0, not the default device
        xT2, _, _ = cpu._kernel_rollout_impl(lib, x0, lam, phi, dts, e, e, s, False, 1)
    assert xT2.is_cpu and torch.equal(xT2, xT)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_kernel_cuda_matches_cpu():
    ship, basis = ContainerShip(), ShipBasis.for_horizon(100.0)
    x0, lam = perturbed_ship_batch(70, seed=13)
    ref = rollout(ship, basis, x0, lam, 100.0, integrator=KERNEL, sensitivity=True)
    out = rollout(ship, basis, x0.cuda(), lam.cuda(), 100.0, integrator=KERNEL, sensitivity=True)
    assert out.backend == "kernel" and out.x_T.is_cuda
    assert rel(out.x_T.cpu(), ref.x_T) < TOL and rel(out.xi_T.cpu(), ref.xi_T) < TOL


_WARM = """
import sys, torch, torchplan as tp
pr = tp.paper_problem("son-nomoto")
tr = tp.rollout(pr.system, pr.basis, torch.tensor([pr.x0], dtype=torch.float64),
                torch.tensor([pr.lam0], dtype=torch.float64), pr.T, integrator=tp.Integrator(step_size=2.0, backend="kernel"))
print(tr.backend, "sympy" in sys.modules, repr(tr.x_T[0].tolist()))
"""


def test_a_warm_start_reuses_the_generated_source_without_tracing(tmp_path):
    """The generated C++ is kept on disk under a fingerprint of the model and of the generator's files: a second
    process loads the library without importing sympy (the trace costs ~0.5 s of a command-line start) and gets
    the same bits; another model (variant) gets another source file."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, TORCHPLAN_CACHE_DIR=str(tmp_path))
    runs = [subprocess.run([sys.executable, "-c", _WARM], capture_output=True, text=True, env=env, timeout=300)
            for _ in range(2)]
    out = [r.stdout.split(" ", 2) for r in runs]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr
    assert out[0][0] == out[1][0] == "kernel" and out[0][1] == "True" and out[1][1] == "False"
    assert out[0][2] == out[1][2]
    sources = list(tmp_path.glob("source-*.cpp"))
    assert len(sources) == 1
    ships = [ContainerShip(variant=v) for v in ("paper", "son-nomoto")]
    keys = [cpu._source_fingerprint(s, (s.symbolic_key(), (0, 1, 1, 1, 1))) for s in ships]
    assert None not in keys and keys[0] != keys[1]


def test_inline_sin_cos_are_within_two_ulp_and_lane_independent():
    """The kernel's tp_sincos (the prelude, kernel/templates.py) against libm's sin/cos (< 1 ulp): within 2 ulp of them
    on |x| <= 1e5 (the routine: 1.6 ulp), the wide and the one-lane type bit-identical, and libm's
    values exactly beyond 1e5 and for inf/NaN (the fallback)."""
    import ctypes

    import numpy as np

    from torchplan.integrate.kernel import templates

    src = templates._PRELUDE % dict(width=8, cl=templates.CL) + r'''
extern "C" void tp_sincos_w(int64_t n, const double* x, double* s, double* c) {
    for (int64_t i = 0; i + W <= n; i += W) {
        vw a, so, co; for (int l = 0; l < W; ++l) a[l] = x[i + l];
        tp_sincos<vw, vwi, W>(a, so, co);
        for (int l = 0; l < W; ++l) { s[i + l] = so[l]; c[i + l] = co[l]; }
    }
}
extern "C" void tp_sincos_1(int64_t n, const double* x, double* s, double* c) {
    for (int64_t i = 0; i < n; ++i) { v1 a, so, co; a[0] = x[i]; tp_sincos<v1, v1i, 1>(a, so, co); s[i] = so[0]; c[i] = co[0]; }
}
'''
    lib = build.build(src).lib
    rng = np.random.default_rng(7)
    x = np.concatenate([rng.uniform(-r, r, 40000) for r in (0.8, 4.0, 40.0, 1e3, 1e5)]
                       + [np.array([0.0, -0.0, 1e-300, np.pi / 4, np.pi / 2, np.pi, 3e5, -1e7, 1e300, np.inf, -np.inf,
                                    np.nan, 1e5, -1e5, 7.0, 8.0])])
    x = np.ascontiguousarray(x[: len(x) // 8 * 8])
    out = {}
    for name in ("tp_sincos_w", "tp_sincos_1"):
        fn = getattr(lib, name)
        fn.argtypes = [ctypes.c_int64] + [ctypes.c_void_p] * 3
        s, c = np.empty_like(x), np.empty_like(x)
        fn(len(x), x.ctypes.data, s.ctypes.data, c.ctypes.data)
        out[name] = (s, c)
    s, c = out["tp_sincos_w"]
    assert np.array_equal(s.view(np.int64), out["tp_sincos_1"][0].view(np.int64))
    assert np.array_equal(c.view(np.int64), out["tp_sincos_1"][1].view(np.int64))
    small = np.abs(x) <= 1e5
    with np.errstate(invalid="ignore"):
        for got, ref in ((s, np.array([math.sin(v) if np.isfinite(v) else np.nan for v in x])),
                         (c, np.array([math.cos(v) if np.isfinite(v) else np.nan for v in x]))):
            ulp = np.spacing(np.abs(ref[small]))
            assert (np.abs(got[small] - ref[small]) <= 2 * ulp).all()
            big = ~small
            assert np.array_equal(got[big], ref[big], equal_nan=True)


def test_the_stage_table_is_computed_on_one_thread_and_matches_libm():
    """``stage_features`` (the kernel's feature table, reused by every rollout of a process): the basis at the RK4
    stage times to 1 ulp of NumPy's libm, computed on one torch thread (with two, torch's sin of the table
    came back wrong by ~7e-9 on its second worker's half in about one process in 30), the caller's thread
    count restored."""
    import numpy as np

    from torchplan.integrate.settings import time_grid

    basis = ShipBasis.for_horizon(1500.0)
    grid = time_grid(1500.0, 2.0, dtype=torch.float64, device="cpu")
    seen = []
    real = torch.set_num_threads
    n = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        with pytest.MonkeyPatch.context() as m:
            m.setattr(torch, "set_num_threads", lambda k: seen.append(k) or real(k))
            phi = cpu.stage_features(basis, grid)
        assert seen == [1, 2] and torch.get_num_threads() == 2
    finally:
        real(n)
    t0, t1 = grid[:-1].numpy(), grid[1:].numpy()
    ts = np.stack([t0, t0 + (t1 - t0) * (1.0 / 3.0), t0 + (t1 - t0) * (2.0 / 3.0), t1], axis=1) * basis.omega
    ref = np.stack([np.ones_like(ts), np.ones_like(ts), np.sin(ts), np.cos(ts), np.sin(2.0 * ts)], axis=-1)
    assert phi.shape == (750, 4, 5)
    np.testing.assert_allclose(phi.numpy(), ref, rtol=0, atol=2.3e-16)
