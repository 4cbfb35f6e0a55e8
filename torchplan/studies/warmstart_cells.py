"""Five warm starts compared on held-out problems, one cell per (variant, step rule, mode) (``docs/montecarlo.md``,
``experiments/results/warmstart_compare*.json``).

The starts, each built from the converged rows of the mode being solved in a training dataset
(:func:`build_starts`):

- ``lam0``: the problems' own guess (the paper's ``(300000, 0, 0.1, 0, 0)``);
- ``mlp``: :class:`~torchplan.studies.warmstart_mlp.WarmStartMLP` (2 x 64 tanh, full-batch Adam);
- ``knn``: :class:`~torchplan.studies.warmstart_nearest.NearestNeighbourWarmStart` with ``k`` neighbours
  (inverse-distance weights);
- ``nearest``: the same with ``k = 1``;
- ``nearest_first_order``: ``k = 1`` plus the column-scaled Gauss-Newton correction from the neighbour's
  end-point Jacobian.

:func:`compare_cell` solves all starts of all held-out problems in ONE planner batch
(:func:`torchplan.studies.warmstart.compare_starts`) and reports per start the success with its 95 % Wilson
interval, the evaluations and iterations over the converged problems, the end-point error ``||e_1||`` of the guess
before the first update (:func:`initial_errors`), and against ``lam0`` the paired differences.  :func:`pick_best`
names the best warm start of each cell.
"""
from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
import torch

from .summary import percentile
from .warmstart import compare_starts
from .warmstart_mlp import train, training_data
from .warmstart_nearest import NearestNeighbourWarmStart

__all__ = ["STARTS", "initial_errors", "build_starts", "compare_cell", "pick_best"]

STARTS = ("lam0", "mlp", "knn", "nearest", "nearest_first_order")


def initial_errors(starts: dict, problems, solver) -> dict:
    """``{start: ||e_1|| (N,)}``: the end-point error of each guess ``starts[name] (N, d)`` for the ``problems`` (a
    :class:`~torchplan.ship.batch.ProblemSet`) before the first update (the ship variant and integrator of
    ``solver``, a :class:`~torchplan.ship.batch.SolveConfig`; one rollout per horizon)."""
    from ..jacobian import endpoint_map
    from ..ship.problem import ShipProblem

    out = {}
    for name, lam0 in starts.items():
        err = np.empty(len(problems))
        for T in sorted(set(problems.T.tolist())):
            sel = problems.T == T
            prob = ShipProblem(variant=solver.variant, T=float(T))
            y = endpoint_map(prob.system, prob.basis, torch.as_tensor(problems.x0[sel]), torch.as_tensor(lam0[sel]),
                             float(T), integrator=solver.integrator())
            err[sel] = (y - torch.as_tensor(problems.target[sel])).norm(dim=1).numpy()
        out[name] = err
    return out


def build_starts(table, problems, *, mode: str, solver, k: int = 8, epochs: int = 2000, seed: int = 0):
    """The five :data:`STARTS` for ``problems`` from the converged ``mode`` rows of the dataset ``table`` (the
    first-order correction with the variant and integrator of ``solver``).  Returns ``(starts, fit, info)``:
    ``{name: lam0 (N, d)}``, the MLP's :class:`~torchplan.studies.warmstart_mlp.TrainResult` and ``n_train_rows``
    with the seconds of the MLP training and of the three lookups' construction."""
    z, lam = training_data(table, mode=mode)
    t0 = time.perf_counter()
    fit = train(z, lam, epochs=epochs, seed=seed)
    mlp_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    lookups = dict(knn=NearestNeighbourWarmStart.from_table(table, mode=mode, k=k),
                   nearest=NearestNeighbourWarmStart.from_table(table, mode=mode, k=1),
                   nearest_first_order=NearestNeighbourWarmStart.from_table(table, mode=mode, k=1, first_order=True,
                                                                             solver=solver))
    lookup_s = time.perf_counter() - t0
    x0, target, T = problems.x0, problems.target, problems.T
    starts = dict(lam0=problems.lam0, mlp=fit.model.predict(x0, target, T),
                  **{n: m.predict(x0, target, T) for n, m in lookups.items()})
    return starts, fit, dict(n_train_rows=len(z), mlp_train_s=mlp_s, lookup_build_s=lookup_s)


def compare_cell(table, problems, *, mode: str, step: str, train_solver, data_step: str | None = None,
                 k: int = 8, epochs: int = 2000, seed: int = 12345, dataset_build_s: float | None = None):
    """One cell: the :func:`build_starts` of ``table`` (a dataset solved by ``train_solver``, whose rule is
    ``data_step``) solved in ``mode`` with the rule ``step`` (the variant, ``dt`` and budget of ``train_solver``) in
    one batch.  Returns ``(cell, rows)``: the cell of ``warmstart_compare.json`` and the results table's columns
    ``variant, step, mode, start, problem_id, status, iterations, evaluations, energy`` (a ``pyarrow.Table``)."""
    import pyarrow as pa

    starts, fit, info = build_starts(table, problems, mode=mode, solver=train_solver, k=k, epochs=epochs)
    e0 = initial_errors(starts, problems, train_solver)
    solver = dc.replace(train_solver, modes=(mode,), step=step)
    rep = compare_starts(starts, problems, solver, mode=mode, seed=seed, reference="lam0")
    t = rep.pop("table")
    d = t.to_pydict()
    variant = train_solver.variant
    cell = dict(variant=variant, mode=mode, step=step, training_data_step=data_step or train_solver.step,
                n_train_rows=info["n_train_rows"], wall_s=rep["wall_time"], dataset_build_s=dataset_build_s,
                mlp_train_s=info["mlp_train_s"], lookup_build_s=info["lookup_build_s"],
                mlp_loss=dict(train=fit.loss[-1], validation=fit.val_loss[-1], n_train=fit.n_train, n_val=fit.n_val),
                backend=sorted(set(d["backend"])), starts={}, paired=rep["paired"])
    for name in starts:
        s = rep["starts"][name]
        cell["starts"][name] = dict(
            n=s["n"], converged=s["converged"], success_rate=s["success_rate"], wilson95=s["success_rate_wilson95"],
            status_counts=s["status_counts"], evaluations=s["evaluations_converged"],
            iterations=s["iterations_converged"],
            initial_error=dict(median=percentile(e0[name], 50), p10=percentile(e0[name], 10),
                               p90=percentile(e0[name], 90)))
    rows = pa.table(dict(variant=[variant] * t.num_rows, step=[step] * t.num_rows, mode=d["mode"], start=d["start"],
                         problem_id=d["problem_id"], status=d["status"], iterations=d["iterations"],
                         evaluations=d["evaluations"], energy=d["energy"]))
    return cell, rows


def pick_best(cells) -> dict:
    """``{"<variant>/<step>/<mode>": start}`` per cell: the warm start (not ``lam0``) with the highest success;
    starts within one converged problem of it tie, and a tie goes to the lower median of evaluations (then to the
    higher success)."""
    best = {}
    for c in cells:
        cand = [(n, s) for n, s in c["starts"].items() if n != "lam0"]
        top = max(s["converged"] for _, s in cand)
        tied = [(n, s) for n, s in cand if s["converged"] >= top - 1]
        name = min(tied, key=lambda ns: (ns[1]["evaluations"].get("median", np.inf), -ns[1]["converged"]))[0]
        best[f"{c['variant']}/{c['step']}/{c['mode']}"] = name
    return best
