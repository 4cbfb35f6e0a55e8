"""The generated kernel alone on one CUDA device: rollout + sensitivity of B random ship problems (float64).

    PYTHONPATH=$PWD python experiments/bench_gpu_kernel.py --batch 65536 --json bench_gpu_kernel.json

Without a GPU the same script runs as a dry run of its own code (no figure to quote):
``--device cpu`` times the C++ kernel; with ``TORCHPLAN_KERNEL_TRITON=1 TRITON_INTERPRET=1`` it times
the Triton kernel under Triton's interpreter (e.g. ``--device cpu --batch 70 --reps 1 --dt 30``, ~10 s).

Reports seconds per rollout, sample-iterations/s (one sample-iteration needs one rollout + sensitivity),
and the achieved DRAM traffic and float64 flop rate against the device's peak.  Traffic is counted from
what the kernel must move (x0, lam in; x_T, xi_T out; the feature table once per program); flops are
counted from the generated source (operators per step, x steps x B).  Peaks: from a
table of known devices (H100 SXM/PCIe, H200, A100), else left empty.  Checks the result against the CPU
kernel on the first 256 samples (1e-12 relative).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# float64 vector peak [flop/s] and DRAM bandwidth [B/s] (vendor data sheets)
PEAKS = {"H100 SXM": (67e12, 3.35e12), "H100 PCIe": (51e12, 2.0e12), "H100": (67e12, 3.35e12),
         "H200": (67e12, 4.8e12), "A100": (9.7e12, 2.0e12)}


def count_flops(source: str, kernel: str = "tp_sens") -> int:
    """Arithmetic operators (+ - * / and sqrt/sin/cos calls, each as one) in one loop iteration of ``kernel``."""
    start = source.index(f"def {kernel}(")
    end = source.find("\n@triton.jit", start + 1)
    body = source[start:end if end > 0 else None]
    body = body[body.index("for st in range(steps):"):body.index("jlo = ")]
    ops = sum(body.count(c) for c in "+*/") + body.count(" - ") + sum(body.count(f) for f in ("tl.sqrt(", "tl.sin(", "tl.cos("))
    return ops - body.count("tl.load(") * 2  # address arithmetic of the feature loads


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=65536)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--json")
    ap.add_argument("--device", default="cuda", choices=("cuda", "cpu"),
                    help="cuda (the measurement) or cpu (a dry run, see above)")
    ap.add_argument("--dt", type=float, default=2.0, help="step [s] (default: the paper's 2 s, 750 RK4 steps)")
    ap.add_argument("--method", default="rk4", choices=("rk4", "dop853"),
                    help="fixed-step method (dop853: the planner's automatic choice, e.g. at --dt 15)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import math

    import torch

    from torchplan import Integrator, rollout
    from torchplan.integrate.kernel import cpu as kcpu, triton as tk
    from torchplan.ship.problem import paper_problem
    from torchplan.studies.bench import sample_problems
    from torchplan.systems.symbolic import trace

    from torchplan.studies.bench_timing import machine_info

    cuda = args.device.startswith("cuda")
    if cuda and not torch.cuda.is_available():
        print("no CUDA device (a dry run without one: --device cpu)")
        return 2

    def sync():
        if cuda:
            torch.cuda.synchronize()

    pp = paper_problem()
    prob = sample_problems(args.batch, seed=0)
    x0, lam = prob.x0.to(args.device), prob.lam0.to(args.device)
    lam = lam + 1e-3 * torch.randn_like(lam) * lam.abs()
    integ = Integrator(method=args.method, step_size=args.dt, backend="kernel")
    t0 = time.perf_counter()
    tr = rollout(pp.system, pp.basis, x0, lam, pp.T, integrator=integ, sensitivity=True)
    sync()
    first = time.perf_counter() - t0
    ts = []
    for _ in range(args.reps):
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
    B, n, d = args.batch, pp.system.n, pp.basis.d
    steps = math.ceil(pp.T / args.dt)  # torchdiffeq's grid, last step clamped (750 at the paper's 2 s)
    src = tk.triton_source(trace(pp.system), pp.basis.owner, method=args.method)
    flops = count_flops(src) * steps * B
    programs = (B + tk.BLOCK - 1) // tk.BLOCK
    traffic = 8 * B * (n + d + n + n * d) + 8 * programs * steps * (tk.stages(args.method) * d + 1)
    name = torch.cuda.get_device_name(0) if cuda else "cpu"
    peak = next((v for k, v in PEAKS.items() if k in name), (None, None))
    out = dict(device=name, kernel=route, dry_run=not cuda, machine=machine_info(args.device),
               kernel_threads=None if route == "triton" else kcpu.kernel_threads(), method=args.method, dt=args.dt,
               steps=steps,
               batch=B, first_call_s=first, seconds=sec, all_seconds=ts,
               sample_iterations_per_s=B / sec, flops=flops, flop_rate=flops / sec, bytes=traffic,
               bandwidth=traffic / sec, peak_flop_rate=peak[0], peak_bandwidth=peak[1],
               flop_fraction=(flops / sec / peak[0]) if peak[0] else None,
               bandwidth_fraction=(traffic / sec / peak[1]) if peak[1] else None, max_rel_vs_cpu=rel,
               backend=tr.backend)
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
