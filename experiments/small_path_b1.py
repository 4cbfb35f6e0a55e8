"""Why the small-batch path stays: the paper problem at B = 1, the small NumPy path against the batched torch rules.

Regenerates ``experiments/results/small_path_b1.json`` (``docs/architecture.md``, "Two paths for a few
samples"): ``ShipProblem(variant="son-nomoto").solve()`` with the default rule and with ``step="fixed"``, the
small path (:mod:`torchplan.planner.small`) on and off (``eligible`` patched to refuse), alternating, one
thread, the minimum of 6 rounds of 5 solves each.

Usage: ``OMP_NUM_THREADS=1 python experiments/small_path_b1.py``, then
``python experiments/render_docs.py docs/architecture.md``.
"""
from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import torch

import torchplan as tp
import torchplan.planner.small as small
from torchplan.atomic import atomic_write_json

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "experiments" / "results" / "small_path_b1.json"


def timed(problem, step, use_small: bool, reps: int = 5):
    """``(best seconds, evaluations, status)`` of ``reps`` solves with the small path on or off."""
    eligible = small.eligible
    small.eligible = eligible if use_small else (lambda *a, **k: False)
    try:
        best = float("inf")
        for _ in range(reps):
            t0 = time.perf_counter()
            res = problem.solve(**({} if step is None else {"step": step}))
            best = min(best, time.perf_counter() - t0)
    finally:
        small.eligible = eligible
    return best, int(res.evaluations[0]), res.status_labels()[0]


def main() -> None:
    torch.set_num_threads(1)
    sys.path.insert(0, str(ROOT / "experiments"))
    from _common import cpu_model

    problem = tp.paper_problem(variant="son-nomoto")
    out = dict(cpu=cpu_model() or platform.processor(), threads=1, load_average_start=os.getloadavg(), rules={})
    for step in (None, "fixed"):
        for use_small in (True, False):  # warm-up: kernel build, imports
            timed(problem, step, use_small, 2)
        runs = {True: [], False: []}
        for k in range(6):
            for use_small in ((True, False) if k % 2 == 0 else (False, True)):
                runs[use_small].append(timed(problem, step, use_small))
        a, b = min(r[0] for r in runs[True]), min(r[0] for r in runs[False])
        out["rules"][step or "default"] = dict(small_ms=1e3 * a, batched_ms=1e3 * b, ratio_batched_over_small=b / a,
                                               evaluations=[runs[True][0][1], runs[False][0][1]],
                                               status=[runs[True][0][2], runs[False][0][2]])
        print(step or "default", out["rules"][step or "default"], flush=True)
    out["load_average_end"] = os.getloadavg()
    atomic_write_json(RESULT, out)
    print(f"wrote {RESULT}")


if __name__ == "__main__":
    main()
