"""Is the task-priority plan a stationary point of the rudder energy on the solution set?

For the ``lam`` of each cell of ``docs/paper_reproduction_cells.json`` with ``omega = 2 pi / T`` (at primary
convergence, "stop", and at the end of the run, "final"), ``||P1 Q lam|| / ||Q lam||``
(:mod:`torchplan.studies.stationarity`).  Writes ``experiments/results/stationarity.json``, cited in
``docs/paper_reproduction.md``, "Stop vs continue" (block ``paper_claims_3_to_5``)::

    PYTHONPATH=. python experiments/stationarity.py
"""
from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import ROOT, setup, write_json  # noqa: E402

from torchplan.studies.stationarity import cell_rows  # noqa: E402

CELLS = os.path.join(ROOT, "docs", "paper_reproduction_cells.json")


def main():
    setup()
    with open(CELLS, encoding="utf-8") as fh:
        rows = cell_rows(json.load(fh))
    for row in rows:
        print(row, flush=True)
    print(write_json("stationarity", dict(source="docs/paper_reproduction_cells.json", rows=rows)))


if __name__ == "__main__":
    main()
