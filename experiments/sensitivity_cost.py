"""What a plan's sensitivity (the layer's backward pass) costs, against one end-point evaluation, at B = 1,024.

Regenerates ``experiments/results/sensitivity_cost.json`` (``docs/sensitivity.md``, "Left out"): 1,024 Monte
Carlo problems (the default distribution, son-nomoto) planned in priority mode with the defaults; then, one
thread, the best of 7 interleaved rounds: ``res.sensitivity()`` (with the whole Lagrangian Hessian, what ``replan`` and the
warm starts use), and what the layer's backward pass computes, ``res.sensitivity(hessian=False)`` when ``x0``
requires grad and ``res.sensitivity(wrt=("target",), hessian=False)`` when only the target does, against one
batched ``endpoint_jacobian`` (a rollout with its Jacobian) on the same plans at the largest step (most
plans converged at it), and against one evaluation of every plan on its own step (the sensitivity's
discretisation: a few plans converged at finer steps).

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
from torchplan.sensitivity import step_groups
from torchplan.studies.amortized import ship_problems
from torchplan.studies.sampling import SamplerConfig, sample_problems

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "experiments" / "results" / "sensitivity_cost.json"


def best_interleaved(fns: dict, reps: int = 7) -> dict:
    """``{name: best seconds}`` over ``reps`` rounds, each round running every function once in turn (a slow
    spell of the machine hits all of them alike)."""
    out = dict.fromkeys(fns, float("inf"))
    for _ in range(reps):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            out[name] = min(out[name], time.perf_counter() - t0)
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
    groups = step_groups(res)  # one evaluation of every plan on its own step (the sensitivity's discretisation)

    def own_steps():
        for sel, g in groups:
            tp.endpoint_jacobian(prob.system, prob.basis, x0[sel], res.lam[sel], prob.T, integrator=g)

    wrts = {"backward_x0": ("target", "x0"), "backward_target": ("target",)}
    t = best_interleaved(dict(
        evaluation=lambda: tp.endpoint_jacobian(prob.system, prob.basis, x0, res.lam, prob.T, integrator=integ),
        own=own_steps, sensitivity=lambda: res.sensitivity(),
        **{name: (lambda w=w: res.sensitivity(wrt=w, hessian=False)) for name, w in wrts.items()}))
    evaluation, evaluation_own, sensitivity = t["evaluation"], t["own"], t["sensitivity"]
    runs = {name: (t[name], res.sensitivity(wrt=w, hessian=False)) for name, w in wrts.items()}
    S = res.sensitivity()
    out = dict(cpu=cpu_model() or platform.processor(), threads=1, B=B, step=step, same_step=int(ok.sum()),
               converged=int(res.converged.sum()), valid=int(S.valid.sum()), evaluation_seconds=evaluation,
               sensitivity_seconds=sensitivity, ratio=sensitivity / evaluation,
               evaluations_per_sample=S.evaluations, load_average=os.getloadavg())
    out.update(evaluation_own_steps_seconds=evaluation_own, steps=len(groups),
               ratio_own_steps=sensitivity / evaluation_own)
    for name, (seconds, sens) in runs.items():
        out.update({f"{name}_seconds": seconds, f"{name}_ratio": seconds / evaluation,
                    f"{name}_ratio_own_steps": seconds / evaluation_own,
                    f"{name}_evaluations_per_sample": sens.evaluations, f"{name}_valid": int(sens.valid.sum()),
                    f"{name}_max_rel_difference": float(((sens.target - S.target).norm(dim=(1, 2))
                                                         / S.target.norm(dim=(1, 2)))[sens.valid].max())})
    atomic_write_json(RESULT, out)
    print(out)


if __name__ == "__main__":
    main()
