"""The generated C++ kernel alone: two source trees side by side, and fixed-step methods side by side.

* :func:`compare_trees`: the sensitivity kernel (``tp_sens``, one worker) of two source trees, each in its
  own subprocesses (``PYTHONPATH=<tree>``, one torch thread, ``TORCHPLAN_KERNEL_THREADS=1``), so each compiles
  and loads the kernel its own code generator writes.  The subprocesses alternate, ``rounds`` times per
  batch size; each times ``reps`` calls of the prepared kernel call
  (:meth:`~torchplan.integrate.kernel.cpu.KernelBackend.prepare`: one library call on fresh outputs, what
  the planner calls every iteration) on the paper case (son-nomoto ship, 750 RK4 steps of 2 s) at the bench's
  sample problems (:func:`kernel_call`).  The child runs this file by path (``python -P``), so the measuring
  code is this tree's whatever the measured tree holds.
* :func:`compare_methods`: one sensitivity rollout of the paper case (B copies of its ``x0`` and ``lam0``)
  through the prepared kernel call with each of :data:`METHODS` (RK4 at 2 s against DOP853 at 15 s and
  20 s), the settings alternating call by call, and each setting's end point against two references.

Times are the calling thread's CPU time (``time.thread_time``), the minimum and the median over all calls;
``sample_iterations_per_s = B / minimum`` (one sample-iteration: one rollout with its variational equations
of one sample).  Written by ``experiments/bench_kernel_speed.py`` (``results/kernel_speed.json``) and
``experiments/bench_kernel_dop853.py`` (``results/kernel_dop853.json``).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

__all__ = ["METHODS", "compare_methods", "compare_trees", "git_info", "kernel_call", "tree_row"]

#: the settings of :func:`compare_methods`: ``(method, step [s])``, the first one the reference of the ratios
METHODS = (("rk4", 2.0), ("dop853", 15.0), ("dop853", 20.0))
#: the source folders whose modification marks a tree's kernel as changed (``kernel_sources_modified``)
KERNEL_SOURCES = ("torchplan/integrate/", "torchplan/systems/", "torchplan/ship/")


def _git(path: str, *args) -> str | None:
    try:
        return subprocess.run(["git", "-C", path, *args], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def git_info(path: str) -> dict:
    """The tree at ``path``: ``commit``, ``branch``, ``kernel_sources_tree`` (git's tree hash of
    ``torchplan/integrate/kernel`` at HEAD), ``modified_files`` (tracked files changed in the work tree) and
    ``kernel_sources_modified`` (one of them under :data:`KERNEL_SOURCES`); ``None`` fields outside git."""
    status = _git(path, "status", "--porcelain", "--untracked-files=no") or ""
    dirty = [ln.split(maxsplit=1)[-1] for ln in status.splitlines()]
    return dict(commit=_git(path, "rev-parse", "HEAD"), branch=_git(path, "rev-parse", "--abbrev-ref", "HEAD"),
                kernel_sources_tree=_git(path, "rev-parse", "HEAD:torchplan/integrate/kernel"), modified_files=dirty,
                kernel_sources_modified=any(f.startswith(KERNEL_SOURCES) for f in dirty))


def _rel(a, b) -> float:
    """``max |a - b| / max |b|`` over all entries."""
    return ((a - b).abs().max() / b.abs().max()).item()


def kernel_call(*, batch: int, reps: int, ref_samples: int = 16, save: str | None = None) -> dict:
    """Time ``reps`` prepared kernel calls on the first ``batch`` sample problems of the imported torchplan.

    Returns ``times`` (CPU s per call), ``torchplan`` (the imported package's folder), ``library`` (the loaded
    shared library), ``ref_rel`` (``{x_T, xi_T, samples}``: the largest relative difference against
    ``torchdiffeq`` on the first ``ref_samples`` samples; ``None`` for 0), ``torch_threads`` and
    ``kernel_threads``.  ``save``: a ``torch.save`` file of the end points ``x_T (B, n)``, ``xi_T (B, n, d)``.
    Checks that the prepared call gives the bits of ``rollout``.
    """
    import torch

    import torchplan.integrate
    from torchplan.integrate import Integrator, rollout
    from torchplan.integrate.backend import RolloutRequest
    from torchplan.integrate.kernel import cpu as kcpu
    from torchplan.ship.problem import paper_problem
    from torchplan.studies.bench_timing import sample_problems

    prob = paper_problem("son-nomoto")
    system, basis = prob.system, prob.basis
    integ = Integrator(step_size=2.0, backend="kernel")
    sp = sample_problems(max(batch, 8), seed=0)
    x0, lam = sp.x0[:batch].contiguous(), sp.lam0[:batch].contiguous()
    req = RolloutRequest(system=system, basis=basis, x0=x0, lam=lam, T=prob.T, integrator=integ, times=None,
                         sensitivity=True)
    run = kcpu.KernelBackend().prepare(req)
    if run is None:
        raise RuntimeError("the kernel backend cannot prepare this request")
    tr = run(x0, lam)  # compiles or loads the library
    check = rollout(system, basis, x0, lam, prob.T, integrator=integ, sensitivity=True)
    if not (check.backend == "kernel" and torch.equal(check.x_T, tr.x_T) and torch.equal(check.xi_T, tr.xi_T)):
        raise RuntimeError("the prepared kernel call and rollout() disagree")
    times = []
    for _ in range(reps):
        c0 = time.thread_time()
        run(x0, lam)
        times.append(time.thread_time() - c0)
    ref_rel = None
    if ref_samples:
        k = min(ref_samples, batch)
        ref = rollout(system, basis, x0[:k], lam[:k], prob.T, integrator=Integrator(step_size=2.0, backend="torchdiffeq"),
                      sensitivity=True)
        ref_rel = dict(x_T=_rel(tr.x_T[:k], ref.x_T), xi_T=_rel(tr.xi_T[:k], ref.xi_T), samples=k)
    if save:
        torch.save(dict(x_T=tr.x_T, xi_T=tr.xi_T), save)
    package = os.path.dirname(os.path.dirname(os.path.abspath(torchplan.integrate.__file__)))
    return dict(times=times, torchplan=package, library=kcpu.kernel_library(system, basis.owner),
                ref_rel=ref_rel, torch_threads=torch.get_num_threads(), kernel_threads=kcpu.kernel_threads())


def tree_row(batch: int, runs: dict, info: dict, ends: dict, *, reps: int, rounds: int, load_average) -> dict:
    """One row of :func:`compare_trees` from what the subprocesses gave: ``runs[tree]`` (CPU s of every call),
    ``info[tree]`` (a :func:`kernel_call` record with ``ref_rel``) and ``ends[tree]`` (``{x_T, xi_T}``)."""
    import torch

    a, b = ends["after"], ends["before"]
    row = dict(batch=batch, reps_per_round=reps, rounds=rounds, load_average=load_average,
               bit_identical=all(torch.equal(a[q], b[q]) for q in ("x_T", "xi_T")),
               max_rel_after_vs_before={q: _rel(a[q], b[q]) for q in ("x_T", "xi_T")})
    for k in ("before", "after"):
        ts = sorted(runs[k])
        row[k] = dict(min_cpu_ms=1e3 * ts[0], median_cpu_ms=1e3 * ts[len(ts) // 2], calls=len(ts),
                      sample_iterations_per_s=batch / ts[0], library=os.path.basename(info[k]["library"]),
                      torch_threads=info[k]["torch_threads"], kernel_threads=info[k]["kernel_threads"],
                      max_rel_vs_torchdiffeq=info[k]["ref_rel"])
    row["speedup_min"] = row["before"]["min_cpu_ms"] / row["after"]["min_cpu_ms"]
    return row


def compare_trees(trees: dict, *, batches=(4096, 1), reps=None, rounds: int = 4, ref_samples: int = 16,
                  log=print) -> list[dict]:
    """:func:`kernel_call` of ``trees["before"]`` and ``trees["after"]`` (source folders) in alternating
    subprocesses, ``rounds`` per batch size (``reps``: calls per subprocess, one per batch size; default 5 at
    B >= 1024, 300 at B = 1, else 20; the first two rounds also check against torchdiffeq).  Returns one
    :func:`tree_row` per batch size."""
    import torch

    reps = list(reps or [5 if b >= 1024 else 300 if b == 1 else 20 for b in batches])
    if len(reps) != len(batches):
        raise ValueError(f"reps: one count per batch size ({len(batches)}), got {len(reps)}")
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", TORCHPLAN_KERNEL_THREADS="1")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for B, r in zip(batches, reps):
            runs, info = {k: [] for k in ("before", "after")}, {}
            for rnd in range(rounds):
                for k in (("before", "after") if rnd % 2 == 0 else ("after", "before")):
                    save = os.path.join(tmp, f"{k}-{B}.pt")
                    args = dict(batch=B, reps=r, ref_samples=ref_samples if rnd < 2 else 0, save=save)
                    p = subprocess.run([sys.executable, "-P", os.path.abspath(__file__), json.dumps(args)],
                                       env=dict(env, PYTHONPATH=trees[k]), capture_output=True, text=True, cwd=tmp)
                    if p.returncode:
                        raise RuntimeError(f"{k} tree failed at B = {B}:\n{p.stderr[-2000:]}")
                    out = json.loads(p.stdout.strip().splitlines()[-1])
                    if not out["torchplan"].startswith(os.path.abspath(trees[k])):
                        raise RuntimeError(f"{k}: imported {out['torchplan']}, not the tree {trees[k]}")
                    runs[k] += out["times"]
                    if out["ref_rel"] is not None:
                        info[k] = out
            ends = {k: torch.load(os.path.join(tmp, f"{k}-{B}.pt")) for k in ("before", "after")}
            rows.append(tree_row(B, runs, info, ends, reps=r, rounds=rounds, load_average=os.getloadavg()))
            row = rows[-1]
            log(f"B = {B}: before {row['before']['min_cpu_ms']:.3f} ms (median {row['before']['median_cpu_ms']:.3f}), "
                f"after {row['after']['min_cpu_ms']:.3f} ms (median {row['after']['median_cpu_ms']:.3f}), "
                f"x{row['speedup_min']:.3f}, bit-identical {row['bit_identical']}, load {row['load_average'][0]:.2f}")
    return rows


def compare_methods(*, batches=(1, 1024), reps=None, rounds: int = 5, methods=METHODS, log=print) -> dict:
    """The prepared kernel call of the paper case with each of ``methods``, alternating call by call.

    ``reps``: calls per setting and round, one per batch size (default 200 at B = 1, 3 at B >= 1024, else
    20).  Returns ``settings`` (names ``"method@steps"``), ``rows`` (per batch size each setting's
    ``min_ms``, ``median_ms``, ``calls`` and ``"ratio NAME / FIRST"``, ``"ratio_median NAME / FIRST"``) and
    ``accuracy`` (B = 1: ``steps`` and the position error [m] and heading error [rad] at T against
    ``torchdiffeq``'s dopri8 at rtol = atol = 1e-13, ``vs_dopri8_1e13``, and against the kernel's DOP853
    at a 1 s step, ``vs_dop853_1s``), with ``problem`` and ``load_average_start``.
    """
    import torch
    from torchdiffeq import odeint

    from ..integrate import Integrator
    from ..integrate.backend import RolloutRequest
    from ..integrate.kernel import cpu as kcpu
    from ..integrate.rhs import state_rhs
    from ..integrate.settings import time_grid
    from ..ship.problem import paper_problem

    f64 = torch.float64
    prob = paper_problem("son-nomoto")
    system, basis, T = prob.system, prob.basis, float(prob.T)
    x1, l1 = torch.tensor([prob.x0], dtype=f64), torch.tensor([prob.lam0], dtype=f64)
    reps = list(reps or [200 if B == 1 else 3 if B >= 1024 else 20 for B in batches])
    names = [f"{m}@{h:g}s" for m, h in methods]

    def request(x0, lam, method, h, sensitivity):
        return RolloutRequest(system=system, basis=basis, x0=x0, lam=lam, T=T, times=None, sensitivity=sensitivity,
                              integrator=Integrator(method=method, step_size=h, backend="kernel"))

    ref = odeint(state_rhs(system, basis, basis.mask(dtype=f64), l1), x1, torch.tensor([0.0, T], dtype=f64),
                 method="dopri8", rtol=1e-13, atol=1e-13)[-1]
    fine = kcpu.KernelBackend().run(request(x1, l1, "dop853", 1.0, False)).x_T
    rec = dict(kernel_threads=kcpu.kernel_threads(), torch_threads=torch.get_num_threads(),
               problem=dict(variant="son-nomoto", T=T, x0=list(prob.x0), lam0=list(prob.lam0)),
               load_average_start=os.getloadavg(), settings=names, rows=[], accuracy={})
    for B, r in zip(batches, reps):
        x0, lam = x1.repeat(B, 1).contiguous(), l1.repeat(B, 1).contiguous()
        runs = {}
        for (method, h), name in zip(methods, names):
            req = request(x0, lam, method, h, True)
            run = kcpu.KernelBackend().prepare(req)
            if run is None:
                raise RuntimeError(f"{name}: the kernel backend cannot prepare this request")
            tr = run(x0, lam)  # compiles or loads the library
            check = kcpu.KernelBackend().run(req)
            if not (torch.equal(check.x_T, tr.x_T) and torch.equal(check.xi_T, tr.xi_T)
                    and torch.equal(tr.x_T, tr.x_T[:1].expand_as(tr.x_T))):  # every copy the same bits
                raise RuntimeError(f"{name}: the prepared call, run() and the copies disagree")
            runs[name] = dict(run=run, times=[])
            if B == 1:
                e, f = (tr.x_T[0] - ref[0]).abs(), (tr.x_T[0] - fine[0]).abs()
                rec["accuracy"][name] = dict(
                    steps=int(time_grid(T, h).numel() - 1),
                    vs_dopri8_1e13=dict(position_m=float(e[:2].norm()), heading_rad=float(e[2])),
                    vs_dop853_1s=dict(position_m=float(f[:2].norm()), heading_rad=float(f[2])))
        for rnd in range(rounds):
            for _ in range(r):
                for name in (names if rnd % 2 == 0 else names[::-1]):
                    c0 = time.thread_time()
                    runs[name]["run"](x0, lam)
                    runs[name]["times"].append(time.thread_time() - c0)
        row = dict(batch=B, reps_per_round=r, rounds=rounds, load_average=os.getloadavg())
        for name in names:
            ts = sorted(runs[name]["times"])
            row[name] = dict(min_ms=1e3 * ts[0], median_ms=1e3 * ts[len(ts) // 2], calls=len(ts))
        for name in names[1:]:
            row[f"ratio {name} / {names[0]}"] = row[name]["min_ms"] / row[names[0]]["min_ms"]
            row[f"ratio_median {name} / {names[0]}"] = row[name]["median_ms"] / row[names[0]]["median_ms"]
        rec["rows"].append(row)
        log(f"B = {B}: " + ", ".join(f"{n} {row[n]['min_ms']:.4g} ms" for n in names) + "; ratios "
            + ", ".join(f"{row[f'ratio {n} / {names[0]}']:.3f}" for n in names[1:])
            + f"; load {row['load_average'][0]:.2f}")
    return rec


if __name__ == "__main__":  # the child of compare_trees: python -P this_file '{"batch": ..., ...}'
    sys.stdout.write(json.dumps(kernel_call(**json.loads(sys.argv[1]))) + "\n")
