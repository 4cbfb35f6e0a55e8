"""Warm starts compared on held-out problems: the paper's lam0, the MLP, k nearest neighbours, the nearest solution.

Regenerates ``experiments/results/warmstart_compare.json`` (+ ``warmstart_compare_rows.parquet``, one row per
problem, start and cell) and the figure ``docs/figures/warmstart_compare.png``; with ``--train-step adaptive``
``warmstart_compare_adaptive_data.json`` (+ rows, figure) instead (``docs/montecarlo.md``, "Warm starts compared on
1,000 held-out problems"; the page's tables: ``python experiments/render_docs.py docs/montecarlo.md``).

Training data: ``torchplan dataset`` of ``--n-train`` problems of the Monte Carlo distribution (``SamplerConfig()``
defaults, seed 1), both modes, solved with each step rule, in ``--out/train_<rule>_<variant>`` (resumable, checked
with ``verify``); with ``--train-step same`` (default) a cell of the fixed rule looks up solutions of the fixed rule
and a cell of the adaptive rule those of the adaptive rule (``--train-step adaptive``: adaptive-rule solutions for
every cell).  Held-out: ``--n-test`` problems of the same distribution with seed 12345.  Same ``dt`` (default 5 s,
RK4, the half-step check off) for training and evaluation.  The five starts and the statistics of a cell:
``torchplan/studies/warmstart_cells.py``.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/warmstart_compare.py            # everything
    PYTHONPATH=$PWD python experiments/warmstart_compare.py --table [--compact]          # markdown of the result
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import RESULTS, pyplot, save_figure, setup, write_json  # noqa: E402

from torchplan.ship.batch import SolveConfig  # noqa: E402
from torchplan.studies import dataset as ds  # noqa: E402
from torchplan.studies.sampling import SamplerConfig, sample_problems  # noqa: E402
from torchplan.studies.warmstart_cells import compare_cell, pick_best  # noqa: E402

TRAIN_SEED, TEST_SEED = 1, 12345
#: RK4 at dt without the half-step check (the committed results predate the check), training and evaluation alike
DISCRETE = dict(discretisation_tol=float("inf"))
NAME = "warmstart_compare"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    ap.add_argument("--n-train", type=int, default=4000)
    ap.add_argument("--n-test", type=int, default=1000)
    ap.add_argument("--dt", type=float, default=5.0)
    ap.add_argument("--max-iter", type=int, default=500)
    ap.add_argument("--k", type=int, default=8, help="neighbours of the knn start")
    ap.add_argument("--epochs", type=int, default=2000)
    ap.add_argument("--out", default="runs/warmstart", help="folder of the training datasets")
    ap.add_argument("--train-step", choices=["same", "adaptive", "fixed"], default="same",
                    help="step rule of the training solves: same (each cell looks up solutions of its own rule) "
                         "or one rule for every cell")
    ap.add_argument("--name", default=None, help=f"result name (default: {NAME}, {NAME}_<rule>_data for one rule)")
    ap.add_argument("--table", action="store_true", help="print the markdown tables of the result file and exit")
    ap.add_argument("--compact", action="store_true", help="with --table: one row per cell, one column per start")
    ap.add_argument("--plot-only", action="store_true", help="redraw the figure from the result file and exit")
    args = ap.parse_args()
    args.name = args.name or (NAME if args.train_step == "same" else f"{NAME}_{args.train_step}_data")
    path = os.path.join(RESULTS, args.name + ".json")
    if args.table:
        sys.path.insert(0, os.path.join(ROOT, "docs"))
        from docblocks.montecarlo_warmstart import compact, markdown

        with open(path, encoding="utf-8") as fh:
            print((compact if args.compact else markdown)(json.load(fh)))
        return
    if not args.plot_only:
        run(args)
    with open(path, encoding="utf-8") as fh:
        plot(json.load(fh), args.name)


def run(args) -> None:
    """Build (or resume) the training datasets, then solve and write every cell."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    setup(1)
    test = sample_problems(SamplerConfig(), TEST_SEED, np.arange(args.n_test))
    config = dict(n_train=args.n_train, train_seed=TRAIN_SEED, n_test=args.n_test, test_seed=TEST_SEED,
                  sampler="SamplerConfig() defaults", dt=args.dt, max_iter=args.max_iter, tol=1e-6, k=args.k,
                  mlp=dict(hidden=64, layers=2, epochs=args.epochs, lr=3e-3, val_fraction=0.1, seed=0),
                  training_solver="both modes; step rule: see train_step", backend="auto (compile=True): kernel",
                  threads=1, train_step=args.train_step)
    cells, rows = [], []
    for variant in args.variants:
        tables, solvers, build_s = {}, {}, {}
        for data_step in (("fixed", "adaptive") if args.train_step == "same" else (args.train_step,)):
            solvers[data_step] = SolveConfig(variant=variant, modes=("single", "priority"), step=data_step, dt=args.dt,
                                             max_iter=args.max_iter, compile=True, **DISCRETE)
            spec = ds.DatasetSpec(sampler=SamplerConfig(), solver=solvers[data_step], seed=TRAIN_SEED, n=args.n_train,
                                  shard_size=1000)
            folder = os.path.join(args.out, f"train_{data_step}_{variant}")
            t0 = time.perf_counter()
            ds.build(spec, folder, progress=False)
            bad = ds.verify(folder)
            if bad:
                raise SystemExit(f"{folder}: {bad}")
            tables[data_step] = ds.read_dataset(folder)
            build_s[data_step] = time.perf_counter() - t0
        for mode in ("single", "priority"):
            for step in ("fixed", "adaptive"):
                data_step = step if args.train_step == "same" else args.train_step
                cell, table = compare_cell(tables[data_step], test, mode=mode, step=step,
                                           train_solver=solvers[data_step], data_step=data_step, k=args.k,
                                           epochs=args.epochs, seed=TEST_SEED, dataset_build_s=build_s[data_step])
                cells.append(cell)
                rows.append(table)
                print(f"{variant:10s} {mode:8s} {step:8s} (data: {data_step}) {cell['wall_s']:6.1f} s | "
                      + " | ".join(f"{n} {s['converged']} ev {s['evaluations'].get('median')}"
                                   for n, s in cell["starts"].items()), flush=True)
                write_json(args.name, dict(config=config, cells=cells, best=pick_best(cells)))
    pq.write_table(pa.concat_tables(rows), os.path.join(RESULTS, args.name + "_rows.parquet"), compression="zstd")


def plot(res, name=NAME):
    """Success (95 % Wilson) and median evaluations per start, one row of panels per variant."""
    plt = pyplot()
    variants = list(dict.fromkeys(c["variant"] for c in res["cells"]))
    fig, axes = plt.subplots(len(variants), 2, figsize=(12, 3.6 * len(variants)), squeeze=False)
    combos = [(s, m) for s in ("fixed", "adaptive") for m in ("single", "priority")]
    width = 0.8 / len(combos)
    for row, variant in zip(axes, variants):
        cells = {(c["step"], c["mode"]): c for c in res["cells"] if c["variant"] == variant}
        names = list(next(iter(cells.values()))["starts"])
        x = np.arange(len(names))
        for j, combo in enumerate(combos):
            if combo not in cells:
                continue
            st = cells[combo]["starts"]
            rate = np.array([st[n]["success_rate"] for n in names])
            lo = np.array([st[n]["wilson95"][0] for n in names])
            hi = np.array([st[n]["wilson95"][1] for n in names])
            med = np.array([st[n]["evaluations"].get("median", np.nan) for n in names])
            off = (j - (len(combos) - 1) / 2) * width
            row[0].bar(x + off, rate, width, yerr=[rate - lo, hi - rate], capsize=2, label=f"{combo[0]}, {combo[1]}")
            row[1].bar(x + off, med, width, label=f"{combo[0]}, {combo[1]}")
        for ax in row:
            ax.set_xticks(x, [n.replace("_", "\n") for n in names], fontsize=8)
            ax.grid(alpha=0.3, axis="y")
        row[0].set_ylabel("success rate [-] (95 % Wilson)"), row[0].set_ylim(0, 1.05)
        row[0].set_title(f"{variant}: converged (||e1|| <= 1e-6 m, {res['config']['max_iter']} iterations)")
        row[1].set_yscale("log"), row[1].set_ylabel("end-point evaluations, median [-]")
        row[1].set_title(f"{variant}: evaluations of the converged problems")
        row[0].legend(fontsize=7, loc="lower right")
    rule = res["config"].get("train_step", "adaptive")
    fig.suptitle("warm starts from solutions of " + ("the same step rule" if rule == "same" else f"the {rule} rule")
                 + f" ({res['config']['n_train']} training problems, {res['config']['n_test']} held out, "
                   f"dt = {res['config']['dt']:g} s)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, name)


if __name__ == "__main__":
    main()
