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
"""
from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time

from ..atomic import atomic_write_json

__all__ = ["run_bench", "sample_problems", "SETTINGS", "THREADS", "machine_info"]

#: name -> (jacobian, integrator keyword arguments)
SETTINGS = {
    "torchdiffeq/variational": ("variational", dict(backend="torchdiffeq")),
    "fused/variational": ("variational", dict(backend="fused")),
    "fused+compile/variational": ("variational", dict(backend="fused", compile=True)),
    "kernel/variational": ("variational", dict(backend="kernel")),
    "kernel/variational/2threads": ("variational", dict(backend="kernel")),
    "torchdiffeq/autograd": ("autograd", dict(backend="torchdiffeq")),
    "fused/autograd": ("autograd", dict(backend="fused")),
}
#: kernel workers of a setting (``TORCHPLAN_KERNEL_THREADS``; torch itself stays on one thread)
THREADS = {"kernel/variational/2threads": 2}
#: the autograd Jacobian keeps the whole RK graph (O(B * steps) memory) and
#: takes seconds per iteration: W2 rows only up to this batch size
AUTOGRAD_MAX_B = 16


def sample_problems(B: int, *, seed: int = 0, r_min: float = 100.0, r_max: float = 600.0, heading: float = 0.3):
    """``B`` ship problems around the paper's: targets in an annulus.

    Target position = paper target + ``rho (cos a, sin a)`` with ``rho`` uniform
    in ``[r_min, r_max]`` m and ``a`` uniform; target heading = paper heading
    + uniform ``[-heading, heading]`` rad.  ``x0``, ``lam0`` and ``T`` are the
    paper's.  Returns a :class:`~torchplan.ship.problem.ShipProblem` (float64, CPU).
    """
    import numpy as np
    import torch

    from ..ship.problem import PAPER, ShipProblem

    rng = np.random.default_rng(seed)
    rho = rng.uniform(r_min, r_max, B)
    a = rng.uniform(0.0, 2.0 * math.pi, B)
    dphi = rng.uniform(-heading, heading, B)
    tgt = np.array(PAPER["target"], float)[None, :] + np.stack([rho * np.cos(a), rho * np.sin(a), dphi], 1)
    return ShipProblem(x0=torch.tensor(PAPER["x0"], dtype=torch.float64).repeat(B, 1),
                       target=torch.tensor(tgt, dtype=torch.float64),
                       lam0=torch.tensor(PAPER["lam0"], dtype=torch.float64).repeat(B, 1))


def machine_info(device: str = "cpu") -> dict:
    import torch

    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = dict(cpu=cpu, cores=os.cpu_count(), torch=torch.__version__, torch_threads=torch.get_num_threads(),
                python=platform.python_version(), platform=platform.platform(), device=device)
    try:
        import casadi

        info["casadi"] = casadi.__version__
    except ImportError:
        info["casadi"] = None
    if device.startswith("cuda") and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    try:
        info["load_average"] = os.getloadavg()
    except OSError:
        pass
    return info


def _integrator(name, dt):
    from ..integrate import Integrator

    jac, kw = SETTINGS[name]
    return jac, Integrator(step_size=dt, **kw)


def _sync(device):
    import torch

    if str(device).startswith("cuda"):
        torch.cuda.synchronize()


def ran(res) -> dict:
    """What integrated a timed plan: ``backend``, ``compiled`` and ``fallback`` of the :class:`PlanResult`."""
    return dict(backend=res.backend, compiled=res.compiled, fallback=res.fallback)


def _timed_plan(problem, mode, *, name, dt, device, **overrides):
    """Run ``problem.solve`` with setting ``name``; returns (result, wall, cpu)."""

    jac, integ = _integrator(name, dt)
    with _kernel_threads(name):
        _sync(device)
        w0, c0 = time.perf_counter(), time.process_time()
        res = problem.solve(mode, jacobian=jac, integrator=integ, **overrides)
        _sync(device)
        return res, time.perf_counter() - w0, time.process_time() - c0


def _timed_iterations(problem, mode, *, name, dt, device, iters, **overrides):
    """W2: ``iters`` updates of ``problem``; returns ``(result, wall, cpu, iter_wall, iter_cpu)``.

    ``wall``/``cpu``: the whole call (``iters + 1`` evaluations, ``iters``
    updates).  ``iter_wall``/``iter_cpu``: from the start of the call to the
    start of its last evaluation (taken in the planner's callback), i.e.
    exactly ``iters`` evaluations + updates, the unit the baseline's rate
    counts (its ``k`` updates take ``k + 1`` evaluations too, so its rate
    is, if anything, slightly low).
    """
    from dataclasses import replace

    from ..planner import plan

    jac, integ = _integrator(name, dt)
    tasks = problem.tasks(mode)
    settings = replace(problem.settings, gains=tuple(problem.gains[: len(tasks)]), jacobian=jac, integrator=integ,
                       max_iter=iters, **overrides)
    mark = {}

    def at_last_evaluation(state):
        if state.iteration == iters:
            _sync(device)
            mark["wall"], mark["cpu"] = time.perf_counter(), time.process_time()

    with _kernel_threads(name):
        _sync(device)
        w0, c0 = time.perf_counter(), time.process_time()
        res = plan(problem.system, problem.basis, tasks, problem.x0, problem.initial_lam(), problem.T,
                   settings=settings, callback=at_last_evaluation)
        _sync(device)
        w1, c1 = time.perf_counter(), time.process_time()
    return res, w1 - w0, c1 - c0, mark.get("wall", w1) - w0, mark.get("cpu", c1) - c0


class _kernel_threads:
    """Set ``TORCHPLAN_KERNEL_THREADS`` for setting ``name`` (1 unless :data:`THREADS` says otherwise)."""

    def __init__(self, name):
        self.n = THREADS.get(name, 1)

    def __enter__(self):
        self.old = os.environ.get("TORCHPLAN_KERNEL_THREADS")
        os.environ["TORCHPLAN_KERNEL_THREADS"] = str(self.n)

    def __exit__(self, *exc):
        if self.old is None:
            os.environ.pop("TORCHPLAN_KERNEL_THREADS", None)
        else:
            os.environ["TORCHPLAN_KERNEL_THREADS"] = self.old


def _to(problem, device):
    from dataclasses import replace

    import torch

    def mv(v):
        return torch.as_tensor(v, dtype=torch.float64).to(device)

    return replace(problem, x0=mv(problem.x0), target=mv(problem.target), lam0=mv(problem.lam0))


_KERNEL_FIRST_CALL = """
import json, resource, sys, time
import torch
from torchplan import Integrator, rollout
from torchplan.ship.problem import paper_problem
from torchplan.integrate.kernel import build
pp = paper_problem()
x0 = torch.tensor(pp.x0, dtype=torch.float64).reshape(1, -1).to(sys.argv[2])
lam = torch.tensor(pp.lam0, dtype=torch.float64).reshape(1, -1).to(sys.argv[2])
t0, c0 = time.perf_counter(), time.process_time()
tr = rollout(pp.system, pp.basis, x0, lam, pp.T, integrator=Integrator(step_size=float(sys.argv[1]), backend="kernel"),
             sensitivity=True)
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
ch = resource.getrusage(resource.RUSAGE_CHILDREN)  # the compiler
print(json.dumps(dict(wall=wall, cpu=cpu + ch.ru_utime + ch.ru_stime, compiler_cpu=ch.ru_utime + ch.ru_stime, backend=tr.backend, fallback=tr.fallback, compiles=build.STATS["compiles"],
                      compile_seconds=build.STATS["compile_seconds"])))
"""


def _kernel_first_calls(dt, device, log):
    """First rollout + Jacobian of the paper problem in a fresh process: empty cache (codegen + compile), then cached."""
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, TORCHPLAN_CACHE_DIR=cache, OMP_NUM_THREADS="1")
        for label in ("cold", "cached"):
            try:
                p = subprocess.run([sys.executable, "-c", _KERNEL_FIRST_CALL, str(dt), device], capture_output=True,
                                   text=True, env=env, timeout=600)
                out[label] = json.loads(p.stdout.strip().splitlines()[-1])
            except Exception as exc:  # report, never abort the bench
                out[label] = dict(error=str(exc)[:200])
            log(f"  kernel first call ({label} cache): {out[label].get('wall', float('nan')):.2f} s wall, "
                f"{out[label].get('cpu', float('nan')):.2f} s cpu (compiler {out[label].get('compile_seconds', float('nan')):.2f} s "
                f"wall, {out[label].get('compiler_cpu', float('nan')):.2f} s cpu)")
    return out


def _warm(name, dt, device, sizes, log):
    """Compile (first call) for every batch-size class; returns seconds per class.

    The kernel: first calls in fresh processes (cold and cached disk cache),
    then the in-process first call.
    """
    out = {}
    if SETTINGS[name][1].get("backend") == "kernel":
        if name == "kernel/variational":
            out.update(_kernel_first_calls(dt, device, log))
        prob = _to(sample_problems(1, seed=123), device)
        _, wall, cpu = _timed_plan(prob, "priority", name=name, dt=dt, device=device, max_iter=0)
        out["in-process"] = dict(wall=wall, cpu=cpu)
        return out
    if not SETTINGS[name][1].get("compile"):
        return out
    classes = sorted({1 if b == 1 else 2 for b in sizes})
    for b in classes:
        prob = _to(sample_problems(b, seed=123), device)
        _, wall, cpu = _timed_plan(prob, "priority", name=name, dt=dt, device=device, max_iter=0)
        out["B=1" if b == 1 else "B>=2"] = dict(wall=wall, cpu=cpu)
        log(f"  compile {name} ({'B=1' if b == 1 else 'dynamic B'}): {wall:.1f} s wall")
    return out


# ----------------------------------------------------------------------------- baseline
def _baseline(dt, *, n_problems, iters, w1_iter, log):
    from ..ship.baseline import CasadiShipPlanner
    from ..ship.problem import paper_problem

    pp = paper_problem()
    cp = CasadiShipPlanner(pp.system, pp.basis, pp.T, dt, jit=True)
    log(f"baseline: CasADi {'JIT-compiled' if cp.compiled else 'VM (no compiler)'}, build {cp.build_time:.1f} s")
    out = dict(compiled=cp.compiled, build_time=cp.build_time, w1={}, w2={})
    for mode, gains in (("single", (0.08, 0.0)), ("priority", (0.08, 0.04))):
        r = cp.solve(list(pp.x0), list(pp.target), list(pp.lam0), gains, max_iter=w1_iter)
        out["w1"][mode] = dict(iterations=r.iterations, converged=r.converged, error_norm=r.error_norm,
                               wall=r.wall_time, cpu=r.cpu_time)
        log(f"  W1 {mode}: {r.iterations} it, ||e1|| {r.error_norm:.2e}, {r.wall_time:.2f} s wall, {r.cpu_time:.2f} s cpu")
    prob = sample_problems(n_problems, seed=0)
    x0, tg, l0 = prob.x0.numpy(), prob.target.numpy(), prob.lam0.numpy()
    w = c = 0.0
    it = 0
    for i in range(n_problems):
        r = cp.solve(x0[i], tg[i], l0[i], (0.08, 0.04), tol=1e-300, max_iter=iters)
        w, c, it = w + r.wall_time, c + r.cpu_time, it + r.iterations
    out["w2"] = dict(problems=n_problems, sample_iterations=it, wall=w, cpu=c,
                     rate_wall=it / w, rate_cpu=it / c)
    log(f"  W2 throughput: {it / w:.0f} sample-it/s wall, {it / c:.0f} cpu ({n_problems} problems x {iters} it)")
    return out, cp


def _baseline_converge(cp, n, max_iter):
    prob = sample_problems(n, seed=0)
    x0, tg, l0 = prob.x0.numpy(), prob.target.numpy(), prob.lam0.numpy()
    runs = [cp.solve(x0[i], tg[i], l0[i], (0.08, 0.04), max_iter=max_iter) for i in range(n)]
    return dict(problems=n, wall_per_problem=sum(r.wall_time for r in runs) / n,
                cpu_per_problem=sum(r.cpu_time for r in runs) / n,
                iterations_mean=sum(r.iterations for r in runs) / n,
                converged_fraction=sum(r.converged for r in runs) / n)


# ----------------------------------------------------------------------------- breakdown
def _rollout_time(name, B, dt, device, reps):
    """Seconds of one ``rollout(..., sensitivity=True)`` (the Jacobian's integration) of setting ``name`` at batch ``B``."""
    import torch

    from ..integrate import rollout
    from ..ship.problem import paper_problem

    pp = paper_problem()
    prob = _to(sample_problems(B, seed=0), device)
    _, integ = _integrator(name, dt)
    with _kernel_threads(name), torch.no_grad():
        rollout(pp.system, pp.basis, prob.x0, prob.lam0, pp.T, integrator=integ, sensitivity=True)  # warm
        _sync(device)
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(reps):
            rollout(pp.system, pp.basis, prob.x0, prob.lam0, pp.T, integrator=integ, sensitivity=True)
        _sync(device)
        return (time.perf_counter() - w0) / reps, (time.process_time() - c0) / reps


# ----------------------------------------------------------------------------- memory
def memory_probe(name: str, B: int, dt: float, device: str) -> dict:
    """Peak memory of one iteration at batch ``B`` (run in a fresh process)."""
    import resource

    import torch

    torch.set_num_threads(1)
    warm = _to(sample_problems(2, seed=1), device)
    _timed_plan(warm, "priority", name=name, dt=dt, device=device, max_iter=1, tol=1e-300)
    prob = _to(sample_problems(B, seed=0), device)
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
        _timed_plan(prob, "priority", name=name, dt=dt, device=device, max_iter=1, tol=1e-300)
        peak = torch.cuda.max_memory_allocated() - base
        how = "torch.cuda.max_memory_allocated"
    else:
        with open("/proc/self/statm") as fh:
            rss0 = int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
        _timed_plan(prob, "priority", name=name, dt=dt, device=device, max_iter=1, tol=1e-300)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - rss0
        how = f"peak RSS (ru_maxrss) - RSS before, MALLOC_MMAP_THRESHOLD_={os.environ.get('MALLOC_MMAP_THRESHOLD_', 'default')}"
    return dict(setting=name, B=B, bytes=int(max(peak, 0)), bytes_per_sample=max(peak, 0) / B, method=how)


def _memory(name, B, dt, device, log):
    code = (f"import json,torch;from torchplan.studies.bench import memory_probe;"
            f"print(json.dumps(memory_probe({name!r},{B},{dt},{device!r})))")
    # glibc keeps freed multi-MB tensors in its heap (RSS stays up); serving them by mmap makes
    # the RSS peak track live memory (set TORCHPLAN_BENCH_MALLOC=default to measure without it)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if os.environ.get("TORCHPLAN_BENCH_MALLOC") != "default":
        env.setdefault("MALLOC_MMAP_THRESHOLD_", "65536")
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=900)
        row = json.loads(p.stdout.strip().splitlines()[-1])
    except Exception as exc:  # report, never abort the bench
        log(f"  memory {name} B={B}: failed ({exc})")
        return dict(setting=name, B=B, bytes=None, bytes_per_sample=None, error=str(exc)[:200])
    log(f"  memory {name} B={B}: {row['bytes_per_sample'] / 1024:.1f} KiB/sample")
    return row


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
    out = dict(machine=machine_info(device), config=dict(quick=quick, device=device, sizes=list(sizes), settings=settings,
                                                         dt=dt, iters=iters, fastest=fastest), compile={},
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
                       error_norm=float(res.error_norm[0]), status=res.status_labels()[0])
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
                       **ran(res))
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
                           iteration_cpu=per_it_c, rollout_share_cpu=rc / per_it_c)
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


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=10).stdout.strip()
    except Exception:  # noqa: BLE001 - informative only
        return ""
