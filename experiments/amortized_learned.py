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

import argparse
import sys
from pathlib import Path

import torch

from torchplan.studies.amortized import learned_study

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "experiments" / "results" / "amortized_learned.json"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-data", type=int, default=10000)
    ap.add_argument("--n-test", type=int, default=1000)
    ap.add_argument("--variants", nargs="+", default=["son-nomoto"],
                    help="ship variants (default: son-nomoto alone; the Sobolev fit takes ~10 min per mode)")
    ap.add_argument("--sobolev", type=float, nargs="+", default=[0.0, 1.0])
    ap.add_argument("--epochs", type=int, default=2000)
    ap.add_argument("--out", default=str(RESULT), help="the result file (default: the committed one)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sys.path.insert(0, str(ROOT / "experiments"))
    from _common import record_variants

    out = Path(args.out)
    record_variants(out, [(v, lambda v=v: learned_study(v, n_data=args.n_data, n_test=args.n_test,
                                                        sobolev=args.sobolev, epochs=args.epochs,
                                                        log=lambda m: print(m, flush=True)))
                          for v in args.variants])
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
