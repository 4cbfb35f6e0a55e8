"""The paper case against the committed reference plans: same iterations, same lam.

Solves the paper's experiment (both variants, both algorithms, w = 2 pi / T, dt = 2 s) with the
current default fast path and compares with ``docs/paper_reproduction_cells.json`` (written by
``torchplan paper`` before the package was restructured).  Writes
``experiments/results/paper_regression.json``.

    python experiments/paper_regression.py [--backend auto] [--no-compile]
"""
from __future__ import annotations

import argparse
import json
import os
import time

import torch

from _common import setup, write_json
from torchplan.ship.paper import run_paper

CELLS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "paper_reproduction_cells.json")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--compile", action=argparse.BooleanOptionalAction, default=True)
    args = ap.parse_args()
    setup(threads=1)
    cells = {c["cell"]: c for c in json.load(open(CELLS))}
    rows = []
    for variant in ("paper", "son-nomoto"):
        t0 = time.perf_counter()
        run = run_paper(variant, compile=args.compile, backend=args.backend)
        wall = time.perf_counter() - t0
        ref = cells[f"{variant}_w2piT_dt2_torchplan_paper"]["stop"]
        for b, r in enumerate(run.rows("final")):
            lam, lam_ref = run.result.lam[b], torch.tensor(ref[b]["lam"], dtype=torch.float64)
            rows.append(dict(variant=variant, algorithm=r["algorithm"], iterations=r["iterations"],
                             iterations_reference=ref[b]["iterations"], energy=r["energy"],
                             energy_reference=ref[b]["energy"],
                             lam_max_relative_difference=((lam - lam_ref).abs() / lam_ref.abs()).max().item(),
                             backend=run.result.backend, compiled=run.result.compiled, wall_time=wall))
            print(json.dumps(rows[-1]), flush=True)
    write_json("paper_regression", dict(rows=rows, torch=torch.__version__))


if __name__ == "__main__":
    main()
