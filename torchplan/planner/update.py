"""The paper's prioritised update ``sum_i gamma_i (P_0 ... P_{i-1}) J_i# e_i`` and metric checks."""
from __future__ import annotations

import torch

from ..linalg import pinv, projector

__all__ = ["priority_update", "metric_inverse"]


def metric_inverse(W) -> torch.Tensor:
    """``W^{-1}`` of an SPD metric ``W (d, d)`` (Cholesky); ``ValueError`` otherwise."""
    W = W if isinstance(W, torch.Tensor) else torch.as_tensor(W)  # as_tensor would copy W to the default device
    if W.dim() != 2 or W.shape[0] != W.shape[1]:
        raise ValueError(f"metric: expected a square (d, d) matrix, got shape {tuple(W.shape)}")
    if not torch.isfinite(W).all() or not ((W - W.T).abs().max() <= 1e-10 * W.abs().max()):
        raise ValueError("metric: must be finite and symmetric (e.g. W = basis.gram(R, T) with R SPD)")
    W = 0.5 * (W + W.T)
    Lc, info = torch.linalg.cholesky_ex(W)
    if int(info) != 0:
        raise ValueError("metric: not positive definite; use an SPD W such as basis.gram(R, T) with R positive definite")
    return torch.cholesky_inverse(Lc)


def priority_update(evals, gains: torch.Tensor, *, damping: float = 0.0, rcond=None, metric=None):
    """``sum_i gamma_i (P_0 ... P_{i-1}) J_i# e_i`` for one set of task evaluations.

    ``evals``: list of :class:`~torchplan.tasks.TaskEval` (batch ``B``);
    ``gains``: ``(B, l)``; ``metric``: ``None`` (Euclidean) or SPD ``W (d, d)``
    (weighted pseudo-inverses ``J#_W`` and projectors ``I - J#_W J``).
    Returns ``(step (B, d), primary_singular (B,))``.
    """
    J1 = evals[0].jacobian
    B, _, d = J1.shape
    step = torch.zeros(B, d, dtype=J1.dtype, device=J1.device)
    P = None  # product P_0 ... P_{i-1}; None means identity
    primary_singular = None
    kw = {} if metric is None else dict(metric_inv=metric_inverse(torch.as_tensor(metric, dtype=J1.dtype, device=J1.device)))
    for i, ev in enumerate(evals):
        Jp, singular = pinv(ev.jacobian, damping=damping, rcond=rcond, rows=ev.active, **kw)
        if i == 0:
            primary_singular = singular
        term = (Jp @ ev.error.unsqueeze(-1)).squeeze(-1)  # (B, d)
        if P is not None:
            term = (P @ term.unsqueeze(-1)).squeeze(-1)
        step = step + gains[:, i : i + 1] * term
        if i < len(evals) - 1:
            Pi = projector(ev.jacobian, Jp)
            P = Pi if P is None else P @ Pi
    return step, primary_singular
