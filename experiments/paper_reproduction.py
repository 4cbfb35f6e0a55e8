"""Reproduction study of the paper's ship experiment: the grid of docs/paper_reproduction.md.

Grid: model variant {paper, son-nomoto} x omega in {2 pi/T, pi/T, 4 pi/T} x (stop at primary convergence |
continue up to N extra iterations) x both algorithms; each (variant, omega) cell is ONE batched solve of both
algorithms (:func:`torchplan.studies.paper_grid.run_cell`; the readings ``stop`` and ``final`` of one run).

Every cell is written to ``OUT/cells/<variant>_w<k>piT.json`` (atomically) as soon as it finishes; finished cells
are skipped on a rerun, so an interrupted study resumes where it stopped.  ``--summary`` only collects the cells
(and ``torchplan paper`` output folders, ``--source``) into ``OUT/summary.json`` and prints them; ``--report`` also
writes the figures of docs/paper_reproduction.md to ``DOCS/figures/`` (the 2 pi/T cells) and prints the page's grid
and claims tables for the collected cells.  The committed cells of the page are
``docs/paper_reproduction_cells.json``; its blocks: ``python experiments/render_docs.py docs/paper_reproduction.md``.

    OMP_NUM_THREADS=1 python experiments/paper_reproduction.py [--variant paper] [--extra 500]
    python experiments/paper_reproduction.py --summary --report
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from torchplan.atomic import atomic_write_text  # noqa: E402
from torchplan.studies.paper_grid import OMEGA_K, VARIANTS, cell_name, collect, run_cell  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/paper_reproduction")
    ap.add_argument("--variant", choices=VARIANTS, action="append", help="repeatable; default both")
    ap.add_argument("--omega-k", type=int, action="append", help="omega = k pi/T; repeatable; default 2 1 4")
    ap.add_argument("--extra", type=int, default=500, help="extra iterations after primary convergence")
    ap.add_argument("--max-iter", type=int, default=1000, help="total update budget per run")
    ap.add_argument("--dt", type=float, default=2.0)
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--summary", action="store_true", help="only collect finished cells")
    ap.add_argument("--report", action="store_true", help="write DOCS/figures/ and print the markdown tables")
    ap.add_argument("--docs", default="docs", help="folder of paper_reproduction.md (with --report)")
    ap.add_argument("--source", action="append", help="with --summary: grid folders (cells/*.json) and `torchplan "
                    "paper` output folders (results.json) to collect; repeatable; default --out")
    args = ap.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    cells_dir = os.path.join(args.out, "cells")
    os.makedirs(cells_dir, exist_ok=True)
    if not args.summary:
        for k in args.omega_k or OMEGA_K:
            for variant in args.variant or VARIANTS:
                path = os.path.join(cells_dir, cell_name(variant, k) + ".json")
                if os.path.exists(path):
                    print(f"{cell_name(variant, k)}: done already ({path})", flush=True)
                    continue
                t0 = time.perf_counter()
                cell = run_cell(variant, k, extra=args.extra, max_iter=args.max_iter, dt=args.dt,
                                progress=args.progress)
                atomic_write_text(path, json.dumps(cell, indent=1) + "\n")
                print(f"{cell_name(variant, k)}: {time.perf_counter() - t0:.0f} s -> {path}", flush=True)
    cells, histories = collect(args.source or [args.out])
    atomic_write_text(os.path.join(args.out, "summary.json"), json.dumps(cells, indent=1) + "\n")
    if args.report:
        figures(cells, histories, os.path.join(args.docs, "figures"))
        sys.path.insert(0, os.path.join(ROOT, "docs"))
        from docblocks.paper_reproduction import claims_doc_table, grid_table

        print(grid_table(cells))
        print()
        print(claims_doc_table(cells))
        return 0
    print(f"{'cell':<18} {'reading':<8} {'algorithm':<9} {'status':<9} {'iter':>5} {'||e1||':>9} {'thrust':>10} "
          f"{'max|d|':>7} {'energy':>8} {'out':>6}")
    for c in cells:
        for reading in ("stop", "final"):
            for r in c[reading]:
                print(f"{c['cell']:<18} {reading:<8} {r['algorithm']:<9} {r['status']:<9} {r['iterations']:>5} "
                      f"{r['error_norm']:>9.2e} {r['thrust']:>10.1f} {r['max_abs_rudder']:>7.4f} {r['energy']:>8.4f} "
                      f"{r['fraction_outside_bound']:>6.3f}")
    return 0


def figures(cells: list[dict], histories: dict, figdir: str) -> None:
    """The figures of the 2 pi/T cells under ``figdir``: for a stopped run (``extra_iterations = 0``) the route,
    rudder and convergence figures (all of :data:`torchplan.ship.paper.FIGURES` for variant ``paper`` at dt = 2 s);
    for a continued run those of both readings."""
    import matplotlib

    matplotlib.use("Agg")
    from torchplan.integrate import Integrator
    from torchplan.ship.paper import ALGORITHMS, EXTRA_FIGURES, FIGURES, write_figures
    from torchplan.ship.problem import ShipProblem

    allnames = {**FIGURES, **EXTRA_FIGURES}
    for c in cells:
        if c["omega_k"] != 2:
            continue
        cfg = c["config"]
        extra = cfg["extra_iterations"]
        if extra == 0:
            full = c["variant"] == "paper" and cfg["dt"] == 2.0
            prefix = f"{c['variant']}_" if cfg["dt"] == 2.0 else f"{c['variant']}_dt{cfg['dt']:g}_"
            readings = [("final", prefix, list(allnames) if full else ["route_both", "rudder_both", "convergence"],
                         "stop at primary convergence")]
        else:
            readings = [("stop", f"{c['variant']}_dt{cfg['dt']:g}_stop_", ["route_both", "rudder_both"],
                         "stop at primary convergence"),
                        ("final", f"{c['variant']}_extra{extra}_dt{cfg['dt']:g}_",
                         ["route_both", "rudder_both", "convergence"], f"+ up to {extra} extra iterations")]
        for reading, prefix, keys, what in readings:
            lam = torch.tensor([r["lam"] for r in c[reading]], dtype=torch.float64)
            names = {k: prefix + v for k, v in allnames.items()}
            hist = histories[c["cell"]]
            if reading == "stop":  # the history a run with extra_iterations = 0 has
                hist = {a: {k: v[: r["iterations"] + 1] for k, v in hist[a].items()}
                        for a, r in zip(ALGORITHMS, c["stop"])}
            tag = f"(variant {c['variant']}, ω = 2π/T, dt = {cfg['dt']:g} s, {what})"
            for path in write_figures(figdir, problem=ShipProblem(variant=c["variant"], omega=c["omega"]), lam=lam,
                                      history=hist, integrator=Integrator(step_size=cfg["dt"]), names=names, tag=tag):
                if os.path.basename(path) not in [names[k] for k in keys]:
                    os.unlink(path)


if __name__ == "__main__":
    sys.exit(main())
