"""``torchplan warmstart train|eval``: the learned warm start."""
from __future__ import annotations

import json
from pathlib import Path

from .common import CLIError, add_output_arguments, add_problem_arguments, check_output_file, configs_from_args, flag_message

__all__ = ["add_parser", "cmd_train", "cmd_eval"]


def add_parser(sub) -> None:
    p = sub.add_parser("warmstart", help="learned warm start: train an MLP (x0, target, T) -> lam0, evaluate it",
                       description="train: fit an MLP (x0, target, T) -> lam0 to a dataset's converged solutions; "
                                   "eval: solve held-out problems from the learned and the default lam0.")
    wsub = p.add_subparsers(dest="warmstart_command", metavar="{train,eval}")
    wsub.required = True
    t = wsub.add_parser("train", help="fit the MLP to a dataset's converged solutions",
                        description="Fit the warm-start MLP (x0, target, T) -> lam0 to the converged rows of one "
                                    "or more datasets and save it to --out.")
    t.add_argument("--data", required=True, nargs="+", help="dataset directories (torchplan dataset) or results.parquet files")
    t.add_argument("--out", required=True, help="model file (.pt)")
    t.add_argument("--mode", choices=["single", "priority"], default="priority", help="which solutions to learn")
    t.add_argument("--hidden", type=int, default=64, help="hidden units per layer")
    t.add_argument("--layers", type=int, default=2, help="hidden layers")
    t.add_argument("--epochs", type=int, default=2000, help="full-batch Adam steps")
    t.add_argument("--lr", type=float, default=3e-3, help="Adam learning rate")
    t.add_argument("--val-fraction", type=float, default=0.1, help="share of rows held out for validation")
    t.add_argument("--seed", type=int, default=0, help="seed of the split and the initial weights")
    add_output_arguments(t, bar=False)
    t.set_defaults(func=cmd_train)
    e = wsub.add_parser("eval", help="solve held-out problems from the learned and the default lam0",
                        description="Sample --n held-out problems, solve each from the default and from the "
                                    "learned lam0 (one mode) and report iterations saved.")
    e.add_argument("--model", required=True, help="model file written by warmstart train")
    e.add_argument("--n", type=int, default=64, help="held-out problems")
    e.add_argument("--seed", type=int, default=12345, help="sampler seed of the held-out problems (not the training seed)")
    e.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    add_problem_arguments(e)
    add_output_arguments(e, bar=False)
    e.set_defaults(func=cmd_eval, mode="priority")
    for a in e._actions:  # eval solves one mode
        if a.dest == "mode":
            a.choices, a.default = ["single", "priority"], "priority"
            a.help = "single: end-point task alone; priority: end point > rudder energy"


def _read_tables(paths):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ..studies.dataset import meta_path, read_dataset

    tables = []
    for p in paths:
        p = Path(p)
        if p.is_dir() and meta_path(p) is not None:
            tables.append(read_dataset(p))
        elif p.is_dir() and (p / "results.parquet").exists():
            tables.append(pq.read_table(p / "results.parquet"))
        elif p.is_file():
            tables.append(pq.read_table(p))
        else:
            raise ValueError(f"data: {p} is neither a dataset directory nor a Parquet file")
    return pa.concat_tables(tables)


def cmd_train(args) -> int:
    for flag, v in (("--hidden", args.hidden), ("--layers", args.layers), ("--epochs", args.epochs)):
        if v < 1:
            raise CLIError(f"{flag}: must be >= 1, got {v}")
    check_output_file("--out", args.out)  # before the training, not after it
    import torch

    from ..studies.warmstart import save_model, train, training_data

    torch.set_num_threads(1)
    try:
        z, lam = training_data(_read_tables(args.data), mode=args.mode)
        res = train(z, lam, hidden=args.hidden, layers=args.layers, epochs=args.epochs, lr=args.lr,
                    val_fraction=args.val_fraction, seed=args.seed)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    cfg = dict(data=[str(p) for p in args.data], mode=args.mode, hidden=args.hidden, layers=args.layers,
               epochs=args.epochs, lr=args.lr, seed=args.seed, n_train=res.n_train, n_val=res.n_val,
               loss_first=res.loss[0], loss_last=res.loss[-1], val_loss_last=res.val_loss[-1])
    save_model(res.model, args.out, config=cfg)
    print(f"torchplan warmstart train: {res.n_train} train / {res.n_val} validation rows, {args.epochs} epochs, "
          f"loss {res.loss[0]:.4g} -> {res.loss[-1]:.4g}, validation {res.val_loss[-1]:.4g} "
          f"(standardised MSE), {res.wall_time:.1f} s; wrote {args.out}")
    return 0


def cmd_eval(args) -> int:
    import torch

    from ..studies.sampling import sample_problems
    from ..studies.warmstart import eval_markdown, evaluate, load_model

    torch.set_num_threads(1)
    if args.n <= 0:
        raise CLIError(f"--n: must be positive, got {args.n}")
    sampler, solver = configs_from_args(args)
    if args.json:
        check_output_file("--json", args.json)
    try:
        model, cfg = load_model(args.model)
        problems = sample_problems(sampler, args.seed, range(args.n))
        report = evaluate(model, problems, solver, mode=args.mode, seed=args.seed)
    except ValueError as exc:
        raise CLIError(flag_message(exc)) from None
    print(eval_markdown(report))
    if args.json:
        from ..atomic import atomic_write_text

        rep = {k: v for k, v in report.items() if k != "table"}
        rep["model_config"] = cfg
        atomic_write_text(args.json, json.dumps(rep, indent=1))
    return 0
