"""Amortized planning with the plans' sensitivities: a solved dataset, then warm starts of held-out problems.

Regenerates ``experiments/results/amortized.json`` (``docs/sensitivity.md``, "Warm starts from a dataset"):
for each ship variant, a dataset of ``--n-data`` Monte Carlo problems (the default distribution and rule)
solved once with its sensitivities, and ``--n-test`` held-out problems solved cold and from their nearest
dataset plan moved by its sensitivity, with 0, 1, 2 KKT Newton steps
(:func:`torchplan.studies.amortized.amortized_study`).  One thread.  The file is rewritten after each
variant (an interruption keeps the finished ones).

Usage: ``OMP_NUM_THREADS=1 python experiments/amortized.py [--n-data 10000] [--n-test 1000]``, then
``python experiments/render_docs.py docs/sensitivity.md``.
"""
from __future__ import annotations

import sys
from pathlib import Path


from torchplan.studies.amortized import amortized_study

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "experiments" / "results" / "amortized.json"


def main(argv=None) -> None:
    sys.path.insert(0, str(ROOT / "experiments"))
    from _common import amortized_parser, run_variants

    ap = amortized_parser(__doc__, RESULT)
    ap.add_argument("--newton", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args(argv)
    run_variants(args, amortized_study, newton=args.newton)


if __name__ == "__main__":
    main()
