"""The ``torchplan bench`` suite's main run and its figure, docs/figures/bench_throughput.png.

Regenerates ``experiments/results/bench_cpu.json`` (``--json``; the main run quoted by docs/benchmarks.md is
``experiments/results/bench_cpu_kernel.json``: ``--json experiments/results/bench_cpu_kernel.json``, or
``python -m torchplan bench --iters 2 --json ...``) and the throughput figure of docs/benchmarks.md ("W2:
random ship problems, throughput"), and prints the run's tables.  The blocks of docs/benchmarks.md and
README.md's ``readme_speed`` come from the committed result files::

    PYTHONPATH=$PWD python experiments/bench.py                     # full CPU run (~30 min on 2 shared cores)
    PYTHONPATH=$PWD python experiments/bench.py --from-json experiments/results/bench_cpu_kernel.json   # figure only
    PYTHONPATH=$PWD python experiments/bench.py --quick --json /tmp/bench.json --figure /tmp/bench.png  # smoke run
    python experiments/render_docs.py docs/benchmarks.md README.md

The study: :func:`torchplan.studies.bench.run_bench`; the tables: ``docs/docblocks/_bench.py``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "docs")]


def plot_throughput(data: dict, *, ax=None, clock: str = "wall"):
    """Sample-iterations/s vs batch size (log-log), one line per setting, the baseline dashed."""
    import matplotlib.pyplot as plt

    fig = ax.figure if ax is not None else plt.figure(figsize=(7, 4.5))
    ax = ax or fig.add_subplot(111)
    settings = []
    for r in data["w2"]:
        if r["setting"] not in settings:
            settings.append(r["setting"])
    for s in settings:
        rows = sorted((r for r in data["w2"] if r["setting"] == s), key=lambda r: r["B"])
        ax.plot([r["B"] for r in rows], [r[f"rate_{clock}"] for r in rows], "o-", label=s)
    if data.get("baseline"):
        b = data["baseline"]["w2"][f"rate_{clock}"]
        ax.axhline(b, color="k", ls="--", label=f"CasADi per problem ({b:.0f}/s)")
        ax.axhline(30 * b, color="k", ls=":", label="target: 30x baseline")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("batch size B")
    ax.set_ylabel(f"sample-iterations / s ({clock} clock)")
    ax.set_title(f"W2 random ship problems, {data['machine']['device']}, 1 thread, float64")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from-json", help="plot and tabulate an existing result file instead of running")
    ap.add_argument("--json", default="experiments/results/bench_cpu.json")
    ap.add_argument("--figure", default="docs/figures/bench_throughput.png")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    from torchplan.atomic import atomic_savefig, atomic_write_json

    if args.from_json:
        with open(args.from_json, encoding="utf-8") as fh:
            data = json.load(fh)
    else:
        from torchplan.studies.bench import run_bench

        data = run_bench(quick=args.quick, device=args.device, log=lambda s: print(s, flush=True))
        atomic_write_json(args.json, data)
    import matplotlib

    matplotlib.use("Agg")
    from docblocks._bench import tables

    atomic_savefig(plot_throughput(data), args.figure, dpi=120)
    print(tables(data))
    print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
