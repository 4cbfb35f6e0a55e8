"""The planar rigid-motion symmetry a system declares (``AffineSystem.planar_pose``): a rotated and translated start
gives the rotated and translated end state, to rounding, on every system that claims it."""
from __future__ import annotations

import math

import pytest
import torch

import torchplan as tp

F64 = torch.float64
T = 30.0


def _systems():
    ship = tp.ContainerShip("son-nomoto")
    return {"unicycle": (tp.Unicycle(), torch.tensor([0.0, 0.0, 0.3], dtype=F64)),
            "hovercraft": (tp.Hovercraft(), torch.tensor([0.0, 0.0, 0.3, 1.0, 0.1, 0.05], dtype=F64)),
            "ship paper": (tp.ContainerShip("paper"), torch.tensor([0.0, 0.0, 0.3, 2.0, 0.1, 0.01], dtype=F64)),
            "ship son-nomoto": (ship, torch.tensor([0.0, 0.0, 0.3, 2.0, 0.1, 0.01], dtype=F64)),
            "bounded ship": (tp.BoundedInputs(ship, {1: (-0.2, 0.2)}),
                             torch.tensor([0.0, 0.0, 0.3, 2.0, 0.1, 0.01], dtype=F64))}


def _moved(x, pose, angle, shift):
    """``x (B, n)`` with its pose rotated by ``angle`` about the origin and translated by ``shift``."""
    ix, iy, ih = pose
    c, s = math.cos(angle), math.sin(angle)
    out = x.clone()
    out[:, ix] = c * x[:, ix] - s * x[:, iy] + shift[0]
    out[:, iy] = s * x[:, ix] + c * x[:, iy] + shift[1]
    out[:, ih] = x[:, ih] + angle
    return out


@pytest.mark.parametrize("name", list(_systems()))
def test_a_moved_start_ends_moved(name):
    """Three random plans (a Fourier basis, two harmonics per control; the ship's thrust near 300 kN), a rotation
    by 1.1 rad and a shift of (40, -25): the end states agree within 1e-9 relative (the pose) and 1e-11 (the
    body-frame components).  A wrong claim, e.g. the ship's pose as ``(0, 1, 3)``, fails by orders of
    magnitude."""
    system, x0 = _systems()[name]
    pose = system.planar_pose
    assert pose is not None
    basis = tp.FourierBasis(system.m, 2, omega=2 * math.pi / T)
    g = torch.Generator().manual_seed(4)
    lam = 0.1 * torch.randn(3, basis.d, dtype=F64, generator=g)
    if isinstance(system, (tp.ContainerShip, tp.BoundedInputs)):
        lam[:, 0] = 3e5 * (1 + 0.1 * torch.randn(3, dtype=F64, generator=g))  # thrust [N], the first coefficient
    x0 = x0.expand(3, -1).clone()
    x0[:, pose[0]] += torch.tensor([5.0, -3.0, 1.0], dtype=F64)
    integ = tp.Integrator(method="dop853", step_size=0.5, backend="fused")  # eager torch: no kernel to build
    end = tp.rollout(system, basis, x0, lam, T, integrator=integ).x_T
    moved = tp.rollout(system, basis, _moved(x0, pose, 1.1, (40.0, -25.0)), lam, T, integrator=integ).x_T
    want = _moved(end, pose, 1.1, (40.0, -25.0))
    p = list(pose)
    body = [i for i in range(system.n) if i not in p]
    assert float((moved[:, p] - want[:, p]).norm() / want[:, p].norm()) < 1e-9
    if body:
        assert float((moved[:, body] - want[:, body]).norm() / want[:, body].norm()) < 1e-11
