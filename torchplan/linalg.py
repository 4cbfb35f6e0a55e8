"""Batched pseudo-inverses and null-space projectors.

``pinv(J)`` returns ``J# = J^T (J J^T + mu^2 I)^{-1}`` (``mu = 0``: the
Moore-Penrose right inverse of a full-row-rank ``J``) computed with
``torch.linalg.solve`` on the ``(B, s, s)`` Gram matrix, never an explicit
inverse, plus a per-sample flag of numerically singular Gram matrices.
``projector(J, J#) = I - J# J`` projects onto the null space of ``J``.

Weighted metric: with an SPD metric ``W (d, d)`` on ``lam``,
``pinv(J, metric_inv=W^{-1})`` returns ``J#_W = W^{-1} J^T (J W^{-1} J^T)^{-1}``,
the right inverse of minimum ``W``-norm ``||dlam||_W^2 = dlam^T W dlam``.
``projector(J, J#_W) = I - J#_W J`` is then the ``W``-orthogonal projector
onto the null space of ``J``: ``J P = 0``, ``P^2 = P`` and
``P^T W (I - P) = 0`` (equivalently ``W P`` symmetric).
"""
from __future__ import annotations

import torch

__all__ = ["pinv", "projector", "default_rcond"]


def default_rcond(dtype: torch.dtype) -> float:
    """Reciprocal condition number below which a Gram matrix counts as singular."""
    return 1e4 * torch.finfo(dtype).eps


def pinv(J: torch.Tensor, *, damping: float = 0.0, rcond: float | None = None,
         metric_inv: torch.Tensor | None = None):
    """Right pseudo-inverse of ``J (B, s, d)``.

    ``metric_inv``: ``W^{-1}`` of shape ``(d, d)`` (SPD); ``None`` is the
    Euclidean metric ``W = I`` (and takes exactly the unweighted code path).
    With it, the Gram matrix is ``J W^{-1} J^T`` and ``J# = W^{-1} J^T
    (J W^{-1} J^T + mu^2 I)^{-1}``; the singularity test applies to that Gram.

    Returns ``(J_pinv (B, d, s), singular (B,) bool)``.  ``singular`` marks
    samples whose Gram matrix ``J J^T`` has ``lambda_min <= rcond *
    lambda_max`` (or is not finite); their ``J_pinv`` rows are set to zero so
    that downstream arithmetic stays finite.  With ``damping = mu > 0`` the
    damped (singularity-robust) inverse is used and only non-finite Gram
    matrices count as singular.
    """
    if metric_inv is None:
        JW = J  # (B, s, d): rows of J W^{-1} (W = I)
    else:
        Wi = metric_inv.to(dtype=J.dtype, device=J.device)
        if Wi.shape != (J.shape[-1], J.shape[-1]):
            raise ValueError(f"metric_inv: expected shape ({J.shape[-1]}, {J.shape[-1]}), got {tuple(Wi.shape)}")
        JW = J @ Wi  # W^{-1} symmetric
    gram = JW @ J.transpose(-1, -2)
    s = gram.shape[-1]
    rcond = default_rcond(J.dtype) if rcond is None else rcond
    finite = torch.isfinite(gram).flatten(1).all(dim=1)
    safe = torch.where(finite[:, None, None], gram, torch.eye(s, dtype=J.dtype, device=J.device))
    if damping > 0:
        singular = ~finite
        safe = safe + (damping**2) * torch.eye(s, dtype=J.dtype, device=J.device)
    else:
        ev = torch.linalg.eigvalsh(safe)
        singular = ~finite | (ev[:, 0] <= rcond * ev[:, -1].clamp_min(0)) | (ev[:, -1] <= 0)
        safe = torch.where(singular[:, None, None], torch.eye(s, dtype=J.dtype, device=J.device), safe)
    Jp = torch.linalg.solve(safe, torch.where(finite[:, None, None], JW, torch.zeros_like(JW))).transpose(-1, -2)
    Jp = torch.where(singular[:, None, None], torch.zeros_like(Jp), Jp)
    return Jp, singular


def projector(J: torch.Tensor, J_pinv: torch.Tensor) -> torch.Tensor:
    """``P = I - J# J`` of shape ``(B, d, d)``."""
    d = J.shape[-1]
    return torch.eye(d, dtype=J.dtype, device=J.device) - J_pinv @ J
