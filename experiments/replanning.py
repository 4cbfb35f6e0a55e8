"""The ship replans every 60 s from a disturbed measured state, each time from its previous plan.

Regenerates ``experiments/results/replanning.json`` (``docs/sensitivity.md``, "Replanning along the way"):
per ship variant, ``--batch`` disturbance realisations of the paper's problem in priority mode on the rudder
series with two full harmonics (closed under time shifts); a replanning every ``--every`` seconds up to
``--until`` from the disturbed state, from the previous plan shifted to local time, with the same problems
solved from the default ``lam0`` beside it; the final miss replanned and open loop
(:func:`torchplan.studies.replanning.replanning_study`).  One thread.  The file is rewritten after each variant.

Usage: ``OMP_NUM_THREADS=1 python experiments/replanning.py``, then
``python experiments/render_docs.py docs/sensitivity.md``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from torchplan.studies.replanning import replanning_study

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "experiments" / "results" / "replanning.json"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    ap.add_argument("--batch", type=int, default=32, help="disturbance realisations")
    ap.add_argument("--every", type=float, default=60.0, help="seconds between replannings")
    ap.add_argument("--until", type=float, default=1200.0, help="the last replanning [s]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(RESULT), help="the result file (default: the committed one)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sys.path.insert(0, str(ROOT / "experiments"))
    from _common import record_variants

    out = Path(args.out)
    record_variants(out, [(v, lambda v=v: replanning_study(v, B=args.batch, every=args.every, until=args.until,
                                                           seed=args.seed, log=lambda m: print(m, flush=True)))
                          for v in args.variants])
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
