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


def readme_speed_now(b1: dict, after: dict, tts: dict) -> str:
    """The README's speed paragraph: the paper case at B = 1 (``overhead_b1.json``, the last tree), the batch to
    convergence against CasADi (``bench_cpu_after_kernel.json``) and the time to solution against IPOPT
    (``bench_tts.json``)."""
    last = b1["after_priority"]["rules"]
    conv = next(r for r in after["converge"] if r["B"] == 1024)
    rows = {r["solver"]: r for r in tts["rows"]}
    pr, ip = rows["torchplan priority"], next(r for k, r in rows.items() if k.startswith("IPOPT"))
    return (f"On a 2-core CPU (one thread) the paper problem (son-nomoto variant) takes {last['auto']['ms']:.1f} ms of CPU with the default "
            f"rule ({last['auto']['evaluations']} evaluations; the paper's fixed rule: {last['fixed']['ms']:.1f} ms for "
            f"its {last['fixed']['evaluations']}), `experiments/results/overhead_b1.json`;\n"
            f"1,024 random problems converge with the fixed rule {conv['speedup_cpu']:.1f}x faster per core than a "
            f"JIT-compiled CasADi loop of the same algorithm (`experiments/results/bench_cpu_after_kernel.json`); and on "
            f"{pr['problems']:,} Monte Carlo problems\nthe default rule solves {pr['share']:.0%} at "
            f"{pr['problems_per_cpu_s']:.0f} problems per CPU second, {pr['rate_ratio_cpu']:,.0f}x the rate of CasADi + "
            f"IPOPT (which solves {ip['solved']} of {ip['problems']}), its rudder energy within 1% of IPOPT's on "
            f"{pr['energy_share_within_1pct']:.0%} of the {pr['energy_n']} plans compared\n"
            f"(`experiments/results/bench_tts.json`; all in [docs/benchmarks.md](docs/benchmarks.md)).")


def speed_targets(b1: dict, after: dict, kernel: dict, cli: dict, tts: dict) -> str:
    """The speed targets (section "Targets", second table) against the files that measure them."""
    last, conv = b1["after_priority"]["rules"], next(r for r in after["converge"] if r["B"] == 1024)
    k4096 = next(r for r in kernel["rows"] if r["batch"] == 4096)["after"]
    pr = next(r for r in tts["rows"] if r["solver"] == "torchplan priority")
    met = lambda ok: "**met**" if ok else "missed"  # noqa: E731
    rows = [
        ("paper case, default rule, B = 1, in process, warm: <= 10 ms CPU", f"{last['auto']['ms']:.1f} ms",
         last["auto"]["ms"] <= 10, "overhead_b1.json"),
        ("the same, the paper's fixed rule: <= 60 ms", f"{last['fixed']['ms']:.1f} ms", last["fixed"]["ms"] <= 60,
         "overhead_b1.json"),
        ("`torchplan solve` from the shell, warm cache: <= import torch + 0.3 s",
         f"{cli['solve_minus_import_torch']:+.2f} s (against `import torch` + `gc.freeze()`: "
         f"{cli['solve_minus_import_torch_freeze']:+.2f} s)", cli["solve_minus_import_torch"] <= cli["target_s"],
         "cli_startup.json"),
        ("fixed rule, B = 1,024 to convergence: >= 25x CasADi per core", f"{conv['speedup_cpu']:.1f}x",
         conv["speedup_cpu"] >= 25, "bench_cpu_after_kernel.json"),
        ("kernel alone, B = 4096: >= 40,000 sample-iterations/s per core", f"{k4096['sample_iterations_per_s']:,.0f}",
         k4096["sample_iterations_per_s"] >= 40000, "kernel_speed.json"),
        ("default rule against IPOPT, B >= 1,024: >= 100x problems/s per core",
         f"{pr['rate_ratio_cpu']:,.0f}x, {pr['share']:.1%} solved, energy within 1% of IPOPT's on "
         f"{pr['energy_share_within_1pct']:.0%} of {pr['energy_n']}", pr["rate_ratio_cpu"] >= 100, "bench_tts.json"),
    ]
    out = ["| target | measured | status | file (`experiments/results/`) |", "|---|---|---|---|"]
    out += [f"| {t} | {m} | {met(ok)} | `{f}` |" for t, m, ok, f in rows]
    return "\n".join(out)


def doc_speed_targets():
    print(speed_targets(other_run("overhead_b1"), other_run(AFTER_KERNEL_RUN), other_run("kernel_speed"),
                        other_run("cli_startup"), other_run("bench_tts")))


def doc_readme_speed():
    print(readme_speed_now(other_run("overhead_b1"), other_run(AFTER_KERNEL_RUN), other_run("bench_tts")))


def doc_w1():
    print(table_w1(main_run()))


#: the short run after the kernel's last changes (the kernel setting at B = 1024 and 4096, to convergence)
AFTER_KERNEL_RUN = "bench_cpu_after_kernel"


def doc_after_kernel():
    data = other_run(AFTER_KERNEL_RUN)
    c = data["config"]
    conv = max(r["B"] for r in data["converge"])
    print(f"`torchplan bench --settings {' '.join(c['settings'])} --sizes {' '.join(map(str, c['sizes']))} "
          f"--converge-max-b {conv} --no-memory` (`experiments/results/{AFTER_KERNEL_RUN}.json`, "
          f"{data['total_time']:.0f} s, the paper's `{c.get('step', 'fixed')}` rule):\n")
    print(table_w2(data))
    print()
    print(table_converge(data))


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


THREADS_RUNS = ("bench_cpu_kernel_threads", "bench_cpu_kernel_threads2")


def other_run(name: str) -> dict:
    """``experiments/results/<name>.json`` (one of the short runs of the section "Two cores")."""
    with open(os.path.join(os.path.dirname(MAIN_RUN), name + ".json"), encoding="utf-8") as fh:
        return json.load(fh)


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


def baseline_sentence(data: dict) -> str:
    """The baseline's W2 rate in the main run (section "What is compared")."""
    b = data["baseline"]["w2"]
    its = sorted({m["iterations"] for m in data["baseline"]["w1"].values()})
    return ("* **baseline**: `torchplan.ship.baseline.CasadiShipPlanner`: one RK4 step as a CasADi `SX` function, "
            "`mapaccum` over the 750 steps, end point and `casadi.jacobian` of it as ONE `casadi.Function`, JIT-compiled "
            "to C, called per problem in a plain Python loop with the same task-priority update in NumPy "
            f"({' / '.join(str(i) for i in its)} iterations on the paper case, both modes, as torchplan).\n"
            f"  In this run it takes {1e3 / b['rate_cpu']:.1f} ms CPU per sample-iteration in W2 "
            f"({b['rate_cpu']:.0f} sample-iterations/s CPU, {b['rate_wall']:.0f}/s wall).\n"
            "  The previous run's result file was replaced by this one (it is in the git history, commit `c49a5d9`),\n"
            "  so its figures are not quoted here.")


def compile_second_run(data: dict, other: dict) -> str:
    """The sentence after the compile-cost table: cold and cached first calls of the second short run."""
    k = other["compile"]["kernel/variational"]
    cold = data["compile"]["kernel/variational"]["cold"]
    return (f"On an idle core the cold first call is the CPU figure, ~{cold['cpu']:.0f} s; under this\n"
            f"run's load ({_load_range(data)}) it took {cold['wall']:.1f} s of wall time.  The second short run measured\n"
            f"{k['cold']['wall']:.2f} s wall / {k['cold']['cpu']:.2f} s CPU cold and {k['cached']['wall']:.2f} s / "
            f"{k['cached']['cpu']:.2f} s cached\n"
            f"(`experiments/results/{THREADS_RUNS[0]}.json`).")


def table_threads(other: dict) -> str:
    """The table of the section "Two cores" from one short run (its own baseline)."""
    b = other["baseline"]["w2"]
    v = [r["load_average"][0] for r in other.get("load") or []]
    out = ["`kernel/variational/2threads` sets only the kernel's workers",
           "(`TORCHPLAN_KERNEL_THREADS=2`; torch stays on one thread).  The main run's",
           "2threads rows above, and a second short run",
           f"(`experiments/results/{THREADS_RUNS[0]}.json`, sizes "
           f"{' and '.join(str(x) for x in sorted({r['B'] for r in other['w2']}))},",
           f"{other['config']['iters']} updates, its own CasADi baseline: {b['rate_cpu']:.0f} sample-it/s CPU, "
           f"{b['rate_wall']:.0f} wall, load",
           f"average {min(v):.1f}-{max(v):.1f} throughout):", "",
           "| setting | B | sample-it/s (wall) | sample-it/s (CPU) | x baseline (wall / CPU) | rollout alone, wall [ms] |",
           "|---|---|---|---|---|---|"]
    for B in sorted({r["B"] for r in other["w2"]}, reverse=True):
        for s, label in (("kernel/variational", "1 worker"), ("kernel/variational/2threads", "2 workers")):
            r, ro = _w2(other, s, B), _roll(other, s, B)
            ms = ro["rollout_wall"] * 1e3
            x = lambda v: f"{v:.1f}" if v >= 10 else f"{v:.2f}"  # noqa: E731
            out.append(f"| {s} ({label}) | {B} | {r['rate_wall']:.0f} | {r['rate_cpu']:.0f} | "
                       f"{x(r['ratio_wall'])} / {x(r['ratio_cpu'])} | {ms:.0f} |" if ms >= 10 else
                       f"| {s} ({label}) | {B} | {r['rate_wall']:.0f} | {r['rate_cpu']:.0f} | "
                       f"{x(r['ratio_wall'])} / {x(r['ratio_cpu'])} | {ms:.1f} |")
    return "\n".join(out)


def threads_prose(data: dict, second: dict, third: dict) -> str:
    """The paragraph after the table of "Two cores": the main, second and third runs at B = 4096."""
    one, two = _w2(data, "kernel/variational", 4096), _w2(data, "kernel/variational/2threads", 4096)
    r2 = lambda d, s: _roll(d, s, 4096)["rollout_wall"] * 1e3  # noqa: E731
    w1 = _w1(third)
    t1, t2 = _w2(third, "kernel/variational", 4096), _w2(third, "kernel/variational/2threads", 4096)
    return (f"Main run (load {_load_range(data)}): {one['rate_wall']:.0f} (1 worker) vs {two['rate_wall']:.0f} "
            f"(2 workers) sample-it/s wall\n"
            f"at B = 4096, {_two_worker_ratio(data):.2f}x.  With no idle core on the machine, the\n"
            f"second worker brings nothing measurable: in the second run the rollout's wall time is\n"
            f"{r2(second, 'kernel/variational/2threads'):.0f} vs {r2(second, 'kernel/variational'):.0f} ms "
            f"({1 / _rollout_speedup(second):.2f}x of the time), the planner's rate "
            f"{_two_worker_ratio(data):.2f}-{_two_worker_ratio(second):.2f}x; the\n"
            f"2-core scaling target could not be measured here.  A third short run\n"
            f"(same command, `experiments/results/{THREADS_RUNS[1]}.json`), when\n"
            f"the load was {_load_range(third)}, read the same: {t2['rate_wall']:.0f} (2 workers) vs "
            f"{t1['rate_wall']:.0f}\n"
            f"(1 worker) sample-it/s wall at B = 4096 ({_two_worker_ratio(third):.2f}x), rollout alone "
            f"{r2(third, 'kernel/variational/2threads'):.0f} vs\n"
            f"{r2(third, 'kernel/variational'):.0f} ms wall ({_rollout_speedup(third):.2f}x faster); its W1 ratios were "
            f"{w1['single']['ratio_wall']:.2f}x / {w1['single']['ratio_cpu']:.2f}x (single,\n"
            f"wall / CPU) and {w1['priority']['ratio_wall']:.2f}x / {w1['priority']['ratio_cpu']:.2f}x (priority).")


def table_targets(data: dict, second: dict, third: dict) -> str:
    """The Targets table: each target against the main run (and the short runs where stated)."""
    w1, w1b = _w1(data), _w1(second)
    cold = data["compile"]["kernel/variational"]["cold"]
    cached = data["compile"]["kernel/variational"]["cached"]
    big = _w2(data, "kernel/variational", 4096)
    loads = [x["load_average"][0] for d in (data, second, third) for x in d["load"]]
    met = lambda ok: "**met**" if ok else "**missed**"  # noqa: E731
    w1_ok = max(w1[m][k] for m in w1 for k in ("ratio_wall", "ratio_cpu")) <= 1.0
    w2_ok = min(big["ratio_wall_whole"], big["ratio_cpu_whole"]) >= 30
    mem = next(r for r in data["memory"] if r["setting"] == "kernel/variational")
    return "\n".join([
        "| target | measured (main run unless stated) | status |",
        "|---|---|---|",
        f"| W1 paper problem, warm cache, <= 1.0x CasADi's time | {w1['single']['ratio_wall']:.2f}x wall / "
        f"{w1['single']['ratio_cpu']:.2f}x CPU (single), {w1['priority']['ratio_wall']:.2f}x / "
        f"{w1['priority']['ratio_cpu']:.2f}x (priority); second run {w1b['single']['ratio_wall']:.2f}x / "
        f"{w1b['single']['ratio_cpu']:.2f}x and {w1b['priority']['ratio_wall']:.2f}x / {w1b['priority']['ratio_cpu']:.2f}x "
        f"| {met(w1_ok)} |",
        f"| first-ever call incl. codegen + compile <= 5 s | {cold['cpu']:.2f} s CPU, {cold['wall']:.1f} s wall under load "
        f"{_load_range(data)} (cold cache); {cached['wall']:.2f} s wall cached | "
        + ("met in CPU time; not in wall time on this loaded machine" if cold["cpu"] <= 5 < cold["wall"]
           else met(cold["wall"] <= 5)) + " |",
        f"| W2 B = 4096, one thread, >= 30x CasADi sample-it/s | {big['ratio_wall']:.1f}x wall / {big['ratio_cpu']:.1f}x CPU "
        f"(k evaluations + updates, see W2); {big['ratio_wall_whole']:.1f}x / {big['ratio_cpu_whole']:.1f}x counting the "
        f"last evaluation too (the previous runs' timing) | {met(w2_ok)} with either timing |",
        f"| two cores >= 1.8x the one-thread rate | {_two_worker_ratio(data):.2f}x wall (main run), "
        f"{_two_worker_ratio(second):.2f}x (second run), {_two_worker_ratio(third):.2f}x (third run, load "
        f"{_load_range(third)}); rollout alone {_rollout_speedup(second):.2f}x / {_rollout_speedup(third):.2f}x | "
        f"**not measurable**: no idle core (load {min(loads):.0f}-{max(loads):.0f} on {data['machine']['cores']} cores) |",
        f"| <= 1 KiB per sample of kernel state, no per-step allocation | 288 B/sample allocated (outputs) + fixed 16 KiB "
        f"stack per worker; no allocation in the step loop (the RSS probe, {mem['bytes_per_sample'] / 1024:.1f} KiB/sample, "
        f"includes the planner's tensors, see \"Memory per sample\") | met |",
        "| GPU B = 65,536 >= 1e6 sample-it/s | no GPU was lent to this session | not measured; "
        "`experiments/bench_gpu.sh` ready |",
    ])


def doc_baseline():
    print(baseline_sentence(main_run()))


COMPILE_ROWS = (("kernel/variational", "cold", "cold (empty disk cache)"),
                ("kernel/variational", "cached", "cached (library on disk)"),
                ("kernel/variational", "in-process", "in-process, after the above"),
                ("fused+compile/variational", "B=1", "B = 1 (inductor's disk cache warm)"),
                ("fused+compile/variational", "B>=2", "B >= 2 (same)"))


def table_compile_doc(data: dict) -> str:
    """The compile-cost table of docs/benchmarks.md (the rows of ``compile`` it discusses, labelled)."""
    out = ["| setting | first call | wall [s] | CPU [s] |", "|---|---|---|---|"]
    for s, key, label in COMPILE_ROWS:
        r = data["compile"][s][key]
        cc = f" (compiler: {r['compiler_cpu']:.2f})" if r.get("compiler_cpu") else ""
        out.append(f"| {s} | {label} | {r['wall']:.2f} | {r['cpu']:.2f}{cc} |")
    return "\n".join(out)


def doc_compile():
    print(table_compile_doc(main_run()))


def doc_compile_second():
    print(compile_second_run(main_run(), other_run(THREADS_RUNS[0])))


def doc_threads():
    print(table_threads(other_run(THREADS_RUNS[0])))


def doc_threads_prose():
    print(threads_prose(main_run(), *(other_run(n) for n in THREADS_RUNS)))


def doc_targets():
    print(table_targets(main_run(), *(other_run(n) for n in THREADS_RUNS)))


def w1_converged_sentence(data: dict) -> str:
    """The sentence after the W1 table: where the kernel's W1 runs ended."""
    w1 = _w1(data)
    s, p = w1["single"], w1["priority"]
    its = s["iterations"] if s["iterations"] == p["iterations"] else f"{s['iterations']} / {p['iterations']}"
    e = lambda v: f"{v:.1e}".replace("e-0", "e-")  # noqa: E731
    return (f"Both modes reach the paper case's ||e1|| = {e(s['error_norm'])} / {e(p['error_norm'])} in {its}\n"
            f"iterations on the kernel, as on every other path, with the same `lam` bit\n"
            f"for bit as before the changes below.")


def converge_baseline_sentence(data: dict) -> str:
    """How the baseline estimate of the convergence table was made."""
    b = data["baseline_converge"]
    conv = "all converged" if b["converged_fraction"] == 1 else f"{b['converged_fraction']:.0%} converged"
    return (f"The baseline estimate is the mean time per problem of {b['problems']} problems solved to convergence by\n"
            f"CasADi (mean {b['iterations_mean']:.0f} iterations, {conv}; {b['wall_per_problem']:.2f} s wall, "
            f"{b['cpu_per_problem']:.2f} s CPU per\nproblem in this run) times B.")


def memory_prose(data: dict, previous: dict) -> str:
    """The paragraph after the memory table: the eager backends' common peak, the previous run's probe."""
    eager = [r for r in data["memory"] if r["setting"] in ("torchdiffeq/variational", "fused/variational", "kernel/variational")]
    kib = sorted({round(r["bytes_per_sample"] / 1024) for r in eager})
    prev = [r["bytes_per_sample"] / 1024 for r in previous["memory"] if r["setting"] != "torchdiffeq/autograd"]
    return (f"The same figure ({'-'.join(str(k) for k in kib)} KiB) for `torchdiffeq`, `fused` and `kernel` says that "
            f"the peak is set by\nthe planner's part of the iteration (the previous run, `bench_cpu.json`,\n"
            f"read {min(prev):.1f}-{max(prev):.1f} KiB on the same probe; the difference between the two runs is\n"
            f"not understood).")


def memory_glibc_sentence(previous: dict) -> str:
    glibc = next(r for r in previous["memory_glibc_default"] if r["setting"] == "torchdiffeq/autograd")
    return (f"With glibc's default heap settings the previous run read {glibc['bytes_per_sample'] / 2**20:.1f} MiB/sample\n"
            f"for autograd at B = {glibc['B']} (`memory_glibc_default` in `bench_cpu.json`).")


def doc_w1_converged():
    print(w1_converged_sentence(main_run()))


def doc_converge_baseline():
    print(converge_baseline_sentence(main_run()))


def doc_memory_prose():
    print(memory_prose(main_run(), other_run("bench_cpu")))


def doc_memory_glibc():
    print(memory_glibc_sentence(other_run("bench_cpu")))


def machine_table(data: dict) -> str:
    """The "Machine" table: what the main run recorded (``machine``, ``load``, ``config``) and the build setup."""
    m, load = data["machine"], data["load"]
    start, end = load[0]["load_average"], load[-1]["load_average"]
    return "\n".join([
        "| | |", "|---|---|",
        f"| CPU | `{m['cpu']}` (from /proc/cpuinfo; a VM, AVX-512) |",
        f"| cores | {m['cores']}, shared with other agents during the run: load average {start[0]:.1f} at the start, "
        f"{min(end[:2]):.1f}-{max(end[:2]):.1f} at the end (table \"Machine load\" below), so wall times are ~2-2.5x the CPU times |",
        f"| threads | {m['torch_threads']} torch thread (`torch.set_num_threads({m['torch_threads']})`); CasADi is "
        "single-threaded; the kernel runs one worker unless stated |",
        f"| software | Python {m['python']}, torch {m['torch']}, torchdiffeq, CasADi {m['casadi']} (JIT through gcc 12.2), "
        "the kernel built by gcc 12.2 (`-O3 -march=native -ffp-contract=fast`, glibc's libmvec for sin/cos; the flags in "
        "`torchplan/integrate/kernel/build.py`) |",
        f"| dtype | float64 everywhere; RK4 (3/8 rule, torchdiffeq's `rk4`) with dt = {data['config']['dt']:g} s, "
        f"T = 1500 s: {1500 / data['config']['dt']:.0f} steps |",
    ])


def breakdown_note(data: dict) -> str:
    """The note under the breakdown table: the kernel's W1 time per iteration."""
    w1 = _w1(data)
    cpu = sorted(w1[m]["cpu"] for m in w1)
    its = w1["single"]["iterations"]
    return ("(Shares above 100% are timing noise of the shared machine: the rollout alone\n"
            "was timed minutes after the W2 rows, at a higher load; CPU time of a shared\n"
            "VM also grows with the load.  The kernel's B = 1 row is the W2 B = 1 call\n"
            f"with its set-up, not the W1 iteration: {its} iterations in {cpu[0]:.2f}-{cpu[-1]:.2f} s CPU\n"
            f"are ~{1e3 * cpu[0] / its:.1f}-{1e3 * cpu[-1] / its:.1f} ms each.)")


def doc_machine():
    print(machine_table(main_run()))


def doc_breakdown_note():
    print(breakdown_note(main_run()))


def time_goes(data: dict) -> str:
    """The bullets of "Where the time goes": the kernel's rollout against its iteration (``breakdown``)."""
    steps = 1500 / data["config"]["dt"]
    r1, r4 = _roll(data, "kernel/variational", 1), _roll(data, "kernel/variational", 4096)
    per_step = r4["rollout_cpu"] / (4096 * steps)
    torch_shares = [r["rollout_share_cpu"] for r in data["breakdown"] if not r["setting"].startswith("kernel")]
    return "\n".join([
        f"* **kernel, B = 1**: the {steps:.0f} steps of `x` and `xi`, with the Python around them (`time_grid`",
        "  and the stage features cached per basis, output allocation, ctypes arguments), take",
        f"  {r1['rollout_cpu'] * 1e3:.2f} ms CPU of the {r1['iteration_cpu'] * 1e3:.2f} ms W2 B = 1 call.  The rest of a W1",
        "  iteration is the tasks, the two pseudo-inverses (each a handful of torch calls) and the update.",
        "* **kernel, B = 4096**: the kernel is the iteration (the rollout alone, timed at a higher load,",
        f"  took {r4['rollout_cpu'] * 1e3:.0f} ms CPU against {r4['iteration_cpu'] * 1e3:.0f} ms for the whole iteration),",
        "  compute-bound (36 vectors of state per 8 samples, several hundred vector operations per RK4",
        "  stage, no memory traffic in the step loop but the shared feature table):",
        f"  {r4['rollout_cpu'] * 1e3:.0f} ms CPU for 4096 x {steps:.0f} steps is ~{per_step * 1e9:.0f} ns per sample-step,",
        f"  ~{per_step * 1e9 / 4:.0f} ns per sample and right-hand-side evaluation.",
        "* **torch paths**: the integration is most of the iteration (integration share "
        f"{min(torch_shares):.0%}-{max(torch_shares):.0%}",
        "  in the table; eager: many small torch ops per stage; compiled: the dispatch of each compiled call",
        "  at B = 1 and full-batch buffers per step at large B).",
    ])


def doc_time_goes():
    print(time_goes(main_run()))


def perf_dev_log() -> dict:
    """``experiments/results/bench_perf_dev.log`` parsed: ``w1`` (one dict per W1 A/B section: ``load`` (lo, hi),
    ``cpu`` {(side, mode): [CPU s, ...]}) and ``kernel`` (the kernel-flags section: ``load``, ``cpu``
    {setting: [min CPU ms, ...]})."""
    import re

    path = os.path.join(os.path.dirname(MAIN_RUN), "bench_perf_dev.log")
    out, sec = {"w1": [], "kernel": None}, None
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if line.startswith("## "):
                m = re.search(r"load ([\d.]+)(?:-([\d.]+))?", line)
                load = (float(m.group(1)), float(m.group(2) or m.group(1))) if m else None
                if line.startswith("## W1, new ="):
                    sec = {"load": load, "cpu": {}}
                    out["w1"].append(sec)
                elif line.startswith("## Kernel alone"):
                    sec = {"load": load, "cpu": {}}
                    out["kernel"] = sec
                else:
                    sec = None
                continue
            if sec is None:
                continue
            m = re.match(r"(base|new)\s*: single: .* cpu=([\d.]+) priority: .* cpu=([\d.]+)", line)
            if m:
                sec["cpu"].setdefault((m.group(1), "single"), []).append(float(m.group(2)))
                sec["cpu"].setdefault((m.group(1), "priority"), []).append(float(m.group(3)))
                continue
            m = re.match(r"(\w+)\s+min wall\s+[\d.]+ ms\s+min cpu\s+([\d.]+) ms", line)
            if m:
                sec["cpu"].setdefault(m.group(1), []).append(float(m.group(2)))
    return out


def perf_dev_w1(log: dict) -> str:
    """The A/B figures of the W1 changes (``bench_perf_dev.log``)."""
    r = lambda v: f"{min(v):.2f}-{max(v):.2f}"  # noqa: E731
    parts = []
    for label, sec in zip(("the first two changes", "all of them"), log["w1"]):
        c = sec["cpu"]
        load = f"{sec['load'][0]:.1f}-{sec['load'][1]:.1f}"
        parts.append(f"{label}, load {load}: {r(c[('base', 'single')])} -> {r(c[('new', 'single')])} (single), "
                     f"{r(c[('base', 'priority')])} -> {r(c[('new', 'priority')])} (priority)")
    return "  " + ";\n  ".join(parts) + "."


def perf_dev_kernel(log: dict) -> str:
    """The kernel-alone A/B figures (``bench_perf_dev.log``): the ``dt/3``, ``dt/8`` change and the other flags."""
    k = log["kernel"]
    c = k["cpu"]
    base, dt = c["base"], c["dt"]
    # the dt runs alternate with the last base runs: pair them in order
    pairs = list(zip(base[-len(dt):], dt))
    ch = sorted(100 * (b - a) / a for a, b in pairs)
    first = base[0]
    slower = {f: 100 * (c[f][0] - first) / first for f in ("O2", "notrap", "W4", "W16", "nofma") if f in c}
    faster = [f for f, v in slower.items() if v < 0]
    return "\n".join([
        f"took {min(base):.0f}-{max(base):.0f} ms CPU before and {min(dt):.0f}-{max(dt):.0f} ms",
        f"after the `dt/3`, `dt/8` change ({ch[0]:.0f}% to {ch[-1]:.0f}% under load {k['load'][0]:.1f}-{k['load'][1]:.1f}; "
        "other flags",
        "tried there, `-O2`, `-fno-trapping-math`, W = 4 or 16 lanes, were "
        + ("not faster" if not faster else "faster: " + ", ".join(faster)) + ",",
        f"and `-ffp-contract=off` was {slower['nofma']:.0f}% slower, one run each).",
    ])


def doc_perf_dev_w1():
    print(perf_dev_w1(perf_dev_log()))


def doc_perf_dev_kernel():
    print(perf_dev_kernel(perf_dev_log()))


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
