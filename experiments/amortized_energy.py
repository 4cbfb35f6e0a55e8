"""What the warm starts' energy test compares: the start of least predicted energy among the k nearest plans.

Regenerates ``experiments/results/amortized_energy.json`` (``docs/sensitivity.md``, "Warm starts from a
dataset"): for each ship variant, priority mode, the 10,000-problem dataset and the 1,000 held-out problems of
``experiments/amortized.py`` (the same seeds), the cold starts, and the warm starts from the plan of least
predicted rudder energy among the ``k`` nearest, for each ``--k`` (:func:`torchplan.studies.amortized_energy.
energy_selection_study`; ``k = 1`` is the amortized study's start).  One thread.  The file is rewritten after each
variant.

Usage: ``OMP_NUM_THREADS=1 python experiments/amortized_energy.py``, then
``python experiments/render_docs.py docs/sensitivity.md``.
"""
from __future__ import annotations

import sys
from pathlib import Path


from torchplan.studies.amortized_energy import energy_selection_study

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "experiments" / "results" / "amortized_energy.json"


def main(argv=None) -> None:
    sys.path.insert(0, str(ROOT / "experiments"))
    from _common import amortized_parser, run_variants

    ap = amortized_parser(__doc__, RESULT)
    ap.add_argument("--k", type=int, nargs="+", default=[1, 4, 16])
    args = ap.parse_args(argv)
    run_variants(args, energy_selection_study, ks=args.k)


if __name__ == "__main__":
    main()
