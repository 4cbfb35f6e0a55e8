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

import argparse
import sys
from pathlib import Path

import torch

from torchplan.studies.amortized import amortized_study

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "experiments" / "results" / "amortized.json"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-data", type=int, default=10000)
    ap.add_argument("--n-test", type=int, default=1000)
    ap.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    ap.add_argument("--newton", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--out", default=str(RESULT), help="the result file (default: the committed one)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sys.path.insert(0, str(ROOT / "experiments"))
    from _common import record_variants

    out = Path(args.out)
    record_variants(out, [(v, lambda v=v: amortized_study(v, n_data=args.n_data, n_test=args.n_test,
                                                          newton=args.newton, log=lambda m: print(m, flush=True)))
                          for v in args.variants])
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
