"""The generated C++ kernel: fixed-step DOP853 at 15 s and 20 s against RK4 at the paper's 2 s, side by side.

    python experiments/bench_kernel_dop853.py

One sensitivity rollout (``tp_sens``: the state and ``xi = dx/dlam``) of the paper case (son-nomoto ship,
T = 1500 s, the paper's ``x0`` and ``lam0``; B copies of that sample) through the prepared kernel call
(:meth:`~torchplan.integrate.kernel.cpu.KernelBackend.prepare`: one library call, what the planner calls
every iteration), one worker (``TORCHPLAN_KERNEL_THREADS=1``, ``torch.set_num_threads(1)``), at
B = 1 and B = 1024.  The settings alternate call by call within each round, ``--rounds`` rounds of
``--reps`` calls per batch size; a time is the calling thread's CPU time (``time.thread_time``), the
minimum (and the median) over all calls.  ``ratio`` = DOP853's minimum over RK4's.

Accuracy (B = 1): each setting's end point against ``torchdiffeq.odeint(method="dopri8")`` at
rtol = atol = 1e-13 on the state and against the kernel's DOP853 at a 1 s step (position error in
metres, heading in rad).  In the son-nomoto variant dopri8 at 1e-13 is itself only good to ~6e-8 m
(the DOP853 kernel at 3.75 s and 7.5 s agree to 4e-12 m), so the second reference is the one that
resolves DOP853's error.

Writes ``results/kernel_dop853.json`` (``--out``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

os.environ["TORCHPLAN_KERNEL_THREADS"] = "1"
os.environ.setdefault("OMP_NUM_THREADS", "1")
HERE = os.path.dirname(os.path.abspath(__file__))

SETTINGS = (("rk4", 2.0), ("dop853", 15.0), ("dop853", 20.0))


def _cpu() -> str | None:
    sys.path.insert(0, HERE)
    from _common import cpu_model

    return cpu_model()


def doc_dop853_table():
    """The kernel-speed table of docs/benchmarks.md ("The automatic method: dop853 against RK4")."""

    r = json.load(open(os.path.join(HERE, "results", "kernel_dop853.json"), encoding="utf-8"))
    acc = r["accuracy"]
    print(f"One sensitivity rollout of the paper case ({r['problem']['variant']}, its `lam0`), the C++ kernel on "
          f"one thread ({r['cpu']}, {r['nproc']} cores; load {r['load_average_start'][0]:.1f} at the start: other "
          "work was running, the settings alternate within each round), minimum over "
          f"{r['rows'][0]['rounds']} rounds (`experiments/results/kernel_dop853.json`). The planner's automatic "
          "choice for this problem is dop853 at 15 s. Accuracy: the position error at T against dop853 at 1 s.")
    print()
    print("| B | " + " | ".join(f"{s} [ms]" for s in r["settings"]) + " | dop853@15s / rk4@2s | dop853@20s / rk4@2s |")
    print("|" + "---|" * (len(r["settings"]) + 3))
    for row in r["rows"]:
        cells = " | ".join(f"{row[s]['min_ms']:.4g}" for s in r["settings"])
        print(f"| {row['batch']} | {cells} | {row['ratio dop853@15s / rk4@2s']:.3f} | "
              f"{row['ratio dop853@20s / rk4@2s']:.3f} |")
    print("| position error [m] | " + " | ".join(f"{acc[s]['vs_dop853_1s']['position_m']:.1e}" for s in r["settings"])
          + " | | |")

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 1024])
    ap.add_argument("--reps", type=int, nargs="+", default=None,
                    help="calls per setting and round, one per batch size (default: 200 at B = 1, 3 at B >= 1024)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "kernel_dop853.json"))
    ap.add_argument("--doc", action="store_true", help="rewrite the generated block of docs/benchmarks.md and exit")
    args = ap.parse_args(argv)
    if args.doc:
        sys.path.insert(0, HERE)
        from _common import fill_docs

        print(", ".join(fill_docs("bench_kernel_dop853", globals())))
        return 0
    import torch

    torch.set_num_threads(1)
    import torchplan
    from torchdiffeq import odeint

    from torchplan.integrate import Integrator
    from torchplan.integrate.backend import RolloutRequest
    from torchplan.integrate.kernel import cpu as kcpu
    from torchplan.integrate.rhs import state_rhs
    from torchplan.integrate.settings import time_grid
    from torchplan.ship.problem import paper_problem

    f64 = torch.float64
    prob = paper_problem("son-nomoto")
    system, basis, T = prob.system, prob.basis, float(prob.T)
    x1 = torch.tensor([prob.x0], dtype=f64)
    l1 = torch.tensor([prob.lam0], dtype=f64)
    reps = args.reps or [200 if B == 1 else 3 if B >= 1024 else 20 for B in args.batches]
    names = [f"{m}@{h:g}s" for m, h in SETTINGS]
    ref = odeint(state_rhs(system, basis, basis.mask(dtype=f64), l1), x1, torch.tensor([0.0, T], dtype=f64),
                 method="dopri8", rtol=1e-13, atol=1e-13)[-1]
    fine = kcpu.KernelBackend().run(RolloutRequest(
        system=system, basis=basis, x0=x1, lam=l1, T=T, integrator=Integrator(method="dop853", step_size=1.0,
                                                                                backend="kernel"),
        times=None, sensitivity=False)).x_T
    rec = dict(script="experiments/bench_kernel_dop853.py", argv=sys.argv[1:], machine=platform.node(),
               platform=platform.platform(), cpu=_cpu(), nproc=os.cpu_count(), python=sys.version.split()[0],
               torch=torch.__version__, torchplan=torchplan.__file__, torch_threads=torch.get_num_threads(),
               kernel_threads=kcpu.kernel_threads(), problem=dict(variant="son-nomoto", T=T, x0=list(prob.x0),
                                                                  lam0=list(prob.lam0)),
               load_average_start=os.getloadavg(), settings=names, rows=[], accuracy={})
    t_start = time.time()
    for B, r in zip(args.batches, reps):
        x0, lam = x1.repeat(B, 1).contiguous(), l1.repeat(B, 1).contiguous()
        runs = {}
        for (method, h), name in zip(SETTINGS, names):
            integ = Integrator(method=method, step_size=h, backend="kernel")
            req = RolloutRequest(system=system, basis=basis, x0=x0, lam=lam, T=T, integrator=integ, times=None,
                                 sensitivity=True)
            run = kcpu.KernelBackend().prepare(req)
            assert run is not None, name
            tr = run(x0, lam)  # compiles or loads the library
            check = kcpu.KernelBackend().run(req)
            assert torch.equal(check.x_T, tr.x_T) and torch.equal(check.xi_T, tr.xi_T), name
            assert torch.equal(tr.x_T, tr.x_T[:1].expand_as(tr.x_T)), name  # every copy the same bits
            runs[name] = dict(run=run, times=[])
            if B == 1:
                e, f = (tr.x_T[0] - ref[0]).abs(), (tr.x_T[0] - fine[0]).abs()
                rec["accuracy"][name] = dict(steps=int(time_grid(T, h).numel() - 1),
                                             vs_dopri8_1e13=dict(position_m=float(e[:2].norm()),
                                                                 heading_rad=float(e[2])),
                                             vs_dop853_1s=dict(position_m=float(f[:2].norm()),
                                                               heading_rad=float(f[2])))
        for rnd in range(args.rounds):
            for _ in range(r):
                for name in (names if rnd % 2 == 0 else names[::-1]):
                    c0 = time.thread_time()
                    runs[name]["run"](x0, lam)
                    runs[name]["times"].append(time.thread_time() - c0)
        row = dict(batch=B, reps_per_round=r, rounds=args.rounds, load_average=os.getloadavg())
        for name in names:
            ts = sorted(runs[name]["times"])
            row[name] = dict(min_ms=1e3 * ts[0], median_ms=1e3 * ts[len(ts) // 2], calls=len(ts))
        for name in names[1:]:
            row[f"ratio {name} / {names[0]}"] = row[name]["min_ms"] / row[names[0]]["min_ms"]
            row[f"ratio_median {name} / {names[0]}"] = row[name]["median_ms"] / row[names[0]]["median_ms"]
        rec["rows"].append(row)
        print(f"B = {B}: " + ", ".join(f"{n} {row[n]['min_ms']:.4g} ms" for n in names) + "; ratios "
              + ", ".join(f"{row[f'ratio {n} / {names[0]}']:.3f}" for n in names[1:])
              + f"; load {row['load_average'][0]:.2f}", flush=True)
    rec["load_average_end"] = os.getloadavg()
    rec["seconds"] = time.time() - t_start
    print(json.dumps(rec["accuracy"], indent=1))
    from torchplan.atomic import atomic_write_json

    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    atomic_write_json(args.out, rec)
    print(args.out)
    return 0

if __name__ == "__main__":
    sys.exit(main())
