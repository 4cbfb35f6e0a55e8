"""Per-sample status codes and the batched :class:`PlanResult`."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import torch

__all__ = ["Status", "PlanResult", "PlanHistory"]


class Status(IntEnum):
    """Outcome of one sample."""

    RUNNING = -1  #: internal: still iterating
    CONVERGED = 0  #: ||e_1|| <= tol
    MAX_ITER = 1  #: iteration budget spent
    DIVERGED = 2  #: a value, a Jacobian or lam became non-finite
    SINGULAR = 3  #: the primary Gram matrix J J^T is numerically singular

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass
class PlanHistory:
    """Per-iteration record, ``(I+1, B)``: NaN where a sample was no longer active.

    ``lam (I+1, B, d)``: the coefficients evaluated at each iteration (only
    with ``PlannerSettings(history_lam=True)``).
    """

    error_norm: torch.Tensor
    task_values: list[torch.Tensor]  # each (I+1, B, s_i)
    lam: torch.Tensor | None = None


@dataclass
class PlanResult:
    """Batched planner output (batch first).

    lam ``(B, d)``: final coefficients; status ``(B,)`` (:class:`Status`
    codes); iterations ``(B,)``: updates applied; error_norm ``(B,)``: final
    ``||e_1||``; task_values: per task ``(B, s_i)`` at the final ``lam``;
    y_T ``(B, r)``, x_T ``(B, n)``: final end point.  evaluations ``(B,)``:
    end-point evaluations (rollout + Jacobian) spent on each sample, rejected
    trial points of the adaptive step included (``None`` if not counted).  backend: the
    integration backend(s) that ran (``"+"``-joined if several); compiled:
    whether compiled code ran; fallback: why a preferred backend did not run
    (``None``: it did).
    """

    lam: torch.Tensor
    status: torch.Tensor
    iterations: torch.Tensor
    error_norm: torch.Tensor
    task_values: list[torch.Tensor]
    task_names: list[str]
    y_T: torch.Tensor
    x_T: torch.Tensor
    wall_time: float = 0.0
    history: PlanHistory | None = None
    info: dict = field(default_factory=dict)
    backend: str = ""
    compiled: bool = False
    fallback: str | None = None
    evaluations: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.lam.shape[0]

    @property
    def converged(self) -> torch.Tensor:
        """``(B,)`` bool mask of converged samples."""
        return self.status == Status.CONVERGED

    def status_labels(self) -> list[str]:
        return [Status(int(s)).label for s in self.status.tolist()]

    def counts(self) -> dict[str, int]:
        """Number of samples per status label."""
        labels = self.status_labels()
        return {s.label: labels.count(s.label) for s in Status if s is not Status.RUNNING}

    def task_value(self, name: str) -> torch.Tensor:
        return self.task_values[self.task_names.index(name)]

    def summary(self) -> str:
        c = self.counts()
        parts = ", ".join(f"{k} {v}" for k, v in c.items() if v)
        it = self.iterations.double()
        return (f"{len(self)} samples: {parts}; iterations median {it.median().item():.0f}, max {int(it.max())}; "
                f"max ||e1|| {self.error_norm.max().item():.3g}; {self.wall_time:.2f} s")
