"""The result files of ``torchplan bench`` (``experiments/results/bench_cpu*.json``) for the pages: their
loaders, row look-ups and the markdown tables of one run (also printed by ``experiments/bench.py``)."""
from __future__ import annotations

from ._results import load_result, path

#: the main benchmark run that README.md and docs/benchmarks.md quote
MAIN_RUN = "bench_cpu_kernel"
#: the short run after the kernel's last changes (the kernel setting at B = 1024 and 4096, to convergence)
AFTER_KERNEL_RUN = "bench_cpu_after_kernel"
#: the short runs of the section "Two cores"
THREADS_RUNS = ("bench_cpu_kernel_threads", "bench_cpu_kernel_threads2")


def run(name: str) -> dict:
    """``experiments/results/<name>.json`` (an error that names the file if it is missing)."""
    data = load_result(name)
    if data is None:
        raise FileNotFoundError(path(name + ".json"))
    return data


def main_run() -> dict:
    """The main benchmark run (:data:`MAIN_RUN`)."""
    return run(MAIN_RUN)


def _w2(data: dict, setting: str, B: int) -> dict:
    return next(r for r in data["w2"] if r["setting"] == setting and r["B"] == B)


def _roll(data: dict, setting: str, B: int) -> dict:
    return next(r for r in data["breakdown"] if r["setting"] == setting and r["B"] == B)


def _w1(data: dict, setting: str = "kernel/variational") -> dict:
    return {r["mode"]: r for r in data["w1"] if r["setting"] == setting}


def _load_range(data: dict) -> str:
    """The 1-minute load average over the run's checkpoints, ``lo-hi`` to one decimal."""
    v = [r["load_average"][0] for r in data.get("load") or []]
    return f"{min(v):.1f}-{max(v):.1f}"


def _two_worker_ratio(data: dict, B: int = 4096) -> float:
    return _w2(data, "kernel/variational/2threads", B)["rate_wall"] / _w2(data, "kernel/variational", B)["rate_wall"]


def _rollout_speedup(data: dict, B: int = 4096) -> float:
    """One-worker rollout wall time / two-worker rollout wall time (the rollout alone)."""
    return _roll(data, "kernel/variational", B)["rollout_wall"] / _roll(data, "kernel/variational/2threads", B)["rollout_wall"]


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
