"""The generated kernel alone on one device: rollout + sensitivity of B random ship problems (float64).

:func:`kernel_rollout_bench` times ``rollout(..., sensitivity=True)`` through the ``"kernel"`` backend (the
Triton kernel on CUDA tensors; the C++ kernel on CPU tensors, or the Triton kernel under its interpreter
with ``TORCHPLAN_KERNEL_TRITON=1 TRITON_INTERPRET=1``: a dry run of the same code without a GPU) and reports
seconds per rollout, sample-iterations/s (one sample-iteration: one rollout + sensitivity), and the
achieved DRAM traffic and float64 flop rate against the device's peak (:data:`PEAKS`).  Traffic is what
the kernel must move (:func:`traffic_bytes`); flops are counted from the generated Triton source
(:func:`count_flops`, operators per step, times steps and B).  The result is checked against the C++ kernel
on the first 256 samples.  Run by ``experiments/bench_gpu_kernel.py`` (``experiments/bench_gpu.sh``).
"""
from __future__ import annotations

import math
import os
import time

__all__ = ["PEAKS", "count_flops", "kernel_rollout_bench", "traffic_bytes"]

#: float64 vector peak [flop/s] and DRAM bandwidth [B/s] by device name (vendor data sheets); the first
#: key contained in the device's name is taken
PEAKS = {"H100 SXM": (67e12, 3.35e12), "H100 PCIe": (51e12, 2.0e12), "H100": (67e12, 3.35e12),
         "H200": (67e12, 4.8e12), "A100": (9.7e12, 2.0e12)}


def count_flops(source: str, kernel: str = "tp_sens") -> int:
    """Arithmetic operators in one step of the Triton kernel ``kernel`` of ``source``: each ``+``, ``*``,
    ``/``, binary `` - `` and ``tl.sqrt(``, ``tl.sin(``, ``tl.cos(`` counts one, between ``for st in
    range(steps):`` and ``jlo = `` of that kernel; minus two per ``tl.load(`` (the address arithmetic of
    the feature loads)."""
    start = source.index(f"def {kernel}(")
    end = source.find("\n@triton.jit", start + 1)
    body = source[start:end if end > 0 else None]
    body = body[body.index("for st in range(steps):"):body.index("jlo = ")]
    ops = sum(body.count(c) for c in "+*/") + body.count(" - ") + sum(body.count(f) for f in ("tl.sqrt(", "tl.sin(", "tl.cos("))
    return ops - body.count("tl.load(") * 2


def traffic_bytes(B: int, n: int, d: int, *, steps: int, stages: int, block: int) -> int:
    """The DRAM bytes a sensitivity rollout must move, float64: ``x0 (B, n)`` and ``lam (B, d)`` in,
    ``x_T (B, n)`` and ``xi_T (B, n, d)`` out, and the feature table (``stages * d + 1`` numbers per step)
    read once by each of the ``ceil(B / block)`` programs."""
    programs = (B + block - 1) // block
    return 8 * B * (n + d + n + n * d) + 8 * programs * steps * (stages * d + 1)


def kernel_rollout_bench(*, batch: int = 65536, reps: int = 5, device: str = "cuda", dt: float = 2.0,
                         method: str = "rk4") -> dict:
    """Time the kernel's sensitivity rollout of ``batch`` sample problems (the paper's ``lam0`` perturbed by
    0.1 %, seed 0) on ``device``: the first call (``first_call_s``: compile or load) and the minimum of
    ``reps`` (``seconds``; ``all_seconds``).  Returns the JSON-ready record: ``sample_iterations_per_s``,
    ``flops`` / ``flop_rate`` / ``flop_fraction``, ``bytes`` / ``bandwidth`` / ``bandwidth_fraction`` (the
    fractions of :data:`PEAKS`, ``None`` for an unknown device), ``max_rel_vs_cpu`` (against the C++ kernel
    on the first 256 samples), ``kernel`` (``"triton"`` or ``"c++"``), ``dry_run`` (not CUDA) and ``machine``."""
    import torch

    from ..integrate import Integrator, rollout
    from ..integrate.kernel import cpu as kcpu, triton as tk
    from ..ship.problem import paper_problem
    from ..systems.symbolic import trace
    from .bench_timing import machine_info, sample_problems

    cuda = device.startswith("cuda")

    def sync():
        if cuda:
            torch.cuda.synchronize()

    pp = paper_problem()
    prob = sample_problems(batch, seed=0)
    gen = torch.Generator().manual_seed(0)
    lam = prob.lam0 + 1e-3 * torch.randn(prob.lam0.shape, generator=gen, dtype=prob.lam0.dtype) * prob.lam0.abs()
    x0, lam = prob.x0.to(device), lam.to(device)
    integ = Integrator(method=method, step_size=dt, backend="kernel")
    t0 = time.perf_counter()
    tr = rollout(pp.system, pp.basis, x0, lam, pp.T, integrator=integ, sensitivity=True)
    sync()
    first = time.perf_counter() - t0
    ts = []
    for _ in range(reps):
        sync()
        t0 = time.perf_counter()
        tr = rollout(pp.system, pp.basis, x0, lam, pp.T, integrator=integ, sensitivity=True)
        sync()
        ts.append(time.perf_counter() - t0)
    sec = min(ts)
    route = "triton" if cuda or kcpu.triton_on_cpu() else "c++"
    saved = os.environ.get("TORCHPLAN_KERNEL_TRITON")
    os.environ["TORCHPLAN_KERNEL_TRITON"] = "0"  # the reference: the C++ kernel
    try:
        ref = rollout(pp.system, pp.basis, x0[:256].cpu(), lam[:256].cpu(), pp.T, integrator=integ, sensitivity=True)
    finally:
        if saved is None:
            os.environ.pop("TORCHPLAN_KERNEL_TRITON")
        else:
            os.environ["TORCHPLAN_KERNEL_TRITON"] = saved
    rel = max(((tr.x_T[:256].cpu() - ref.x_T).abs().max() / ref.x_T.abs().max()).item(),
              ((tr.xi_T[:256].cpu() - ref.xi_T).abs().max() / ref.xi_T.abs().max()).item())
    n, d = pp.system.n, pp.basis.d
    steps = math.ceil(pp.T / dt)  # torchdiffeq's grid, last step clamped (750 at the paper's 2 s)
    flops = count_flops(tk.triton_source(trace(pp.system), pp.basis.owner, method=method)) * steps * batch
    traffic = traffic_bytes(batch, n, d, steps=steps, stages=tk.stages(method), block=tk.BLOCK)
    name = torch.cuda.get_device_name(0) if cuda else "cpu"
    peak = next((v for k, v in PEAKS.items() if k in name), (None, None))
    return dict(device=name, kernel=route, dry_run=not cuda, machine=machine_info(device),
                kernel_threads=None if route == "triton" else kcpu.kernel_threads(), method=method, dt=dt,
                steps=steps, batch=batch, first_call_s=first, seconds=sec, all_seconds=ts,
                sample_iterations_per_s=batch / sec, flops=flops, flop_rate=flops / sec, bytes=traffic,
                bandwidth=traffic / sec, peak_flop_rate=peak[0], peak_bandwidth=peak[1],
                flop_fraction=(flops / sec / peak[0]) if peak[0] else None,
                bandwidth_fraction=(traffic / sec / peak[1]) if peak[1] else None, max_rel_vs_cpu=rel,
                backend=tr.backend)
