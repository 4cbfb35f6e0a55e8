"""The hovercraft studies of ``docs/beyond_the_paper.md``: the planner unchanged on a second system.

* :func:`monte_carlo`: random reachable targets ``y_d = h(x(T; x0, lam*))`` of random controls ``lam*``
  (:func:`mc_problems`: Fourier basis with 1 harmonic, d = 6, a moving start u = 0.5 m/s), single-task and
  end point > energy in one batch (per-sample gains), from ``lam0 = 0`` (``hovercraft_mc.json``);
* :func:`obstacle_study`: a disc on the end point > energy route, where the null space is rich (3 harmonics,
  d = 14): end point > obstacle > energy from the same ``lam0`` (``obstacle_hovercraft*.json``);
* :func:`bases_study`: basis type and size against convergence of the single-task algorithm on fixed targets
  of smooth random controls that lie in none of the bases tried (``bases*.json``).

Every run uses the paper's fixed-gain rule on the discrete problem
(:data:`torchplan.studies.ship_tasks.PAPER_RULE`: the committed results predate the other step rules and the
half-step check).  Each returns the dict that ``experiments/beyond_the_paper.py`` writes (tensors inside; the
script makes them JSON) and what its figure needs.  float64 throughout.
"""
from __future__ import annotations

import time

import numpy as np
import torch

from ..basis import FourierBasis, LegendreBasis, PiecewiseConstantBasis
from ..integrate import Integrator, rollout
from ..jacobian import endpoint_map
from ..planner import plan
from ..result import Status
from ..systems.hovercraft import Hovercraft
from ..tasks import ControlEnergyTask, EndpointTask, ObstacleTask
from .ship_tasks import PAPER_RULE

__all__ = ["mc_problems", "energy", "monte_carlo", "obstacle_study", "bases_targets", "contraction_rates",
           "bases_study", "BASES"]

F64 = torch.float64
#: the bases of :func:`bases_study`: (kind, size, constructor of (T) -> basis)
BASES = ([("fourier", k, lambda T, k=k: FourierBasis.for_horizon(2, k, T)) for k in (1, 2, 4)]
         + [("legendre", k, lambda T, k=k: LegendreBasis(2, k, T=T)) for k in (2, 4, 8)]
         + [("piecewise", k, lambda T, k=k: PiecewiseConstantBasis(2, k, T=T)) for k in (3, 5, 10)])


def _label(status) -> str:
    return Status(int(status)).name.lower()


def mc_problems(N: int, T: float, dt: float, *, output: str = "pose", seed: int = 2024):
    """``(system, basis, integrator, x0 (N, 6), lam_star (N, d), y (N, r))``: reachable targets ``y``, the end points
    of random controls ``lam_star`` (``torch.Generator`` seeded with ``seed``; standard deviation 0.3 on the surge
    force's coefficients, 0.05 on the yaw torque's), from a moving start (u = 0.5 m/s), Fourier basis with 1
    harmonic per control (d = 6), RK4 at ``dt``."""
    system = Hovercraft(output=output)
    basis = FourierBasis.for_horizon(2, 1, T)
    integrator = Integrator(step_size=dt)
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([0.3 if o == 0 else 0.05 for o in basis.owner], dtype=F64)
    lam_star = torch.randn(N, basis.d, dtype=F64, generator=g) * scale
    x0 = torch.zeros(N, 6, dtype=F64)
    x0[:, 3] = 0.5
    y = endpoint_map(system, basis, x0, lam_star, T, integrator=integrator)
    return system, basis, integrator, x0, lam_star, y


def energy(basis, lam: torch.Tensor, T: float, *, sigma=(1.0, 1.0)) -> torch.Tensor:
    """``0.5 lam^T Q lam (B,)`` for ``lam (B, d)``, ``Q = basis.gram(sigma, T)``."""
    Q = basis.gram(list(sigma), T)
    return 0.5 * ((lam @ Q) * lam).sum(1)


def monte_carlo(*, N: int = 64, T: float = 5.0, dt: float = 0.1, max_iter: int = 300,
                gains=((0.5, 0.0), (0.5, 0.02))):
    """Single-task and end point > energy (``gains``: one row each) on the ``N`` problems of :func:`mc_problems`,
    in one batch of ``2 N`` from ``lam0 = 0``.  Returns ``(result, history (I+1, 2 N))``: the dict of
    ``hovercraft_mc.json`` (per mode: statuses, iterations, energies, final ``||e_1||`` and the medians over the
    converged samples) and ``||e_1||`` per iteration (single-task samples first)."""
    system, basis, integrator, x0, lam_star, y = mc_problems(N, T, dt)
    g = torch.tensor(gains, dtype=F64).repeat_interleave(N, dim=0)
    t0 = time.perf_counter()
    res = plan(system, basis, [EndpointTask(y.repeat(2, 1)), ControlEnergyTask([1.0, 1.0])], x0.repeat(2, 1),
               torch.zeros(2 * N, basis.d, dtype=F64), T, gains=g, integrator=integrator, max_iter=max_iter,
               history=True, **PAPER_RULE)
    wall = time.perf_counter() - t0
    E, E_star = energy(basis, res.lam, T), energy(basis, lam_star, T)
    out = dict(N=N, T=T, dt=dt, wall_time=wall, y=y, lam_star=lam_star, energy_star=E_star, modes={})
    for k, mode in enumerate(("single", "priority")):
        sl = slice(k * N, (k + 1) * N)
        conv = res.status[sl] == int(Status.CONVERGED)
        it = res.iterations[sl]
        out["modes"][mode] = dict(
            status=[_label(s) for s in res.status[sl]], iterations=it, converged=int(conv.sum()), energy=E[sl],
            error_norm=res.error_norm[sl],
            iter_median=float(it[conv].double().median()) if conv.any() else None,
            iter_max=int(it[conv].max()) if conv.any() else None,
            energy_ratio_median=float((E[sl][conv] / E_star[conv]).median()) if conv.any() else None)
    return out, res.history.error_norm


def obstacle_study(*, energy_gain: float = 0.02, extra: int = 100, T: float = 10.0, dt: float = 0.1,
                   harmonics: int = 3, radius: float = 0.4, clearance: float = 0.1, at: float = 0.45,
                   max_iter: int = 400):
    """A disc of ``radius`` on the end point > energy route (its centre the route's position at ``at T``), then
    end point > obstacle > energy (gains ``(0.5, 0.5, energy_gain)``, ``extra`` iterations after the end point is
    met) from the same ``lam0 = 0``; Fourier basis with ``harmonics`` per control, start ``(0, 0, 0, 0.5, 0, 0)``,
    target ``(4, 2, 0.5)``.  Returns ``(result, routes)``: the dict of ``obstacle_hovercraft.json`` and
    ``{"baseline": x (501, 6), "obstacle": x (501, 6)}`` (NumPy, on 501 equally spaced times)."""
    system = Hovercraft()
    basis = FourierBasis.for_horizon(2, harmonics, T)
    integrator = Integrator(step_size=dt)
    x0 = torch.tensor([[0.0, 0.0, 0.0, 0.5, 0.0, 0.0]], dtype=F64)
    target = [4.0, 2.0, 0.5]
    lam0 = torch.zeros(1, basis.d, dtype=F64)
    fine = torch.linspace(0, T, 501, dtype=F64)
    kw = dict(integrator=integrator, max_iter=max_iter, **PAPER_RULE)
    tasks = [EndpointTask(target), ControlEnergyTask([1.0, 1.0])]
    t0 = time.perf_counter()
    base = plan(system, basis, tasks, x0, lam0, T, gains=(0.5, 0.02), extra_iterations=50, **kw)
    wall_base = time.perf_counter() - t0
    xb = rollout(system, basis, x0, base.lam, T, integrator=integrator, times=fine).x[0].numpy()
    c = xb[int(at * 500), :2]
    obstacle = ObstacleTask([c.tolist()], [radius], clearance=clearance, times=torch.linspace(0, T, 101, dtype=F64))
    t0 = time.perf_counter()
    res = plan(system, basis, [tasks[0], obstacle, tasks[1]], x0, lam0, T, gains=(0.5, 0.5, energy_gain),
               extra_iterations=extra, history=True, **kw)
    wall = time.perf_counter() - t0
    xo = rollout(system, basis, x0, res.lam, T, integrator=integrator, times=fine).x[0].numpy()

    def edge(x):
        return float(np.sqrt(((x[:, :2] - c) ** 2).sum(1)).min() - radius)

    out = dict(energy_gain=energy_gain, extra=extra, T=T, dt=dt, d=basis.d, target=target, center=c.tolist(),
               radius=radius, clearance=clearance,
               baseline=dict(status=_label(base.status[0]), iterations=int(base.iterations[0]), min_clearance=edge(xb),
                             energy=float(energy(basis, base.lam, T)[0]), wall_time=wall_base),
               obstacle=dict(status=_label(res.status[0]), iterations=int(res.iterations[0]),
                             error_norm=float(res.error_norm[0]), task_value=float(res.task_values[1][0, 0]),
                             min_clearance=edge(xo), energy=float(energy(basis, res.lam, T)[0]), wall_time=wall,
                             obstacle_history=res.history.task_values[1][:, 0, 0]))
    return out, dict(baseline=xb, obstacle=xo)


def bases_targets(system, N: int, T: float, dt: float, *, seed: int = 5, amp_scale: float = 1.0):
    """``(x0 (N, 6), y (N, r))``: end points of smooth random controls (a Fourier basis with 3 harmonics, standard
    deviation ``0.3 amp_scale`` on the surge force's coefficients, ``0.06 amp_scale`` on the yaw torque's) from a
    moving start (u = 0.5 m/s), RK4 at ``dt``."""
    g = torch.Generator().manual_seed(seed)
    ref = FourierBasis.for_horizon(2, 3, T)
    amp = amp_scale * torch.tensor([0.3 if o == 0 else 0.06 for o in ref.owner], dtype=F64)
    lam = torch.randn(N, ref.d, dtype=F64, generator=g) * amp
    x0 = torch.zeros(N, 6, dtype=F64)
    x0[:, 3] = 0.5
    return x0, endpoint_map(system, ref, x0, lam, T, integrator=Integrator(step_size=dt))


def contraction_rates(history: torch.Tensor, iterations, converged) -> list[float]:
    """Per converged sample ``b`` with more than two recorded errors: the mean contraction per iteration
    ``(h[-1] / h[0]) ** (1 / (len(h) - 1))`` of ``h = history[:iterations[b] + 1, b]`` (``history (I+1, B)``)."""
    rates = []
    for b in torch.nonzero(torch.as_tensor(converged)).flatten().tolist():
        h = history[: int(iterations[b]) + 1, b]
        if h.numel() > 2 and h[0] > 0:
            rates.append(float((h[-1] / h[0]) ** (1.0 / (h.numel() - 1))))
    return rates


def bases_study(*, N: int = 32, max_iter: int = 200, gain: float = 0.5, amp: float = 1.0, T: float = 6.0,
                dt: float = 0.1, bases=BASES):
    """The single-task algorithm (gain ``gain``, ``lam0 = 0``) with each of ``bases`` (:data:`BASES`) on the ``N``
    targets of :func:`bases_targets`.  Yields ``(row, median_history)`` per basis: the row of ``bases.json``
    (converged count, statuses, median / max iterations, median :func:`contraction_rates`, wall time, the peak
    ``|u|`` per control over the converged plans) and the per-iteration median ``||e_1|| (I+1,)`` (NumPy)."""
    system = Hovercraft()
    x0, y = bases_targets(system, N, T, dt, amp_scale=amp)
    for kind, size, make in bases:
        basis = make(T)
        t0 = time.perf_counter()
        res = plan(system, basis, [EndpointTask(y)], x0, torch.zeros(N, basis.d, dtype=F64), T, gains=(gain,),
                   integrator=Integrator(step_size=dt), max_iter=max_iter, history=True, **PAPER_RULE)
        wall = time.perf_counter() - t0
        conv = res.status == int(Status.CONVERGED)
        H = res.history.error_norm
        rates = contraction_rates(H, res.iterations, conv)
        it = res.iterations[conv].double()
        peak = (basis.controls(res.lam[conv], torch.linspace(0, T, 601, dtype=F64)).abs().amax(dim=(0, 1))
                if conv.any() else None)
        row = dict(basis=kind, size=size, d=basis.d, converged=int(conv.sum()), N=N,
                   status=[_label(s) for s in res.status],
                   iter_median=float(it.median()) if conv.any() else None,
                   iter_max=int(it.max()) if conv.any() else None,
                   rate_median=float(np.median(rates)) if rates else None, wall_time=wall,
                   max_abs_control=peak)
        yield row, torch.nanmedian(H, dim=1).values.numpy()
