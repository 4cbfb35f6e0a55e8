"""Dataset throughput, local vs Ray executor: ``torchplan dataset`` on short problems with each executor.

Regenerates ``experiments/results/dataset_throughput.json`` (docs/montecarlo.md, "Dataset throughput, local vs
Ray", blocks ``dataset_throughput_table`` and ``dataset_throughput_prose``; step 2 of
``experiments/montecarlo_study.sh``)::

    PYTHONPATH=. python experiments/dataset_throughput.py --sizes 32:8 128:16 --out runs/throughput
    python experiments/render_docs.py docs/montecarlo.md

The study (the commands, ``--verify``, the tables compared, the shard times):
:func:`torchplan.studies.bench_dataset.measure_throughput`.
"""
from __future__ import annotations

import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)


def size(text: str) -> tuple[int, int]:
    """``N:SHARD_SIZE`` -> ``(N, SHARD_SIZE)``."""
    try:
        n, k = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected N:SHARD_SIZE, e.g. 32:8") from None
    return n, k


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", type=size, default=[(32, 8), (128, 16)], help="N:SHARD_SIZE pairs")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--executors", nargs="+", default=["local", "ray"], choices=("local", "ray"))
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "throughput"), help="folder of the datasets")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "dataset_throughput.json"), help="the result file")
    args = ap.parse_args(argv)
    from torchplan.atomic import atomic_write_json
    from torchplan.studies.bench_dataset import measure_throughput

    rows = measure_throughput(args.sizes, seed=args.seed, out=args.out, executors=tuple(args.executors), root=ROOT,
                              log=lambda row: print(row, flush=True))
    atomic_write_json(args.json, dict(seed=args.seed, cpu_count=os.cpu_count(), rows=rows))
    print(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
