"""The planner around the kernel: the paper case at B = 1 per step rule, and the fixed rule on a large batch.

:func:`measure_overhead` times, in this process and warm, the paper case (priority mode) with the default
rule (``auto``) and the adaptive and fixed rules, one bare rollout with its variational equations at the
paper's ``lam0`` (what every evaluation costs at the least), and the fixed rule on ``batch`` of the bench's
sample problems (:func:`~torchplan.studies.bench_timing.sample_problems`).  It measures the torchplan that
Python imports, so two source trees measured back to back (``PYTHONPATH=<tree>``) sit side by side in one
result file (``experiments/bench_overhead.py``, ``experiments/results/overhead_b1.json``).

Times are the minimum over ``reps`` warm calls of the calling thread's CPU time (``time.thread_time``: the
kernel runs in the calling thread with one worker, and a shared machine stretches wall time, not CPU
time) and of the wall time (:func:`best_time`).  :func:`fingerprint` records a plan's ``lam`` as hex floats
with its status and counters, to tell whether two trees give the same plan to the bit.
"""
from __future__ import annotations

import os
import subprocess
import time

__all__ = ["best_time", "fingerprint", "git_commit", "measure_overhead", "RULES"]

#: the rules timed at B = 1 (``auto``: the default, the priority rule on the paper case)
RULES = ("auto", "adaptive", "fixed")


def git_commit(path: str) -> str | None:
    """The commit checked out at ``path`` (``git rev-parse HEAD``), or ``None`` outside a repository."""
    try:
        return subprocess.run(["git", "-C", path, "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def best_time(fn, reps: int):
    """``(cpu, wall, out)``: the minimum thread CPU time and the minimum wall time [s] of ``reps`` calls of
    ``fn()`` after one warm-up call (not counted), and what the last call returned."""
    fn()
    cpu, wall, out = float("inf"), float("inf"), None
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.thread_time()
        out = fn()
        cpu, wall = min(cpu, time.thread_time() - c0), min(wall, time.perf_counter() - w0)
    return cpu, wall, out


def fingerprint(res) -> dict:
    """A plan to the bit: ``lam`` (all samples, flattened, as ``float.hex``), ``status``, ``iterations`` and
    ``evaluations`` (lists of length B)."""
    return dict(lam=[float(v).hex() for v in res.lam.flatten().tolist()], status=res.status.tolist(),
                iterations=res.iterations.tolist(), evaluations=res.evaluations.tolist())


def measure_overhead(*, variant: str = "son-nomoto", reps: int = 20, batch: int = 1024, iters: int = 20,
                     rules=RULES, log=print) -> dict:
    """Time the paper case per rule at B = 1 and the fixed rule at ``batch``; returns the JSON-ready record.

    ``rules[r]``: ``ms`` / ``wall_ms`` (minimum CPU / wall time of a solve), ``evaluations``,
    ``us_per_evaluation`` (CPU per evaluation), ``overhead_us_per_evaluation`` (that minus the bare
    rollout), ``status`` and :func:`fingerprint`.  ``kernel_us``: the bare rollout (``cpu``, ``wall``; the
    minimum of ``5 reps`` calls).  ``batch``: ``iters`` fixed-rule updates of ``batch`` sample problems
    (minimum of 2 timed calls), ``sample_iterations_per_s = updates / wall_s`` and ``ms_per_pass`` (wall
    per evaluation pass, ``iters + 1`` passes).  Also ``tree`` (where the imported torchplan lives), its
    ``commit``, torch's version and threads and the load average.
    """
    import torch

    from ..integrate import rollout
    from ..ship.problem import paper_problem
    from .bench_timing import sample_problems

    tree = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # above torchplan/
    prob = paper_problem(variant)
    rec = dict(tree=tree, commit=git_commit(tree), torch=torch.__version__, threads=torch.get_num_threads(),
               load_average=os.getloadavg(), rules={})
    integ = prob.settings.integrator
    x0 = torch.tensor(prob.x0, dtype=torch.float64)[None]
    lam0 = prob.initial_lam()[None]
    system, basis = prob.system, prob.basis  # one object each (the kernel's step tables are kept per basis object)
    kcpu, kwall, _ = best_time(lambda: rollout(system, basis, x0, lam0, prob.T, integrator=integ, sensitivity=True),
                               5 * reps)
    rec["kernel_us"] = dict(cpu=kcpu * 1e6, wall=kwall * 1e6)
    for rule in rules:
        cpu, wall, res = best_time(lambda: prob.solve("priority", step=rule), reps)
        ev = int(res.evaluations.sum())
        rec["rules"][rule] = dict(ms=cpu * 1e3, wall_ms=wall * 1e3, evaluations=ev, us_per_evaluation=cpu / ev * 1e6,
                                  overhead_us_per_evaluation=(cpu / ev - kcpu) * 1e6, status=res.status_labels(),
                                  fingerprint=fingerprint(res))
        log(f"{rule:9s} B=1: {cpu * 1e3:7.2f} ms CPU ({wall * 1e3:7.2f} wall), {ev} evaluations, "
            f"{cpu / ev * 1e6:6.1f} us each (kernel {kcpu * 1e6:.1f} us)")
    big = sample_problems(batch, seed=0)
    big.solve("priority", step="fixed", max_iter=1)  # warm
    cpu, wall, res = best_time(lambda: big.solve("priority", step="fixed", max_iter=iters), 2)
    updates = int(res.iterations.sum())
    rec["batch"] = dict(B=batch, rule="fixed", max_iter=iters, updates=updates, evaluations=int(res.evaluations.sum()),
                        wall_s=wall, cpu_s=cpu, sample_iterations_per_s=updates / wall,
                        ms_per_pass=wall / (iters + 1) * 1e3)
    log(f"fixed B={batch}: {updates / wall:8.0f} sample-iterations/s ({wall / (iters + 1) * 1e3:.1f} ms per pass)")
    return rec
