"""The pieces of the priority rule (:mod:`torchplan.planner.rules.priority`): its per-sample state,
the checks of its fields, the minimum-norm solve and the damped BFGS update.  (Its step is in
:mod:`~torchplan.planner.rules.priority_step`, the freeing and the restarts, with the studied options'
phase changes, in :mod:`~torchplan.planner.rules.priority_restarts`.)"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ...linalg import eigh

__all__ = ["State", "check_fields", "min_norm", "damped_bfgs"]


def check_fields(rule) -> None:
    """``ValueError`` naming the field of a :class:`~torchplan.planner.rules.priority.PriorityStep` that is out of range."""
    for name in ("stationarity_tol", "eta", "beta_min", "far", "free_weight"):
        v = getattr(rule, name)
        if not (isinstance(v, (int, float)) and v > 0):
            raise ValueError(f"PriorityStep.{name}: must be positive, got {v!r}")
    if rule.kappa is not None and not 0 < rule.kappa < 1:
        raise ValueError(f"PriorityStep.kappa: must be in (0, 1) or None, got {rule.kappa!r}")
    if not 0 < rule.progress <= 1:
        raise ValueError(f"PriorityStep.progress: must be in (0, 1], got {rule.progress!r}")
    for name in ("max_evaluations", "free_after", "window"):
        v = getattr(rule, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"PriorityStep.{name}: must be a non-negative integer, got {v!r}")
    if rule.free_weight_start is not None and not 0 < rule.free_weight_start <= rule.free_weight:
        raise ValueError("PriorityStep.free_weight_start: must be in (0, free_weight] or None, "
                         f"got {rule.free_weight_start!r}")
    if not rule.free_growth > 1:
        raise ValueError(f"PriorityStep.free_growth: must be > 1, got {rule.free_growth!r}")
    if not 0 < rule.alpha_far <= 1 or not rule.flow_gain > 0 or rule.flow_tangent < 0:
        raise ValueError("PriorityStep.alpha_far: must be in (0, 1]; flow_gain > 0; flow_tangent >= 0")
    if rule.tangent_radius is not None and not rule.tangent_radius > 0:
        raise ValueError(f"PriorityStep.tangent_radius: must be positive or None, got {rule.tangent_radius!r}")
    for name in ("flow_steps", "flow_max"):
        v = getattr(rule, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"PriorityStep.{name}: must be a non-negative integer, got {v!r}")
    bad = [k for k in rule.fallback if k not in ("continue", "merit")] if isinstance(rule.fallback, tuple) else [rule.fallback]
    if bad:
        raise ValueError(f"PriorityStep.fallback: a tuple of 'continue' / 'merit', got {rule.fallback!r}")
    if rule.alpha_min < 0 or rule.reg < 0:
        raise ValueError("PriorityStep.alpha_min, reg: must be >= 0")


def damped_bfgs(Bk: torch.Tensor, s: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Powell-damped BFGS update of ``Bk (n, k, k)`` along steps ``s (n, k)`` with gradient changes
    ``v (n, k)``; samples whose update is ill-posed keep ``Bk``."""
    Bs = (Bk @ s.unsqueeze(-1)).squeeze(-1)
    sBs, sv = (s * Bs).sum(1), (s * v).sum(1)
    th_d = torch.where(sv >= 0.2 * sBs, torch.ones_like(sv), 0.8 * sBs / (sBs - sv).clamp_min(1e-300))
    v = th_d[:, None] * v + (1 - th_d)[:, None] * Bs
    sv = (s * v).sum(1)
    scale = Bk.diagonal(dim1=-2, dim2=-1).abs().amax(dim=1)
    good = (sBs > 1e-14 * s.pow(2).sum(1) * scale) & (sv > 0) & torch.isfinite(sv)
    upd = Bk - Bs.unsqueeze(-1) * Bs.unsqueeze(1) / sBs.clamp_min(1e-300)[:, None, None] \
        + v.unsqueeze(-1) * v.unsqueeze(1) / sv.clamp_min(1e-300)[:, None, None]
    return torch.where(good[:, None, None], 0.5 * (upd + upd.transpose(-1, -2)), Bk)


def convexified(H: torch.Tensor, A: torch.Tensor, Wm: torch.Tensor) -> torch.Tensor:
    """A positive definite first quasi-Newton matrix from a Lagrangian Hessian ``H (n, d, d)`` that is positive
    definite only on the null space of the constraint Jacobian ``A (n, r, d)`` (a KKT point's): ``H + rho A_W^T A_W``
    on the weighted block ``Wm (d,)`` (the augmented Lagrangian's Hessian: the same on that null space, so the
    tangent step is unchanged), with ``rho = 0`` where ``H_WW`` is positive definite, else the smallest
    ``rho = 10^k ||H_WW|| / ||A_W||^2``, ``k`` in ``0..8``, that makes it so; NaN where none does."""
    w = torch.nonzero(Wm).flatten()
    Hw, Aw = H[:, w][:, :, w], A[:, :, w]
    AtA = Aw.transpose(-1, -2) @ Aw
    base = Hw.flatten(1).abs().amax(1) / AtA.diagonal(dim1=-2, dim2=-1).sum(1).clamp_min(1e-300)
    out = torch.full_like(H, float("nan"))
    todo = torch.isfinite(Hw).all(dim=-1).all(dim=-1) & torch.isfinite(AtA).all(dim=-1).all(dim=-1)
    eye = torch.eye(w.numel(), dtype=H.dtype, device=H.device)
    for k in [None] + list(range(9)):
        if not bool(todo.any()):
            break
        Bw = Hw if k is None else Hw + (base * 10.0 ** k)[:, None, None] * AtA
        sym = 0.5 * (Bw + Bw.transpose(-1, -2))
        if k is not None:  # H itself is returned as it is (to the bit) where it is positive definite already
            Bw = sym
        low = eigh(torch.where(todo[:, None, None], sym, eye), eigenvectors=False)
        pd = todo & (low[:, 0] > 1e-12 * low[:, -1].abs())
        if pd.any():
            i = torch.nonzero(pd).flatten()
            full = H[i].clone()
            full[:, w[:, None], w[None, :]] = Bw[i]
            out[i] = full
        todo &= ~pd
    return out


def min_norm(A, b, rcond=1e-12, mu=None):
    """Minimum-norm least-squares ``A^+ b`` for ``A (n, s, d)``, ``b (n, s)`` (truncated eigen-pinv of ``A A^T``);
    with ``mu (n,)`` the damped ``A^T (A A^T + mu max eig(A A^T) I)^{-1} b`` (Levenberg)."""
    G = A @ A.transpose(-1, -2)
    w, V = eigh(G)  # a sample whose iteration fails gets NaN, not the batch an exception
    wmax = w.amax(dim=1, keepdim=True).clamp_min(1e-300)
    cut = rcond * wmax
    if mu is not None:
        winv = torch.where(w > cut, 1.0 / (w + mu[:, None] * wmax).clamp_min(1e-300), torch.zeros_like(w))
    else:
        winv = torch.where(w > cut, 1.0 / w.clamp_min(1e-300), torch.zeros_like(w))
    c = (V.transpose(-1, -2) @ b.unsqueeze(-1)).squeeze(-1) * winv
    return (A.transpose(-1, -2) @ (V @ c.unsqueeze(-1))).squeeze(-1)


@dataclass
class State:
    """Per-sample state of :class:`PriorityStep` (batch first): the weighted / held masks ``Wm, Hm (d,)``,
    the scaling ``D (B, d)``, at the accepted point the error ``e``, Jacobian ``J``, objective ``F``,
    infeasibility ``th``, gradient ``g`` (in ``u``), the Hessian approximation ``Bh``, the steps ``pn, pt``,
    the step controls ``alpha, beta``, the penalty ``rho``, the pending trial's merit ``phi`` at the
    accepted point, its predicted decrease ``pred`` and linearised error ``elin``; the stationarity
    ``stat``; ``freed``/``freed_at``; the row weights ``R``."""

    Wm: torch.Tensor
    Hm: torch.Tensor
    D: torch.Tensor
    two: bool
    secondary: torch.Tensor
    freed: torch.Tensor
    freed_at: torch.Tensor
    e: torch.Tensor
    J: torch.Tensor
    F: torch.Tensor
    th: torch.Tensor
    g: torch.Tensor
    Bh: torch.Tensor
    R: torch.Tensor
    pn: torch.Tensor
    pt: torch.Tensor
    alpha: torch.Tensor
    beta: torch.Tensor
    rho: torch.Tensor
    phi: torch.Tensor
    pred: torch.Tensor
    elin: torch.Tensor
    stat: torch.Tensor
    th_check: torch.Tensor
    soc: torch.Tensor
    need_hessian: torch.Tensor
    weights_set: torch.Tensor
    reg_on: torch.Tensor | None = None
    fw: torch.Tensor | None = None
    mu: torch.Tensor | None = None
    flow: torch.Tensor | None = None
    flows: torch.Tensor | None = None
    t0: torch.Tensor | None = None
    lam_now: torch.Tensor | None = None
    fallbacks: torch.Tensor | None = None
    merit: torch.Tensor | None = None
    lam_freed: torch.Tensor | None = None
