"""docs/benchmarks.md, the kernel alone and the planner around it at B = 1: the kernel of two trees side by
side (``experiments/results/kernel_speed.json``, ``experiments/bench_kernel_speed.py``), DOP853 against RK4
(``kernel_dop853.json``, ``experiments/bench_kernel_dop853.py``) and the paper case per rule at B = 1
(``overhead_b1.json``, ``experiments/bench_overhead.py``)."""
from __future__ import annotations

from ._bench import run

DOC = "docs/benchmarks.md"


def kernel_table(rec: dict) -> str:
    """The docs/benchmarks.md table of ``results/kernel_speed.json``: per B the two trees' minimum CPU time per
    call, the rate, whether the bits agree and each tree's largest difference against torchdiffeq."""
    t = rec["trees"]
    lines = [f"Trees: before `{t['before'].get('commit', '?')[:7]}`, after `{t['after'].get('commit', '?')[:7]}`; "
             f"{rec['rows'][0]['rounds']} alternating rounds per B, one worker, load average "
             f"{min(r['load_average'][0] for r in rec['rows']):.1f}-{max(r['load_average'][0] for r in rec['rows']):.1f}.",
             "",
             "| B | before: min CPU per call [ms] | after [ms] | sample-iterations/s per core | speed-up | same bits | "
             "max rel. diff. vs torchdiffeq (x_T, xi_T; before / after) |",
             "|---|---|---|---|---|---|---|"]
    for r in rec["rows"]:
        b, a = r["before"], r["after"]
        fmt = lambda v: f"{v:.3f}" if v < 1 else f"{v:.1f}"  # noqa: E731
        ref = lambda x: f"{x['max_rel_vs_torchdiffeq']['x_T']:.1e}, {x['max_rel_vs_torchdiffeq']['xi_T']:.1e}"  # noqa: E731
        same = "yes" if r["bit_identical"] else f"no ({r['max_rel_after_vs_before']['x_T']:.1e} in x_T)"
        lines.append(f"| {r['batch']} | {fmt(b['min_cpu_ms'])} | {fmt(a['min_cpu_ms'])} | "
                     f"{b['sample_iterations_per_s']:,.0f} -> {a['sample_iterations_per_s']:,.0f} | "
                     f"{r['speedup_min']:.2f}x | {same} | {ref(b)} / {ref(a)} |")
    return "\n".join(lines)


#: the labels of ``results/overhead_b1.json`` the docs table shows, in order, with what each tree was
DOC_LABELS = {"before": "before the small-batch path", "after": "the small-batch path (fixed, adaptive)",
              "before_priority": "the priority rule on the batched path",
              "after_priority": "the priority rule on the small path, the faster kernel"}


def b1_table(data: dict) -> str:
    """The B = 1 table of docs/benchmarks.md: per tree and rule the paper case's CPU time and evaluations."""
    lines = ["| tree | commit | rule | evaluations | CPU [ms] | per evaluation [us] | kernel [us] | load |",
             "|---|---|---|---|---|---|---|---|"]
    for label, what in DOC_LABELS.items():
        rec = data.get(label)
        if rec is None:
            continue
        for rule, r in rec["rules"].items():
            name = "auto (priority)" if rule == "auto" else rule
            lines.append(f"| {what} | `{rec['commit'][:7]}` | {name} | {r['evaluations']} | {r['ms']:.1f} | "
                         f"{r['us_per_evaluation']:.0f} | {rec['kernel_us']['cpu']:.0f} | {rec['load_average'][0]:.1f} |")
    return "\n".join(lines)


def b1_sentence(data: dict) -> str:
    """The targets of the B = 1 section against the last tree measured."""
    last = data[[k for k in DOC_LABELS if k in data][-1]]
    auto, fixed = last["rules"]["auto"], last["rules"]["fixed"]
    met = lambda v, t: "met" if v <= t else "missed"  # noqa: E731
    return (f"The default rule (`auto`, here the priority rule) takes {auto['ms']:.1f} ms of CPU for the paper case "
            f"({auto['evaluations']} evaluations; target <= 10 ms: {met(auto['ms'], 10)}); the paper's fixed rule "
            f"{fixed['ms']:.1f} ms ({fixed['evaluations']} evaluations; target <= 60 ms: {met(fixed['ms'], 60)}), of which "
            f"the kernel alone is {fixed['evaluations'] * last['kernel_us']['cpu'] / 1e3:.1f} ms.  The fixed rule on "
            f"{last['batch']['B']} problems ({last['batch']['max_iter']} updates each) in the same run: "
            f"{last['batch']['sample_iterations_per_s']:,.0f} sample-iterations/s.")


def doc_kernel_table():
    print(kernel_table(run("kernel_speed")))


def doc_dop853_table():
    """The kernel-speed table of docs/benchmarks.md ("The automatic method: dop853 against RK4")."""
    r = run("kernel_dop853")
    acc = r["accuracy"]
    print(f"One sensitivity rollout of the paper case ({r['problem']['variant']}, its `lam0`), the C++ kernel on "
          f"one thread ({r['cpu']}, {r['nproc']} cores; load {r['load_average_start'][0]:.1f} at the start: other "
          "work was running, the settings alternate within each round), minimum over "
          f"{r['rows'][0]['rounds']} rounds (`experiments/results/kernel_dop853.json`). The planner's automatic "
          "choice for this problem is dop853 at 15 s. Accuracy: the position error at T against dop853 at 1 s.")
    print()
    print("| B | " + " | ".join(f"{s} [ms]" for s in r["settings"]) + " | dop853@15s / rk4@2s | dop853@20s / rk4@2s |")
    print("|" + "---|" * (len(r["settings"]) + 3))
    for row in r["rows"]:
        cells = " | ".join(f"{row[s]['min_ms']:.4g}" for s in r["settings"])
        print(f"| {row['batch']} | {cells} | {row['ratio dop853@15s / rk4@2s']:.3f} | "
              f"{row['ratio dop853@20s / rk4@2s']:.3f} |")
    print("| position error [m] | " + " | ".join(f"{acc[s]['vs_dop853_1s']['position_m']:.1e}" for s in r["settings"])
          + " | | |")


def doc_b1_table():
    print(b1_table(run("overhead_b1")))


def doc_b1_sentence():
    print(b1_sentence(run("overhead_b1")))


BLOCKS = {"bench_kernel_speed": doc_kernel_table, "bench_kernel_dop853": doc_dop853_table,
          "bench_b1_table": doc_b1_table, "bench_b1_targets": doc_b1_sentence}
