"""``torchplan bench``: throughput against the CasADi baseline (``docs/benchmarks.md``)."""
from __future__ import annotations

from . import defaults
from .common import CLIError, add_output_arguments, check_output_file

__all__ = ["add_parser", "cmd_bench"]


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="benchmark torchplan against a compiled CasADi baseline",
                       description="W1 (paper problem), W2 (random ship problems), memory per sample, and a "
                                   "per-problem CasADi baseline measured in the same run (docs/benchmarks.md).")
    p.add_argument("--quick", action="store_true", help="small smoke run (a few minutes on a busy 2-core CPU): B in {1, 16}")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--json", metavar="FILE", help="write all figures to FILE (JSON)")
    p.add_argument("--sizes", type=int, nargs="+", metavar="B", help="batch sizes for W2")
    p.add_argument("--settings", nargs="+", metavar="NAME", help="subset of the benchmark settings (see docs/benchmarks.md)")
    p.add_argument("--iters", type=int, help="iterations per throughput measurement (default 3; quick 2)")
    p.add_argument("--dt", type=float, default=defaults.PAPER["dt"], help="RK4 step [s]")
    p.add_argument("--no-baseline", action="store_true", help="skip the CasADi baseline")
    p.add_argument("--no-memory", action="store_true", help="skip the memory probes")
    p.add_argument("--no-converge", action="store_true", help="skip the W2 time-to-convergence runs")
    p.add_argument("--converge-max-b", type=int, default=256, help="largest B of the time-to-convergence runs")
    add_output_arguments(p, bar=False)  # one line per measurement on stdout (-q: none)
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    # checks that need no torch first: a bad argument answers at once
    if args.device not in ("cpu", "cuda") and not args.device.startswith("cuda:"):
        raise CLIError(f"--device: expected cpu or cuda, got {args.device!r}")
    if args.sizes and any(b < 1 for b in args.sizes):
        raise CLIError(f"--sizes: batch sizes must be positive, got {args.sizes}")
    if args.iters is not None and args.iters < 1:
        raise CLIError(f"--iters: must be >= 1, got {args.iters}")
    if not (args.dt > 0):
        raise CLIError(f"--dt: must be positive, got {args.dt}")
    if args.converge_max_b < 1:
        raise CLIError(f"--converge-max-b: must be >= 1, got {args.converge_max_b}")
    if args.json:
        check_output_file("--json", args.json)  # before the run, not after it
    import torch

    from ..atomic import atomic_write_json
    from ..studies.bench import SETTINGS, run_bench

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise CLIError("--device: cuda is not available on this machine; use --device cpu")
    if args.settings and any(s not in SETTINGS for s in args.settings):
        raise CLIError(f"--settings: unknown {[s for s in args.settings if s not in SETTINGS]}; choose from {list(SETTINGS)}")
    out = run_bench(quick=args.quick, device=args.device, sizes=args.sizes, settings=args.settings, dt=args.dt,
                    iters=args.iters, baseline=not args.no_baseline, converge=not args.no_converge,
                    memory=not args.no_memory, json_path=args.json, converge_max_b=args.converge_max_b,
                    log=(lambda s: None) if args.quiet else (lambda s: print(s, flush=True)))
    if args.json:
        atomic_write_json(args.json, out)
        print(f"wrote {args.json}")
    return 0
