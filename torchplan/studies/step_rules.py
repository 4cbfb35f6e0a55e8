"""Step-rule studies: the paper's fixed gain against the adaptive rule on sampled ship problems.

The studies of ``docs/step_rules.md`` (driven by ``experiments/step_rules.py``; the 1,000-problem comparison of
``docs/montecarlo.md`` is :mod:`torchplan.studies.step_rules_mc`):

* :func:`compare_run` -- one (variant, rule) of the first comparison (``results/step_rules.json``);
* :func:`tune_run` -- one variant of the adaptive rule (``results/adaptive_tuning.json``): overrides of
  :class:`~torchplan.planner.AdaptiveStep` and :class:`~torchplan.planner.PlannerSettings` fields
  (:func:`parse_overrides`, :func:`tuned_settings`), optionally with :func:`diagnose` of the samples that did not
  converge (``results/adaptive_diagnosis.json``).

Problems: :func:`problems_of` (``SamplerConfig()`` defaults, seed :data:`SEED`: the problems of the 1,000-problem
study of ``docs/montecarlo.md``); the paper's gains (:data:`GAINS`); RK4 at a fixed step ``dt``.  The studies
measure the discrete problem, so the planner's half-step check of the continuous end point is off
(:data:`DISCRETE`).

A *results table* ``d`` is ``BatchSolution.table.to_pydict()`` (:func:`torchplan.ship.batch.solve_batch`):
``{column: list}``, ``n`` rows, one per (problem, mode).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from .summary import paired_ratio, percentile, ratio_summary, wilson_interval

__all__ = ["SEED", "DISCRETE", "GAINS", "ROW_COLUMNS", "problems_of", "solve", "short_summary", "rows_of",
           "compare_run", "parse_overrides", "tuned_settings", "diagnose", "tune_run"]

#: the sampler's seed of every step-rule study
SEED = 2026
#: ``discretisation_tol`` of the studies: the half-step check is off (the results were made before it existed)
DISCRETE = float("inf")
#: the gains, as the result files record them
GAINS = "paper (0.08, 0.04); single (0.08, 0)"
#: the columns of a results table kept per run (``rows`` of the result files)
ROW_COLUMNS = ("problem_id", "mode", "status", "iterations", "evaluations", "energy", "error_norm")
MODES = ("single", "priority")


def problems_of(ids, *, seed: int = SEED):
    """The problems ``ids`` (shape ``(n,)``) of ``SamplerConfig()`` with ``seed``, as a
    :class:`~torchplan.studies.sampling.ProblemSet` of ``n`` problems."""
    from .sampling import SamplerConfig, sample_problems

    return sample_problems(SamplerConfig(), seed, np.asarray(ids))


def solve(problems, config, *, settings=None, chunk: int | None = None, seed: int = SEED):
    """Solve ``problems`` (``n`` problems) with ``config`` (a :class:`~torchplan.ship.batch.SolveConfig`) in
    planner batches of ``chunk`` problems (``None``: one batch).

    settings: planner settings instead of ``config.settings()``.  Returns ``(solutions, table, wall, cpu)``: the
    :class:`~torchplan.ship.batch.BatchSolution` of each chunk, the pyarrow table of all ``n * len(config.modes)``
    rows, and the wall and CPU seconds of the solves.
    """
    import pyarrow as pa

    from ..ship.batch import solve_batch

    n = len(problems.problem_id)
    chunk = chunk or n
    extra = {} if settings is None else {"settings": settings}
    t0, c0 = time.perf_counter(), time.process_time()
    sols = [solve_batch(problems.subset(np.arange(lo, min(lo + chunk, n))), config, seed=seed, **extra)
            for lo in range(0, n, chunk)]
    table = pa.concat_tables([s.table for s in sols])
    return sols, table, time.perf_counter() - t0, time.process_time() - c0


def short_summary(d: dict) -> dict:
    """Per mode (``single``, ``priority``) of the results table ``d``: ``n``, ``converged``, ``success_rate``,
    ``wilson95`` (95 % Wilson interval), ``statuses`` (status -> count), the median and p90 of ``iterations`` and
    ``evaluations`` over the converged rows; and ``energy_ratio_priority_single``: the priority / single rudder
    energy on the problems converging in both modes (``n_both``, ``median``, ``p10``, ``p90``, ``fraction_le_1``)."""
    mode, status = np.array(d["mode"]), np.array(d["status"])
    conv = status == "converged"
    out = {}
    for m in MODES:
        sel = mode == m
        n, k = int(sel.sum()), int((sel & conv).sum())
        it, ev = np.array(d["iterations"])[sel & conv], np.array(d["evaluations"])[sel & conv]
        out[m] = dict(n=n, converged=k, success_rate=k / n, wilson95=list(wilson_interval(k, n)),
                      statuses={s: int(((status == s) & sel).sum()) for s in sorted(set(d["status"]))},
                      iterations_median=percentile(it, 50), iterations_p90=percentile(it, 90),
                      evaluations_median=percentile(ev, 50), evaluations_p90=percentile(ev, 90))
    ids, ratio = paired_ratio(d["problem_id"], mode, d["energy"], conv)
    r = ratio_summary(ratio)
    out["energy_ratio_priority_single"] = dict(n_both=int(ids.size), median=r["median"], p10=r["p10"], p90=r["p90"],
                                               fraction_le_1=r["fraction_le_1"])
    return out


def rows_of(d: dict, *, extra=()) -> dict:
    """The columns :data:`ROW_COLUMNS` (and ``extra``) of the results table ``d``."""
    return {c: d[c] for c in ROW_COLUMNS + tuple(extra)}


def compare_run(problems, *, variant: str, step: str, dt: float = 5.0, max_iter: int = 500, compile: bool = False,
                backend: str = "fused", chunk: int | None = None) -> dict:
    """One (variant, step rule) of the comparison ``results/step_rules.json``: ``problems`` in both modes.

    compile: the generated kernel (``backend="auto"``); else ``backend``.  Returns ``variant``, ``step``,
    ``wall_s``, ``cpu_s``, ``backend`` (the backends that ran), ``summary`` (:func:`short_summary`) and
    ``rows`` (:func:`rows_of`).
    """
    from ..ship.batch import SolveConfig

    cfg = SolveConfig(variant=variant, step=step, dt=dt, discretisation_tol=DISCRETE, max_iter=max_iter,
                      compile=compile, backend="auto" if compile else backend)
    _, table, wall, cpu = solve(problems, cfg, chunk=chunk)
    d = table.to_pydict()
    return dict(variant=variant, step=step, wall_s=wall, cpu_s=cpu, backend=sorted(set(d["backend"])),
                summary=short_summary(d), rows=rows_of(d))


def _value(v: str):
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(v.lower(), v)


def parse_overrides(pairs) -> dict:
    """``["NAME=VALUE", ...]`` -> ``{NAME: value}``, each value an int, a float, ``true``/``false`` (any case) as a
    bool, or else the string."""
    out = {}
    for kv in pairs:
        name, sep, value = kv.partition("=")
        if not sep or not name:
            raise ValueError(f"{kv!r}: expected NAME=VALUE")
        out[name] = _value(value)
    return out


def tuned_settings(base, overrides: dict):
    """``base`` (:class:`~torchplan.planner.PlannerSettings`) with ``step=AdaptiveStep(**...)`` built from the
    :class:`~torchplan.planner.AdaptiveStep` fields of ``overrides`` and its other
    :class:`~torchplan.planner.PlannerSettings` fields replaced; a name that is neither is a ``ValueError``."""
    from ..planner import AdaptiveStep, PlannerSettings

    rule_fields = {f.name for f in dataclasses.fields(AdaptiveStep)}
    settings_fields = {f.name for f in dataclasses.fields(PlannerSettings)} - {"step"}
    unknown = sorted(set(overrides) - rule_fields - settings_fields)
    if unknown:
        raise ValueError(f"--set {', '.join(unknown)}: neither an AdaptiveStep nor a PlannerSettings field "
                         f"(AdaptiveStep: {', '.join(sorted(rule_fields))})")
    rule = AdaptiveStep(**{k: v for k, v in overrides.items() if k in rule_fields})
    return dataclasses.replace(base, step=rule, **{k: v for k, v in overrides.items() if k in settings_fields})


def diagnose(sol) -> list:
    """Where the search of each sample of ``sol`` (a :class:`~torchplan.ship.batch.BatchSolution`) that did not
    converge stopped: per sample ``problem_id``, ``mode``, ``status``, ``error_norm`` (``||e1||`` at its last
    ``lam``), ``singular_values`` (of the column-scaled end-point Jacobian ``Js (r, d)``, descending),
    ``relative_gradient`` (``||Js^T e1|| / (sigma_max ||e1||)``, in ``[0, 1]``; 0 at a stationary point of the
    residual) and ``thrust`` (``lam[0]``)."""
    import torch

    from ..jacobian import endpoint_jacobian

    out = []
    for g in sol.groups:
        res, pr = g.result, g.problem
        bad = torch.nonzero(res.status != 0).flatten()
        if not bad.numel():
            continue
        ep = endpoint_jacobian(pr.system, pr.basis, pr.x0[bad], res.lam[bad], pr.T, integrator=pr.settings.integrator)
        e = ep.y - pr.target[bad]
        Js = ep.J / ep.J.norm(dim=1, keepdim=True)
        sv = torch.linalg.svdvals(Js)
        grad = (Js.transpose(1, 2) @ e.unsqueeze(-1)).squeeze(-1).norm(dim=1) / (sv[:, 0] * e.norm(dim=1))
        n = len(g.problem_ids)
        for j, b in enumerate(bad.tolist()):
            out.append(dict(problem_id=int(g.problem_ids[b % n]), mode=g.modes[b // n], status=res.status_labels()[b],
                            error_norm=float(e[j].norm()), singular_values=sv[j].tolist(),
                            relative_gradient=float(grad[j]), thrust=float(res.lam[b, 0])))
    return out


def tune_run(problems, *, variant: str, label: str, overrides: dict, dt: float = 5.0, max_iter: int = 500,
             modes=MODES, diagnosis: bool = False) -> dict:
    """One variant of the adaptive rule (``results/adaptive_tuning.json``): ``problems`` in ``modes`` with the
    generated kernel and the settings :func:`tuned_settings` makes of ``overrides``.

    Returns ``variant``, ``label``, ``overrides``, ``wall_s``, ``cpu_s``, ``ids`` (the problem ids),
    ``summary`` (:func:`short_summary`; ``None`` unless both modes ran), ``diagnosis`` (:func:`diagnose`, with
    ``diagnosis=True``; else ``None``) and ``rows`` (:func:`rows_of` with ``thrust``).
    """
    from ..ship.batch import SolveConfig

    cfg = SolveConfig(variant=variant, step="adaptive", dt=dt, discretisation_tol=DISCRETE, max_iter=max_iter,
                      compile=True, backend="auto", modes=tuple(modes))
    sols, table, wall, cpu = solve(problems, cfg, settings=tuned_settings(cfg.settings(), overrides))
    d = table.to_pydict()
    return dict(variant=variant, label=label, overrides=overrides, wall_s=wall, cpu_s=cpu,
                ids=[int(p) for p in problems.problem_id],
                summary=short_summary(d) if set(modes) == set(MODES) else None,
                diagnosis=diagnose(sols[0]) if diagnosis else None, rows=rows_of(d, extra=("thrust",)))
