"""Shared pieces of the step-rule page modules (:mod:`docblocks.step_rules`, :mod:`docblocks.step_rules_refine`,
:mod:`docblocks.montecarlo_steps`): the targets of docs/step_rules.md, the runs of the result files, number
formats."""
from __future__ import annotations

#: the targets of docs/step_rules.md: success single / priority, median evaluations single / priority, share of
#: priority plans with an energy <= the single-task plan's
TARGET_SINGLE, TARGET_PRIORITY, TARGET_EVALS_SINGLE, TARGET_EVALS_PRIORITY, TARGET_ENERGY = 0.995, 0.99, 15, 40, 0.95


def _runs(d, step="adaptive") -> dict:
    """variant -> run of ``results/step_rules.json`` with the given step rule."""
    return {r["variant"]: r for r in d["runs"] if r["step"] == step}


def _tuned(d, label) -> dict:
    """variant -> run of ``results/adaptive_tuning.json`` with the given label."""
    return {r["variant"]: r for r in d["runs"] if r["label"] == label}


def _num(v) -> str:
    return f"{v:.0f}" if float(v).is_integer() else f"{v:g}"


def _fmt_e(v: float) -> str:
    m, e = f"{v:.1e}".split("e")
    return f"{m}e{int(e)}"

