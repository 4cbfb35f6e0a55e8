"""README.md, the speed paragraph of "Quick start": the paper case at B = 1 (``overhead_b1.json``), the batch to
convergence against CasADi (``bench_cpu_after_kernel.json``) and the time to solution against IPOPT
(``bench_tts.json``); the sections of docs/benchmarks.md that measure them."""
from __future__ import annotations

from ._bench import AFTER_KERNEL_RUN, run

DOC = "README.md"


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


def doc_readme_speed():
    print(readme_speed_now(run("overhead_b1"), run(AFTER_KERNEL_RUN), run("bench_tts")))


BLOCKS = {"readme_speed": doc_readme_speed}
