"""Warm starts: a small MLP ``(x0, target, T) -> lam0`` and a nearest-neighbour lookup in a dataset.

The planner's update ``lam <- lam - gamma J# e`` contracts the end-point
error by roughly ``(1 - gamma)`` per iteration near the solution, so the
iteration count grows like ``log(||e(lam0)|| / tol) / gamma``: a guess closer
to the solution saves iterations in proportion to the log of the error it
removes.  :class:`WarmStartMLP` regresses the solutions ``lam*`` of a dataset
(:mod:`torchplan.studies.dataset`, converged rows of one mode) on the problem data.

Features ``(10,)``: ``x0 (6)``, ``target (3)`` (heading unwrapped, as the
task compares it), ``T``; inputs and outputs are standardised with the
training set's mean and standard deviation (saved with the weights; constant
features get standard deviation 1).  The checkpoint is a plain dict of tensors
and numbers: ``torch.load(path, weights_only=True)`` loads it.

:class:`NearestNeighbourWarmStart` looks the problem up in a dataset instead:
the inverse-distance weighted mean of the solutions of the ``k`` nearest solved
problems in a normalised feature space (the target relative to the start, in
the start's body frame, and ``T``); ``k = 1`` is the dataset's solution nearest
in target space.  ``first_order=True`` moves each neighbour's solution by the
minimum-norm (column-scaled) Gauss-Newton correction ``S (J S)^+ (y_d - y)``
computed once per dataset row at its solution, so the guess is accurate to
second order in the distance to the neighbour (an offline cost: one
rollout + Jacobian per dataset row, no evaluation per query).

Both have ``predict(x0, target, T) -> lam0 (N, 5)``; :func:`predict_lam0`,
:func:`evaluate` and :func:`compare_starts` take either.

CLI::

    torchplan warmstart train --data DIR --out model.pt [--mode priority] [--epochs 2000]
    torchplan warmstart eval --model model.pt --n 64 --seed 99 [problem options]
    torchplan warmstart eval --method nearest --data DIR [--k 1] [--first-order] --n 64 [problem options]
"""
from __future__ import annotations

import time

import numpy as np

from .summary import paired_ratio, ratio_counts

# the warm starts themselves (torchplan/studies/warmstart_mlp.py, warmstart_nearest.py); every name
# stays importable from here
from .warmstart_mlp import (N_FEATURES, TrainResult, WarmStartMLP, features, load_model, save_model,  # noqa: F401
                            train, training_data)
from .warmstart_nearest import (NearestNeighbourWarmStart, _endpoint_jacobians, _in_frame_of,  # noqa: F401
                                _scaled_gauss_newton, relative_features, solved_rows)

__all__ = ["WarmStartMLP", "NearestNeighbourWarmStart", "relative_features", "features", "TrainResult", "train",
           "save_model", "load_model", "predict_lam0", "evaluate", "compare_starts", "iteration_savings",
           "evaluation_savings", "energy_comparison", "training_data", "solved_rows", "WARM_START_METHODS"]

#: the warm starts of ``torchplan warmstart eval --method``
WARM_START_METHODS = ("mlp", "knn", "nearest")


def predict_lam0(model, x0, target, T) -> np.ndarray:
    """``(N, 5)`` initial guesses of a warm start (:class:`WarmStartMLP` or :class:`NearestNeighbourWarmStart`)."""
    return model.predict(x0, target, T)


def compare_starts(starts: dict, problems, solver, *, mode: str = "priority", seed: int = 0,
                   reference: str = "default") -> dict:
    """Solve ``problems`` (a :class:`~torchplan.ship.batch.ProblemSet`) in one mode from several
    initial guesses, all in ONE planner batch, and compare each with ``reference``.

    starts: ``{name: lam0 (N, d)}`` (``problems.lam0`` is the usual reference).  Returns
    ``mode, n, wall_time``, ``starts`` (:func:`~torchplan.studies.montecarlo.summarize` per start),
    ``paired`` (per start other than ``reference``: :func:`evaluation_savings` against it) and
    ``table`` (the results table with a ``start`` column after ``mode``; ``problem_id`` as in
    ``problems``).
    """
    import dataclasses as dc

    import pyarrow as pa

    from ..ship.batch import ProblemSet, solve_batch
    from .montecarlo import summarize

    names = list(starts)
    if reference not in starts:
        raise ValueError(f"reference: {reference!r} is not one of the starts {names}")
    N, S = len(problems), len(names)
    guesses = []
    for name in names:
        g = np.asarray(starts[name], dtype=np.float64)
        if g.shape != problems.lam0.shape:
            raise ValueError(f"starts: {name!r} has shape {g.shape}, expected {problems.lam0.shape} (one lam0 per problem)")
        if not np.isfinite(g).all():
            bad = np.flatnonzero(~np.isfinite(g).all(axis=1))
            raise ValueError(f"starts: {name!r} has non-finite guesses for problems {problems.problem_id[bad][:5].tolist()}")
        guesses.append(g)
    solver = dc.replace(solver, modes=(mode,))
    # One batch: start j of problem i is solved under the id S * i + j.
    rep = lambda a: np.concatenate([a] * S)  # noqa: E731
    both = ProblemSet(problem_id=np.concatenate([S * problems.problem_id + j for j in range(S)]), x0=rep(problems.x0),
                      target=rep(problems.target), T=rep(problems.T), lam0=np.concatenate(guesses))
    t0 = time.perf_counter()
    table = solve_batch(both, solver, seed=seed).table
    wall = time.perf_counter() - t0
    d = table.to_pydict()
    table = table.add_column(table.schema.get_field_index("mode") + 1, "start",
                             pa.array([names[pid % S] for pid in d["problem_id"]]))
    table = table.set_column(0, "problem_id", pa.array([pid // S for pid in d["problem_id"]], pa.int64()))
    paired = {name: evaluation_savings(table, start=name, reference=reference) for name in names if name != reference}
    return dict(mode=mode, n=N, wall_time=wall, starts=summarize(table, by="start"), paired=paired, table=table)


def evaluate(model, problems, solver, *, mode: str = "priority", seed: int = 0) -> dict:
    """Solve ``problems`` (a :class:`~torchplan.ship.batch.ProblemSet`) from the default and from
    the warm start's ``lam0`` (``model``: a :class:`WarmStartMLP` or a
    :class:`NearestNeighbourWarmStart`) in one mode, in one batch; returns per-start statistics,
    the iterations saved (:func:`iteration_savings`), the paired comparison
    (:func:`evaluation_savings`, key ``paired``) and in priority mode the energies (:func:`energy_comparison`, key
    ``energy``).

    ``report["table"]`` is the results table with a ``start`` column
    (``"default"`` or ``"learned"``) after the ``mode`` column.
    """
    rep = compare_starts(dict(default=problems.lam0, learned=predict_lam0(model, problems.x0, problems.target, problems.T)),
                         problems, solver, mode=mode, seed=seed)
    paired = rep.pop("paired")["learned"]
    extra = dict(energy=energy_comparison(rep["table"])) if mode == "priority" else {}
    return dict(rep, **iteration_savings(rep["table"]), paired=paired, **extra)


def energy_comparison(table, *, start: str = "learned", reference: str = "default") -> dict:
    """The rudder energy of ``start``'s plans against ``reference``'s on the problems that converged from both
    (paired by ``problem_id``; priority mode): ``n``, ``within_1pct`` (``|E_s / E_r - 1| <= 0.01``),
    ``at_most_1pct_above`` (``E_s <= 1.01 E_r``), ``more_than_1pct_below``, ``median_ratio`` (NaN without
    pairs) and ``same_thrust`` (the plans' thrusts equal to ``1e-9`` relative: two plans at different thrusts are
    minima of different problems, ``docs/sensitivity.md``)."""
    d = table.to_pydict()
    ok = [status == "converged" and e is not None for status, e in zip(d["status"], d["energy"])]
    num = lambda col: [np.nan if v is None else v for v in d[col]]  # noqa: E731  (null where not solved)
    _, r = paired_ratio(d["problem_id"], d["start"], num("energy"), ok, numerator=start, denominator=reference)
    _, rt = paired_ratio(d["problem_id"], d["start"], num("thrust"), ok, numerator=start, denominator=reference)
    c = ratio_counts(r)
    return dict(n=len(r), within_1pct=c["within"], at_most_1pct_above=c["at_most_above"],
                more_than_1pct_below=c["more_than_below"], median_ratio=c["median"] if len(r) else float("nan"),
                same_thrust=int((np.abs(rt - 1) <= 1e-9).sum()))


def _paired_rows(table, start: str, reference: str, column: str):
    d = table.to_pydict()
    rows = {}
    for pid, st, status, v in zip(d["problem_id"], d["start"], d["status"], d[column]):
        if st not in (start, reference):
            continue
        if (pid, st) in rows:
            raise ValueError(f"table: problem {pid} has two rows of start {st!r}")
        rows[(pid, st)] = (status == "converged", int(v))
    pids = sorted({pid for pid, _ in rows})
    return rows, pids


def iteration_savings(table, *, start: str = "learned", reference: str = "default") -> dict:
    """Iterations saved by ``start`` on the problems that converged from both starts.

    ``table``: a results table with ``problem_id``, ``start`` (``"default"`` / ``"learned"``, one
    row of each per problem, in any order), ``status`` and ``iterations``.  For each such problem
    ``i`` the saving is ``s_i = it_default(i) - it_learned(i)`` (negative: the learned start cost
    iterations); returns ``both_converged`` (their number) and
    ``iteration_reduction_both_converged = {mean s_i, median s_i, mean s_i / max(it_default(i), 1)}``
    (NaN without such problems).
    """
    rows, pids = _paired_rows(table, start, reference, "iterations")
    both = [p for p in pids if rows.get((p, reference), (False,))[0] and rows.get((p, start), (False,))[0]]
    default = np.array([rows[(p, reference)][1] for p in both], dtype=np.float64)
    red = default - np.array([rows[(p, start)][1] for p in both], dtype=np.float64)
    nan = float("nan")
    return dict(both_converged=len(both),
                iteration_reduction_both_converged=dict(
                    mean=float(red.mean()) if red.size else nan,
                    median=float(np.median(red)) if red.size else nan,
                    mean_relative=float((red / np.maximum(default, 1)).mean()) if red.size else nan))


def evaluation_savings(table, *, start: str = "learned", reference: str = "default", confidence: float = 0.95) -> dict:
    """``start`` against ``reference`` on the same problems (paired by ``problem_id``).

    Returns ``n`` (problems with both rows), ``success_difference`` ``{difference, low, high}``: the
    success rate of ``start`` minus that of ``reference`` with Newcombe's paired score interval
    (:func:`~torchplan.studies.summary.paired_difference_interval`), the paired counts
    ``both / only_start / only_reference / neither``, and over the ``both_converged`` problems the
    end-point evaluations saved, ``r_i = 1 - ev_start(i) / ev_reference(i)``:
    ``evaluations_saved = {median r_i, mean r_i, mean ev_reference - ev_start, ratio of the medians
    1 - median ev_start / median ev_reference}`` (NaN without such problems).
    """
    from .summary import paired_difference_interval

    rows, pids = _paired_rows(table, start, reference, "evaluations")
    paired = [p for p in pids if (p, start) in rows and (p, reference) in rows]
    ok_s = np.array([rows[(p, start)][0] for p in paired], dtype=bool)
    ok_r = np.array([rows[(p, reference)][0] for p in paired], dtype=bool)
    counts = dict(both=int((ok_s & ok_r).sum()), only_start=int((ok_s & ~ok_r).sum()),
                  only_reference=int((~ok_s & ok_r).sum()), neither=int((~ok_s & ~ok_r).sum()))
    diff, lo, hi = paired_difference_interval(counts["both"], counts["only_start"], counts["only_reference"],
                                              counts["neither"], confidence=confidence)
    both = [p for p, a, b in zip(paired, ok_s, ok_r) if a and b]
    ev_r = np.array([rows[(p, reference)][1] for p in both], dtype=np.float64)
    ev_s = np.array([rows[(p, start)][1] for p in both], dtype=np.float64)
    r = 1.0 - ev_s / np.maximum(ev_r, 1.0)
    nan = float("nan")
    return dict(n=len(paired), counts=counts, both_converged=len(both),
                success_difference=dict(difference=diff, low=lo, high=hi, confidence=confidence,
                                        interval="Newcombe paired score (hybrid Wilson)"),
                evaluations_saved=dict(
                    median_relative=float(np.median(r)) if r.size else nan,
                    mean_relative=float(r.mean()) if r.size else nan,
                    mean=float((ev_r - ev_s).mean()) if r.size else nan,
                    ratio_of_medians=float(1.0 - np.median(ev_s) / np.median(ev_r)) if r.size else nan))


def eval_markdown(report: dict) -> str:
    lines = [f"Warm start vs default lam0 ({report['n']} held-out problems, mode {report['mode']})", "",
             "| start | success | 95 % Wilson | converged | max_iter | diverged | singular | iter median | iter mean | iter p90 "
             "| evaluations median | evaluations p90 |",
             "|" + "---|" * 12]
    for s in ("default", "learned"):
        st = report["starts"][s]
        c, it, ev = st["status_counts"], st["iterations_converged"], st.get("evaluations_converged", {})
        lo, hi = st["success_rate_wilson95"]
        f = lambda d, k: f"{d[k]:.1f}" if k in d else "-"  # noqa: E731
        lines.append(f"| {s} | {st['success_rate']:.3f} | [{lo:.3f}, {hi:.3f}] | {c['converged']} | {c['max_iter']} | "
                     f"{c['diverged']} | {c['singular']} | {f(it, 'median')} | {f(it, 'mean')} | {f(it, 'p90')} | "
                     f"{f(ev, 'median')} | {f(ev, 'p90')} |")
    r = report["iteration_reduction_both_converged"]
    lines += ["", f"Converged from both starts: {report['both_converged']}; iterations saved by the learned start: "
                  f"mean {r['mean']:.1f}, median {r['median']:.1f} ({100 * r['mean_relative']:.1f} % of the default's)."]
    if "paired" in report:
        p = report["paired"]
        sd, e = p["success_difference"], p["evaluations_saved"]
        lines.append(f"Success rate learned - default: {sd['difference']:+.3f}, {100 * sd['confidence']:.0f} % "
                     f"{sd['interval']} interval [{sd['low']:+.3f}, {sd['high']:+.3f}]; end-point evaluations saved "
                     f"(both converged): median {100 * e['median_relative']:.1f} %, mean {100 * e['mean_relative']:.1f} %.")
    if "energy" in report:
        en = report["energy"]
        lines.append(f"Rudder energy of the learned start's plans against the default's (both converged, {en['n']}): "
                     f"within 1 % on {en['within_1pct']}, at most 1 % above on {en['at_most_1pct_above']}, more than "
                     f"1 % below on {en['more_than_1pct_below']}, median ratio {en['median_ratio']:.4f}; the same "
                     f"thrust on {en['same_thrust']} (plans at different thrusts are minima of different problems).")
    return "\n".join(lines)
