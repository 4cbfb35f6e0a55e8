"""The generated kernel alone on one CUDA device: rollout + sensitivity of B random ship problems (float64).

Writes ``--json`` (``bench_gpu_kernel.json``; ``experiments/bench_gpu.sh`` runs it, and the files it writes go to
``experiments/results/`` for docs/benchmarks.md, "GPU", once a device has run them)::

    PYTHONPATH=$PWD python experiments/bench_gpu_kernel.py --batch 65536 --json bench_gpu_kernel.json

Without a GPU the same script runs as a dry run of its own code (no figure to quote): ``--device cpu``
times the C++ kernel; with ``TORCHPLAN_KERNEL_TRITON=1 TRITON_INTERPRET=1`` the Triton kernel under Triton's
interpreter (e.g. ``--device cpu --batch 70 --reps 1 --dt 30``).  The study (seconds, sample-iterations/s,
traffic and flop rate against the device's peak, the check against the C++ kernel):
:func:`torchplan.studies.bench_gpu.kernel_rollout_bench`.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=65536)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--json")
    ap.add_argument("--device", default="cuda", choices=("cuda", "cpu"),
                    help="cuda (the measurement) or cpu (a dry run, see above)")
    ap.add_argument("--dt", type=float, default=2.0, help="step [s] (default: the paper's 2 s, 750 RK4 steps)")
    ap.add_argument("--method", default="rk4", choices=("rk4", "dop853"),
                    help="fixed-step method (dop853: the planner's automatic choice, e.g. at --dt 15)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import torch

    from torchplan.atomic import atomic_write_json
    from torchplan.studies.bench_gpu import kernel_rollout_bench

    if args.device == "cuda" and not torch.cuda.is_available():
        print("no CUDA device (a dry run without one: --device cpu)")
        return 2
    out = kernel_rollout_bench(batch=args.batch, reps=args.reps, device=args.device, dt=args.dt, method=args.method)
    print(json.dumps(out, indent=1))
    if args.json:
        atomic_write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
