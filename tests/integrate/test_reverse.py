"""The reverse-mode rollout (``torchplan/integrate/reverse.py``, the generated ``tp_adj`` of
``torchplan/integrate/kernel/codegen_reverse.py``) against two independent references: the forward variational
equations of the forward kernel (``xi_T^T w``) and reverse-mode autograd through the eager ``"fused"`` rollout of
the same method (both gradients).  Both are exact derivatives of the same discrete map, so they agree to
rounding: 1e-12 relative asserted, 1e-15 to 6e-15 measured on this machine."""
from __future__ import annotations

import pytest
import torch

import torchplan as tp
from torchplan.integrate.reverse import reverse_kernel_available, reverse_rollout
from torchplan.jacobian import endpoint_jacobian, endpoint_vjp
from torchplan.systems.hovercraft import Hovercraft

from ..helpers import perturbed_ship_batch, rel

f64 = torch.float64
TOL = 1e-12


def _ship(B):
    x0, lam = perturbed_ship_batch(B, seed=4)
    return tp.ContainerShip(), tp.ShipBasis(omega=2 * torch.pi / 600.0), x0, lam, 600.0


def _unicycle(B):
    g = torch.Generator().manual_seed(5)
    basis = tp.FourierBasis(2, 2, omega=2 * torch.pi / 3.0)
    return tp.Unicycle(), basis, 0.3 * torch.randn(B, 3, generator=g, dtype=f64), \
        0.5 * torch.randn(B, basis.d, generator=g, dtype=f64), 3.0


def _hovercraft(B):
    g = torch.Generator().manual_seed(6)
    basis = tp.FourierBasis(2, 1, omega=2 * torch.pi / 4.0)
    x0 = torch.zeros(B, 6, dtype=f64) + 0.1 * torch.randn(B, 6, generator=g, dtype=f64)
    return Hovercraft(), basis, x0, 0.3 * torch.randn(B, basis.d, generator=g, dtype=f64), 4.0


def _bounded_ship(B):
    """The ship with saturated rudder and thrust (``BoundedInputs``: ``F`` not affine in the raw control)."""
    system, _, x0, lam, T = _ship(B)
    bounded = tp.BoundedInputs(system, {"Gamma": (1e5, 1.5e6), "delta": (-0.06, 0.06)})
    return bounded, tp.ShipBasis(omega=2 * torch.pi / T), x0, lam, T


def _unicycle_legendre(B):
    """A Legendre basis and a horizon that is no multiple of the step (the last step clamped)."""
    system, _, x0, lam, T = _unicycle(B)
    basis = tp.LegendreBasis(2, (2, 3), T=T)
    return system, basis, x0, 0.5 * torch.randn(B, basis.d, generator=torch.Generator().manual_seed(11),
                                                 dtype=f64), T


CASES = {"ship dop853": (_ship, "dop853", 15.0), "ship rk4": (_ship, "rk4", 20.0),
         "unicycle rk4": (_unicycle, "rk4", 0.05), "hovercraft dop853": (_hovercraft, "dop853", 0.2),
         "bounded ship dop853": (_bounded_ship, "dop853", 15.0),
         "unicycle legendre, clamped last step": (_unicycle_legendre, "rk4", 0.07)}


@pytest.mark.parametrize("case", list(CASES))
def test_the_reverse_kernel_matches_the_variational_equations_and_autograd(case):
    """B = 13 (three full blocks of 4 lanes and one sample on its own) and R = 5 cotangents (two calls of at most
    four): ``lam_bar = xi_T^T w`` of the forward kernel and both gradients of autograd on the fused rollout."""
    make, method, step = CASES[case]
    system, basis, x0, lam, T = make(13)
    integ = tp.Integrator(method=method, step_size=step)
    w = torch.randn(13, 5, system.n, dtype=f64, generator=torch.Generator().manual_seed(7))
    assert reverse_kernel_available(system, basis, x0, lam, T, integrator=integ) is None
    rv = reverse_rollout(system, basis, x0, lam, T, w, integrator=integ)
    assert rv.backend == "kernel" and rv.fallback is None
    tr = tp.rollout(system, basis, x0, lam, T, integrator=integ, sensitivity=True)
    assert tr.backend == "kernel"
    assert rel(rv.x_T, tr.x_T) <= TOL
    assert rel(rv.lam, w @ tr.xi_T) <= TOL
    ref = reverse_rollout(system, basis, x0, lam, T, w,
                          integrator=tp.Integrator(method=method, step_size=step, backend="fused"))
    assert ref.backend == "autograd" and "fused" in ref.fallback
    # another backend named: not the kernel (the sensitivity then takes its route of evaluations)
    fused = tp.Integrator(method=method, step_size=step, backend="fused")
    assert "fused" in reverse_kernel_available(system, basis, x0, lam, T, integrator=fused)
    assert rel(rv.lam, ref.lam) <= TOL and rel(rv.x0, ref.x0) <= TOL
    alone = reverse_rollout(system, basis, x0[-1:], lam[-1:], T, w[-1:], integrator=integ)  # a sample on its own
    assert rel(alone.x0, rv.x0[-1:]) <= TOL and rel(alone.lam, rv.lam[-1:]) <= TOL


def test_workers_give_the_same_bits(monkeypatch):
    """The blocks split over two workers: the same numbers to the bit as one worker (B = 40: ten blocks)."""
    system, basis, x0, lam, T = _ship(40)
    integ = tp.Integrator(method="dop853", step_size=15.0)
    w = torch.randn(40, 2, 6, dtype=f64, generator=torch.Generator().manual_seed(8))
    monkeypatch.setenv("TORCHPLAN_KERNEL_THREADS", "1")
    one = reverse_rollout(system, basis, x0, lam, T, w, integrator=integ)
    monkeypatch.setenv("TORCHPLAN_KERNEL_THREADS", "2")
    two = reverse_rollout(system, basis, x0, lam, T, w, integrator=integ)
    assert torch.equal(one.lam, two.lam) and torch.equal(one.x0, two.x0) and torch.equal(one.x_T, two.x_T)


class _SquaredOutput(tp.Unicycle):
    """A unicycle whose output is not a selection of the state: ``h = (x^2, y, sin theta)``."""

    r = 3

    def h(self, x):
        return torch.stack([x[:, 0] ** 2, x[:, 1], torch.sin(x[:, 2])], dim=1)

    def output_selection(self):
        return None

    def output_jacobian(self, x):
        C = torch.zeros(x.shape[0], 3, 3, dtype=x.dtype, device=x.device)
        C[:, 0, 0], C[:, 1, 1], C[:, 2, 2] = 2 * x[:, 0], 1.0, torch.cos(x[:, 2])
        return C


@pytest.mark.parametrize("system", [tp.Unicycle(), _SquaredOutput()], ids=["selection", "nonlinear output"])
def test_endpoint_vjp_is_the_transposed_jacobian(system):
    """``endpoint_vjp``: ``J^T w`` against the variational Jacobian, ``(dy/dx0)^T w`` against autograd through
    the eager rollout of ``h(x(T))`` (a nonlinear output: the cotangents ``C(x_T)^T w``)."""
    _, basis, x0, lam, T = _unicycle(9)
    integ = tp.Integrator(method="rk4", step_size=0.05)
    w = torch.randn(9, 2, 3, dtype=f64, generator=torch.Generator().manual_seed(9))
    vj = endpoint_vjp(system, basis, x0, lam, T, w, integrator=integ)
    assert vj.backend == "kernel"
    ev = endpoint_jacobian(system, basis, x0, lam, T, integrator=integ)
    assert rel(vj.y, ev.y) <= TOL and rel(vj.lam, w @ ev.J) <= TOL
    with torch.enable_grad():
        xg = x0.clone().requires_grad_(True)
        y = system.h(tp.rollout(system, basis, xg, lam, T,
                                integrator=tp.Integrator(method="rk4", step_size=0.05, backend="fused")).x_T)
        ref = torch.stack([torch.autograd.grad((y * w[:, k]).sum(), xg, retain_graph=True)[0] for k in range(2)], 1)
    assert rel(vj.x0, ref) <= TOL


def test_without_a_compiler_autograd_serves_it(monkeypatch):
    """No C++ compiler: the same numbers from autograd on the eager rollout, the reason recorded."""
    system, basis, x0, lam, T = _unicycle(4)
    integ = tp.Integrator(method="rk4", step_size=0.05)
    w = torch.randn(4, 1, 3, dtype=f64, generator=torch.Generator().manual_seed(10))
    good = reverse_rollout(system, basis, x0, lam, T, w, integrator=integ)
    monkeypatch.setenv("TORCHPLAN_CXX", "/nonexistent/c++")
    bare = reverse_rollout(system, basis, x0, lam, T, w, integrator=integ)
    assert bare.backend == "autograd" and "compiler" in bare.fallback
    assert rel(bare.lam, good.lam) <= TOL and rel(bare.x0, good.x0) <= TOL


def test_bad_cotangents_are_refused():
    system, basis, x0, lam, T = _unicycle(4)
    with pytest.raises(ValueError, match=r"cot: expected \(4, R, 3\)"):
        reverse_rollout(system, basis, x0, lam, T, torch.zeros(4, 3), integrator=tp.Integrator(step_size=0.1))
    with pytest.raises(ValueError, match=r"w: expected \(4, R, 3\)"):
        endpoint_vjp(system, basis, x0, lam, T, torch.zeros(4, 1, 2), integrator=tp.Integrator(step_size=0.1))


_TRITON_REVERSE = """
import json, os, torch
import torchplan as tp
from torchplan.integrate.backend import RolloutRequest
from torchplan.integrate.kernel.reverse import kernel_reverse
f64 = torch.float64
g = torch.Generator().manual_seed(0)
B = 70
out = {}
ship_x0 = torch.tensor([0.0, 0.0, 0.0, 2.0, 0.0, 0.0], dtype=f64).repeat(B, 1) + 0.01 * torch.randn(B, 6, generator=g,
                                                                                                   dtype=f64)
ship_lam = torch.tensor([3e5, 0.0, 0.1, 0.0, 0.0], dtype=f64) + torch.randn(B, 5, generator=g, dtype=f64) * torch.tensor(
    [2e4, 0.05, 0.05, 0.05, 0.05], dtype=f64)
basis = tp.FourierBasis(2, 2, omega=2 * torch.pi / 3.0)
cases = {
    "unicycle rk4": (tp.Unicycle(), basis, 0.3 * torch.randn(B, 3, generator=g, dtype=f64),
                     0.5 * torch.randn(B, basis.d, generator=g, dtype=f64), 3.0, "rk4", 0.1),
    "ship dop853": (tp.ContainerShip(), tp.ShipBasis(omega=2 * torch.pi / 150.0), ship_x0, ship_lam, 150.0, "dop853",
                    15.0),
}
for name, (system, basis, x0, lam, T, method, step) in cases.items():
    cot = torch.randn(B, 5, system.n, generator=g, dtype=f64)
    req = RolloutRequest(system=system, basis=basis, x0=x0, lam=lam, T=T,
                         integrator=tp.Integrator(method=method, step_size=step).resolved(T), times=None,
                         sensitivity=False)
    ref = kernel_reverse(req, cot)  # the C++ kernel
    os.environ["TORCHPLAN_KERNEL_TRITON"] = "1"
    got = kernel_reverse(req, cot)  # the Triton kernel, on CPU tensors under the interpreter
    del os.environ["TORCHPLAN_KERNEL_TRITON"]
    out[name] = [float((a - b).abs().max() / b.abs().max()) for a, b in zip(got, ref)]
print(json.dumps(out))
"""


def test_the_triton_reverse_kernel_under_its_interpreter_matches_the_cpp_one():
    """The Triton twin of the reverse kernel (the CUDA path) under ``TRITON_INTERPRET=1`` on CPU tensors, in a
    subprocess, against the C++ one: B = 70 (two programs of 64, the second partly masked), R = 5 (two calls),
    the unicycle on RK4 and the ship on DOP853; ``x_T`` and both gradients within 1e-12 (measured 1e-16 to
    2e-15).  It has not run on a GPU."""
    import json
    import os
    import subprocess
    import sys

    from torchplan.integrate.kernel import triton as tk

    if not tk.triton_importable():
        pytest.skip("triton is not installed")
    env = dict(os.environ, TRITON_INTERPRET="1", PYTHONPATH=os.pathsep.join(sys.path))
    env.pop("TORCHPLAN_KERNEL_TRITON", None)
    p = subprocess.run([sys.executable, "-c", _TRITON_REVERSE], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    errs = json.loads(p.stdout.strip().splitlines()[-1])
    assert set(errs) == {"unicycle rk4", "ship dop853"}
    for name, e in errs.items():
        assert max(e) < TOL, (name, e)
