"""BoundedInputs: the saturated control map against closed forms and independent integrations."""
import math

import pytest
import torch

import torchplan as tp
from torchplan.integrate import Integrator, rollout
from torchplan.systems.base import linearize_autograd
from torchplan.systems.bounded import BoundedInputs, saturate
from torchplan.systems.symbolic import MATH, TORCH

from ..helpers import ship_batch

BOUNDS = {"Gamma": (1e5, 1.5e6), "delta": (-0.06, 0.06)}


def test_saturation_closed_form_range_and_slope():
    """sat maps R into (lo, hi), is the identity to first order at the centre, and its
    derivative is (1 + z^2)^(-3/2) (checked against autograd: 1e-12 relative, 1e-15 absolute)."""
    lo, hi = -0.06, 0.06
    v = torch.linspace(-50.0, 50.0, 2001, dtype=torch.float64, requires_grad=True)
    u = saturate(v, lo, hi, TORCH)
    assert bool((u > lo).all()) and bool((u < hi).all())
    (g,) = torch.autograd.grad(u.sum(), v)
    z = v.detach() / 0.06
    torch.testing.assert_close(g, (1 + z * z) ** -1.5, rtol=1e-12, atol=1e-15)  # slopes ~1e-9 far out: absolute
    assert saturate(0.0, lo, hi, MATH) == 0.0
    assert abs(saturate(1e-6, lo, hi, MATH) - 1e-6) < 1e-15
    # an off-centre box: the centre is a fixed point, the limits are approached from inside
    assert saturate(8e5, 1e5, 1.5e6, MATH) == 8e5
    assert saturate(1e9, 1e5, 1.5e6, MATH) > 1.5e6 - 1.0


def _sat_unguarded(v, lo, hi, ops):
    """The saturation as first written, c + h z / sqrt(1 + z^2): overflows (z*z = inf) for |z| > 1.3e154."""
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    z = (v - c) / h
    return c + h * z / ops.sqrt(1.0 + z * z)


class _Unguarded(BoundedInputs):
    def symbolic_key(self):
        return ("unguarded",) + super().symbolic_key()

    def rhs(self, x, u, ops):
        sat = tuple(_sat_unguarded(uk, *self.bounds[k], ops) if k in self.bounds else uk for k, uk in enumerate(u))
        return self.system.rhs(x, sat, ops)


BOXES = [(-0.06, 0.06), (1e5, 1.5e6), (299999.0, 300001.0)]


def _ulps(a, b):
    d = (a - b).abs()
    spacing = torch.nextafter(b.abs(), torch.tensor(math.inf, dtype=b.dtype)) - b.abs()
    return (d / spacing).max().item()


@pytest.mark.parametrize("lo,hi", BOXES)
def test_saturation_gives_the_bound_for_huge_and_infinite_inputs(lo, hi):
    """z = (v - c) / h = +-1e200 and +-inf: the bound itself, on torch tensors (with a finite zero slope) and
    on floats, where the unguarded form returned the box centre (z*z = inf) or NaN."""
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    for z, want in ((1e200, hi), (-1e200, lo), (math.inf, hi), (-math.inf, lo), (1e300, hi)):
        v = torch.tensor([c + h * z], dtype=torch.float64, requires_grad=True)
        u = saturate(v, lo, hi, TORCH)
        (g,) = torch.autograd.grad(u.sum(), v)
        assert u.item() == want and g.item() == 0.0, (z, u.item(), g.item())
        assert saturate(c + h * z, lo, hi, MATH) == want
    assert _sat_unguarded(torch.tensor(c + h * 1e200, dtype=torch.float64), lo, hi, TORCH).item() == c  # the old bug
    assert math.isnan(saturate(torch.tensor(math.nan, dtype=torch.float64), lo, hi, TORCH).item())
    # float32 tensors are guarded with their own constant (z*z overflows float32 above 1.8e19)
    v32 = torch.tensor([c + h * 1e30, c - h * 1e30], dtype=torch.float32)
    assert saturate(v32, lo, hi, TORCH).tolist() == torch.tensor([hi, lo], dtype=torch.float32).tolist()


@pytest.mark.parametrize("lo,hi", BOXES)
def test_saturation_guard_leaves_ordinary_values_and_slopes_unchanged(lo, hi):
    """On |z| from 1e-300 to 1e137 (and a linear grid on [-20, 20]) the guarded saturation equals the unguarded
    one bit for bit, value and autograd slope (torch), and as a float (MATH)."""
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    mag = torch.logspace(-300, 137, 3000, dtype=torch.float64)
    z = torch.cat([-mag, torch.zeros(1, dtype=torch.float64), mag, torch.linspace(-20, 20, 4001, dtype=torch.float64)])
    v = (c + h * z).requires_grad_(True)
    new, ref = saturate(v, lo, hi, TORCH), _sat_unguarded(v, lo, hi, TORCH)
    (g_new,) = torch.autograd.grad(new.sum(), v)
    (g_ref,) = torch.autograd.grad(ref.sum(), v)
    assert torch.equal(new, ref) and torch.equal(g_new, g_ref)
    assert all(saturate(x, lo, hi, MATH) == _sat_unguarded(x, lo, hi, MATH) for x in v.detach()[::37].tolist())
    # lo <= u <= hi up to the last rounding, not strictly: far out the rounded value is the bound itself, and the
    # rounding of c + h z / sqrt(1 + z^2) can land one spacing of max(|lo|, |hi|) outside (-0.06 - 6.9e-18)
    ulp = math.ulp(max(abs(lo), abs(hi)))
    assert bool((new >= lo - ulp).all() and (new <= hi + ulp).all()) and bool((new == hi).any())


def test_generated_linearization_with_the_guard():
    """The symbolic trace (sympy, the generated torch code; the C++ kernel starts from the same trace) carries the
    guard (the opaque ``satguard`` of the sympy namespace): on ordinary inputs F and A are within two ulps of each
    component's scale of the unguarded trace's, and G = dF/dv within 1e-13 of the closed form
    G_ship diag((1 + z^2)^(-3/2)) (observed 1.0e-14; the unguarded trace: 4.6e-14); at |z| = 1e200, where the
    unguarded trace gave the box centre, F is the ship's F at the bounds and G is finite."""
    ship = tp.ContainerShip("son-nomoto")
    new, ref = BoundedInputs(ship, BOUNDS), _Unguarded(ship, BOUNDS)
    z = torch.linspace(-10, 10, 2001, dtype=torch.float64)
    x = torch.tensor([[10.0, -5.0, 0.3, 2.5, 0.1, -0.01]], dtype=torch.float64).repeat(len(z), 1)
    c, h = 0.5 * (1e5 + 1.5e6), 0.5 * (1.5e6 - 1e5)
    v = torch.stack([c + h * z.flip(0), 0.06 * z], dim=1)
    F, A, G = new.linearize(x, v)
    F0, A0, _ = ref.linearize(x, v)
    # sympy folds the constants differently around the guard: components near zero differ by a few hundred of
    # their own ulps, and no entry by more than two ulps of its component's scale (max over the grid; observed 2),
    # the rounding level of both (either trace and the eager dynamics: 2.6e-16 of the scale from a 40-digit
    # reference)
    for new_, old_ in ((F, F0), (A, A0)):
        scale = old_.abs().amax(dim=0)
        room = torch.nextafter(scale, torch.tensor(math.inf, dtype=scale.dtype)) - scale
        assert bool(((new_ - old_).abs() <= 2 * room).all())
    _, _, Gs = ship.linearize(x, new.applied_controls(v))
    exact = Gs * torch.stack([(1 + z.flip(0) ** 2) ** -1.5, (1 + z ** 2) ** -1.5], dim=1)[:, None, :]
    nz = exact != 0
    assert ((G - exact).abs()[nz] / exact.abs()[nz]).max().item() <= 1e-13
    far = torch.tensor([[c + h * 1e200, 0.06 * 1e200], [c - h * 1e200, -0.06 * 1e200]], dtype=torch.float64)
    Ff, _, Gf = new.linearize(x[:2], far)
    at_bounds = torch.tensor([[1.5e6, 0.06], [1e5, -0.06]], dtype=torch.float64)
    torch.testing.assert_close(Ff, ship.dynamics(x[:2], at_bounds), rtol=1e-15, atol=1e-17)
    assert bool(torch.isfinite(Gf).all())


def test_kernel_rollout_at_a_huge_virtual_thrust_applies_the_bound():
    """The generated C++ kernel (skipped without a compiler) with the thrust coefficient at 1e200 (z ~ 1e194):
    the ship is driven at the box's upper thrust, as a rollout at that thrust with only the rudder saturated
    (torchdiffeq) shows to 1e-12 relative; the unguarded trace would drive it at the box centre."""
    import shutil

    from torchplan.integrate.kernel.build import compiler

    if shutil.which(compiler()) is None:
        pytest.skip("no C++ compiler")
    T = 200.0
    basis = tp.ShipBasis.for_horizon(T)
    x0, lam = ship_batch(1)
    sysb = BoundedInputs(tp.ContainerShip("son-nomoto"), BOUNDS)
    big = lam.clone()
    big[0, 0] = 1e200
    fast = rollout(sysb, basis, x0, big, T, integrator=Integrator(step_size=5.0, backend="kernel"))
    at_hi = lam.clone()
    at_hi[0, 0] = 1.5e6
    rudder_only = BoundedInputs(tp.ContainerShip("son-nomoto"), {"delta": BOUNDS["delta"]})
    ref = rollout(rudder_only, basis, x0, at_hi, T, integrator=Integrator(step_size=5.0, backend="torchdiffeq"))
    assert fast.backend == "kernel"
    assert bool(torch.isfinite(fast.x_T).all())
    assert ((fast.x_T - ref.x_T).abs() / ref.x_T.abs().amax()).max().item() <= 1e-12


def test_bounded_dynamics_equal_the_wrapped_system_at_the_saturated_controls():
    ship = tp.ContainerShip("son-nomoto")
    sysb = BoundedInputs(ship, BOUNDS)
    x = torch.tensor([[10.0, -5.0, 0.3, 2.5, 0.1, -0.01]], dtype=torch.float64).repeat(4, 1)
    v = torch.tensor([[3e5, 0.02], [2e6, -0.5], [-1e6, 0.1], [8e5, 0.0]], dtype=torch.float64)
    u = sysb.applied_controls(v)
    torch.testing.assert_close(sysb.dynamics(x, v), ship.dynamics(x, u), rtol=1e-15, atol=0)
    # generated derivatives (with the saturation's chain rule) equal autograd
    F, A, G = sysb.linearize(x, v)
    F2, A2, G2 = linearize_autograd(sysb, x, v)
    torch.testing.assert_close(A, A2, rtol=1e-12, atol=1e-18)
    torch.testing.assert_close(G, G2, rtol=1e-12, atol=1e-22)
    # and G = G_ship(x) diag(dsat/dv)
    _, _, Gs = ship.linearize(x, u)
    c, h = 0.5 * (1e5 + 1.5e6), 0.5 * (1.5e6 - 1e5)
    ds = torch.stack([(1 + ((v[:, 0] - c) / h) ** 2) ** -1.5, (1 + (v[:, 1] / 0.06) ** 2) ** -1.5], dim=1)
    torch.testing.assert_close(G, Gs * ds[:, None, :], rtol=1e-12, atol=1e-22)
    # the inverse map
    torch.testing.assert_close(sysb.virtual_controls(u), v, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("backend", ["kernel", "fused"])
def test_bounded_rollout_and_jacobian_match_torchdiffeq(backend):
    """Fast backends integrate F(x, sat(v)) like torchdiffeq's rk4 (1e-12 relative), and the
    variational Jacobian equals the autograd one (1e-9 relative)."""
    sysb = BoundedInputs(tp.ContainerShip("son-nomoto"), BOUNDS)
    T = 300.0
    basis = tp.ShipBasis.for_horizon(T)
    x0, lam = ship_batch(3)
    lam = lam + torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0], [4e5, 0.05, -0.3, 0.1, 0.2], [-2e5, -0.1, 0.2, 0.0, 0.0]],
                             dtype=torch.float64)
    ref = rollout(sysb, basis, x0, lam, T, integrator=Integrator(step_size=5.0, backend="torchdiffeq"), sensitivity=True)
    fast = rollout(sysb, basis, x0, lam, T, integrator=Integrator(step_size=5.0, backend=backend), sensitivity=True)
    assert fast.backend == backend
    scale = ref.x_T.abs().amax(dim=1, keepdim=True)
    assert ((fast.x_T - ref.x_T).abs() / scale).max().item() <= 1e-12
    assert ((fast.xi_T - ref.xi_T).abs().max() / ref.xi_T.abs().max()).item() <= 1e-12
    ev = tp.endpoint_jacobian(sysb, basis, x0, lam, T, integrator=Integrator(step_size=5.0, backend="torchdiffeq"),
                              method="autograd")
    assert ((ev.J - ref.xi_T[:, :3]).abs().max() / ev.J.abs().max()).item() <= 1e-9


def test_bounded_inputs_input_errors_name_the_argument():
    ship = tp.ContainerShip()
    with pytest.raises(ValueError, match=r"bounds: unknown control 'rudder'"):
        BoundedInputs(ship, {"rudder": (-1, 1)})
    with pytest.raises(ValueError, match=r"bounds\['delta'\]: need finite lo < hi"):
        BoundedInputs(ship, {"delta": (0.1, -0.1)})
    with pytest.raises(ValueError, match="does not exist"):
        BoundedInputs(ship, {5: (0, 1)})
    with pytest.raises(ValueError, match="non-empty dict"):
        BoundedInputs(ship, {})
    with pytest.raises(ValueError, match="already a BoundedInputs"):
        BoundedInputs(BoundedInputs(ship, {"delta": (-1, 1)}), {"Gamma": (0, 1)})


def test_bounded_plan_saves_and_reloads_with_its_bounds(tmp_path):
    """The spec of a BoundedInputs names the wrapped system and the bounds: a saved plan rolls
    out again to the same end point and reports the applied (saturated) controls."""
    sysb = BoundedInputs(tp.ContainerShip("son-nomoto"), BOUNDS)
    T = 200.0
    basis = tp.ShipBasis.for_horizon(T)
    x0, lam = ship_batch(1)
    lam[0, 2] = 1.0  # far beyond the bound: the applied rudder saturates
    res = tp.plan(sysb, basis, [tp.EndpointTask([380.0, 40.0, 0.2])], x0, lam, T, max_iter=0, gains=(0.08,),
                  integrator=Integrator(step_size=5.0))
    path = tmp_path / "r.json"
    res.save(path)
    back = tp.PlanResult.load(path)
    assert isinstance(back.info["system"], BoundedInputs) and back.info["system"].bounds == sysb.bounds
    tr = back.trajectory()
    torch.testing.assert_close(tr.x[:, -1], res.x_T, rtol=1e-12, atol=1e-9)
    u = back.controls(torch.linspace(0, T, 401, dtype=torch.float64))
    assert u[..., 1].abs().max().item() < 0.06
    assert u[..., 1].abs().max().item() > 0.059  # saturated, not the virtual 1.0
    assert math.isclose(u[0, 0, 0].item(), sysb.applied_controls(lam[:, :2].new_tensor([[3e5, 0.0]]))[0, 0].item())


def test_unreachable_within_the_bounds_says_which_control_saturates():
    """Variant paper, |delta| <= 0.175: no plan in the paper's basis reaches the target (docs/constraints.md);
    the planner stops unconverged and its message names the saturated rudder."""
    from torchplan.ship.constants import PAPER

    sysb = BoundedInputs(tp.ContainerShip("paper"), {"delta": (-0.175, 0.175), "Gamma": (1e5, 1.5e6)})
    res = tp.plan(sysb, tp.ShipBasis.for_horizon(1500.0), [tp.EndpointTask(PAPER["target"])],
                  torch.tensor(PAPER["x0"], dtype=torch.float64), torch.tensor(PAPER["lam0"], dtype=torch.float64),
                  1500.0, gains=(0.08,), step="adaptive", max_iter=100, integrator=Integrator(step_size=10.0))
    assert res.status_labels() == ["max_iter"] and res.error_norm.item() > 100.0
    assert "delta at its bound" in res.message[0] and "out of reach within the bounds" in res.message[0]
    assert res.controls(torch.linspace(0, 1500.0, 3001, dtype=torch.float64))[..., 1].abs().max().item() < 0.175


def test_refinement_moves_a_saturated_thrust_to_the_ipopt_minimum():
    """son-nomoto, |delta| <= 0.06, thrust saturated into [100 kN, 1.5 MN]: the priority plan with the
    manifold refinement may move the (bounded) thrust and reaches IPOPT's minimum rudder energy of the
    same discrete problem, 0.1879 at 1.5 MN (experiments/results/constraints_oracle.json, docs/constraints.md),
    to 1 %; without the refinement the energy is 7x higher at ~380 kN."""
    from torchplan.ship.problem import ShipProblem

    p = ShipProblem(variant="son-nomoto", rudder_bound=0.06, thrust_range=(1e5, 1.5e6))
    kw = dict(step="adaptive", integrator=Integrator(step_size=5.0), max_iter=500, discretisation_tol=float("inf"))
    plain, refined = p.solve("priority", **kw), p.solve("priority", refine=100, **kw)
    assert plain.status_labels() == refined.status_labels() == ["converged"]
    e0, e1 = p.metrics(plain.lam).energy.item(), p.metrics(refined.lam).energy.item()
    assert e0 > 5 * e1
    assert abs(e1 - 0.1879) <= 0.01 * 0.1879
    m = p.metrics(refined.lam)
    assert m.max_abs_rudder.item() < 0.06 and 1.49e6 < m.thrust.item() <= 1.5e6
