"""The Triton kernel's ``method="dop853"`` (torchplan/integrate/kernel/triton.py) against an eager reference.

The reference is :func:`torchplan.integrate.rhs.erk_step` with the DOP853 tableau
(:func:`torchplan.integrate.tableau.tableau`) on :func:`torchplan.integrate.time_grid`, on
``variational_rhs`` (end point and xi_T) and ``state_rhs``.  The kernel runs under Triton's
interpreter (``TRITON_INTERPRET=1``, CPU tensors) in a subprocess, as in
``tests/integrate/test_kernel.py``.  Tolerance 1e-12 relative (max abs difference over the max abs
reference value): the kernel and the reference make the same operations in the same order; only the
features at the stage times (one table here, one call per stage there) and NumPy's against torch's
sin/cos may round differently.
"""
import re

import pytest
import torch

from torchplan import ContainerShip, FourierBasis, ShipBasis, Unicycle
from torchplan.integrate.kernel import triton as tk
from torchplan.integrate.tableau import tableau
from torchplan.systems.symbolic import trace

TOL = 1e-12

_CHECK = """
import json, time, torch
from torchplan import ContainerShip, FourierBasis, ShipBasis, Unicycle
from torchplan.integrate import time_grid
from torchplan.integrate.kernel import triton as tk
from torchplan.integrate.kernel.codegen import output_table
from torchplan.integrate.rhs import erk_step, rk38_step, state_rhs, variational_rhs
from torchplan.integrate.settings import output_grid
from torchplan.integrate.tableau import tableau
f64 = torch.float64
tab = tableau("dop853")
g = torch.Generator().manual_seed(21)


def stage_table(basis, grid):
    # phi (steps, 12, d) at t0 + c_i dt: t0 itself for c = 0, t1 itself for c = 1
    t0, t1 = grid[:-1], grid[1:]
    dt = t1 - t0
    ts = torch.stack([t0 if c == 0.0 else t1 if c == 1.0 else t0 + dt * c for c in tab.c], dim=1)
    return basis.features(ts).contiguous()


def rel(a, b):
    return ((a - b).abs().max() / b.abs().max()).item()


out = {}
ship_x0 = torch.tensor([0.0, 0.0, 0.0, 2.0, 0.0, 0.0], dtype=f64).repeat(3, 1)
ship_x0[:, 2:] += 0.05 * torch.randn(3, 4, generator=g, dtype=f64)
ship_lam = torch.tensor([3e5, 0.0, 0.1, 0.0, 0.0], dtype=f64) + torch.randn(3, 5, generator=g, dtype=f64) * torch.tensor(
    [2e4, 0.05, 0.05, 0.05, 0.05], dtype=f64)
uni_basis = FourierBasis(2, 1, omega=1.0)
for name, system, basis, x0, lam, T, step in [
        ("ship", ContainerShip("paper"), ShipBasis.for_horizon(60.0), ship_x0, ship_lam, 60.0, 15.0),
        # 3.0 on a 0.7 step: the last step is clamped (0.2)
        ("unicycle", Unicycle(), uni_basis, torch.zeros(3, 3, dtype=f64),
         torch.randn(3, uni_basis.d, generator=g, dtype=f64), 3.0, 0.7)]:
    B, n, d = x0.shape[0], system.n, basis.d
    mask = basis.mask(dtype=f64)
    grid = time_grid(T, step)
    vrhs, srhs = variational_rhs(system, basis, mask, lam), state_rhs(system, basis, mask, lam)
    y, xs, X, x4 = (x0, torch.zeros(B, n, d, dtype=f64)), x0, [x0], x0
    for s in range(grid.numel() - 1):
        t0, t1 = grid[s], grid[s + 1]
        y = erk_step(vrhs, tab, t0, t1 - t0, y)
        xs = erk_step(srhs, tab, t0, t1 - t0, xs)
        x4 = rk38_step(srhs, t0, t1 - t0, t1, x4)
        X.append(y[0])
    X = torch.stack(X)  # (steps + 1, B, n) at the grid points
    times = output_grid(torch.tensor([0.3 * step, step, 2.5 * step, T - 0.5 * step], dtype=f64), T)
    ref_traj = []
    for t in times.tolist():  # linear interpolation between the step ends, as torchdiffeq's fixed grid
        s = min(int(torch.searchsorted(grid, torch.tensor(t, dtype=f64), right=True)) - 1, grid.numel() - 2)
        a, b = grid[s].item(), grid[s + 1].item()
        ref_traj.append(X[s] + (t - a) / (b - a) * (X[s + 1] - X[s]))
    ref_traj = torch.stack(ref_traj, dim=1)  # (B, K, n)
    phi, dts = stage_table(basis, grid), (grid[1:] - grid[:-1]).contiguous()
    first, mode, slope = output_table(grid.tolist(), times.tolist())
    table = (torch.tensor(first), torch.tensor(mode), torch.tensor(slope, dtype=f64))
    none = [a[:0] for a in table]
    w = time.perf_counter()
    xT, xiT, traj = tk.triton_rollout(system, basis.owner, x0, lam, phi, dts, *table, True, method="dop853")
    xT2, _, traj2 = tk.triton_rollout(system, basis.owner, x0, lam, phi, dts, *table, False, method="dop853")
    xT3, _, e3 = tk.triton_rollout(system, basis.owner, x0, lam, phi, dts, *none, False, method="dop853")
    w = time.perf_counter() - w
    out[name] = dict(err=[rel(xT, y[0]), rel(xiT, y[1]), rel(traj, ref_traj), rel(xT2, xs), rel(traj2, ref_traj),
                          rel(xT3, xs), rel(xs, y[0])],
                     steps=grid.numel() - 1, xi_max=y[1].abs().max().item(), rk4_vs_dop853=rel(x4, xs),
                     shapes=[list(xT.shape), list(xiT.shape), list(traj.shape), e3.numel()], seconds=w)
print(json.dumps(out))
"""


@pytest.mark.slow
def test_triton_dop853_interpreter_matches_erk_step():
    """tp_sens (end point, xi_T, trajectory) and tp_state (end point, trajectory; end point without one) for the
    paper ship (T = 60 s on a 15 s step) and the unicycle (T = 3 on a 0.7 step, the last one clamped), B = 3
    (one program of 64, partly masked).  12 to 22 s wall on 2 shared cores (sympy traces, the interpreter's
    first call); measured errors 3e-16 to 3e-15."""
    import json
    import os
    import subprocess
    import sys

    if not tk.triton_importable():
        pytest.skip("triton is not installed")
    env = dict(os.environ, TRITON_INTERPRET="1", PYTHONPATH=os.pathsep.join(sys.path), OMP_NUM_THREADS="1")
    env.pop("TORCHPLAN_KERNEL_TRITON", None)
    p = subprocess.run([sys.executable, "-c", _CHECK], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert set(out) == {"ship", "unicycle"}
    assert out["ship"]["steps"] == 4 and out["unicycle"]["steps"] == 5
    for name, r in out.items():
        assert max(r["err"]) < TOL, (name, r["err"])
        assert r["xi_max"] > 1e-2, (name, r)  # the sensitivity is not trivially small
        # the tolerance tells the methods apart: RK4 on the same grid is far off
        assert r["rk4_vs_dop853"] > 1e4 * TOL, (name, r)
        B, n = 3, (6 if name == "ship" else 3)
        assert r["shapes"][:2] == [[B, n], [B, n, 5 if name == "ship" else 6]] and r["shapes"][3] == 0
        assert r["shapes"][2] == [B, 6, n]  # 0, the four times, T


@pytest.fixture(scope="module")
def unicycle_model():
    return trace(Unicycle()), FourierBasis(2, 1, omega=1.0).owner


def test_dop853_source_has_the_tableau_exactly(unicycle_model):
    """The generated module: 12 stages of features per step, every non-zero coefficient as a float64 constant
    equal to the tableau's (repr round trip), the sums over the non-zero coefficients in the tableau's order;
    rk4 (the default) unchanged by the method argument and without the dop853 constants."""
    model, owner = unicycle_model
    d = len(owner)
    tab = tableau("dop853")
    src = tk.triton_source(model, owner, method="dop853")
    compile(src, "<dop853>", "exec")  # valid Python
    assert "# method=dop853 stages=12" in src
    consts = {m.group(1): float(m.group(2)) for m in re.finditer(r"^    ([AB]\d+(?:_\d+)?) = tl\.full\(\[BLOCK\], ([^,]+), "
                                                                  r"tl\.float64\)$", src, re.M)}
    want = {f"A{s}_{j}": a for s in range(12) for j, a in enumerate(tab.a[s]) if a != 0.0}
    want.update({f"B{s}": b for s, b in enumerate(tab.b) if b != 0.0})
    assert consts == want  # both kernels define the same, exactly
    assert src.count("def tp_") == 2
    for kern in src.split("@triton.jit")[1:]:
        for s in range(12):  # the stage loads
            assert f"ph{s}_0 = tl.load(phi_ptr + st * {12 * d} + {s * d})" in kern
        assert "yy_0 = y0_0 + dt * (k1_0 * A1_0)\n" in kern
        assert ("yy_0 = y0_0 + dt * (k1_0 * A11_0 + k4_0 * A11_3 + k5_0 * A11_4 + k6_0 * A11_5 + k7_0 * A11_6 + "
                "k8_0 * A11_7 + k9_0 * A11_8 + k10_0 * A11_9 + k11_0 * A11_10)\n") in kern
        assert ("y1_0 = y0_0 + dt * (k1_0 * B0 + k6_0 * B5 + k7_0 * B6 + k8_0 * B7 + k9_0 * B8 + k10_0 * B9 + "
                "k11_0 * B10 + k12_0 * B11)\n") in kern
    rk4 = tk.triton_source(model, owner)
    assert rk4 == tk.triton_source(model, owner, method="rk4") != src
    assert "ONE_THIRD" in rk4 and "A1_0" not in rk4 and "method=" not in rk4
    assert f"tl.load(phi_ptr + st * {4 * d} + {3 * d})" in rk4


def test_unknown_method_and_wrong_phi_shape_raise(unicycle_model):
    model, owner = unicycle_model
    with pytest.raises(ValueError, match="no Butcher tableau"):
        tk.triton_source(model, owner, method="dopri5")
    assert tk.stages("rk4") == 4 and tk.stages("dop853") == 12
    f64 = torch.float64
    x0, lam = torch.zeros(2, 3, dtype=f64), torch.zeros(2, len(owner), dtype=f64)
    e = torch.empty(0, dtype=torch.int64)
    phi4, dts = torch.zeros(3, 4, len(owner), dtype=f64), torch.ones(3, dtype=f64)
    with pytest.raises(ValueError, match=r"needs phi of shape \(steps, 12, d\)"):
        tk.triton_rollout(Unicycle(), owner, x0, lam, phi4, dts, e, e, torch.empty(0, dtype=f64), True, method="dop853")
