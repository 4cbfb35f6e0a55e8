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
from _common import RESULTS, load_result, setup, write_json  # noqa: E402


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--label", required=True, help="key of this tree's numbers in the result file (e.g. before, after)")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--iters", type=int, default=20, help="fixed-rule updates at the large batch")
    ap.add_argument("--out", default="overhead_b1")
    args = ap.parse_args(argv)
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
