"""Benchmarks: ``torchplan bench [--quick] [--device cpu|cuda] [--json FILE]``.

Workloads (docs/benchmarks.md):

* **W1** the paper problem alone (``B = 1``), both modes: time to
  ``||e1|| <= 1e-6`` and iterations.  The fastest setting is run to
  convergence; slower settings are timed over a few iterations and
  extrapolated to the same iteration count (flagged ``extrapolated``).
* **W2** random ship problems (:func:`sample_problems`, fixed seed) for each
  batch size: sample-iterations per second over a fixed number of
  iterations (one sample-iteration = one rollout + Jacobian + update of one
  problem; ``k`` updates are timed from the call's start to the start of
  its last evaluation, exactly ``k`` evaluations + updates as in the
  baseline's count; ``rate_*_whole`` also counts the last evaluation;
  nothing converges at ``tol = 1e-300``; the autograd Jacobian,
  seconds per iteration, is timed over one iteration and only up to
  ``B = 16`` since its graph grows with the number of steps), and, for the
  fastest setting, the time until the whole batch has converged (at most
  ``converge_iter`` iterations, ``B <= converge_max_b``).
* **memory**: peak memory per sample of one iteration, measured in a fresh
  subprocess: CPU ``(peak RSS - RSS before) / B`` (``ru_maxrss``; an upper
  bound; the subprocess runs with ``MALLOC_MMAP_THRESHOLD_=65536`` so that
  freed large tensors leave the RSS), CUDA ``torch.cuda.max_memory_allocated / B``.
* **breakdown** (not quick): the integration alone (one
  ``rollout(..., sensitivity=True)``, what the variational Jacobian costs)
  against a whole iteration, per setting, at the smallest and largest ``B``.
* **compile**: first-call seconds; for the generated kernel also in fresh
  processes with an empty and with a warm disk cache (codegen + compiler,
  then cached).
* **load**: ``uptime`` and the load average at every section (the machine
  may be shared).
* **baseline**: :class:`~torchplan.ship.baseline.CasadiShipPlanner` (compiled
  CasADi, per problem, plain loop), measured in the same process run;
  every torchplan figure is also given as a ratio to it.

Timings record wall and process-CPU seconds (the machine may be shared;
CPU time is the steadier figure when other processes compete).

Threads: torch runs one thread (``torch.set_num_threads(1)``) and the C++
kernel the workers of its setting (:data:`THREADS`, else one), so that a row
is a per-core figure unless its name says otherwise.  Every W1, W2,
breakdown and convergence row records ``kernel_threads`` (``None`` where no
C++ kernel ran) and ``torch_threads``; ``machine`` records the logical
(``cores``), physical (``physical_cores``) and allowed (``affinity_cpus``)
CPUs and torch's thread count before the bench pinned it
(``torch_default_threads``: the kernel's default outside the bench).
"""
from __future__ import annotations

import os
import time

from ..atomic import atomic_write_json
from .bench_baseline import _baseline, _baseline_converge
# the torchplan side (torchplan/studies/bench_timing.py); every name stays importable from here
from .bench_timing import (_KERNEL_FIRST_CALL, AUTOGRAD_MAX_B, BENCH_STEP, SETTINGS, THREADS, _integrator,  # noqa: F401
                           _kernel_first_calls, _kernel_threads, _memory, _rollout_time, _sync, _timed_iterations,
                           _timed_plan, _to, _uptime, _warm, machine_info, memory_probe, ran, sample_problems,
                           threads_used)

__all__ = ["run_bench", "sample_problems", "SETTINGS", "THREADS", "machine_info"]


# ----------------------------------------------------------------------------- main driver
def run_bench(*, quick: bool = False, device: str = "cpu", sizes=None, settings=None, dt: float = 2.0,
              iters: int | None = None, baseline: bool = True, converge: bool = True, memory: bool = True,
              converge_iter: int = 500, converge_max_b: int = 256, json_path: str | None = None,
              log=print) -> dict:
    """Run W1, W2, memory and the baseline; returns a JSON-ready dict.

    With ``json_path`` the figures so far are written there after every
    section (an interrupted run keeps what it measured).
    """
    import torch

    from ..ship.problem import paper_problem

    default_threads = torch.get_num_threads()  # the kernel's workers outside the bench (kernel_threads)
    torch.set_num_threads(1)
    cuda = device.startswith("cuda")
    if sizes is None:
        sizes = [1, 16] if quick else ([1, 256, 4096, 65536] if cuda else [1, 16, 256, 4096])
    if settings is None:
        if quick:
            settings = ["kernel/variational", "fused/variational", "torchdiffeq/autograd"]
        elif cuda:
            settings = ["torchdiffeq/variational", "fused/variational", "fused+compile/variational", "kernel/variational"]
        else:
            settings = ["torchdiffeq/variational", "fused/variational", "fused+compile/variational",
                        "kernel/variational", "kernel/variational/2threads", "torchdiffeq/autograd"]
    for s in settings:
        if s not in SETTINGS:
            raise ValueError(f"settings: unknown {s!r}; expected some of {sorted(SETTINGS)}")
    iters = iters or (1 if quick else 3)
    fastest = next((s for s in ("kernel/variational", "fused+compile/variational", "fused/variational") if s in settings),
                   settings[0])
    out = dict(machine=machine_info(device, torch_default_threads=default_threads), config=dict(quick=quick, device=device, sizes=list(sizes), settings=settings,
                                                         dt=dt, iters=iters, fastest=fastest, step=BENCH_STEP), compile={},
               w1=[], w2=[], converge=[], memory=[], breakdown=[], load=[], baseline=None)
    t_all = time.perf_counter()

    def load(section):
        try:
            out["load"].append(dict(section=section, time=time.perf_counter() - t_all, uptime=_uptime(),
                                    load_average=os.getloadavg()))
        except OSError:
            pass

    def save():
        if json_path:
            out["total_time"] = time.perf_counter() - t_all
            atomic_write_json(json_path, out)

    cp = None
    load("start")
    if baseline:
        try:
            out["baseline"], cp = _baseline(dt, n_problems=4 if quick else 16, iters=2 if quick else 20,
                                            w1_iter=5 if quick else 1000, log=log)
        except ImportError:
            log("baseline: casadi not installed (pip install 'torchplan[bench]'); skipped")

    for s in settings:
        out["compile"][s] = _warm(s, dt, device, sizes, log)
    load("compile")
    save()

    # W1: the paper problem, both modes
    pp = _to(paper_problem(), device)
    w1_iters = {}
    w1_settings = [fastest] if quick else [fastest] + [x for x in settings if x != fastest]
    for s in w1_settings:
        for mode in ("single", "priority"):
            full = (s == fastest) and not quick
            kw = dict(max_iter=1000) if full else dict(max_iter=1, tol=1e-300)
            res, wall, cpu = _timed_plan(pp, mode, name=s, dt=dt, device=device, **kw)
            it = int(res.iterations[0])
            row = dict(setting=s, mode=mode, measured_iterations=it, wall=wall, cpu=cpu, **ran(res),
                       **threads_used(s, res, device), error_norm=float(res.error_norm[0]), status=res.status_labels()[0])
            if full:
                w1_iters[mode] = it
                row.update(iterations=it, extrapolated=False)
            else:
                target_it = w1_iters.get(mode) or (out["baseline"] or {}).get("w1", {}).get(mode, {}).get("iterations") or 270
                per = 1.0 / (it + 1)  # it updates + 1 evaluation
                row.update(iterations=target_it, extrapolated=True, wall=wall * per * (target_it + 1),
                           cpu=cpu * per * (target_it + 1))
            if out["baseline"]:
                b = out["baseline"]["w1"][mode]
                if b["converged"] or quick:
                    scale = 1.0 if b["converged"] else (row["iterations"] + 1) / (b["iterations"] + 1)
                    row["ratio_wall"] = row["wall"] / (b["wall"] * scale)
                    row["ratio_cpu"] = row["cpu"] / (b["cpu"] * scale)
            out["w1"].append(row)
            save()
            log(f"W1 {s:<27} {mode:<8} {row['iterations']:>4} it {row['wall']:8.2f} s wall {row['cpu']:8.2f} s cpu"
                + (" (extrapolated)" if row["extrapolated"] else "")
                + (f"  x{row['ratio_wall']:.1f} baseline" if "ratio_wall" in row else ""))

    load("w1")
    # W2 throughput
    for B in sizes:
        prob = _to(sample_problems(B, seed=0), device)
        for s in settings:
            if SETTINGS[s][0] == "autograd" and B > AUTOGRAD_MAX_B:
                continue
            k = 1 if SETTINGS[s][0] == "autograd" else iters  # autograd: seconds per iteration
            res, wall, cpu, iw, ic = _timed_iterations(prob, "priority", name=s, dt=dt, device=device, iters=k,
                                                       tol=1e-300)
            si = int(res.iterations.sum())
            row = dict(setting=s, B=B, sample_iterations=si, wall=wall, cpu=cpu, iter_wall=iw, iter_cpu=ic,
                       rate_wall=si / iw, rate_cpu=si / ic, rate_wall_whole=si / wall, rate_cpu_whole=si / cpu,
                       **ran(res), **threads_used(s, res, device))
            if out["baseline"]:
                for clock in ("wall", "cpu"):
                    base = out["baseline"]["w2"][f"rate_{clock}"]
                    row[f"ratio_{clock}"] = row[f"rate_{clock}"] / base
                    row[f"ratio_{clock}_whole"] = row[f"rate_{clock}_whole"] / base
            out["w2"].append(row)
            save()
            log(f"W2 {s:<27} B={B:<6} {row['rate_wall']:10.1f} sample-it/s wall {row['rate_cpu']:10.1f} cpu"
                + (f"  x{row['ratio_wall']:.2f} baseline (cpu x{row['ratio_cpu']:.2f})" if "ratio_wall" in row else ""))

    load("w2")
    # where the time goes: the integration (rollout + sensitivity) alone against a whole iteration
    if not quick:
        for B in sorted({min(sizes), max(sizes)}):
            for s in settings:
                if SETTINGS[s][0] != "variational":
                    continue
                it = next((r for r in out["w2"] if r["setting"] == s and r["B"] == B), None)
                if it is None:
                    continue
                reps = max(1, min(20, int(2.0 / max(it["wall"] / iters, 1e-4))))
                rw, rc = _rollout_time(s, B, dt, device, reps)
                per_it_w, per_it_c = it["iter_wall"] / iters, it["iter_cpu"] / iters  # evaluation + update
                row = dict(setting=s, B=B, rollout_wall=rw, rollout_cpu=rc, iteration_wall=per_it_w,
                           iteration_cpu=per_it_c, rollout_share_cpu=rc / per_it_c,
                           kernel_threads=it["kernel_threads"], torch_threads=it["torch_threads"])
                out["breakdown"].append(row)
                log(f"breakdown {s:<27} B={B:<6} rollout {rc * 1e3:9.2f} ms cpu of {per_it_c * 1e3:9.2f} ms per iteration "
                    f"({row['rollout_share_cpu']:.0%})")
        save()

    # W2 time to convergence (fastest setting; the baseline on a subset, scaled to B)
    if converge and not quick:
        base_c = _baseline_converge(cp, 8, converge_iter) if cp is not None else None
        out["baseline_converge"] = base_c
        for B in [b for b in sizes if b <= converge_max_b]:
            prob = _to(sample_problems(B, seed=0), device)
            res, wall, cpu = _timed_plan(prob, "priority", name=fastest, dt=dt, device=device, max_iter=converge_iter)
            labels = res.status_labels()
            row = dict(setting=fastest, B=B, wall=wall, cpu=cpu, converged_fraction=labels.count("converged") / B, **ran(res),
                       **threads_used(fastest, res, device),
                       iterations_mean=float(res.iterations.double().mean()), iterations_max=int(res.iterations.max()))
            if base_c:
                row["baseline_wall_estimate"] = base_c["wall_per_problem"] * B
                row["baseline_cpu_estimate"] = base_c["cpu_per_problem"] * B
                row["speedup_wall"] = row["baseline_wall_estimate"] / wall
                row["speedup_cpu"] = row["baseline_cpu_estimate"] / cpu
            out["converge"].append(row)
            save()
            log(f"W2-converge {fastest} B={B}: {wall:.1f} s wall, {row['converged_fraction']:.0%} converged, "
                f"mean {row['iterations_mean']:.0f} it" + (f", x{row['speedup_wall']:.1f} faster than the baseline" if base_c else ""))

    load("converge")
    if memory:
        mem_b = max(sizes)
        for s in (settings[:1] if quick else [x for x in settings if x not in THREADS]):
            b = min(mem_b, AUTOGRAD_MAX_B) if SETTINGS[s][0] == "autograd" else mem_b
            out["memory"].append(_memory(s, b, dt, device, log))
            save()
    load("end")
    save()
    out["total_time"] = time.perf_counter() - t_all
    return out
