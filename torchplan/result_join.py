"""One :class:`~torchplan.result.PlanResult` from the results of disjoint parts of a batch."""
from __future__ import annotations

import torch

from .result import PlanHistory, PlanResult

__all__ = ["join_results"]


def join_results(parts, B: int) -> PlanResult:
    """One result of ``B`` samples from ``parts``, a list of ``(sel (B_k,), PlanResult of B_k samples)`` whose
    ``sel`` cover the batch once: per-sample outputs, counters and per-sample ``info`` tensors scattered
    (``info`` entries a part lacks: NaN, 0 for counters, -1 for other integers, ``False``; the others from
    the first part), the history
    rows aligned by iteration (NaN past a part's last row), the backends joined."""
    (_, r0), results = parts[0], [r for _, r in parts]

    def scatter(get, fill=float("nan")):
        vals = [(sel, get(r)) for sel, r in parts]
        ref = next(v for _, v in vals if v is not None)
        if ref.dtype == torch.bool:
            fill = False
        elif not ref.dtype.is_floating_point and fill != fill:  # an integer entry a part lacks: -1 (e.g. freed_at)
            fill = -1
        out = torch.full((B,) + tuple(ref.shape[1:]), fill, dtype=ref.dtype, device=ref.device)
        for sel, v in vals:
            if v is not None:
                out[sel] = v
        return out

    info = dict(r0.info)
    keys = dict.fromkeys(k for r in results for k, v in r.info.items()
                         if isinstance(v, torch.Tensor) and v.dim() >= 1 and v.shape[0] == len(r))
    for k in keys:
        how = PlanResult.MERGED_INFO.get(k)
        info[k] = scatter(lambda r: r.info.get(k) if isinstance(r.info.get(k), torch.Tensor) else None,
                          fill=0 if how == "add" else float("nan"))
    history = None
    if all(r.history is not None for r in results):
        rows = max(r.history.error_norm.shape[0] for r in results)

        def rows_of(get):
            vals = [(sel, get(r.history)) for sel, r in parts]
            ref = vals[0][1]
            out = torch.full((rows, B) + tuple(ref.shape[2:]), float("nan"), dtype=ref.dtype, device=ref.device)
            for sel, v in vals:
                out[: v.shape[0], sel] = v
            return out

        history = PlanHistory(error_norm=rows_of(lambda h: h.error_norm),
                              task_values=[rows_of(lambda h, i=i: h.task_values[i]) for i in range(len(r0.task_values))],
                              lam=None if any(r.history.lam is None for r in results) else rows_of(lambda h: h.lam))
    return PlanResult(
        lam=scatter(lambda r: r.lam), status=scatter(lambda r: r.status, fill=0), iterations=scatter(lambda r: r.iterations, fill=0),
        error_norm=scatter(lambda r: r.error_norm),
        task_values=[scatter(lambda r, i=i: r.task_values[i]) for i in range(len(r0.task_values))],
        task_names=list(r0.task_names), y_T=scatter(lambda r: r.y_T), x_T=scatter(lambda r: r.x_T),
        wall_time=sum(r.wall_time for r in results), history=history, info=info,
        backend="+".join(dict.fromkeys(b for r in results for b in r.backend.split("+") if b)),
        compiled=any(r.compiled for r in results),
        fallback="; ".join(dict.fromkeys(r.fallback for r in results if r.fallback)) or None,
        evaluations=None if any(r.evaluations is None for r in results) else scatter(lambda r: r.evaluations, fill=0),
        constraint_names=list(r0.constraint_names),
        constraint_violation=None if any(r.constraint_violation is None for r in results)
        else scatter(lambda r: r.constraint_violation))
