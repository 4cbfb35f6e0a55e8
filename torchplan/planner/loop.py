"""The one loop every step rule (and the manifold refinement) runs in, and its per-sample state.

Each pass: the trial points of the active samples are evaluated in one batch (one rollout with
its Jacobian), the stage (a :class:`~torchplan.planner.rules.StepRule`, or the refinement) judges
them and sets the next trial points, and the samples that are done leave the active set, so
converged samples cost nothing.  The loop owns what is common: the active set, the callback,
the evaluation counters, the history and the progress bar.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from ..result import Status
from .problem import Evaluation, Problem
from .settings import IterationState

__all__ = ["LoopState", "run", "RUNNING"]

#: status code of a sample still iterating (internal: never in a returned result)
RUNNING = -1


@dataclass
class LoopState:
    """Per-sample outputs and counters of one solve, batch first (``B`` samples).

    ``lam (B, d)``: the accepted coefficients; ``trial (B, d)``: the next point to evaluate;
    ``status (B,)``: :class:`~torchplan.result.Status` codes, :data:`RUNNING` while iterating;
    ``iterations``: accepted updates; ``evaluations``: end-point evaluations;
    ``error_norm``, ``values`` (per task ``(B, s_i)``), ``y_T``, ``x_T``: at the accepted point;
    ``started``: the sample's first point has been accepted (its evaluation is not an update);
    ``first_conv``: the iteration at which ``||e1|| <= tol`` first held (-1: not yet);
    ``ran``: the backends that ran; ``rule_state``: what the step rule keeps per sample;
    ``J1 (B, r, d)``: the end-point Jacobian ``dy/dlam`` at the accepted point (what the plan's sensitivity
    starts from, ``result.info["jacobian"]``).
    """

    lam: torch.Tensor
    trial: torch.Tensor
    status: torch.Tensor
    iterations: torch.Tensor
    evaluations: torch.Tensor
    error_norm: torch.Tensor
    values: list[torch.Tensor]
    y_T: torch.Tensor
    x_T: torch.Tensor
    started: torch.Tensor
    first_conv: torch.Tensor
    ran: dict = field(default_factory=dict)
    rule_state: object = None
    history: dict | None = None  # {"error": [...], "values": [[...] per task], "lam": [...]}
    J1: torch.Tensor | None = None

    @classmethod
    def create(cls, problem: Problem) -> "LoopState":
        """Status running, counters 0, outputs NaN, ``lam = trial = lam0``."""
        B, dtype, device = problem.B, problem.lam0.dtype, problem.lam0.device

        def nan(*shape):
            return torch.full(shape, float("nan"), dtype=dtype, device=device)

        zeros = torch.zeros(B, dtype=torch.long, device=device)
        s = problem.settings
        return cls(lam=problem.lam0.clone(), trial=problem.lam0.clone(),
                   status=torch.full((B,), RUNNING, dtype=torch.long, device=device), iterations=zeros,
                   evaluations=zeros.clone(), error_norm=nan(B), values=[nan(B, k) for k in problem.sizes],
                   y_T=nan(B, problem.system.r), x_T=nan(B, problem.system.n),
                   started=torch.zeros(B, dtype=torch.bool, device=device),
                   first_conv=torch.full((B,), -1, dtype=torch.long, device=device),
                   history=dict(error=[], values=[[] for _ in problem.tasks], lam=[])
                   if (s.history or s.history_lam) else None,
                   J1=nan(B, problem.system.r, problem.basis.d))

    # ------------------------------------------------------------------ shared bookkeeping of the rules
    def accept(self, active: torch.Tensor, accept: torch.Tensor | None, z: torch.Tensor, ev: Evaluation, *,
               count: bool = True):
        """Take the trial points ``z`` of ``active[accept]`` (``accept=None``: all of them) with their
        evaluation: ``lam``, the outputs, and (``count``) ``iterations`` (+1 unless it was the sample's
        first point).  Returns the accepted global indices."""
        whole = count and accept is None and active.numel() == self.lam.shape[0]
        if whole:  # every sample, every trial accepted: plain copies, no indexing
            self.lam.copy_(z)
            self.error_norm.copy_(ev.e1)
            self.y_T.copy_(ev.y)
            self.x_T.copy_(ev.x_T)
            for v, tev in zip(self.values, ev.tasks):
                v.copy_(tev.value)
            if self.J1 is not None and ev.J is not None:
                self.J1.copy_(ev.J)
            self.iterations += self.started.long()
            self.started.fill_(True)
            return active
        if accept is None:
            acc, zs, sub = active, z, ev
        else:
            acc, zs, sub = active[accept], z[accept], ev.select(accept)
        self.lam[acc] = zs
        self.error_norm[acc] = sub.e1
        self.y_T[acc], self.x_T[acc] = sub.y, sub.x_T
        for v, tev in zip(self.values, sub.tasks):
            v[acc] = tev.value
        if self.J1 is not None and sub.J is not None:
            self.J1[acc] = sub.J
        if count:
            self.iterations[acc] += self.started[acc].long()
            self.started[acc] = True
        return acc

    def converge(self, acc: torch.Tensor, e1: torch.Tensor, ok: torch.Tensor, settings) -> torch.Tensor:
        """Convergence and budget of the accepted samples ``acc`` (``e1 (k,)`` their errors; ``ok (k,)``:
        those still running with a finite evaluation).  Sets ``converged`` (``||e1|| <= tol``, after
        ``extra_iterations`` more updates) and ``max_iter`` (budget spent); returns ``(k,)`` bool, the
        samples that go on."""
        met = ok & (e1 <= settings.tol)
        it = self.iterations[acc]
        if met.any():
            fc = self.first_conv[acc]
            fc = torch.where(met & (fc < 0), it, fc)
            self.first_conv[acc] = fc
            conv = met & (it - fc >= settings.extra_iterations)
        else:
            conv = torch.zeros_like(met)
        spent = ok & ~conv & (it >= settings.max_iter)
        done = conv | (spent & met)
        if done.any():
            self.status[acc[done]] = int(Status.CONVERGED)
        if (spent & ~met).any():
            self.status[acc[spent & ~met]] = int(Status.MAX_ITER)
        return ok & ~conv & ~spent

    def record(self, active: torch.Tensor) -> None:
        """One history row: the accepted values of the samples ``active`` (NaN elsewhere)."""
        h = self.history
        B = self.lam.shape[0]
        row = torch.full((B,), float("nan"), dtype=self.lam.dtype, device=self.lam.device)
        row[active] = self.error_norm[active]
        h["error"].append(row)
        mask = torch.zeros(B, dtype=torch.bool, device=self.lam.device)
        mask[active] = True
        for hv, v in zip(h["values"], self.values):
            hv.append(torch.where(mask[:, None], v, torch.nan))
        hl = torch.full_like(self.lam, float("nan"))
        hl[active] = self.lam[active]
        h["lam"].append(hl)


def run(stage, problem: Problem, loop: LoopState, *, progress: bool = False, callback=None) -> None:
    """Run ``stage`` (a step rule or the refinement) to the end on ``loop``.

    ``stage.start(problem, loop) -> active (B_a,)``: the samples it works on;
    ``stage.observe(problem, loop, active, z, ev) -> running (B_a,) bool`` after each batched
    evaluation ``ev`` of the trial points ``z = loop.trial[active]``; ``stage.max_passes(settings)``;
    ``stage.label``; ``stage.iteration(p)`` (what the callback reports for pass ``p``);
    ``stage.records_history``.
    """
    settings = problem.settings
    active = stage.start(problem, loop)
    record = loop.history is not None and stage.records_history
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=stage.progress_total(settings), desc=stage.label, unit="pass", leave=False)
    B = problem.B
    for p in range(stage.max_passes(settings)):
        if active.numel() == 0:
            break
        z = loop.trial if active.numel() == B else loop.trial[active]
        if callback is not None:
            callback(IterationState(iteration=stage.iteration(p), index=active.clone(), lam=z.clone()))
        ev = problem.evaluate(active, z, loop.ran)
        if active.numel() == B:
            loop.evaluations += 1
        else:
            loop.evaluations[active] += 1
        running = stage.observe(problem, loop, active, z, ev)
        if record:
            loop.record(active)
        if not bool(running.all()):
            active = active[running]
        if bar is not None:
            err = loop.error_norm[active]
            bar.set_postfix(active=int(active.numel()), err=f"{err.max().item() if err.numel() else 0:.2e}")
            bar.update(1)
    if bar is not None:
        bar.close()
