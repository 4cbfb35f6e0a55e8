"""What a plan's sensitivity (the layer's backward pass) costs, against one end-point evaluation, at B = 1,024.

Regenerates ``experiments/results/sensitivity_cost.json`` (``docs/sensitivity.md``, "Left out"): 1,024 Monte
Carlo problems (the default distribution, son-nomoto) planned in priority mode with the defaults; then, one
thread, the best of 3: ``res.sensitivity()`` (what the backward pass of the layer computes when ``x0``
requires grad) and ``res.sensitivity(wrt=("target",))`` (when only the target does) against one batched
``endpoint_jacobian`` (a rollout with its Jacobian) on the same plans and step.

Usage: ``OMP_NUM_THREADS=1 python experiments/sensitivity_cost.py``, then
``python experiments/render_docs.py docs/sensitivity.md``.
"""
from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

import torchplan as tp
from torchplan.atomic import atomic_write_json
from torchplan.studies.amortized import ship_problems
from torchplan.studies.sampling import SamplerConfig, sample_problems

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "experiments" / "results" / "sensitivity_cost.json"


def best(fn, reps=3) -> float:
    out = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out


def main() -> None:
    torch.set_num_threads(1)
    sys.path.insert(0, str(ROOT / "experiments"))
    from _common import cpu_model

    B = 1024
    ps = sample_problems(SamplerConfig(), 0, np.arange(B))
    prob = ship_problems("son-nomoto", ps)
    res = prob.solve("priority")
    step = float(res.info["step_size"].max())
    ok = res.info["step_size"] == step
    integ = tp.Integrator(method="dop853", step_size=step)
    x0 = torch.as_tensor(ps.x0)
    evaluation = best(lambda: tp.endpoint_jacobian(prob.system, prob.basis, x0, res.lam, prob.T, integrator=integ))
    sensitivity = best(lambda: res.sensitivity())
    target_only = best(lambda: res.sensitivity(wrt=("target",)))
    S = res.sensitivity()
    out = dict(cpu=cpu_model() or platform.processor(), threads=1, B=B, step=step, same_step=int(ok.sum()),
               converged=int(res.converged.sum()), valid=int(S.valid.sum()), evaluation_seconds=evaluation,
               sensitivity_seconds=sensitivity, ratio=sensitivity / evaluation,
               evaluations_per_sample=S.evaluations, target_only_seconds=target_only,
               target_only_ratio=target_only / evaluation,
               target_only_evaluations_per_sample=res.sensitivity(wrt=("target",)).evaluations,
               load_average=os.getloadavg())
    atomic_write_json(RESULT, out)
    print(out)


if __name__ == "__main__":
    main()
