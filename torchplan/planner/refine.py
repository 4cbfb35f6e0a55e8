"""Refinement on the solution manifold: lower the second task where the primary one is met.

A sample whose primary task has converged (and whose second gain is positive) keeps lowering
the second task on the solution manifold ``e1 = 0``.  At a base point ``lam_b`` with
``||e1|| <= tol``: ``Z`` an orthonormal basis of the null space of ``J1 M`` over the coefficients
the second task weighs (:meth:`~torchplan.tasks.Task.weighted_coefficients`; a
:class:`~torchplan.tasks.ControlEnergyTask` with ``sigma = diag(0, 1)`` keeps the ship's thrust,
except where the system saturates that control into bounds), ``M`` their column scaling, the
tangent step ``t = M Z w``, ``w = -(Z^T H Z + nu I)^{-1} Z^T g`` (Newton on the task's quadratic
model :meth:`~torchplan.tasks.Task.quadratic_model` restricted to the tangent space), then
Gauss-Newton restoration steps ``z <- z - M (J1 M)# e1`` back to ``||e1|| <= tol``.  A trial is
accepted when the restored point lowers the objective (``nu`` adapted by the ratio of actual to
predicted decrease).  It stops when ``||Z^T g|| <= tol ||g||`` (a first-order stationarity measure,
``result.info["stationarity"]``) or after ``PlannerSettings.refine`` tangent trials.

Any step rule whose ``refinable`` is true hands its converged samples over to it.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..linalg import eigh, pinv, right_singular_vectors
from ..result import Status

__all__ = ["Refinement", "RefinementStage"]


@dataclass(frozen=True)
class Refinement:
    """Tuning of the manifold refinement (the number of steps is ``PlannerSettings.refine``).

    tol: stop when ``||Z^T g|| <= tol ||g||`` (scaled variables): a constrained stationary point.
    restore_steps: Gauss-Newton restoration steps per tangent trial.  nu_floor: the tangent damping
    is raised from at least this (relative to the reduced Hessian).  nu_max: tangent damping above
    which the refinement stops.
    """

    tol: float = 1e-6
    restore_steps: int = 6
    nu_floor: float = 1e-8
    nu_max: float = 1e8

    def __post_init__(self):
        for name in ("tol", "nu_floor", "nu_max"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"Refinement.{name}: must be positive, got {v!r}")
        if isinstance(self.restore_steps, bool) or not isinstance(self.restore_steps, int) or self.restore_steps < 1:
            raise ValueError(f"Refinement.restore_steps: must be a positive integer, got {self.restore_steps!r}")


def free_coefficients(problem) -> torch.Tensor:
    """``(d,)`` bool: the coefficients the refinement may move: those the second task weighs, and those of
    controls that the system saturates into bounds (:class:`~torchplan.systems.bounded.BoundedInputs`:
    a bounded thrust may move, it stays in its range)."""
    d, device = problem.basis.d, problem.lam0.device
    free = problem.tasks[1].weighted_coefficients(d, device)
    bounded = getattr(problem.system, "bounds", None) or {}
    if bounded and not free.all():
        free = free | torch.tensor([o in bounded for o in problem.basis.owner], dtype=torch.bool, device=device)
    return free


class RefinementStage:
    """The refinement as a stage of :func:`torchplan.planner.loop.run` (module docstring).

    After the run, ``stationarity (B,)`` holds ``||Z^T g_s|| / ||g_s||`` at the final point (NaN where not
    refined) and ``steps (B,)`` the accepted refinement steps.
    """

    label = "refine"
    records_history = False

    def __init__(self, wanted: torch.Tensor):
        self.wanted = wanted

    def max_passes(self, settings) -> int:
        return 64 * (settings.refine + 1)

    def progress_total(self, settings):
        return None

    def iteration(self, p: int) -> int:
        return -1

    def start(self, problem, loop):
        B, d = loop.lam.shape
        dtype, device = loop.lam.dtype, loop.lam.device
        self.stationarity = torch.full((B,), float("nan"), dtype=dtype, device=device)
        self.steps = torch.zeros(B, dtype=torch.long, device=device)
        todo = torch.nonzero((loop.status == int(Status.CONVERGED)) & self.wanted).flatten()
        s = problem.sizes[0]
        # rows always active: the primary task's (constraint rows stacked below it count only where active)
        primary = getattr(problem.tasks[0], "primary", None)
        s_floor = s if primary is None else primary.size(problem.system, problem.basis)
        self.free = free = free_coefficients(problem)
        df = int(free.sum())
        if todo.numel() == 0 or df <= s_floor:
            return todo[:0]
        k = df - s_floor
        self.s, self.s_floor = s, s_floor
        self.phi_b = torch.full((B,), float("inf"), dtype=dtype, device=device)
        self.Mb = torch.eye(df, dtype=dtype, device=device).repeat(B, 1, 1)
        self.Zb = torch.zeros(B, df, k, dtype=dtype, device=device)
        self.eig_b = torch.ones(B, k, dtype=dtype, device=device)  # eigen-decomposition of the reduced Hessian
        self.Vb = torch.eye(k, dtype=dtype, device=device).repeat(B, 1, 1)
        self.gr_b = torch.zeros(B, k, dtype=dtype, device=device)
        self.pred_b = torch.zeros(B, dtype=dtype, device=device)
        self.nu = torch.zeros(B, dtype=dtype, device=device)
        self.trials = torch.zeros(B, dtype=torch.long, device=device)
        self.restore = torch.zeros(B, dtype=torch.long, device=device)  # restoration steps in this trial; -1: base
        self.restore[todo] = -1
        self.e_prev = torch.full((B,), float("inf"), dtype=dtype, device=device)
        loop.trial = loop.lam.clone()
        return todo

    def _tangent(self, loop, idx):
        """Trial points ``lam_b + t(nu)`` and their predicted decrease for the samples ``idx``."""
        tiny = torch.finfo(loop.lam.dtype).tiny
        ev, V = self.eig_b[idx], self.Vb[idx]
        lo = ev.clamp_min(0.0) + (self.nu[idx, None] * ev.abs().amax(dim=1, keepdim=True))
        c = (V.transpose(-1, -2) @ self.gr_b[idx].unsqueeze(-1)).squeeze(-1)
        wc = -c / lo.clamp_min(tiny)
        w = (V @ wc.unsqueeze(-1)).squeeze(-1)
        self.pred_b[idx] = -(c * wc).sum(dim=1) - 0.5 * (ev.clamp_min(0.0) * wc * wc).sum(dim=1)
        t = torch.zeros(idx.numel(), loop.lam.shape[1], dtype=loop.lam.dtype, device=loop.lam.device)
        t[:, self.free] = (self.Mb[idx] @ (self.Zb[idx] @ w.unsqueeze(-1))).squeeze(-1)
        loop.trial[idx] = loop.lam[idx] + t
        self.restore[idx] = 0
        self.e_prev[idx] = float("inf")
        self.trials[idx] += 1

    def observe(self, problem, loop, active, z, ev):
        settings, r, free, s = problem.settings, problem.settings.refinement, self.free, self.s
        tiny = torch.finfo(z.dtype).tiny
        e1, finite = ev.e1, ev.finite
        base = self.restore[active] < 0
        on = finite & (e1 <= settings.tol)
        J1f = ev.tasks[0].jacobian[:, :, free]
        cn = J1f.norm(dim=1)
        M = torch.diag_embed(torch.where(cn > 0, 1.0 / cn, torch.ones_like(cn)))  # column scaling of the free part
        phi, g, H = problem.tasks[1].quadratic_model(ev.tasks[1])
        Mt = M.transpose(-1, -2)
        g_s = (Mt @ g[:, free].unsqueeze(-1)).squeeze(-1)
        H_s = Mt @ H[:, free][:, :, free] @ M
        ratio = (self.phi_b[active] - phi) / self.pred_b[active].clamp_min(tiny)
        accept = on & (base | (phi < self.phi_b[active]))
        done = torch.zeros_like(accept)
        # ---- accepted (or the base point): new base model
        if accept.any():
            sel = torch.nonzero(accept).flatten()
            idx = loop.accept(active, accept, z, ev, count=False)
            self.phi_b[idx] = phi[sel]
            self.steps[idx] += (~base[sel]).long()
            Js = J1f[sel] @ M[sel]
            rows = ev.tasks[0].active
            if s > self.s_floor and rows is not None:  # inactive constraint rows do not bound the tangent space
                act = rows[sel]
                Vh = right_singular_vectors(Js * act[:, :, None])
                Z = Vh[:, self.s_floor:, :].transpose(-1, -2)  # (n, df, k), then the columns in the row space off
                j = torch.arange(self.s_floor, self.s_floor + Z.shape[-1], device=Z.device)
                Z = Z * (j[None, :] >= act.sum(dim=1, keepdim=True))[:, None, :]
            else:
                Vh = right_singular_vectors(Js)  # (n, d, d)
                Z = Vh[:, s:, :].transpose(-1, -2)
            self.Mb[idx], self.Zb[idx] = M[sel], Z
            gr = (Z.transpose(-1, -2) @ g_s[sel].unsqueeze(-1)).squeeze(-1)
            self.gr_b[idx] = gr
            ev_r, V_r = eigh(Z.transpose(-1, -2) @ H_s[sel] @ Z)
            self.eig_b[idx], self.Vb[idx] = ev_r, V_r
            self.stationarity[idx] = gr.norm(dim=1) / g_s[sel].norm(dim=1).clamp_min(tiny)
            rt = ratio[sel]
            nu = self.nu[idx]
            self.nu[idx] = torch.where(base[sel], nu, torch.where(rt > 0.75, nu / 4, torch.where(
                rt < 0.25, nu.clamp_min(r.nu_floor) * 4, nu)))
            stop = (self.stationarity[idx] <= r.tol) | (self.trials[idx] >= settings.refine) | (gr.norm(dim=1) == 0)
            done[sel[stop]] = True
            nxt = idx[~stop]
            if nxt.numel():
                self._tangent(loop, nxt)
        # ---- off the manifold: restore, or give the trial up
        off = (~accept & ~on & finite & (e1 < self.e_prev[active]) & (self.restore[active] < r.restore_steps)
               & ~base)
        if off.any():
            sel = torch.nonzero(off).flatten()
            idx = active[sel]
            rows = ev.tasks[0].active
            Jp, sing = pinv(J1f[sel] @ M[sel], damping=settings.damping, rcond=settings.rcond,
                            rows=None if rows is None else rows[sel])
            dz = torch.zeros(idx.numel(), z.shape[1], dtype=z.dtype, device=z.device)
            dz[:, free] = (M[sel] @ (Jp @ ev.tasks[0].error[sel].unsqueeze(-1))).squeeze(-1)
            loop.trial[idx] = loop.trial[idx] - dz
            self.restore[idx] += 1
            self.e_prev[idx] = e1[sel]
            off[sel[sing]] = False
        # ---- rejected trials: back to the base point with more damping
        rej = ~accept & ~off & ~base
        if rej.any():
            idx = active[rej]
            self.nu[idx] = self.nu[idx].clamp_min(r.nu_floor) * 4
            stop = (self.nu[idx] > r.nu_max) | (self.trials[idx] >= settings.refine)
            done[torch.nonzero(rej).flatten()[stop]] = True
            nxt = idx[~stop]
            if nxt.numel():
                self._tangent(loop, nxt)
        done |= base & ~accept  # the base point itself left the manifold (should not happen)
        return ~done
