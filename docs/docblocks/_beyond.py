"""Shared readers and formats of the docs/beyond_the_paper.md page modules (``beyond_the_paper.py``,
``beyond_the_paper_prose.py``); the result files are written by ``experiments/beyond_the_paper.py``,
``experiments/priority_systems.py`` and ``experiments/optimality_gap.py``."""
from __future__ import annotations

import numpy as np

from ._results import load_result


def load(name: str):
    """``experiments/results/<name>.json``; for ``rudder_bound`` and ``metric``, the per-variant files
    (``<name>_son-nomoto``, ``<name>_paper``) merged (their ``rows`` concatenated)."""
    if name in ("rudder_bound", "metric"):
        parts = [p for p in (load_result(f"{name}_{v}") for v in ("son-nomoto", "paper")) if p]
        if parts:
            return dict(parts[0], rows=[r for p in parts for r in p["rows"]])
    return load_result(name)


def rows(name: str) -> dict:
    """(variant, stack or mode) -> row of the merged ``rudder_bound`` / ``metric`` files."""
    return {(r["variant"], r.get("stack", r["mode"])): r for r in (load(name) or dict(rows=[]))["rows"]}


def fmt(x, spec=".4g"):
    """``x`` in ``spec`` (floats), ``str(x)`` (others), an en dash for ``None``."""
    if x is None:
        return "–"
    if isinstance(x, float):
        return format(x, spec)
    return str(x)


def e(v, spec=".1e"):
    """``v`` in ``spec`` with the exponent's leading zero dropped (7.8e-07 -> 7.8e-7)."""
    return format(v, spec).replace("e-0", "e-").replace("e+0", "e+")


def m(v, spec) -> str:
    """``v`` in ``spec`` with a typographic minus sign."""
    return format(v, spec).replace("-", "−")


def ipopt_fixed_paper():
    """The first fixed-thrust IPOPT run on the paper case, variant ``paper`` (``optimality_gap_paper_fixed_v1.json``):
    its best energy, the worse local minimum that another start reached, and the number of starts."""
    r = next(r for r in load("optimality_gap_paper_fixed_v1")["paper"] if r["variant"] == "paper")
    others = [x["energy"] for x in r["ipopt_runs"] if x["success"] and x["energy"] > r["ipopt_energy"] * (1 + 1e-9)]
    return r["ipopt_energy"], max(others), len(r["ipopt_runs"])


def gap_numbers() -> dict:
    """The figures of the optimality-gap bullets, from the ``optimality_gap*.json`` files and the rudder-bound rows."""
    free = {r["variant"]: r for r in load("optimality_gap_paper")["paper"]}
    fixed = {(r["variant"], r["mode"]): r for r in load("optimality_gap_paper_fixed")["paper"]}
    best_p, worse_p, _ = ipopt_fixed_paper()
    g = load("optimality_gap")
    R = g["random"]
    conv = [r for r in R if r["tp_status"] == "converged"]
    gf = np.array([r["gap_fixed"] for r in R if r.get("gap_fixed") is not None])
    gfree = np.array([r["gap"] for r in R if r["gap"] is not None])
    starts_random = [x["wall_time"] for r in R for x in r["ipopt_runs"] + r.get("ipopt_fixed_runs", [])]
    paper_files = [load(f"optimality_gap_paper{s}") for s in ("", "_fixed", "_fixed_v1")]
    starts_paper = [x["wall_time"] for f in paper_files for r in f["paper"] for x in r["ipopt_runs"]]
    return dict(rb=rows("rudder_bound"), free=free, fixed=fixed, best_p=best_p, worse_p=worse_p, g=g, R=R, conv=conv,
                gf=gf, gfree=gfree, starts_random=starts_random, starts_paper=starts_paper,
                dt=load("optimality_gap_paper")["dt"])
