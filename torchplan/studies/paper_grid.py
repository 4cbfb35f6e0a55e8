"""The reproduction grid of the paper's ship experiment (``docs/paper_reproduction.md``).

Grid: model variant ``{paper, son-nomoto}`` x ``omega = k pi / T``, ``k in {2, 1, 4}`` x (stop at primary
convergence | continue up to ``extra`` iterations) x both algorithms.  Each (variant, omega) cell is ONE batched
solve of both algorithms (:func:`torchplan.ship.paper.run_paper`) with ``extra_iterations = extra`` and the
per-iteration record of ``lam``: the ``"stop"`` reading is the iterate at the first iteration with
``||e_1|| <= tol`` (what a run with ``extra_iterations = 0`` returns), the ``"final"`` reading the end of the run.

:func:`run_cell` solves a cell, :func:`collect` gathers the cells of grid folders (``cells/*.json``) and of
``torchplan paper`` output folders (``results.json``), :func:`claims` evaluates the paper's five claims on one
(cell, reading).
"""
from __future__ import annotations

import json
import math
import os

from ..ship.constants import PAPER

__all__ = ["VARIANTS", "OMEGA_K", "BOUND", "cell_name", "run_cell", "claims", "readings_of", "load_paper_output",
           "collect"]

VARIANTS = ("paper", "son-nomoto")
#: omega = k pi / T
OMEGA_K = (2, 1, 4)
#: the rudder band of claims 3 and 4 [rad]
BOUND = PAPER["rudder_bound"]


def cell_name(variant: str, k: int) -> str:
    """``<variant>_w<k>piT``: the file name (without ``.json``) of a grid cell."""
    return f"{variant}_w{k}piT"


def run_cell(variant: str, k: int, *, extra: int, max_iter: int, dt: float, progress: bool = False) -> dict:
    """Solve the cell ``(variant, omega = k pi / T)``: both algorithms, ``extra`` iterations after primary
    convergence, ``max_iter`` updates in all, RK4 at ``dt``.  Returns the cell (``config``, ``wall_time``, the rows of
    both readings ``stop`` and ``final`` and the ``history`` per algorithm, see
    :class:`torchplan.ship.paper.PaperRun`)."""
    from ..ship.paper import run_paper

    omega = k * math.pi / PAPER["T"]
    run = run_paper(variant, omega=omega, max_iter=max_iter, extra_iterations=extra, dt=dt, progress=progress)
    return dict(cell=cell_name(variant, k), variant=variant, omega_k=k, omega=omega, config=run.config,
                wall_time=run.wall_time, stop=run.rows("stop"), final=run.rows("final"), history=run.history_dict())


def claims(rows: list[dict]) -> dict:
    """The paper's claims on one (cell, reading), ``rows`` = (single-task row, task-priority row): ``True``/``False``
    per claim (``under_500``: both first meet the tolerance in under 500 iterations; ``thrust_300kN``: both thrusts
    within 1 % of 300 kN); the rudder and energy claims (``single_leaves_band``: max ``|delta|`` of the single task
    above :data:`BOUND`; ``priority_inside_band``; ``priority_less_energy``) are ``None`` (not applicable) unless
    both algorithms converged."""
    s, p = rows
    both = all(r["status"] == "converged" for r in rows)
    return dict(
        under_500=all(r["first_convergence"] is not None and r["first_convergence"] < 500 for r in rows),
        thrust_300kN=all(abs(r["thrust"] - 3e5) / 3e5 < 0.01 for r in rows),
        single_leaves_band=s["max_abs_rudder"] > BOUND if both else None,
        priority_inside_band=p["max_abs_rudder"] <= BOUND if both else None,
        priority_less_energy=p["energy"] < s["energy"] if both else None,
    )


def readings_of(cell: dict) -> tuple[str, ...]:
    """The readings a cell has: ``("stop",)`` for a run without extra iterations, else ``("stop", "final")``."""
    return ("stop",) if cell["config"]["extra_iterations"] == 0 else ("stop", "final")


def load_paper_output(folder) -> tuple[dict, dict]:
    """``(cell, history)`` of a ``torchplan paper`` output folder (``extra_iterations = 0``: stop = final)."""
    with open(os.path.join(folder, "results.json"), encoding="utf-8") as fh:
        doc = json.load(fh)
    cfg = doc["config"]
    k = round(cfg["omega"] * cfg["T"] / math.pi, 9)
    cell = dict(cell=f"{cfg['variant']}_w{k:g}piT_dt{cfg['dt']:g}_paper", variant=cfg["variant"], omega_k=int(k),
                omega=cfg["omega"], config=cfg, wall_time=doc["results"][0]["wall_time"], source=str(folder),
                stop=doc["stop_at_primary"] or doc["results"], final=doc["results"])
    return cell, doc["history"]


def collect(folders) -> tuple[list[dict], dict]:
    """``(cells, histories)`` of grid folders (``cells/*.json``, named ``<cell>_dt<dt>_x<extra>``) and ``torchplan
    paper`` folders (``results.json``), sorted by omega (:data:`OMEGA_K` order), variant (``paper`` first), ``dt``
    and extra iterations; ``histories``: cell name -> per-algorithm history (taken out of the cells)."""
    cells, histories = [], {}
    for folder in folders:
        if os.path.exists(os.path.join(folder, "results.json")):
            c, h = load_paper_output(folder)
            cells.append(c)
            histories[c["cell"]] = h
            continue
        cdir = os.path.join(folder, "cells")
        for name in sorted(os.listdir(cdir)) if os.path.isdir(cdir) else []:
            if name.endswith(".json") and not name.startswith("."):
                with open(os.path.join(cdir, name), encoding="utf-8") as fh:
                    c = json.load(fh)
                c["cell"] = f"{c['cell']}_dt{c['config']['dt']:g}_x{c['config']['extra_iterations']}"
                c["source"] = str(folder)
                histories[c["cell"]] = c.pop("history", None)
                cells.append(c)
    order = {k: i for i, k in enumerate(OMEGA_K)}
    cells.sort(key=lambda c: (order.get(c["omega_k"], 9), c["variant"] != "paper", c["config"]["dt"],
                              c["config"]["extra_iterations"]))
    return cells, histories
