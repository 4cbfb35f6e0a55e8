"""``torchplan montecarlo``: a Monte Carlo convergence study over random ship problems."""
from __future__ import annotations

import json
from pathlib import Path

from .common import (CLIError, add_executor_arguments, add_output_arguments, add_problem_arguments, check_output_dir,
                     configs_from_args, logger)
from .dataset import build_shards, check_seed_and_threads

__all__ = ["add_parser", "cmd_montecarlo"]


def add_parser(sub) -> None:
    p = sub.add_parser("montecarlo", help="Monte Carlo convergence study over random ship problems",
                       description="Sample N problems (see docs/montecarlo.md), solve them in batches and write "
                                   "results.parquet, summary.json, summary.md and figures into --out.  Warns "
                                   "about a mode in which no problem converged.")
    p.add_argument("--n", type=int, required=True, help="number of problems")
    p.add_argument("--seed", type=int, default=0, help="sampler seed")
    p.add_argument("--batch-size", type=int, default=256,
                   help="problems per batch/shard; every mode of a problem is in its batch (B = batch-size x modes)")
    p.add_argument("--out", required=True, help="output folder (resumes: finished batches are kept)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    add_problem_arguments(p)
    add_executor_arguments(p)
    add_output_arguments(p)
    p.set_defaults(func=cmd_montecarlo)


def cmd_montecarlo(args) -> int:
    if args.n <= 0:
        raise CLIError(f"--n: must be a positive integer, got {args.n}")
    if args.batch_size <= 0:
        raise CLIError(f"--batch-size: must be a positive integer, got {args.batch_size}")
    check_seed_and_threads(args)
    sampler, solver = configs_from_args(args)

    import pyarrow.parquet as pq

    from ..atomic import atomic_write, atomic_write_text
    from ..studies import dataset as ds
    from ..studies.montecarlo import plot_study, summarize, summary_markdown

    out = Path(args.out)
    spec = ds.DatasetSpec(sampler=sampler, solver=solver, seed=args.seed, n=args.n, shard_size=args.batch_size)
    check_output_dir("--out", out)
    meta, solved, wall = build_shards(
        spec, out / "shards", args,
        lambda exc: f"--out: writing {out} failed ({exc.strerror or exc}); rerunning the same command "
                    "resumes from the finished batches")
    if not solved:
        logger.info(f"nothing to solve: all {spec.n_shards} batches in {out / 'shards'} were already complete; "
                    "rewriting the summary")
    table = ds.read_dataset(out / "shards")
    atomic_write(out / "results.parquet", lambda tmp: pq.write_table(table, tmp))
    summary = summarize(table)
    for mode, s in summary.items():
        if s["n"] and s["converged"] == 0:
            logger.warning(f"mode {mode}: none of the {s['n']} problems converged; check the problem "
                           "distribution, --max-iter and --tol")
    solve_time = sum(s["wall_time"] for s in meta["shards"].values())
    config = dict(spec.to_dict(), executor=args.executor, wall_time_this_run=wall, solve_time_all_shards=solve_time)
    atomic_write_text(out / "summary.json", json.dumps(dict(config=config, modes=summary), indent=1))
    atomic_write_text(out / "summary.md", summary_markdown(summary, config=config))
    figs = [] if args.no_plots else plot_study(table, out)
    print(summary_markdown(summary))
    print(f"wrote {out / 'results.parquet'} ({table.num_rows} rows), summary.json, summary.md"
          + (f", {len(figs)} figures" if figs else ""))
    return 0
