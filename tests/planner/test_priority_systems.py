"""The priority rule (``step="priority"``) on the unicycle and the hovercraft, without and with a control bound.

Every plan is judged independently of the rule: the end point by a fresh rollout, the first-order
stationarity of the energy on the end-point manifold from a central-difference Jacobian of the end-point
map and its own SVD null space (not the rule's), and a bound on a fine grid in NumPy.
"""
from __future__ import annotations


import numpy as np
import pytest
import torch

import torchplan as tp
from torchplan.testing.problems import UNICYCLE_LAM0, reachable_unicycle
from torchplan.constraints import ControlBound
from torchplan.planner.rules.priority import PriorityStep

from ..helpers import central_fd_jacobian

F64 = torch.float64
UNI_T, UNI_INTEG = 1.0, tp.Integrator(step_size=0.05)
HC_T, HC_INTEG = 5.0, tp.Integrator(step_size=0.1)
NOT_CHECKED = dict(discretisation_tol=float("inf"))  # the discrete problem (the half-step check: planner/test_check.py)


def unicycle_problems(B, seed):
    """Reachable unicycle targets (end points of random controls), Fourier basis with 1 harmonic (d = 6)."""
    basis, x0, _, target = reachable_unicycle(B, seed, T=UNI_T, integrator=UNI_INTEG)
    lam0 = torch.tensor(UNICYCLE_LAM0, dtype=F64).expand(B, -1).clone()
    return tp.Unicycle(), basis, x0, target, lam0, UNI_T, UNI_INTEG


def hovercraft_problems(B, seed, *, output="pose", lam_star=None):
    """Reachable hovercraft targets as in ``torchplan.studies.hovercraft.mc_problems`` (moving start u = 0.5 m/s,
    lam0 = 0)."""
    hc = tp.Hovercraft(output=output)
    basis = tp.FourierBasis.for_horizon(2, 1, HC_T)
    gen = torch.Generator().manual_seed(seed)
    scale = torch.tensor([0.3 if o == 0 else 0.05 for o in basis.owner], dtype=F64)
    if lam_star is None:
        lam_star = torch.randn(B, basis.d, generator=gen, dtype=F64) * scale
    x0 = torch.zeros(B, 6, dtype=F64)
    x0[:, 3] = 0.5
    target = tp.endpoint_map(hc, basis, x0, lam_star, HC_T, integrator=HC_INTEG)
    return hc, basis, x0, target, torch.zeros(B, basis.d, dtype=F64), HC_T, HC_INTEG


def fd_stationarity(system, basis, x0, lam, T, integrator, Q, weighted):
    """``||Z^T g|| / ||g_W||`` per sample, ``Z`` the null space (SVD, 1e-8 relative cut) of a central-difference
    end-point Jacobian over the weighted coefficients ``W`` (the others held), ``g = (Q lam)_W``."""
    out = []
    for b in range(lam.shape[0]):
        def y(pts, b=b):
            return tp.endpoint_map(system, basis, x0[b:b + 1].expand(pts.shape[0], -1), pts, T, integrator=integrator)

        J = central_fd_jacobian(y, lam[b], rel=1e-6, abs_=1e-6)[:, weighted]
        g = (Q @ lam[b])[weighted]
        _, S, Vh = torch.linalg.svd(J, full_matrices=True)
        Z = Vh[int((S > 1e-8 * S[0]).sum()):].T
        out.append(float((Z.T @ g).norm() / g.norm()))
    return np.array(out)


def _plan(problem, step, *, sigma=(1.0, 1.0), gains=(0.3, 0.05), tol=1e-8, **kw):
    system, basis, x0, target, lam0, T, integ = problem
    return tp.plan(system, basis, [tp.EndpointTask(target), tp.ControlEnergyTask(list(sigma))], x0, lam0, T,
                   gains=gains, step=step, integrator=integ, max_iter=300, tol=tol, **NOT_CHECKED, **kw)


def _endpoint_error(problem, lam):
    system, basis, x0, target, _, T, integ = problem
    return (tp.endpoint_map(system, basis, x0, lam, T, integrator=integ) - target).norm(dim=1)


@pytest.mark.parametrize("which", ["unicycle", "hovercraft"])
def test_priority_rule_converges_both_levels_and_its_plans_are_stationary_by_finite_differences(which):
    """On small unicycle / hovercraft batches (energy on both controls: nothing held) every sample converges both
    levels; the end point holds in a fresh rollout and the stationarity recomputed from a finite-difference
    Jacobian is below 1e-5 (the rule's tolerance 1e-6 plus the difference error) and agrees with the rule's
    ``info["stationarity"]``.  The adaptive rule's plans of the same problems are not stationary by the same
    measure (the check can tell)."""
    problem = unicycle_problems(4, seed=11) if which == "unicycle" else hovercraft_problems(4, seed=5)
    gains = (0.3, 0.05) if which == "unicycle" else (0.5, 0.02)
    system, basis, x0, _, _, T, integ = problem
    Q, W = basis.gram([1.0, 1.0], T), torch.ones(basis.d, dtype=torch.bool)
    res = _plan(problem, "priority", gains=gains)
    assert res.converged.all(), res.status_labels()
    assert (_endpoint_error(problem, res.lam) <= 1e-8).all()
    stat = fd_stationarity(system, basis, x0, res.lam, T, integ, Q, W)
    assert (stat <= 1e-5).all(), stat
    assert np.allclose(stat, res.info["stationarity"].numpy(), rtol=0, atol=1e-6)
    other = _plan(problem, "adaptive", gains=gains)
    assert other.converged.all()
    assert (fd_stationarity(system, basis, x0, other.lam, T, integ, Q, W) > 1e-3).all()


def test_hovercraft_position_output_holds_the_coefficients_the_energy_does_not_weigh():
    """Position output (r = 2) with the energy on the yaw torque only (3 weighted coefficients > 2 rows): the
    surge force's coefficients are held; where the held search converges they stay at ``lam0`` exactly
    (``held_drift`` 0, not freed) and the plan is stationary over the yaw-torque coefficients with the surge
    fixed (finite differences).  With the pose output (3 rows) the same energy is refused."""
    basis = tp.FourierBasis.for_horizon(2, 1, HC_T)
    lam0 = torch.zeros(3, basis.d, dtype=F64)
    lam0[:, 0] = 0.1  # a constant surge force that keeps u = 0.5 m/s against the damping d11 = 0.2
    gen = torch.Generator().manual_seed(2)
    lam_star = lam0.clone()
    lam_star[:, 3:] = 0.05 * torch.randn(3, 3, generator=gen, dtype=F64)  # the targets need no other surge force
    system, basis, x0, target, _, T, integ = hovercraft_problems(3, 0, output="position", lam_star=lam_star)
    problem = (system, basis, x0, target, lam0, T, integ)
    res = _plan(problem, "priority", sigma=(0.0, 1.0), gains=(0.5, 0.02))
    assert res.converged.all(), res.status_labels()
    assert not res.info["freed"].any() and torch.equal(res.info["held_drift"], torch.zeros(3, 3, dtype=F64))
    assert torch.equal(res.lam[:, :3], lam0[:, :3])
    Q = basis.gram([0.0, 1.0], T)
    W = Q.abs().sum(1) > 0
    assert W.tolist() == [False] * 3 + [True] * 3
    assert (fd_stationarity(system, basis, x0, res.lam, T, integ, Q, W) <= 1e-5).all()
    pose = hovercraft_problems(1, 0)
    with pytest.raises(ValueError, match="weighs 3 coefficients, not more than the primary task's 3 rows"):
        _plan(pose, "priority", sigma=(0.0, 1.0))


def _omega_numpy(basis, lam, t):
    """The unicycle's omega of a Fourier plan (coefficients ``(c, s_1, c_1)`` per control), in NumPy."""
    c = np.asarray(lam, float)[:, 3:]
    w = basis.omega
    return c[:, :1] + c[:, 1:2] * np.sin(w * t)[None, :] + c[:, 2:3] * np.cos(w * t)[None, :]


BOUND = 1.0  # |omega| <= 1 rad/s; the unconstrained plans of these problems reach 0.67-1.94 (5 of 6 above)


def _bounded(rule):
    problem = unicycle_problems(6, seed=3)
    res = _plan(problem, rule, constraints=[ControlBound("omega", -BOUND, BOUND)], tol=1e-6)
    free = _plan(problem, "priority", tol=1e-6)
    return problem, res, free


def test_priority_rule_with_a_control_bound_row_keeps_the_bound_on_a_fine_grid():
    """A ``ControlBound`` row on the unicycle's turn rate (the constraint method, 3 + 1 rows, 6 coefficients):
    5 of the 6 unconstrained priority plans exceed the bound.  The bounded plans that meet the end point
    (``converged``, or ``secondary_unmet`` where the bound binds: the set-based row is zero on the bound, so the
    tangent step is not held back by it and the two-level test, one for equality constraints, is not met) meet
    it in a fresh rollout and keep |omega| <= bound + 1e-9 on a 1e-4 s grid (NumPy), at least two of them where
    the unconstrained plan exceeds the bound; no sample ends ``converged`` outside the bound."""
    problem, res, free = _bounded("priority")
    basis = problem[1]
    fine = np.linspace(0.0, UNI_T, 10001)
    assert (np.abs(_omega_numpy(basis, free.lam.numpy(), fine)).max(1) > BOUND).sum() == 5
    peak = np.abs(_omega_numpy(basis, res.lam.numpy(), fine)).max(1)
    labels = np.array(res.status_labels())
    met = np.isin(labels, ["converged", "secondary_unmet"])
    over = np.abs(_omega_numpy(basis, free.lam.numpy(), fine)).max(1) > BOUND
    # (which bounded samples meet both levels follows the last bits of the search where the bound binds:
    # 3-4 of 6 meet the end point here, with 1 or 4 torch threads)
    assert met.sum() >= 3 and (labels == "converged").sum() >= 2, labels
    assert (met & over).sum() >= 2, (labels, over)  # plans the bound changed: their unconstrained plan exceeds it
    assert (peak[met] <= BOUND + 1e-9).all(), peak
    assert (_endpoint_error(problem, res.lam)[torch.from_numpy(met)] <= 1e-6).all()


def test_a_converged_plan_whose_bound_row_is_inactive_is_stationary_on_the_whole_null_space():
    """Where the bound does not bind at a ``converged`` bounded plan (|omega| below the bound minus the margin:
    the row is inactive, zero), the plan must be stationary on the end point's whole null space (finite
    differences), as an unconstrained one is.  The rule that counted inactive rows in the null space reported 4e-8 / 9e-8 there while
    the
    independent stationarity was 7e-2 / 6e-3 (samples 3 and 5); counting the active rows gives the
    unconstrained optimum."""
    rule = PriorityStep()
    problem, res, _ = _bounded(rule)
    system, basis, x0, _, _, T, integ = problem
    fine = np.linspace(0.0, UNI_T, 10001)
    peak = np.abs(_omega_numpy(basis, res.lam.numpy(), fine)).max(1)
    inside = res.converged.numpy() & (peak < BOUND - 2e-4)
    assert inside.sum() >= 2, (res.status_labels(), peak)
    Q, W = basis.gram([1.0, 1.0], T), torch.ones(basis.d, dtype=torch.bool)
    stat = fd_stationarity(system, basis, x0[inside], res.lam[inside], T, integ, Q, W)
    assert (stat <= 1e-5).all(), stat


def test_a_disc_row_that_holds_leaves_the_secondary_task_its_room():
    """The paper ship case with a disc beside the route (phase 2: 3 end-point rows + 1 disc row against the 4
    rudder coefficients): the disc row is zero where the disc is kept, so the rule is not refused and converges
    both levels at the unconstrained plan's energy (the disc does not bind)."""
    from torchplan.ship.problem import paper_problem

    free = paper_problem("son-nomoto").solve("priority", step="priority")
    disc = paper_problem("son-nomoto", obstacles=[(1000.0, -1500.0, 100.0)]).solve("priority", step="priority")
    assert free.status_labels() == ["converged"] and disc.status_labels() == ["converged"], disc.message
    torch.testing.assert_close(disc.lam, free.lam, rtol=1e-9, atol=1e-9)
