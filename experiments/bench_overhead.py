"""Overhead of the planner around the kernel: the paper case at B = 1 (the default rule and the adaptive and fixed
rules) and the fixed rule at B = 1024.

Measures the torchplan that Python imports (run it with ``PYTHONPATH=<tree>``) and records the numbers
under ``--label`` in ``results/overhead_b1.json`` (other labels in the file are kept), with the tree's
commit, so two trees measured back to back in one shell session sit side by side::

    OMP_NUM_THREADS=1 PYTHONPATH=/path/to/main python experiments/bench_overhead.py --label before
    OMP_NUM_THREADS=1 PYTHONPATH=$PWD        python experiments/bench_overhead.py --label after

Times are the minimum over ``--reps`` warm solves of the thread's CPU time (``time.thread_time``: the
kernel runs in the calling thread with one worker, and a 2-core machine shared with other jobs
stretches wall time, not CPU time) and of wall time.  ``kernel_us``: one bare rollout with its
variational equations at the paper's ``lam0`` (``torchplan.integrate.rollout``, what every evaluation
costs at the least).  ``fingerprint``: the plan's ``lam`` (hex floats), status, iterations and
evaluations, to tell whether two trees give the same plan to the bit.  B = 1024: the bench's sample
problems (:func:`torchplan.studies.bench_timing.sample_problems`), ``--iters`` fixed-rule updates;
``sample_iterations_per_s = B * updates / wall``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import RESULTS, fill_docs, load_result, setup, write_json  # noqa: E402


def _commit(path: str) -> str | None:
    try:
        return subprocess.run(["git", "-C", path, "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def _best(fn, reps):
    fn()
    cpu, wall, out = float("inf"), float("inf"), None
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.thread_time()
        out = fn()
        cpu, wall = min(cpu, time.thread_time() - c0), min(wall, time.perf_counter() - w0)
    return cpu, wall, out


def fingerprint(res) -> dict:
    return dict(lam=[float(v).hex() for v in res.lam.flatten().tolist()], status=res.status.tolist(),
                iterations=res.iterations.tolist(), evaluations=res.evaluations.tolist())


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


def doc_b1_table():
    print(b1_table(load_result("overhead_b1")))


def doc_b1_sentence():
    print(b1_sentence(load_result("overhead_b1")))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--doc", action="store_true", help="rewrite the generated blocks of docs/benchmarks.md and exit")
    ap.add_argument("--label", help="key of this tree's numbers in the result file (e.g. before, after)")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--iters", type=int, default=20, help="fixed-rule updates at the large batch")
    ap.add_argument("--out", default="overhead_b1")
    args = ap.parse_args(argv)
    if args.doc:
        print(", ".join(fill_docs("bench_overhead", globals())))
        return 0
    if not args.label:
        ap.error("--label: required unless --doc")
    setup(1)
    import torchplan
    from torchplan.integrate import rollout
    from torchplan.ship.problem import paper_problem
    from torchplan.studies.bench_timing import sample_problems

    tree = os.path.dirname(os.path.dirname(os.path.abspath(torchplan.__file__)))
    prob = paper_problem("son-nomoto")
    rec = dict(tree=tree, commit=_commit(tree), torch=torch.__version__, threads=torch.get_num_threads(),
               load_average=os.getloadavg(), rules={})
    integ = prob.settings.integrator
    x0 = torch.tensor(prob.x0, dtype=torch.float64)[None]
    lam0 = prob.initial_lam()[None]
    system, basis = prob.system, prob.basis  # one object each (the kernel's step tables are kept per basis object)
    kcpu, kwall, _ = _best(lambda: rollout(system, basis, x0, lam0, prob.T, integrator=integ, sensitivity=True),
                           5 * args.reps)
    rec["kernel_us"] = dict(cpu=kcpu * 1e6, wall=kwall * 1e6)
    for rule in ("auto", "adaptive", "fixed"):  # auto: the default, the priority rule on this problem
        cpu, wall, res = _best(lambda: prob.solve("priority", step=rule), args.reps)
        ev = int(res.evaluations.sum())
        rec["rules"][rule] = dict(ms=cpu * 1e3, wall_ms=wall * 1e3, evaluations=ev, us_per_evaluation=cpu / ev * 1e6,
                                  overhead_us_per_evaluation=(cpu / ev - kcpu) * 1e6, status=res.status_labels(),
                                  fingerprint=fingerprint(res))
        print(f"{rule:9s} B=1: {cpu * 1e3:7.2f} ms CPU ({wall * 1e3:7.2f} wall), {ev} evaluations, "
              f"{cpu / ev * 1e6:6.1f} us each (kernel {kcpu * 1e6:.1f} us)", flush=True)
    big = sample_problems(args.batch, seed=0)
    big.solve("priority", step="fixed", max_iter=1)  # warm
    cpu, wall, res = _best(lambda: big.solve("priority", step="fixed", max_iter=args.iters), 2)
    updates = int(res.iterations.sum())
    rec["batch"] = dict(B=args.batch, rule="fixed", max_iter=args.iters, updates=updates, evaluations=int(res.evaluations.sum()),
                        wall_s=wall, cpu_s=cpu, sample_iterations_per_s=updates / wall,
                        ms_per_pass=wall / (args.iters + 1) * 1e3)
    print(f"fixed B={args.batch}: {updates / wall:8.0f} sample-iterations/s ({wall / (args.iters + 1) * 1e3:.1f} ms per pass)")
    data = load_result(args.out) or {}
    data[args.label] = rec
    print("wrote", write_json(args.out, data))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
