"""docs/benchmarks.md, "Time to solution" (``experiments/results/bench_tts.json``, written by
``python -m torchplan bench --tts --tts-batch 1024 --tts-ipopt 48 --json experiments/results/bench_tts.json``)
and "Start-up: one solve from the shell" (``cli_startup.json``, ``experiments/cli_startup.py``)."""
from __future__ import annotations

import textwrap

import numpy as np

from ._bench import _load_range, run

DOC = "docs/benchmarks.md"
NAME = "bench_tts"


def _num(v) -> str:
    """``1e-06`` -> ``1e-6``; other values as ``str``."""
    if isinstance(v, float):
        return format(v, "g").replace("e-0", "e-").replace("e+0", "e+")
    return str(v)


def setup_paragraph(data: dict) -> str:
    """Machine, configuration and IPOPT's build, from the result file."""
    m, c, ip = data["machine"], data["config"], data["ipopt"]
    lines = [f"One run, `experiments/results/{NAME}.json` ({data['total_time'] / 60:.0f} minutes): "
             f"{m['cores']} cores (`{m['cpu']}`), torch {m['torch']} with {m['torch_threads']} thread and one kernel worker, "
             f"CasADi {m['casadi']}; load average {_load_range(data)} during the run "
             f"(the machine was shared with other jobs: wall times are longer than CPU times, and the CPU-time rates are the figures to read)."]
    rules = "; ".join(f"{r}: " + ", ".join(f"`{k}={v!r}`" for k, v in kw.items()) for r, kw in c["rule_settings"].items())
    lines.append(f"Problems: ids {c['first']}-{c['first'] + c['batch'] - 1} of `SamplerConfig()`, seed {c['seed']}, "
                 f"`{c['variant']}`, priority mode, dt = {c['dt']:g} s (T = {c['T']:g} s, {int(round(c['T'] / c['dt']))} steps), "
                 f"`discretisation_tol = inf`; rules ({rules}); success is ||e1|| <= {_num(c['tol'])} on the planner's "
                 f"end-point map, for every solver.")
    if ip is not None:
        opts = ", ".join(f"`{k} = {_num(v)}`" for k, v in ip["options"].items() if k != "print_level")
        lines.append(f"IPOPT: {ip['steps']} shooting nodes, {'JIT-compiled (gcc)' if ip['compiled'] else 'CasADi virtual machine'}, "
                     f"built in {ip['build_time']:.1f} s (not counted); {opts}; the first {ip['n']} problems one after another, "
                     f"{ip['cpu'] / ip['n']:.2f} s CPU ({ip['wall'] / ip['n']:.2f} s wall) per problem on average.")
    if data.get("notes"):
        lines.append(f"Notes of the run: {data['notes']}")
    return "\n".join(lines)


def at_plan_thrust_paragraph(data: dict) -> str:
    """IPOPT's solves at each plan's thrust: how many, solved, time per solve."""
    ip = data["ipopt"]
    if ip is None:
        return data.get("ipopt_missing") or "IPOPT did not run."
    parts = []
    for rule, rows in ip["at_plan_thrust"].items():
        done = [r for r in rows if r is not None]
        new = [r for r in done if not r.get("reused_held")]
        solved = sum(r["solved"] for r in done)
        cpu = np.mean([r["cpu_time"] for r in new]) if new else None
        parts.append(f"{rule}: {len(done)} converged plans, IPOPT solved {solved}"
                     + (f" ({cpu:.2f} s CPU per solve)" if cpu is not None else "")
                     + (f", {len(done) - len(new)} reused from the held-thrust solve (same thrust)" if len(done) > len(new) else ""))
    return ("The energy columns: IPOPT again from `lam0`, with the thrust fixed to each plan's own, on the plans "
            "of the first " + str(ip["n"]) + " problems that converged (" + "; ".join(parts) + ").")


def reading_paragraph(data: dict) -> str:
    """The table read: rates against IPOPT's, successes, where IPOPT's time goes."""
    t, ip = data["torchplan"], data["ipopt"]
    lines = []
    for rule, x in t.items():
        lo, hi = x["wilson95"]
        lines.append(f"`{rule}`: {x['problems_per_cpu_s']:.3g} problems per CPU second, {100 * x['share']:.1f} % solved "
                     f"({100 * lo:.1f}-{100 * hi:.1f} %)")
    text = "Per core: " + "; ".join(lines) + "."
    if ip is None:
        return text + " " + (data.get("ipopt_missing") or "")
    lo, hi = ip["wilson95"]
    ok = [r["cpu_time"] for r in ip["held"] if r["solved"]]
    bad = [r["cpu_time"] for r in ip["held"] if not r["solved"]]
    statuses = {}
    for r in ip["held"]:
        if not r["solved"]:
            statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    text += (f" IPOPT from `lam0` (thrust held): {ip['problems_per_cpu_s']:.3g} problems per CPU second, "
             f"{ip['solved']} of {ip['n']} solved ({100 * lo:.0f}-{100 * hi:.0f} %)")
    if ok:
        text += f"; a solved problem took {np.median(ok):.2f} s CPU (median, {min(ok):.2f}-{max(ok):.2f})"
    if bad:
        text += (f", a failed one {np.median(bad):.2f} s (median, {min(bad):.2f}-{max(bad):.2f}; "
                 + ", ".join(f"{k} {v}" for k, v in sorted(statuses.items(), key=lambda kv: -kv[1])) + ")")
    share = sum(bad) / (sum(ok) + sum(bad)) if ok or bad else 0.0
    text += f": {100 * share:.0f} % of IPOPT's CPU time went to problems it did not solve."
    return text


def startup_paragraph(data: dict) -> str:
    """The measured medians against the target, from the result file."""
    w, c, p = data["wall"], data["cpu"], data["paired_vs_import_torch"]
    la = [x[0] for x in data["load_average"]]
    met = "within" if data["target_met"] else "over"

    def row(name, label):
        return (f"{label} {w[name]['median']:.2f} s wall (min {w[name]['min']:.2f}; {c[name]['median']:.2f} s CPU), "
                f"{p[name]['median']:+.2f} s against import torch in the same round (median)")

    text = (f"Medians of {data['repeat']} rounds, the commands alternating (`experiments/results/cli_startup.json`, "
            f"commit `{(data['commit'] or 'unknown')[:7]}`, torch {data['torch']}, {data['cores']} cores shared with "
            f"other jobs, load average {min(la):.1f}-{max(la):.1f}, warm kernel cache): "
            f"`python -c \"import torch\"` {w['import_torch']['median']:.2f} s wall (min {w['import_torch']['min']:.2f}; "
            f"{c['import_torch']['median']:.2f} s CPU); `python -c \"import torchplan\"` "
            f"{w['import_torchplan']['median']:.3f} s (no torch); "
            + row("solve", "`torchplan solve --variant son-nomoto -q`") + ".  "
            f"Median(solve) - median(import torch) = {data['solve_minus_import_torch']:+.2f} s "
            f"(CPU {data['cpu_solve_minus_import_torch']:+.2f} s), {met} the {data['target_s']:g} s target: the "
            f"command's exit skips the collector's pass over torch's objects that `import torch` still pays.  Against "
            f"`python -c \"import torch, gc; gc.freeze()\"` (the same exit; {w['import_torch_freeze']['median']:.2f} s, "
            f"{c['import_torch_freeze']['median']:.2f} s CPU) what the command adds, torchplan's modules and the solve, "
            f"is {data['paired_diff_freeze']['median']:+.2f} s per round (median; "
            f"{data['solve_minus_import_torch_freeze']:+.2f} s between the medians); the solve's own wall time inside "
            f"the process (`--json`, `config.wall_time`) is {data['first_solve_wall']['median']:.3f} s.")
    if "solve_baseline" in w:
        b = data["baseline"]
        text += "  " + row("solve_baseline", f"The same command on commit `{(b['commit'] or 'unknown')[:7]}` "
                                             "(before these changes), in the same rounds:") + "."
    if "solve_1thread" in w:
        text += "  " + row("solve_1thread", "With `OMP_NUM_THREADS=1` (on a loaded machine each op that torch splits "
                                            "over two threads waits for the busy second core):") + "."
    return text


def doc_tts_setup():
    print(setup_paragraph(run(NAME)))


def doc_tts_table():
    from torchplan.studies.bench_tts import tts_table

    print(tts_table(run(NAME)))


def doc_tts_at_plan_thrust():
    print(at_plan_thrust_paragraph(run(NAME)))


def doc_tts_reading():
    print(reading_paragraph(run(NAME)))


def doc_cli_startup():
    print(textwrap.fill(startup_paragraph(run("cli_startup")), 100, break_on_hyphens=False))


BLOCKS = {"bench_tts_setup": doc_tts_setup, "bench_tts": doc_tts_table, "bench_tts_at_plan_thrust": doc_tts_at_plan_thrust,
          "bench_tts_reading": doc_tts_reading, "cli_startup": doc_cli_startup}
