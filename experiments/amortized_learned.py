"""The learned warm start (an MLP, plain and Sobolev-trained on the plans' sensitivities) against the lookup.

Regenerates ``experiments/results/amortized_learned.json`` (``docs/sensitivity.md``, "Warm starts from a
dataset"): for each ship variant (default: son-nomoto) and mode, the 10,000-problem dataset of ``experiments/amortized.py`` solved
with its sensitivities, the warm-start MLP fitted to it with each ``--sobolev`` weight, and the 1,000 held-out
problems solved from each start (:func:`torchplan.studies.amortized.learned_study`).  One thread.  The file is
rewritten after each variant.

Usage: ``OMP_NUM_THREADS=1 python experiments/amortized_learned.py``, then
``python experiments/render_docs.py docs/sensitivity.md``.
"""
from __future__ import annotations

import sys
from pathlib import Path


from torchplan.studies.amortized import learned_study

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "experiments" / "results" / "amortized_learned.json"


def main(argv=None) -> None:
    sys.path.insert(0, str(ROOT / "experiments"))
    from _common import amortized_parser, run_variants

    ap = amortized_parser(__doc__, RESULT, variants=("son-nomoto",))
    ap.add_argument("--sobolev", type=float, nargs="+", default=[0.0, 1.0])
    ap.add_argument("--epochs", type=int, default=2000)
    args = ap.parse_args(argv)
    run_variants(args, learned_study, sobolev=args.sobolev, epochs=args.epochs)


if __name__ == "__main__":
    main()
