"""docs/benchmarks.md, the short runs beside the main one and the targets: the kernel setting after the
kernel's last changes (``bench_cpu_after_kernel.json``), "Two cores" (``bench_cpu_kernel_threads*.json``),
the targets tables, and the A/B figures measured while developing (``bench_perf_dev.log``)."""
from __future__ import annotations

from ._bench import (AFTER_KERNEL_RUN, THREADS_RUNS, _load_range, _roll, _rollout_speedup, _two_worker_ratio, _w1,
                     _w2, main_run, run, table_converge, table_w2)
from ._results import path

DOC = "docs/benchmarks.md"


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


def perf_dev_log() -> dict:
    """``experiments/results/bench_perf_dev.log`` parsed: ``w1`` (one dict per W1 A/B section: ``load`` (lo, hi),
    ``cpu`` {(side, mode): [CPU s, ...]}) and ``kernel`` (the kernel-flags section: ``load``, ``cpu``
    {setting: [min CPU ms, ...]})."""
    import re

    out, sec = {"w1": [], "kernel": None}, None
    with open(path("bench_perf_dev.log"), encoding="utf-8") as fh:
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


def doc_after_kernel():
    data = run(AFTER_KERNEL_RUN)
    c = data["config"]
    conv = max(r["B"] for r in data["converge"])
    print(f"`torchplan bench --settings {' '.join(c['settings'])} --sizes {' '.join(map(str, c['sizes']))} "
          f"--converge-max-b {conv} --no-memory` (`experiments/results/{AFTER_KERNEL_RUN}.json`, "
          f"{data['total_time']:.0f} s, the paper's `{c.get('step', 'fixed')}` rule):\n")
    print(table_w2(data))
    print()
    print(table_converge(data))


def doc_compile_second():
    print(compile_second_run(main_run(), run(THREADS_RUNS[0])))


def doc_threads():
    print(table_threads(run(THREADS_RUNS[0])))


def doc_threads_prose():
    print(threads_prose(main_run(), *(run(n) for n in THREADS_RUNS)))


def doc_targets():
    print(table_targets(main_run(), *(run(n) for n in THREADS_RUNS)))


def doc_speed_targets():
    print(speed_targets(run("overhead_b1"), run(AFTER_KERNEL_RUN), run("kernel_speed"), run("cli_startup"),
                        run("bench_tts")))


def doc_perf_dev_w1():
    print(perf_dev_w1(perf_dev_log()))


def doc_perf_dev_kernel():
    print(perf_dev_kernel(perf_dev_log()))


BLOCKS = {"bench_after_kernel": doc_after_kernel, "bench_compile_second": doc_compile_second,
          "bench_threads": doc_threads, "bench_threads_prose": doc_threads_prose, "bench_targets": doc_targets,
          "bench_speed_targets": doc_speed_targets, "bench_perf_dev_w1": doc_perf_dev_w1,
          "bench_perf_dev_kernel": doc_perf_dev_kernel}
