"""The 1,000-problem step-rule study of ``docs/montecarlo.md`` (``results/montecarlo_steps.json``).

Each (variant, rule) solves every problem in both modes (:func:`montecarlo_run`; ``"adaptive+refineN"`` is the
adaptive rule with ``N`` manifold-refinement steps, ``"auto"`` the default rule, see :func:`solve_modes`) and is
summarised by :func:`torchplan.studies.montecarlo.summarize`; :func:`montecarlo_record` adds, over all runs, the
paired success differences against the fixed rule (:func:`paired`, Newcombe) and the priority-mode energy of each
rule's plan over the fixed rule's (:func:`energy_vs_fixed`).  :func:`same_problems` and :func:`versus_committed`
compare with the committed 1,000-problem study (``results/montecarlo_1000_results.parquet``).

A *results table* is ``BatchSolution.table`` (pyarrow) or its ``to_pydict()`` ``d`` (:mod:`torchplan.studies.step_rules`);
a *part* is the table of one run with the columns ``variant``, ``step`` and :data:`MC_KEEP`.
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np

from .step_rules import DISCRETE, solve
from .summary import paired_difference_interval, paired_ratio, ratio_summary, share_at_most

__all__ = ["MC_KEEP", "PAIRED_STEPS", "MODE_KEYS", "same_problems", "versus_committed", "mc_ratios", "paired",
           "solve_modes", "energy_vs_fixed", "montecarlo_run", "montecarlo_record"]

#: the columns of a results table kept in ``results/montecarlo_steps_results.parquet`` (after ``variant``, ``step``)
MC_KEEP = ("problem_id", "mode", "target", "status", "iterations", "evaluations", "error_norm", "energy",
           "max_abs_rudder", "thrust", "backend")
#: the rules whose success :func:`paired` compares with the fixed rule's (``adaptive+refine30`` converges where
#: ``adaptive`` does)
PAIRED_STEPS = ("adaptive", "auto")
#: the per-mode statistics of :func:`torchplan.studies.montecarlo.summarize` kept per run
MODE_KEYS = ("n", "converged", "success_rate", "success_rate_wilson95", "status_counts", "evaluations_converged",
             "iterations_converged", "fraction_error_below", "max_abs_rudder_converged", "energy_converged")
MODES = ("single", "priority")


def same_problems(problems, reference: str, *, label: str | None = None) -> dict:
    """Are ``problems`` (a :class:`~torchplan.studies.sampling.ProblemSet`) bit-identical (targets, horizons,
    ``lam0``) to the single-mode rows of the same ids in the results parquet ``reference``?  ``checked``
    (``False`` where ``reference`` does not exist), ``problems_compared``, ``bit_identical`` and ``table``
    (``label``, default ``reference``)."""
    import pyarrow.parquet as pq

    if not os.path.exists(reference):
        return dict(checked=False)
    d = pq.read_table(reference, columns=["problem_id", "mode", "target", "T", "lam0"]).to_pydict()
    rows = {p: i for i, (p, m) in enumerate(zip(d["problem_id"], d["mode"])) if m == "single"}
    ids = [int(p) for p in problems.problem_id if int(p) in rows]
    idx = [rows[p] for p in ids]
    k = np.searchsorted(problems.problem_id, ids)
    equal = (np.array_equal(np.array([d["target"][i] for i in idx]), problems.target[k])
             and np.array_equal(np.array([d["T"][i] for i in idx]), problems.T[k])
             and np.array_equal(np.array([d["lam0"][i] for i in idx]), problems.lam0[k]))
    return dict(checked=True, problems_compared=len(ids), bit_identical=bool(equal),
                table=reference if label is None else label)


def versus_committed(d: dict, reference: str) -> dict | None:
    """Per mode, the rows of the results table ``d`` whose (problem, mode) is in the results parquet ``reference``:
    ``compared``, ``same_status``, ``same_status_and_iterations`` (``None`` where ``reference`` does not exist)."""
    import pyarrow.parquet as pq

    if not os.path.exists(reference):
        return None
    c = pq.read_table(reference, columns=["problem_id", "mode", "status", "iterations"]).to_pydict()
    old = {(p, m): (s, it) for p, m, s, it in zip(c["problem_id"], c["mode"], c["status"], c["iterations"])}
    out = {}
    for mode in MODES:
        keys = [(p, m, s, it) for p, m, s, it in zip(d["problem_id"], d["mode"], d["status"], d["iterations"])
                if m == mode and (p, m) in old]
        out[mode] = dict(compared=len(keys), same_status=sum(old[(p, m)][0] == s for p, m, s, _ in keys),
                         same_status_and_iterations=sum(old[(p, m)] == (s, it) for p, m, s, it in keys))
    return out


def mc_ratios(d: dict) -> dict:
    """Priority / single ratios (:func:`~torchplan.studies.summary.ratio_summary`) of ``energy`` and
    ``max_abs_rudder`` on the problems of the results table ``d`` converging in both modes, and their number
    ``n_both``."""
    conv = np.array(d["status"]) == "converged"
    out = {}
    for key in ("energy", "max_abs_rudder"):
        ids, ratio = paired_ratio(d["problem_id"], d["mode"], d[key], conv)
        out["n_both"] = int(ids.size)
        out[key] = ratio_summary(ratio)
    return out


def paired(runs: list, parts: list) -> dict:
    """Per (variant of ``runs``, rule of :data:`PAIRED_STEPS`, mode): the success of the rule minus the fixed
    rule's on the problems both ran (the parts), with the 95 % Newcombe paired interval; keys
    ``variant/rule/mode``, values ``n``, ``rule_only``, ``fixed_only``, ``difference``, ``low``, ``high``."""
    status = {}
    for t in parts:
        d = t.to_pydict()
        for v, st, p, m, s in zip(d["variant"], d["step"], d["problem_id"], d["mode"], d["status"]):
            status[(v, st, m, p)] = s == "converged"
    out = {}
    for variant in dict.fromkeys(r["variant"] for r in runs):
        for step in PAIRED_STEPS:
            for mode in MODES:
                ids = sorted(p for (v, st, m, p) in status if (v, st, m) == (variant, "fixed", mode)
                             and (variant, step, mode, p) in status)
                if not ids:
                    continue
                a = np.array([status[(variant, step, mode, p)] for p in ids])
                f = np.array([status[(variant, "fixed", mode, p)] for p in ids])
                diff, lo, hi = paired_difference_interval(int((a & f).sum()), int((a & ~f).sum()), int((~a & f).sum()),
                                                          int((~a & ~f).sum()))
                out[f"{variant}/{step}/{mode}"] = dict(n=len(ids), rule_only=int((a & ~f).sum()),
                                                       fixed_only=int((~a & f).sum()), difference=diff, low=lo, high=hi,
                                                       interval="95 % Newcombe paired score (hybrid Wilson)")
    return out


def solve_modes(problems, cfg):
    """``(table, wall s, cpu s, {mode: rule})``: both modes of ``cfg`` (a :class:`~torchplan.ship.batch.SolveConfig`)
    in ONE planner batch, except for ``step="auto"``, whose rule depends on the batch's second gain
    (:func:`~torchplan.planner.rules.resolve_step`: the priority rule when some sample has a positive one): one
    batch per mode there, so that each mode runs its own rule; the rows ordered by (problem, mode) either way."""
    import pyarrow as pa

    from ..planner.rules import resolve_step

    rules = {m: resolve_step(cfg.step, tasks=2, secondary=cfg.mode_gains(m)[1] > 0, refine=cfg.refine)
             for m in cfg.modes}
    if cfg.step != "auto":
        _, table, wall, cpu = solve(problems, cfg)
        return table, wall, cpu, rules
    tables, wall, cpu = [], 0.0, 0.0
    for m in cfg.modes:
        _, t, w, c = solve(problems, dataclasses.replace(cfg, modes=(m,)))
        tables.append(t)
        wall, cpu = wall + w, cpu + c
    table = pa.concat_tables(tables)
    d = table.to_pydict()
    order = sorted(range(table.num_rows), key=lambda i: (d["problem_id"][i], cfg.modes.index(d["mode"][i])))
    return table.take(order), wall, cpu, rules


def energy_vs_fixed(table) -> dict:
    """Per variant and rule of ``table`` (the parts, concatenated): the priority-mode rudder energy of the rule's
    plan over the fixed rule's plan of the same problem where both converge; keys ``variant/rule``, values
    ``n_both``, :func:`~torchplan.studies.summary.ratio_summary` and ``fraction_le_1_01``."""
    d = table.to_pydict()
    out = {}
    for variant in dict.fromkeys(d["variant"]):
        sel = [i for i, (v, m) in enumerate(zip(d["variant"], d["mode"])) if v == variant and m == "priority"]
        if "fixed" not in {d["step"][i] for i in sel}:
            continue
        for step in dict.fromkeys(d["step"][i] for i in sel):
            if step == "fixed":
                continue
            rows = [i for i in sel if d["step"][i] in (step, "fixed")]
            ids, ratio = paired_ratio([d["problem_id"][i] for i in rows], [d["step"][i] for i in rows],
                                      [d["energy"][i] for i in rows], [d["status"][i] == "converged" for i in rows],
                                      numerator=step, denominator="fixed")
            out[f"{variant}/{step}"] = dict(n_both=int(ids.size), **ratio_summary(ratio),
                                            fraction_le_1_01=share_at_most(ratio, 1.01))
    return out


def montecarlo_run(problems, *, variant: str, step: str, dt: float = 5.0, max_iter: int = 500,
                   reference: str | None = None):
    """One (variant, rule) of the study: ``problems`` in both modes with the generated kernel.

    step: a rule name or ``"adaptive+refineN"``.  reference: a results parquet to compare the statuses with
    (:func:`versus_committed`, key ``versus_committed_study``).  Returns ``(run, part)``: the run's record
    (``variant``, ``step``, ``rules`` per mode, ``wall_s``, ``cpu_s``, ``backend``, ``sample_evaluations``,
    ``modes``: :data:`MODE_KEYS` of each mode, ``priority_over_single``: :func:`mc_ratios`) and its part.
    """
    import pyarrow as pa

    from ..ship.batch import SolveConfig
    from .montecarlo import summarize

    rule, _, refine = step.partition("+refine")
    cfg = SolveConfig(variant=variant, modes=MODES, step=rule, dt=dt, discretisation_tol=DISCRETE,
                      max_iter=max_iter, compile=True, refine=int(refine or 0))
    table, wall, cpu, rules = solve_modes(problems, cfg)
    d = table.to_pydict()
    s = summarize(table)
    run = dict(variant=variant, step=step, rules=rules, wall_s=wall, cpu_s=cpu, backend=sorted(set(d["backend"])),
               sample_evaluations=int(sum(d["evaluations"])),
               modes={m: {k: s[m][k] for k in MODE_KEYS} for m in MODES}, priority_over_single=mc_ratios(d))
    if reference is not None:
        run["versus_committed_study"] = versus_committed(d, reference)
    part = pa.table({"variant": [variant] * table.num_rows, "step": [step] * table.num_rows,
                     **{c: table[c] for c in MC_KEEP}})
    return run, part


def montecarlo_record(config: dict, runs: list, parts: list) -> dict:
    """The content of ``results/montecarlo_steps.json``: ``config``, ``runs``, :func:`paired` and
    ``priority_energy_vs_fixed`` (:func:`energy_vs_fixed`) of the runs so far."""
    import pyarrow as pa

    return dict(config=config, runs=runs, paired=paired(runs, parts),
                priority_energy_vs_fixed=energy_vs_fixed(pa.concat_tables(parts)))
