"""The planner around the kernel: the paper case at B = 1 per rule and the fixed rule at B = 1024.

Regenerates ``experiments/results/overhead_b1.json`` (docs/benchmarks.md, "B = 1: the planner around the
kernel, per rule", blocks ``bench_b1_table`` and ``bench_b1_targets``; README.md ``readme_speed``).  It measures
the torchplan that Python imports and records it under ``--label`` (other labels in the file are kept), so two
trees measured back to back sit side by side::

    OMP_NUM_THREADS=1 PYTHONPATH=/path/to/before python experiments/bench_overhead.py --label before
    OMP_NUM_THREADS=1 PYTHONPATH=$PWD             python experiments/bench_overhead.py --label after
    python experiments/render_docs.py docs/benchmarks.md README.md

The study: :func:`torchplan.studies.bench_overhead.measure_overhead`.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import torch

RESULT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "overhead_b1.json")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--label", required=True, help="key of this tree's numbers in the result file (e.g. before, after)")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--iters", type=int, default=20, help="fixed-rule updates at the large batch")
    ap.add_argument("--out", default=RESULT, help="the result file, read and rewritten (default: %(default)s)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from torchplan.atomic import atomic_write_json
    from torchplan.studies.bench_overhead import measure_overhead

    rec = measure_overhead(reps=args.reps, batch=args.batch, iters=args.iters, log=lambda s: print(s, flush=True))
    data = {}
    if os.path.exists(args.out):
        with open(args.out, encoding="utf-8") as fh:
            data = json.load(fh)
    data[args.label] = rec
    atomic_write_json(args.out, data)
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
