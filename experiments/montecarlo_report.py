"""Numbers of docs/montecarlo.md's 1,000-problem study that the summary does not hold.

Reads a study's ``results.parquet`` (``torchplan montecarlo --mode both ... --out DIR``, step 1 of
``experiments/montecarlo_study.sh``; committed as ``experiments/results/montecarlo_1000_results.parquet``) and
writes ``experiments/results/montecarlo_1000.json`` (:func:`torchplan.studies.mode_comparison.compare_modes`: the
failures of the single-task runs by target quadrant, success against target heading, the two modes on the problems
that converge in both, the number of sample-iterations).  The page's blocks (section "1,000-problem Monte Carlo
study"): ``python experiments/render_docs.py docs/montecarlo.md``.

    PYTHONPATH=. python experiments/montecarlo_report.py DIR/results.parquet [--out experiments/results]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import RESULTS, ROOT  # noqa: E402

from torchplan.atomic import atomic_write_json  # noqa: E402
from torchplan.studies.mode_comparison import compare_modes  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("parquet", help="results.parquet of a study with both modes")
    ap.add_argument("--out", default=RESULTS, help="folder of montecarlo_1000.json (default experiments/results)")
    args = ap.parse_args(argv)
    import pyarrow.parquet as pq

    out = dict(source=os.path.relpath(os.path.abspath(args.parquet), ROOT),
               **compare_modes(pq.read_table(args.parquet).to_pydict()))
    path = os.path.join(args.out, "montecarlo_1000.json")
    atomic_write_json(path, out)
    print(path)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
