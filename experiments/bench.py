"""Run the torchplan benchmark suite and draw docs/figures/bench_throughput.png.

    PYTHONPATH=$PWD python experiments/bench.py                     # full CPU run (~30 min on 2 shared cores)
    PYTHONPATH=$PWD python experiments/bench.py --from-json experiments/results/bench_cpu.json   # plot only
    PYTHONPATH=$PWD python experiments/bench.py --quick            # smoke run
    PYTHONPATH=$PWD python experiments/bench.py --doc              # README + docs/benchmarks.md blocks from bench_cpu_kernel.json

Writes experiments/results/bench_cpu.json (all figures, machine, config),
the log-log throughput plot and prints the markdown tables used in
docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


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


def table_w1(data: dict) -> str:
    """W1: the paper problem alone, every setting against the CasADi baseline."""
    out = ["| setting | mode | iterations | wall [s] | CPU [s] | wall / baseline | CPU / baseline |", "|---|---|---|---|---|---|---|"]
    base = data.get("baseline")
    if base:
        for mode, b in base["w1"].items():
            out.append(f"| CasADi (baseline) | {mode} | {b['iterations']} | {b['wall']:.2f} | {b['cpu']:.2f} | 1 | 1 |")
    for r in data["w1"]:
        ex = " (extrapolated)" if r["extrapolated"] else ""
        out.append(f"| {r['setting']} | {r['mode']} | {r['iterations']}{ex} | {r['wall']:.2f} | {r['cpu']:.2f} | "
                   f"{r.get('ratio_wall', float('nan')):.2f} | {r.get('ratio_cpu', float('nan')):.2f} |")
    return "\n".join(out)


def table_w2(data: dict) -> str:
    """W2: throughput of random ship problems against the baseline's per-problem rate."""
    out = ["| setting | B | sample-it/s (wall) | sample-it/s (CPU) | x baseline (wall) | x baseline (CPU) "
           "| x baseline, last evaluation counted (wall / CPU) |", "|---|---|---|---|---|---|---|"]
    base = data.get("baseline")
    if base:
        b = base["w2"]
        out.append(f"| CasADi (baseline) | per problem | {b['rate_wall']:.0f} | {b['rate_cpu']:.0f} | 1 | 1 | 1 / 1 |")
    nan = float("nan")
    for r in sorted(data["w2"], key=lambda r: (r["setting"], r["B"])):
        out.append(f"| {r['setting']} | {r['B']} | {r['rate_wall']:.1f} | {r['rate_cpu']:.1f} | "
                   f"{r.get('ratio_wall', nan):.3f} | {r.get('ratio_cpu', nan):.3f} | "
                   f"{r.get('ratio_wall_whole', nan):.3f} / {r.get('ratio_cpu_whole', nan):.3f} |")
    return "\n".join(out)


def table_converge(data: dict) -> str:
    out = ["| setting | B | wall [s] | CPU [s] | converged | mean / max iterations | baseline estimate wall [s] | speed-up (wall / CPU) |",
           "|---|---|---|---|---|---|---|---|"]
    for r in data.get("converge") or []:
        out.append(f"| {r['setting']} | {r['B']} | {r['wall']:.1f} | {r['cpu']:.1f} | {r['converged_fraction']:.0%} | "
                   f"{r['iterations_mean']:.0f} / {r['iterations_max']} | {r.get('baseline_wall_estimate', float('nan')):.1f} | "
                   f"{r.get('speedup_wall', float('nan')):.2f} / {r.get('speedup_cpu', float('nan')):.2f} |")
    return "\n".join(out)


def table_breakdown(data: dict) -> str:
    out = ["| setting | B | rollout + sensitivity [ms CPU] | whole iteration [ms CPU] | integration share |", "|---|---|---|---|---|"]
    for r in data.get("breakdown") or []:
        out.append(f"| {r['setting']} | {r['B']} | {r['rollout_cpu'] * 1e3:.2f} | {r['iteration_cpu'] * 1e3:.2f} | "
                   f"{r['rollout_share_cpu']:.0%} |")
    return "\n".join(out)


def table_compile(data: dict) -> str:
    out = ["| setting | first call | wall [s] | CPU [s] |", "|---|---|---|---|"]
    for s, rows in (data.get("compile") or {}).items():
        for label, r in rows.items():
            if "wall" in r:
                out.append(f"| {s} | {label} | {r['wall']:.2f} | {r.get('cpu', float('nan')):.2f} |")
    return "\n".join(out)


def table_load(data: dict) -> str:
    out = ["| section done | minutes into the run | uptime |", "|---|---|---|"]
    for r in data.get("load") or []:
        out.append(f"| {r['section']} | {r['time'] / 60:.1f} | `{r['uptime']}` |")
    return "\n".join(out)


def table_memory(data: dict) -> str:
    out = ["| setting | B | peak memory per sample [KiB] | method |", "|---|---|---|---|"]
    for r in data.get("memory") or []:
        v = r.get("bytes_per_sample")
        out.append(f"| {r['setting']} | {r['B']} | {'n/a' if v is None else f'{v / 1024:.1f}'} | {r.get('method', r.get('error', ''))} |")
    return "\n".join(out)


def tables(data: dict) -> str:
    """Every table of a ``torchplan bench`` result (the sections that the result has)."""
    parts = [table_w1(data), table_w2(data)]
    for key, fn in (("converge", table_converge), ("breakdown", table_breakdown), ("compile", table_compile),
                    ("load", table_load), ("memory", table_memory)):
        if data.get(key):
            parts.append(fn(data))
    return "\n\n".join(parts)


def readme_speed(data: dict) -> str:
    """README's sentence on the speed of the paper problem and of a large batch (from the main run)."""
    w1 = {r["mode"]: r for r in data["w1"] if r["setting"] == "kernel/variational"}
    big = max((r for r in data["w2"] if r["setting"] == "kernel/variational"), key=lambda r: r["B"])
    s, p = w1["single"], w1["priority"]
    lo = lambda k: min(s[k], p[k])  # noqa: E731
    hi = lambda k: max(s[k], p[k])  # noqa: E731
    return (f"On a 2-core CPU the paper problem ({s['iterations']} iterations) takes {s['wall']:.2f} s (single task) / {p['wall']:.2f} s (task priority)\n"
            f"wall time once the kernel is built, {lo('ratio_wall'):.2f}–{hi('ratio_wall'):.2f}x the wall time "
            f"({lo('ratio_cpu'):.2f}–{hi('ratio_cpu'):.2f}x the CPU time) of a JIT-compiled CasADi loop of the same\n"
            f"algorithm, and a batch of {big['B']:,} problems runs {big['ratio_wall']:.1f}x ({big['ratio_cpu']:.1f}x CPU) "
            f"faster per problem than that loop\n"
            f"([docs/benchmarks.md](docs/benchmarks.md), `experiments/results/bench_cpu_kernel.json`).")


MAIN_RUN = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "bench_cpu_kernel.json")


def main_run() -> dict:
    """The main benchmark run that README.md and docs/benchmarks.md quote."""
    with open(MAIN_RUN, encoding="utf-8") as fh:
        return json.load(fh)


def doc_readme_speed():
    print(readme_speed(main_run()))


def doc_w1():
    print(table_w1(main_run()))


def doc_w2():
    print(table_w2(main_run()))


def doc_converge():
    print(table_converge(main_run()))


def doc_breakdown():
    print(table_breakdown(main_run()))


def doc_memory():
    print(table_memory(main_run()))


def doc_load():
    print(table_load(main_run()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from-json", help="plot and tabulate an existing result file instead of running")
    ap.add_argument("--json", default="experiments/results/bench_cpu.json")
    ap.add_argument("--figure", default="docs/figures/bench_throughput.png")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--doc", action="store_true", help="rewrite the generated blocks of README.md and docs/benchmarks.md "
                                                       "from experiments/results/bench_cpu_kernel.json and exit")
    args = ap.parse_args(argv)
    if args.doc:
        from _common import fill_docs

        print(", ".join(fill_docs("bench", globals())))
        return 0
    if args.from_json:
        with open(args.from_json, encoding="utf-8") as fh:
            data = json.load(fh)
    else:
        from torchplan.atomic import atomic_write_json as _write_json
        from torchplan.studies.bench import run_bench

        data = run_bench(quick=args.quick, device=args.device, log=lambda s: print(s, flush=True))
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        _write_json(args.json, data)
    import matplotlib

    matplotlib.use("Agg")
    fig = plot_throughput(data)
    os.makedirs(os.path.dirname(args.figure) or ".", exist_ok=True)
    tmp = args.figure + ".tmp.png"
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, args.figure)
    print(tables(data))
    print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
