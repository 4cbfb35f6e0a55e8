"""``torchplan dataset``: sharded, resumable datasets of solved problems; ``--verify``."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from .common import (CLIError, add_executor_arguments, add_output_arguments, add_problem_arguments, check_output_dir,
                     configs_from_args, flag_message, log_compiling, logger, progress_enabled)

__all__ = ["add_parser", "cmd_dataset", "check_seed_and_threads", "build_shards"]


def add_parser(sub) -> None:
    p = sub.add_parser("dataset", help="write a sharded warm-start dataset of solved problems (resumable)",
                       description="Sample and solve N problems, written as Parquet shards plus an index (_meta.json); "
                                   "rerun the same command to resume or repair; --verify DIR checks a dataset "
                                   "(exit 1 if a shard is bad).  Warns about shards in which nothing converged.")
    p.add_argument("--n", type=int, help="number of problems")
    p.add_argument("--seed", type=int, default=0, help="sampler seed")
    p.add_argument("--shard-size", type=int, default=256, help="problems per shard (one batch per T and shard)")
    p.add_argument("--out", help="dataset folder (created if missing)")
    p.add_argument("--verify", metavar="DIR", help="check the shards of DIR instead of writing (exit 1 if any is bad)")
    p.add_argument("--sensitivity", dest="store_sensitivity", action="store_true",
                   help="also store each converged plan's sensitivity dlam*/d target (column 'sensitivity', "
                        "docs/sensitivity.md; in priority mode one more evaluation per plan), which "
                        "`torchplan warmstart eval --sensitivity` then reads instead of re-solving every row")
    add_problem_arguments(p)
    add_executor_arguments(p)
    add_output_arguments(p)
    p.set_defaults(func=cmd_dataset)


def _verify(folder) -> int:
    from ..studies.dataset import read_meta, verify

    if not Path(folder).is_dir():
        raise CLIError(f"--verify: {folder!r} is not a directory")
    problems = verify(folder)
    if problems:
        print(f"torchplan dataset --verify {folder}: {len(problems)} problem(s); rerun the writing "
              "command to regenerate them:")
        for p in problems:
            print(f"  {p}")
        return 1
    meta = read_meta(folder)
    rows = sum(s["rows"] for s in meta["shards"].values())
    print(f"torchplan dataset --verify {folder}: OK, {meta['n_shards']} shards, {rows} rows")
    return 0


def solved_this_run(before: dict | None, after: dict) -> list[int]:
    """Shards whose index record a run wrote (``before``/``after``: the index before and after it)."""
    old = {} if before is None or before.get("config") != after.get("config") else before["shards"]
    return sorted(int(k) for k, rec in after["shards"].items()
                  if old.get(k) != rec and rec.get("converged") is not None)  # adopted shards: converged None


def warn_unconverged(meta: dict, shards) -> None:
    """One warning per shard of ``shards`` in which no solve converged."""
    for k in shards:
        rec = meta["shards"][str(k)]
        if rec.get("converged") == 0:
            logger.warning(f"shard {k}: none of its {rec['rows']} solves converged; check the problem "
                           "distribution, --max-iter and --tol")


def check_seed_and_threads(args) -> None:
    """``--seed >= 0`` and ``--threads >= 1`` (the commands that sample and solve shards)."""
    if args.seed < 0:
        raise CLIError(f"--seed: must be >= 0, got {args.seed}")
    if args.threads < 1:
        raise CLIError(f"--threads: must be >= 1, got {args.threads}")


def build_shards(spec, folder, args, write_failed):
    """Write (or resume) the shards of ``spec`` into ``folder`` with the executor flags of ``args``.

    Returns ``(meta, solved, wall)``: the index, the shards this run solved (:func:`solved_this_run`)
    and the seconds it took.  A locked folder or a bad setting raises ``CLIError`` naming the flag;
    an ``OSError`` raises ``CLIError(write_failed(exc))``.
    """
    from ..studies.dataset import LockedError, build, read_meta

    check_output_dir("--out", folder)
    before = read_meta(folder)
    log_compiling(spec.solver)
    t0 = time.perf_counter()
    try:
        meta = build(spec, folder, executor=args.executor, address=args.address, threads=args.threads,
                     progress=progress_enabled(args))
    except (LockedError, ValueError) as exc:
        raise CLIError(flag_message(exc)) from None
    except OSError as exc:
        raise CLIError(write_failed(exc)) from None
    return meta, solved_this_run(before, meta), time.perf_counter() - t0


def _kept_shards(folder) -> int:
    from ..studies.dataset import read_meta

    try:
        return len(read_meta(folder)["shards"])
    except Exception:  # noqa: BLE001 - the index itself may be what failed
        return 0


def cmd_dataset(args) -> int:
    if args.verify:
        return _verify(args.verify)
    if args.n is None or args.out is None:
        raise CLIError("--n and --out: required (or use --verify DIR)")
    if args.n <= 0 or args.shard_size <= 0:
        raise CLIError(f"--n/--shard-size: must be positive integers, got {args.n}, {args.shard_size}")
    check_seed_and_threads(args)
    sampler, solver = configs_from_args(args)
    if args.store_sensitivity:
        solver = dataclasses.replace(solver, sensitivity=True)
    from ..studies.dataset import DatasetSpec

    spec = DatasetSpec(sampler=sampler, solver=solver, seed=args.seed, n=args.n, shard_size=args.shard_size)
    meta, solved, wall = build_shards(
        spec, args.out, args,
        lambda exc: f"--out: writing {args.out} failed ({exc.strerror or exc}); {_kept_shards(args.out)} finished "
                    "shard(s) are intact (check with --verify) and rerunning the same command resumes")
    rows = sum(s["rows"] for s in meta["shards"].values())
    warn_unconverged(meta, solved)
    if solved and all(meta["shards"][str(k)].get("converged") == 0 for k in solved) and len(solved) > 1:
        logger.warning(f"no solve converged in any of the {len(solved)} shards written")
    if not solved:
        print(f"torchplan dataset: {args.out}: nothing to do, all {spec.n_shards} shards ({rows} rows) were "
              f"already complete ({wall:.1f} s to check)")
        return 0
    problems = sum(spec.rows_of_shard(k) for k in solved) // len(spec.solver.modes)
    rate = f" ({problems / wall:.2f} problems/s)" if wall > 0 else ""
    print(f"torchplan dataset: {args.out}: {spec.n_shards} shards, {rows} rows; solved {len(solved)} shard(s), "
          f"{problems} problems in {wall:.1f} s this run{rate}")
    return 0
