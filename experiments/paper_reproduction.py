"""Reproduction study of the paper's ship experiment (issue 3, docs/paper_reproduction.md).

Grid: model variant {paper, son-nomoto} x omega in {2 pi/T, pi/T, 4 pi/T}
x (stop at primary convergence | continue up to N extra iterations) x both
algorithms.  Each (variant, omega) cell is ONE batched solve of both
algorithms with ``extra_iterations = N`` and the per-iteration record of
``lam``: the "stop" reading is the iterate at the first iteration with
``||e_1|| <= tol`` (what a run with ``extra_iterations = 0`` returns), the
"continue" reading is the end of the run.

Every cell is written to ``OUT/cells/<variant>_w<k>piT.json`` (atomically) as
soon as it finishes; finished cells are skipped on a rerun, so an interrupted
study resumes where it stopped.  ``--summary`` only collects the cells into
``OUT/summary.json`` and prints the table.

    OMP_NUM_THREADS=1 python experiments/paper_reproduction.py [--variant paper] [--extra 500]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import torch  # noqa: E402

from torchplan.paper import atomic_write_text, run_paper  # noqa: E402
from torchplan.problems import PAPER  # noqa: E402

VARIANTS = ("paper", "son-nomoto")
OMEGA_K = (2, 1, 4)  # omega = k pi / T


def cell_name(variant: str, k: int) -> str:
    return f"{variant}_w{k}piT"


def run_cell(variant: str, k: int, *, extra: int, max_iter: int, dt: float, progress: bool) -> dict:
    omega = k * math.pi / PAPER["T"]
    run = run_paper(variant, omega=omega, max_iter=max_iter, extra_iterations=extra, dt=dt, progress=progress)
    return dict(cell=cell_name(variant, k), variant=variant, omega_k=k, omega=omega,
                config=run.config, wall_time=run.wall_time,
                stop=run.rows("stop"), final=run.rows("final"), history=run.history_dict())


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
    cells = []
    for name in sorted(os.listdir(cells_dir)):
        if name.endswith(".json") and not name.startswith("."):
            with open(os.path.join(cells_dir, name), encoding="utf-8") as fh:
                c = json.load(fh)
            c.pop("history", None)
            cells.append(c)
    atomic_write_text(os.path.join(args.out, "summary.json"), json.dumps(cells, indent=1) + "\n")
    hdr = f"{'cell':<18} {'reading':<8} {'algorithm':<9} {'status':<9} {'iter':>5} {'||e1||':>9} {'thrust':>10} {'max|d|':>7} {'energy':>8} {'out':>6}"
    print(hdr)
    for c in cells:
        for reading in ("stop", "final"):
            for r in c[reading]:
                print(f"{c['cell']:<18} {reading:<8} {r['algorithm']:<9} {r['status']:<9} {r['iterations']:>5} "
                      f"{r['error_norm']:>9.2e} {r['thrust']:>10.1f} {r['max_abs_rudder']:>7.4f} {r['energy']:>8.4f} "
                      f"{r['fraction_outside_bound']:>6.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
