"""``torchplan warmstart train|eval``: warm starts (a learned MLP, a nearest-neighbour lookup in a dataset)."""
from __future__ import annotations

import json
from pathlib import Path

from .common import CLIError, add_output_arguments, add_problem_arguments, check_output_file, configs_from_args, flag_message

__all__ = ["add_parser", "cmd_train", "cmd_eval"]


def add_parser(sub) -> None:
    p = sub.add_parser("warmstart", help="warm starts: train an MLP (x0, target, T) -> lam0; evaluate it or a "
                                         "nearest-neighbour lookup",
                       description="train: fit an MLP (x0, target, T) -> lam0 to a dataset's converged solutions; "
                                   "eval: solve held-out problems from a warm start (--method mlp, knn or nearest) "
                                   "and from the default lam0.")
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
    e = wsub.add_parser("eval", help="solve held-out problems from a warm start and from the default lam0",
                        description="Sample --n held-out problems, solve each from the default and from the "
                                    "warm start's lam0 (one mode, one batch) and report success with Wilson "
                                    "intervals, the paired success difference and the evaluations saved.  "
                                    "--method mlp: the model of warmstart train (--model FILE); knn: the inverse-"
                                    "distance weighted mean of the --k nearest solutions of the datasets given as "
                                    "--model (target relative to the start, T); nearest: the single nearest "
                                    "solution (k = 1); --first-order or --sensitivity move each neighbour's "
                                    "solution to the query's target.")
    e.add_argument("--method", choices=["auto", "mlp", "knn", "nearest"], default="auto",
                   help="warm start: the learned MLP, a k-nearest-neighbour lookup, or the nearest solution; auto: "
                        "mlp for a .pt model file, else nearest with --sensitivity (what measured best, "
                        "docs/sensitivity.md) (default: auto)")
    e.add_argument("--model", required=True, nargs="+", metavar="MODEL",
                   help="--method mlp: the model file written by warmstart train; knn/nearest: the dataset "
                        "directories (torchplan dataset) or results.parquet files to look the problems up in")
    e.add_argument("--k", type=int, default=8, help="neighbours of --method knn")
    e.add_argument("--first-order", action="store_true",
                   help="knn/nearest: move each neighbour's solution by a Gauss-Newton step from its end-point "
                        "Jacobian (computed once per dataset row)")
    e.add_argument("--sensitivity", action="store_true",
                   help="knn/nearest: move each neighbour's solution by its plan's sensitivity dlam*/d target "
                        "(in priority mode the prioritised one; docs/sensitivity.md): read from a dataset written with "
                        "`torchplan dataset --sensitivity`, else computed once per dataset row")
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


def _read_tables(paths, flag: str = "--data"):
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
            raise CLIError(f"{flag}: {p} is neither a dataset directory nor a Parquet file")
    from ..ship.batch import upgrade_table

    return pa.concat_tables([upgrade_table(t) for t in tables])  # older tables lack saturation, basis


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
    if args.method == "auto":  # a model file: the MLP; datasets: the nearest plan moved by its sensitivity
        args.method = "mlp" if len(args.model) == 1 and str(args.model[0]).endswith(".pt") else "nearest"
        args.sensitivity = args.sensitivity or (args.method == "nearest" and not args.first_order)
    if args.method == "mlp" and len(args.model) != 1:
        raise CLIError(f"--model: --method mlp takes one model file, got {len(args.model)} paths")
    if args.method == "mlp" and args.first_order:
        raise CLIError("--first-order: only with --method knn or nearest")
    if args.method == "mlp" and args.sensitivity:
        raise CLIError("--sensitivity: only with --method knn or nearest")
    if args.first_order and args.sensitivity:
        raise CLIError("--sensitivity: two corrections of the neighbour's solution; give --first-order or --sensitivity")
    if args.k < 1:
        raise CLIError(f"--k: must be >= 1, got {args.k}")
    sampler, solver = configs_from_args(args)
    if args.json:
        check_output_file("--json", args.json)
    try:
        if args.method == "mlp":
            model, cfg = load_model(args.model[0])
        else:
            from ..studies.warmstart import NearestNeighbourWarmStart

            k = 1 if args.method == "nearest" else args.k
            model = NearestNeighbourWarmStart.from_table(_read_tables(args.model, "--model"), mode=args.mode, k=k,
                                                         first_order=args.first_order, solver=solver,
                                                         sensitivity=args.sensitivity)
            cfg = dict(method=args.method, data=[str(p) for p in args.model], k=k, first_order=args.first_order,
                       sensitivity=args.sensitivity, rows=len(model))
        cfg["method"] = args.method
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
