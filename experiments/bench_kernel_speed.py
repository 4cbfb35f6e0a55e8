"""The generated C++ kernel alone (``tp_sens``, one worker) of two source trees, side by side.

Regenerates ``experiments/results/kernel_speed.json`` (docs/benchmarks.md, "The kernel alone, before and after
its last changes", block ``bench_kernel_speed``; the kernel target of ``bench_speed_targets``)::

    python experiments/bench_kernel_speed.py --before /path/to/before --after $PWD
    python experiments/render_docs.py docs/benchmarks.md

The study (alternating subprocesses per tree, CPU time of the prepared kernel call, the end points of the
trees against each other and against torchdiffeq): :func:`torchplan.studies.bench_kernel.compare_trees`.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from _common import cpu_model  # noqa: E402

sys.path.insert(0, os.path.dirname(HERE))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="source tree measured as 'before'")
    ap.add_argument("--after", default=os.path.dirname(HERE), help="tree measured as 'after' (default: this one)")
    ap.add_argument("--batches", type=int, nargs="+", default=[4096, 1])
    ap.add_argument("--reps", type=int, nargs="+", default=None,
                    help="calls per subprocess, one per batch size (default: 5 at B >= 1024, 300 at B = 1, else 20)")
    ap.add_argument("--rounds", type=int, default=4, help="alternations before/after per batch size")
    ap.add_argument("--ref-samples", type=int, default=16, help="samples checked against torchdiffeq (0: none)")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "kernel_speed.json"))
    args = ap.parse_args(argv)
    if args.reps is not None and len(args.reps) != len(args.batches):
        ap.error("--reps: one count per batch size")
    import torch

    from torchplan.atomic import atomic_write_json
    from torchplan.studies.bench_kernel import compare_trees, git_info

    trees = dict(before=os.path.abspath(args.before), after=os.path.abspath(args.after))
    rec = dict(script="experiments/bench_kernel_speed.py", argv=sys.argv[1:] if argv is None else list(argv),
               trees={k: dict(path=v, **git_info(v)) for k, v in trees.items()}, python=sys.version.split()[0],
               torch=torch.__version__, cpu=cpu_model(), nproc=os.cpu_count(), load_average_start=os.getloadavg())
    t0 = time.time()
    rec["rows"] = compare_trees(trees, batches=args.batches, reps=args.reps, rounds=args.rounds,
                                ref_samples=args.ref_samples, log=lambda s: print(s, flush=True))
    rec.update(load_average_end=os.getloadavg(), seconds=time.time() - t0)
    atomic_write_json(args.out, rec)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
