"""What a plan's sensitivity (the layer's backward pass) costs, against one end-point evaluation, at B = 1,024.

Regenerates ``experiments/results/sensitivity_cost.json`` (``docs/sensitivity.md``, "What the backward pass
costs"): 1,024 Monte Carlo problems (the default distribution, son-nomoto) planned in priority and in single
mode with the defaults; then, per mode, one thread, the best of 7 interleaved rounds: ``res.sensitivity()``
(the whole ``S_x0`` and, in priority mode, the whole Lagrangian Hessian: what ``replan`` and the warm starts
use), the layer's backward pass, :func:`torchplan.plan_vjp` for a random gradient with and without the
start, and in priority mode ``res.sensitivity(hessian=False)`` (the whole ``S_x0`` with the Hessian on the
tangent space only: the backward pass before the adjoint form), against one batched ``endpoint_jacobian`` (a
rollout with its Jacobian) on the same plans at the largest step (most plans converged at it), and against
one evaluation of every plan on its own step (the sensitivity's discretisation: a few plans converged at
finer steps).  The backward pass runs twice: on its default route (the generated reverse kernel:
:func:`torchplan.endpoint_vjp`) and on its difference route (the reverse kernel switched off, as without a
compiler or on CUDA); one reverse pass and one state-only rollout are timed beside them.  The products are
compared with the whole sensitivity contracted with the same gradient, and in single mode with the exact
``-dy/dx0^T b`` (``dy/dx0`` by autograd through the eager rollout), which also judges the whole sensitivity's
``dy/dx0`` (central differences), column by column.

Usage: ``OMP_NUM_THREADS=1 python experiments/sensitivity_cost.py``, then
``python experiments/render_docs.py docs/sensitivity.md``.
"""
from __future__ import annotations

import os
import platform
import sys
import time
from functools import partial
from pathlib import Path
from unittest.mock import patch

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


def _rows_rel(a, b, valid) -> float:
    """The largest per-sample relative difference ``||a - b|| / ||b||`` over the ``valid`` samples."""
    return float(((a - b).norm(dim=1) / b.norm(dim=1))[valid].max())


def _scaled(a, b, S, g, valid) -> float:
    """The largest per-sample ``||a - b|| / (||S||_F ||g||)``: the difference of the products ``a`` and ``b = S^T g``
    on the scale of the matrix and the gradient (a product that cancels to near zero does not inflate it)."""
    return float(((a - b).norm(dim=1) / (S.norm(dim=(1, 2)) * g.norm(dim=1)))[valid].max())


def _start_jacobian_by_differences(prob, res, x0, groups):
    """``(B, r, n)``: ``dy/dx0`` as the whole sensitivity takes it (:func:`torchplan.sensitivity.endpoint_derivatives`:
    central differences of end points, steps ``eps^(1/3) max(|x0_j|, 1)``), every component, on each plan's step."""
    from torchplan.sensitivity import endpoint_derivatives

    out = torch.full((len(res), prob.system.r, prob.system.n), float("nan"), dtype=torch.float64)
    with patch.object(type(prob.system), "planar_pose", None):
        for sel, gi in groups:
            out[sel] = endpoint_derivatives(prob.system, prob.basis, x0[sel], res.lam[sel].detach(), prob.T,
                                            integrator=gi)["Jx"]
    return out


def without_reverse_kernel(fn):
    """``fn()`` with the sensitivity and the backward pass on their difference routes (as without a compiler)."""
    import torchplan.adjoint
    import torchplan.sensitivity

    off = lambda *a, **k: "switched off"  # noqa: E731
    with patch.object(torchplan.adjoint, "reverse_kernel_available", off), \
            patch.object(torchplan.sensitivity, "reverse_kernel_available", off):
        return fn()


def main() -> None:
    torch.set_num_threads(1)
    sys.path.insert(0, str(ROOT / "experiments"))
    from _common import cpu_model

    B = 1024
    ps = sample_problems(SamplerConfig(), 0, np.arange(B))
    prob = ship_problems("son-nomoto", ps)
    x0 = torch.as_tensor(ps.x0)
    out = dict(cpu=cpu_model() or platform.processor(), threads=1, B=B)
    for mode in ("priority", "single"):
        res = prob.solve(mode)
        step = float(res.info["step_size"].max())
        ok = res.info["step_size"] == step
        integ = tp.Integrator(method="dop853", step_size=step)
        groups = step_groups(res)  # one evaluation of every plan on its own step (the sensitivity's discretisation)
        g = torch.randn(res.lam.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(0))

        def own_steps(res=res, groups=groups):
            for sel, gi in groups:
                tp.endpoint_jacobian(prob.system, prob.basis, x0[sel], res.lam[sel], prob.T, integrator=gi)

        w = torch.randn(len(res), 1, prob.system.r, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
        fns = dict(evaluation=lambda: tp.endpoint_jacobian(prob.system, prob.basis, x0, res.lam, prob.T, integrator=integ),
                   own=own_steps, sensitivity=lambda: res.sensitivity(),
                   state=lambda: tp.endpoint_map(prob.system, prob.basis, x0, res.lam, prob.T, integrator=integ),
                   reverse_pass=lambda: tp.endpoint_vjp(prob.system, prob.basis, x0, res.lam, prob.T, w, integrator=integ),
                   backward_target=lambda: tp.plan_vjp(res, g, start=False),
                   backward_x0=lambda: tp.plan_vjp(res, g))
        if mode == "priority":  # the whole S_x0 with H on the tangent space only: the backward pass of stop 32
            fns["whole_x0"] = lambda: res.sensitivity(hessian=False)
        # the difference routes, without the reverse kernel
        for name in ("backward_target", "backward_x0", "sensitivity") + (("whole_x0",) if mode == "priority" else ()):
            fns[f"{name}_differences"] = partial(without_reverse_kernel, fns[name])
        t = best_interleaved(fns)
        S = res.sensitivity()
        ref_t = (S.target.transpose(1, 2) @ g[..., None]).squeeze(-1)
        ref_x = (S.x0.transpose(1, 2) @ g[..., None]).squeeze(-1)
        ev = t["own"]
        rec = dict(step=step, same_step=int(ok.sum()), steps=len(groups), converged=int(res.converged.sum()),
                   valid=int(S.valid.sum()), evaluation_seconds=t["evaluation"], evaluation_own_steps_seconds=ev,
                   sensitivity_seconds=t["sensitivity"], sensitivity_ratio_own_steps=t["sensitivity"] / ev,
                   sensitivity_evaluations_per_sample=S.evaluations, sensitivity_reverse_per_sample=S.reverse)
        Sd = without_reverse_kernel(res.sensitivity)
        rec.update(sensitivity_differences_ratio_own_steps=t["sensitivity_differences"] / ev,
                   sensitivity_differences_evaluations_per_sample=Sd.evaluations,
                   sensitivity_max_rel_difference_between_routes_target=_rows_rel(
                       S.target.flatten(1), Sd.target.flatten(1), S.valid & Sd.valid),
                   sensitivity_max_rel_difference_between_routes_x0=_rows_rel(
                       S.x0.flatten(1), Sd.x0.flatten(1), S.valid & Sd.valid))
        rec.update(state_ratio=t["state"] / t["evaluation"], reverse_pass_ratio=t["reverse_pass"] / t["evaluation"])
        for name in ("backward_target", "backward_x0", "backward_target_differences", "backward_x0_differences"):
            vjp = partial(tp.plan_vjp, res, g, start="backward_x0" in name)
            v = without_reverse_kernel(vjp) if name.endswith("_differences") else vjp()
            rec.update({f"{name}_seconds": t[name], f"{name}_ratio_own_steps": t[name] / ev,
                        f"{name}_ratio": t[name] / t["evaluation"], f"{name}_evaluations_per_sample": v.evaluations,
                        f"{name}_rollouts_per_sample": v.rollouts, f"{name}_reverse_per_sample": v.reverse,
                        f"{name}_valid": int(v.valid.sum()),
                        f"{name}_max_rel_difference_target": _rows_rel(v.target, ref_t, S.valid & v.valid),
                        f"{name}_max_scaled_difference_target": _scaled(v.target, ref_t, S.target, g, S.valid & v.valid)})
            if v.x0 is not None:
                both = S.valid & v.valid
                rel = ((v.x0 - ref_x).norm(dim=1) / ref_x.norm(dim=1))[both]
                rec.update({f"{name}_max_rel_difference_x0": float(rel.max()),
                            f"{name}_median_rel_difference_x0": float(rel.median()),
                            f"{name}_max_scaled_difference_x0": _scaled(v.x0, ref_x, S.x0, g, both)})
        # dy/dx0 exact to rounding (autograd through the eager rollout of each plan's own method and step), against
        # which the whole sensitivity's central differences and the backward pass's start products are judged
        r = prob.system.r
        Jx = torch.full((len(res), r, prob.system.n), float("nan"), dtype=torch.float64)
        eye = torch.eye(r, dtype=torch.float64).expand(len(res), r, r)
        for sel, gi in groups:
            eager = tp.Integrator(method=gi.method, step_size=gi.step_size, backend="fused")
            Jx[sel] = tp.endpoint_vjp(prob.system, prob.basis, x0[sel], res.lam[sel].detach(), prob.T, eye[sel],
                                      integrator=eager).x0
        ok_s = S.valid
        if mode == "single":  # the exact start products: -Jx^T b, b = S_target^T g
            exact = -(Jx.transpose(1, 2) @ ref_t[..., None]).squeeze(-1)
            for name in ("backward_x0", "backward_x0_differences"):
                v = without_reverse_kernel(partial(tp.plan_vjp, res, g)) if name.endswith("_differences") else \
                    tp.plan_vjp(res, g)
                e = ((v.x0 - exact).norm(dim=1) / exact.norm(dim=1))[ok_s & v.valid]
                rec.update({f"{name}_max_rel_difference_x0_exact": float(e.max()),
                            f"{name}_median_rel_difference_x0_exact": float(e.median())})
        # the whole sensitivity's dy/dx0 (central differences of end points) against the exact one, column by column
        Jx_cd = _start_jacobian_by_differences(prob, res, x0, groups)
        col = ((Jx_cd - Jx).norm(dim=1) / Jx.norm(dim=1).clamp_min(1e-300))[ok_s]  # (valid, n)
        rec.update(start_jacobian_differences_max_rel=[float(c) for c in col.max(dim=0).values],
                   start_jacobian_differences_median_rel=[float(c) for c in col.median(dim=0).values])
        if "whole_x0" in t:
            W = res.sensitivity(hessian=False)
            Wd = without_reverse_kernel(partial(res.sensitivity, hessian=False))
            rec.update(whole_x0_seconds=t["whole_x0"], whole_x0_ratio_own_steps=t["whole_x0"] / ev,
                       whole_x0_evaluations_per_sample=W.evaluations, whole_x0_reverse_per_sample=W.reverse,
                       whole_x0_differences_ratio_own_steps=t["whole_x0_differences"] / ev,
                       whole_x0_differences_evaluations_per_sample=Wd.evaluations)
        out[mode] = rec
        print(mode, rec, flush=True)
    out["load_average"] = os.getloadavg()
    atomic_write_json(RESULT, out)


if __name__ == "__main__":
    main()
