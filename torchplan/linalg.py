"""Batched pseudo-inverses and null-space projectors.

``pinv(J)`` returns ``J# = J^T (J J^T + mu^2 I)^{-1}`` (``mu = 0``: the
Moore-Penrose right inverse of a full-row-rank ``J``) computed with
``torch.linalg.solve`` on the ``(B, s, s)`` Gram matrix, never an explicit
inverse, plus a per-sample flag of numerically singular Gram matrices.
``projector(J, J#) = I - J# J`` projects onto the null space of ``J``.
"""
from __future__ import annotations

import torch

__all__ = ["pinv", "projector", "default_rcond"]


def default_rcond(dtype: torch.dtype) -> float:
    """Reciprocal condition number below which a Gram matrix counts as singular."""
    return 1e4 * torch.finfo(dtype).eps


def pinv(J: torch.Tensor, *, damping: float = 0.0, rcond: float | None = None):
    """Right pseudo-inverse of ``J (B, s, d)``.

    Returns ``(J_pinv (B, d, s), singular (B,) bool)``.  ``singular`` marks
    samples whose Gram matrix ``J J^T`` has ``lambda_min <= rcond *
    lambda_max`` (or is not finite); their ``J_pinv`` rows are set to zero so
    that downstream arithmetic stays finite.  With ``damping = mu > 0`` the
    damped (singularity-robust) inverse is used and only non-finite Gram
    matrices count as singular.
    """
    gram = J @ J.transpose(-1, -2)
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
    Jp = torch.linalg.solve(safe, torch.where(finite[:, None, None], J, torch.zeros_like(J))).transpose(-1, -2)
    Jp = torch.where(singular[:, None, None], torch.zeros_like(Jp), Jp)
    return Jp, singular


def projector(J: torch.Tensor, J_pinv: torch.Tensor) -> torch.Tensor:
    """``P = I - J# J`` of shape ``(B, d, d)``."""
    d = J.shape[-1]
    return torch.eye(d, dtype=J.dtype, device=J.device) - J_pinv @ J
