"""Time to solution (docs/benchmarks.md, "Time to solution"): the generated blocks from the committed run.

The run (``experiments/results/bench_tts.json``)::

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python -m torchplan bench --tts --tts-batch 1024 --tts-ipopt 48 \\
        --json experiments/results/bench_tts.json --notes "..."

``--doc`` rewrites the blocks of docs/benchmarks.md that this script fills (no solving):

    PYTHONPATH=$PWD python experiments/bench_tts.py --doc
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from _common import fill_docs, load_result  # noqa: E402
from torchplan.studies.bench_tts import tts_table  # noqa: E402

NAME = "bench_tts"


def result() -> dict:
    data = load_result(NAME)
    if data is None:
        raise FileNotFoundError(f"experiments/results/{NAME}.json: run `python -m torchplan bench --tts --json ...` first")
    return data


def _num(v) -> str:
    """``1e-06`` -> ``1e-6``; other values as ``str``."""
    if isinstance(v, float):
        return format(v, "g").replace("e-0", "e-").replace("e+0", "e+")
    return str(v)


def _load_range(data: dict) -> str:
    la = [x["load_average"][0] for x in data["load"]]
    return f"{min(la):.1f}-{max(la):.1f}"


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


def doc_tts_reading():
    print(reading_paragraph(result()))


def doc_tts_table():
    print(tts_table(result()))


def doc_tts_setup():
    print(setup_paragraph(result()))


def doc_tts_at_plan_thrust():
    print(at_plan_thrust_paragraph(result()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--doc", action="store_true", help="rewrite the generated blocks of docs/benchmarks.md and exit")
    args = ap.parse_args(argv)
    if args.doc:
        print(", ".join(fill_docs("bench_tts", globals())))
        return 0
    print(tts_table(result()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
