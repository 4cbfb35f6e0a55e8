"""The generated C++ kernel: fixed-step DOP853 at 15 s and 20 s against RK4 at the paper's 2 s, side by side.

Regenerates ``experiments/results/kernel_dop853.json`` (docs/benchmarks.md, "The automatic method: dop853
against RK4", block ``bench_kernel_dop853``)::

    python experiments/bench_kernel_dop853.py
    python experiments/render_docs.py docs/benchmarks.md

One worker (``TORCHPLAN_KERNEL_THREADS=1``, one torch thread); the study (timing, accuracy against dopri8 at
1e-13 and against DOP853 at 1 s): :func:`torchplan.studies.bench_kernel.compare_methods`.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

os.environ["TORCHPLAN_KERNEL_THREADS"] = "1"
os.environ.setdefault("OMP_NUM_THREADS", "1")
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from _common import cpu_model  # noqa: E402

sys.path.insert(0, os.path.dirname(HERE))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 1024])
    ap.add_argument("--reps", type=int, nargs="+", default=None,
                    help="calls per setting and round, one per batch size (default: 200 at B = 1, 3 at B >= 1024)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "kernel_dop853.json"))
    args = ap.parse_args(argv)
    if args.reps is not None and len(args.reps) != len(args.batches):
        ap.error("--reps: one count per batch size")
    import json

    import torch

    torch.set_num_threads(1)
    import torchplan
    from torchplan.atomic import atomic_write_json
    from torchplan.studies.bench_kernel import compare_methods

    rec = dict(script="experiments/bench_kernel_dop853.py", argv=sys.argv[1:] if argv is None else list(argv),
               machine=platform.node(), platform=platform.platform(), cpu=cpu_model(), nproc=os.cpu_count(),
               python=sys.version.split()[0], torch=torch.__version__, torchplan=torchplan.__file__)
    t0 = time.time()
    rec.update(compare_methods(batches=args.batches, reps=args.reps, rounds=args.rounds,
                               log=lambda s: print(s, flush=True)))
    rec.update(load_average_end=os.getloadavg(), seconds=time.time() - t0)
    print(json.dumps(rec["accuracy"], indent=1))
    atomic_write_json(args.out, rec)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
