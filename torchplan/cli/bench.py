"""``torchplan bench``: throughput against the CasADi baseline (``docs/benchmarks.md``)."""
from __future__ import annotations

import sys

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
    t = p.add_argument_group("time to solution (--tts)", "the step rules against CasADi + IPOPT on the same Monte Carlo "
                             "problems, solved to the end (docs/benchmarks.md, \"Time to solution\"); runs instead of W1/W2")
    t.add_argument("--tts", action="store_true", help="run the time-to-solution table only: the adaptive, priority and fixed "
                   "rules on --tts-batch problems at once, IPOPT (multiple shooting) one problem after another on --tts-ipopt of them")
    t.add_argument("--tts-batch", type=int, default=1024, metavar="B", help="problems of the torchplan batch")
    t.add_argument("--tts-ipopt", type=int, default=48, metavar="N", help="problems IPOPT solves (0: none; casadi missing: none, with a message)")
    t.add_argument("--tts-dt", type=float, default=5.0, metavar="S", help="RK4 step [s] (the Monte Carlo studies' step)")
    t.add_argument("--tts-seed", type=int, default=2026, metavar="S", help="seed of the problems (SamplerConfig())")
    t.add_argument("--tts-rules", nargs="+", metavar="RULE", help="subset of the rules: adaptive priority fixed")
    t.add_argument("--tts-no-jit", action="store_true", help="run IPOPT's NLP in CasADi's virtual machine (no C compiler)")
    t.add_argument("--notes", help="free text stored in the JSON (--tts), e.g. what else ran on the machine")
    add_output_arguments(p, bar=False)  # one line per measurement on stdout (-q: none)
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    if args.tts:
        return _cmd_tts(args)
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


def _cmd_tts(args) -> int:
    if args.tts_batch < 1:
        raise CLIError(f"--tts-batch: must be >= 1, got {args.tts_batch}")
    if not 0 <= args.tts_ipopt <= args.tts_batch:
        raise CLIError(f"--tts-ipopt: must be in 0..--tts-batch ({args.tts_batch}), got {args.tts_ipopt}")
    if not (args.tts_dt > 0 and args.tts_dt < float("inf")):
        raise CLIError(f"--tts-dt: must be a positive step [s], got {args.tts_dt}")
    if args.tts_seed < 0:
        raise CLIError(f"--tts-seed: must be >= 0, got {args.tts_seed}")
    if args.device != "cpu":
        raise CLIError(f"--device: --tts runs on the CPU only, got {args.device!r}")
    rules = args.tts_rules or ["adaptive", "priority", "fixed"]
    bad = [r for r in rules if r not in ("adaptive", "priority", "fixed")]
    if bad or len(set(rules)) != len(rules):
        raise CLIError(f"--tts-rules: expected distinct names of adaptive priority fixed, got {rules}")
    if args.json:
        check_output_file("--json", args.json)
    from ..atomic import atomic_write_json
    from ..studies.bench_tts import run_tts, tts_table

    out = run_tts(batch=args.tts_batch, ipopt=args.tts_ipopt, seed=args.tts_seed, dt=args.tts_dt, rules=tuple(rules),
                  jit=not args.tts_no_jit, notes=args.notes, json_path=args.json,
                  log=(lambda s: None) if args.quiet else (lambda s: print(s, flush=True)))
    if out["ipopt_missing"]:
        print(f"torchplan bench: {out['ipopt_missing']}", file=sys.stderr)
    print(tts_table(out))
    if args.json:
        atomic_write_json(args.json, out)
        print(f"wrote {args.json}")
    return 0
