"""The torchplan side of the benchmark (:mod:`torchplan.studies.bench`): the settings it times,
its problems, timed solves, iterations and rollouts, the compile warm-up, the memory probe and the
machine it ran on.
"""
from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time

__all__ = ["sample_problems", "SETTINGS", "THREADS", "BENCH_STEP", "AUTOGRAD_MAX_B", "machine_info", "ran",
           "memory_probe", "physical_cores", "kernel_workers", "threads_used"]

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
#: the step rule every timed solve uses: the paper's fixed-gain update, the algorithm the CasADi
#: baseline implements (one evaluation per update, so a sample-iteration is one rollout + Jacobian +
#: update).  Pinned because the planner's default is the adaptive rule, whose rejected trial points
#: would make an "iteration" several evaluations and W1 a different algorithm than the baseline's.
BENCH_STEP = "fixed"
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


def physical_cores() -> int | None:
    """Physical cores of the machine (Linux: distinct ``core_cpus_list`` in ``/sys``, else distinct
    ``(physical id, core id)`` of ``/proc/cpuinfo``); ``None`` where neither can be read.

    The count torch's default thread pool takes (``c10``'s ``defaultNumThreads``: cpuinfo's cores when
    fewer than the logical processors); whole machine, not this process's affinity mask.
    """
    import glob

    sets = set()
    for f in glob.glob("/sys/devices/system/cpu/cpu[0-9]*/topology/core_cpus_list") or glob.glob(
            "/sys/devices/system/cpu/cpu[0-9]*/topology/thread_siblings_list"):
        try:
            with open(f, encoding="utf-8") as fh:
                sets.add(fh.read().strip())
        except OSError:
            pass
    if sets:
        return len(sets)
    try:
        pairs, phys = set(), None
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                key, _, val = line.partition(":")
                key = key.strip()
                if key == "physical id":
                    phys = val.strip()
                elif key == "core id":
                    pairs.add((phys, val.strip()))
        return len(pairs) or None
    except OSError:
        return None


def kernel_workers(name: str) -> int:
    """Workers of the C++ kernel in setting ``name``: what :func:`~torchplan.integrate.kernel.cpu.kernel_threads`
    reads inside the setting's ``TORCHPLAN_KERNEL_THREADS`` (:data:`THREADS`, else 1)."""
    from ..integrate.kernel.cpu import kernel_threads

    with _kernel_threads(name):
        return kernel_threads()


def threads_used(name: str, res, device: str) -> dict:
    """Threads of one timed row: ``kernel_threads`` (the C++ kernel's workers; ``None`` where no C++ kernel
    ran: another backend, or CUDA) and ``torch_threads`` (torch's intra-op threads while timing)."""
    import torch

    cpp = "kernel" in res.backend.split("+") and not str(device).startswith("cuda")
    return dict(kernel_threads=kernel_workers(name) if cpp else None, torch_threads=torch.get_num_threads())


def machine_info(device: str = "cpu", *, torch_default_threads: int | None = None) -> dict:
    """The machine of a run: CPU model, ``cores`` (logical CPUs, ``os.cpu_count()``), ``physical_cores``,
    ``affinity_cpus`` (CPUs this process may run on), torch's threads now (``torch_threads``) and before the
    bench pinned them (``torch_default_threads``: what the kernel's workers default to outside the bench),
    the thread environment variables, software versions, the GPU and the load average."""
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
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    info = dict(cpu=cpu, cores=os.cpu_count(), physical_cores=physical_cores(), affinity_cpus=affinity,
                torch=torch.__version__, torch_threads=torch.get_num_threads(),
                torch_default_threads=torch_default_threads,
                env_threads={k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS",
                                                            "TORCHPLAN_KERNEL_THREADS")},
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
    """Run ``problem.solve`` with setting ``name`` (rule :data:`BENCH_STEP` unless ``overrides`` name one);
    returns (result, wall, cpu)."""
    overrides.setdefault("step", BENCH_STEP)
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
    is, if anything, slightly low).  Rule :data:`BENCH_STEP` unless ``overrides`` name one.
    """
    from dataclasses import replace

    overrides.setdefault("step", BENCH_STEP)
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


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=10).stdout.strip()
    except Exception:  # noqa: BLE001 - informative only
        return ""
