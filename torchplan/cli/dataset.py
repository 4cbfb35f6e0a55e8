"""``torchplan dataset``: sharded, resumable datasets of solved problems; ``--verify``."""
from __future__ import annotations

import time
from pathlib import Path

from .common import CLIError, add_executor_arguments, add_problem_arguments, configs_from_args

__all__ = ["add_parser", "cmd_dataset"]


def add_parser(sub) -> None:
    p = sub.add_parser("dataset", help="write a sharded warm-start dataset of solved problems (resumable)",
                       description="Sample and solve N problems, written as Parquet shards plus _meta.json; "
                                   "rerun the same command to resume or repair; --verify DIR checks a dataset.")
    p.add_argument("--n", type=int, help="number of problems")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--shard-size", type=int, default=256, help="problems per shard (one batch per T and shard)")
    p.add_argument("--out", help="dataset directory")
    p.add_argument("--verify", metavar="DIR", help="check the shards of DIR instead of writing (exit 1 if any is bad)")
    p.add_argument("--no-progress", action="store_true")
    add_problem_arguments(p)
    add_executor_arguments(p)
    p.set_defaults(func=cmd_dataset)


def cmd_dataset(args) -> int:
    from ..studies.dataset import DatasetSpec, LockedError, build, read_meta, verify

    if args.verify:
        if not Path(args.verify).is_dir():
            raise CLIError(f"--verify: {args.verify!r} is not a directory")
        problems = verify(args.verify)
        if problems:
            print(f"torchplan dataset --verify {args.verify}: {len(problems)} problem(s); rerun the writing "
                  "command to regenerate them:")
            for p in problems:
                print(f"  {p}")
            return 1
        meta = read_meta(args.verify)
        rows = sum(s["rows"] for s in meta["shards"].values())
        print(f"torchplan dataset --verify {args.verify}: OK, {meta['n_shards']} shards, {rows} rows")
        return 0
    if args.n is None or args.out is None:
        raise CLIError("--n and --out: required (or use --verify DIR)")
    if args.n <= 0 or args.shard_size <= 0:
        raise CLIError(f"--n/--shard-size: must be positive integers, got {args.n}, {args.shard_size}")
    if args.seed < 0:
        raise CLIError(f"--seed: must be >= 0, got {args.seed}")
    sampler, solver = configs_from_args(args)
    spec = DatasetSpec(sampler=sampler, solver=solver, seed=args.seed, n=args.n, shard_size=args.shard_size)
    t0 = time.perf_counter()
    try:
        meta = build(spec, args.out, executor=args.executor, address=args.address, threads=args.threads,
                     progress=not args.no_progress)
    except (LockedError, ValueError) as exc:
        raise CLIError(str(exc)) from None
    except OSError as exc:
        raise CLIError(f"--out: writing {args.out} failed ({exc.strerror or exc}); finished shards are intact "
                       "(check with --verify) and a rerun resumes") from None
    wall = time.perf_counter() - t0
    rows = sum(s["rows"] for s in meta["shards"].values())
    print(f"torchplan dataset: {args.out}: {spec.n_shards} shards, {rows} rows, {wall:.1f} s this run "
          f"({args.n / wall:.2f} problems/s)" if wall > 0 else "")
    return 0
