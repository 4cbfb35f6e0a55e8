"""docs/benchmarks.md, the main run of ``torchplan bench`` (``experiments/results/bench_cpu_kernel.json``):
machine, baseline, W1, W2, convergence, where the time goes, memory, compile cost and machine load.

The run: ``python -m torchplan bench --iters 2 --json experiments/results/bench_cpu_kernel.json``; its
figure: ``python experiments/bench.py --from-json experiments/results/bench_cpu_kernel.json``.
"""
from __future__ import annotations

from ._bench import (_roll, _w1, main_run, run, table_breakdown, table_converge, table_load, table_memory,
                     table_w1, table_w2)

DOC = "docs/benchmarks.md"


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


def doc_machine():
    print(machine_table(main_run()))


def doc_baseline():
    print(baseline_sentence(main_run()))


def doc_w1():
    print(table_w1(main_run()))


def doc_w1_converged():
    print(w1_converged_sentence(main_run()))


def doc_w2():
    print(table_w2(main_run()))


def doc_converge():
    print(table_converge(main_run()))


def doc_converge_baseline():
    print(converge_baseline_sentence(main_run()))


def doc_breakdown():
    print(table_breakdown(main_run()))


def doc_breakdown_note():
    print(breakdown_note(main_run()))


def doc_time_goes():
    print(time_goes(main_run()))


def doc_memory():
    print(table_memory(main_run()))


def doc_memory_prose():
    print(memory_prose(main_run(), run("bench_cpu")))


def doc_memory_glibc():
    print(memory_glibc_sentence(run("bench_cpu")))


def doc_compile():
    print(table_compile_doc(main_run()))


def doc_load():
    print(table_load(main_run()))


BLOCKS = {"bench_machine": doc_machine, "bench_baseline": doc_baseline, "bench_w1": doc_w1,
          "bench_w1_converged": doc_w1_converged, "bench_w2": doc_w2, "bench_converge": doc_converge,
          "bench_converge_baseline": doc_converge_baseline, "bench_breakdown": doc_breakdown,
          "bench_breakdown_note": doc_breakdown_note, "bench_time_goes": doc_time_goes, "bench_memory": doc_memory,
          "bench_memory_prose": doc_memory_prose, "bench_memory_glibc": doc_memory_glibc, "bench_compile": doc_compile,
          "bench_load": doc_load}
