"""Is the task-priority plan a stationary point of the rudder energy on the solution set?

For the lam of each cell of ``docs/paper_reproduction_cells.json`` (at primary convergence,
"stop", and at the end of the run, "final": +500 iterations where the cell continued) this
computes ``||P1 Q lam|| / ||Q lam||``: the energy gradient ``Q lam`` projected on the null space
of the end-point Jacobian ``J1`` (``P1 = I - J1^+ J1``, Euclidean metric, the cell's RK4 step),
relative to its norm.  0 means stationary.  Writes ``experiments/results/stationarity.json``.

    PYTHONPATH=. python experiments/stationarity.py
"""
from __future__ import annotations

import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import setup, write_json  # noqa: E402

import torchplan as tp  # noqa: E402
from torchplan.ship.problem import paper_problem  # noqa: E402

CELLS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "paper_reproduction_cells.json")


def ratio(prob, lam, dt, sigma):
    lam = torch.tensor([lam], dtype=torch.float64)
    x0 = torch.tensor([prob.x0], dtype=torch.float64)
    J = tp.endpoint_jacobian(prob.system, prob.basis, x0, lam, prob.T,
                             integrator=tp.Integrator(step_size=dt)).J[0]
    P1 = torch.eye(J.shape[1], dtype=torch.float64) - torch.linalg.pinv(J) @ J
    g = prob.basis.gram(sigma, prob.T, dtype=torch.float64) @ lam[0]
    return float((P1 @ g).norm() / g.norm())


def main():
    setup()
    rows = []
    for cell in json.load(open(CELLS)):
        cfg = cell["config"]
        if abs(cfg["omega"] * cfg["T"] - 2 * torch.pi) > 1e-9:
            continue  # the omega = 2 pi / T cells only
        prob = paper_problem(cfg["variant"])
        for reading in ("stop", "final"):
            for r in cell[reading]:
                if r["status"] != "converged":
                    continue
                rows.append(dict(cell=cell["cell"], variant=cfg["variant"], dt=cfg["dt"],
                                 extra_iterations=cfg["extra_iterations"], reading=reading, algorithm=r["algorithm"],
                                 iterations=r["iterations"], error_norm=r["error_norm"],
                                 P1_Qlam_over_Qlam=ratio(prob, r["lam"], cfg["dt"], cfg["sigma"])))
                print(rows[-1], flush=True)
    print(write_json("stationarity", dict(source="docs/paper_reproduction_cells.json", rows=rows)))


if __name__ == "__main__":
    main()
