"""The compiled fused RK4 path before and after the restructuring, side by side in one run.

Runs the same timing in two interpreters, one importing the package at a git revision from before
the restructuring (``--before DIR``: a checkout of that revision), one this checkout, alternating
``--rounds`` times so that both see the same machine load.  Each measures one rollout + Jacobian
(variational, ``Integrator(backend="fused", compile=True)``, paper case, dt = 2 s, 1 thread) at several batch sizes
after a warm-up call.  Writes ``experiments/results/compiled_vs_before.json``.

    python experiments/compiled_vs_before.py --before /tmp/oldtree
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from _common import setup, write_json

PROBE = r"""
import json, sys, time, torch
torch.set_num_threads(1)
import torchplan as tp
ship, basis = tp.ContainerShip(), tp.ShipBasis.for_horizon(1500.0)
integ = tp.Integrator(step_size=2.0, backend="fused", compile=True)  # the compiled fused step in both trees
out = {}
for B in SIZES:
    x0 = torch.tensor([0.0, 0, 0, 2.0, 0, 0], dtype=torch.float64).repeat(B, 1)
    lam = torch.tensor([3e5, 0.0, 0.1, 0.0, 0.0], dtype=torch.float64).repeat(B, 1)
    tp.endpoint_jacobian(ship, basis, x0, lam, 1500.0, integrator=integ)  # compile / warm up
    best = float("inf")
    for _ in range(REPS):
        t = time.perf_counter()
        tp.endpoint_jacobian(ship, basis, x0, lam, 1500.0, integrator=integ)
        best = min(best, time.perf_counter() - t)
    out[B] = best
print(json.dumps(out))
"""


def probe(path: str, sizes, reps: int) -> dict:
    code = PROBE.replace("SIZES", repr(list(sizes))).replace("REPS", str(reps))
    env = dict(os.environ, PYTHONPATH=path, OMP_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=path, check=True)
    return {int(k): v for k, v in json.loads(p.stdout.strip().splitlines()[-1]).items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="checkout of the revision before the restructuring")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 256, 1024])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    setup()
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    runs = {"before": [], "after": []}
    for _ in range(args.rounds):
        for name, path in (("before", args.before), ("after", here)):
            runs[name].append(probe(path, args.sizes, args.reps))
            print(name, runs[name][-1], flush=True)
    best = {name: {B: min(r[B] for r in rs) for B in args.sizes} for name, rs in runs.items()}
    rows = [dict(B=B, before_s=best["before"][B], after_s=best["after"][B], ratio_after_before=best["after"][B] / best["before"][B])
            for B in args.sizes]
    for r in rows:
        print(f"B={r['B']:>5}: before {r['before_s']:.3f} s, after {r['after_s']:.3f} s, after/before {r['ratio_after_before']:.2f}")
    write_json("compiled_vs_before", dict(rows=rows, runs=runs, load=os.getloadavg()))


if __name__ == "__main__":
    main()
