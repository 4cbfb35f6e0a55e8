"""Dataset throughput, local vs Ray executor (docs/montecarlo.md, "Dataset throughput").

Runs ``torchplan dataset`` on short problems (T = 300 s near the free-run end point, dt = 5 s,
tol 2 m, max_iter 40, both modes) with each executor, checks both with ``--verify`` and that
they hold the same table (``batch_wall_time`` aside), and writes the wall time of each command
(Ray: including starting and stopping the local instance), the per-shard solve times from the
index and the load average to ``experiments/results/dataset_throughput.json``.

    PYTHONPATH=. python experiments/dataset_throughput.py [--sizes 32:8 128:16] [--out runs/throughput]
"""
from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import setup, write_json  # noqa: E402

from torchplan.studies.dataset import read_dataset, read_meta  # noqa: E402

SHORT = ["--T", "300", "--r-min", "0", "--r-max", "2000", "--box-n", "950", "1030", "--box-e", "-30", "70",
         "--heading", "-0.2", "0.2", "--dt", "5", "--tol", "2", "--max-iter", "40"]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def same(a, b):
    fix = lambda v: "nan" if isinstance(v, float) and math.isnan(v) else ([fix(x) for x in v] if isinstance(v, list) else v)  # noqa: E731
    da, db = (t.drop_columns(["batch_wall_time"]).to_pydict() for t in (a, b))
    return {k: fix(v) for k, v in da.items()} == {k: fix(v) for k, v in db.items()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", nargs="+", default=["32:8", "128:16"], help="N:SHARD_SIZE pairs")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "throughput"))
    args = ap.parse_args()
    setup()
    env = dict(os.environ, PYTHONPATH=ROOT, OMP_NUM_THREADS="1")
    rows = []
    for size in args.sizes:
        n, k = (int(v) for v in size.split(":"))
        dirs = {}
        for executor in ("local", "ray"):
            out = os.path.join(args.out, f"n{n}_k{k}_{executor}")
            shutil.rmtree(out, ignore_errors=True)
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "torchplan", "dataset", "--n", str(n), "--seed", str(args.seed),
                            "--shard-size", str(k), *SHORT, "--executor", executor, "--no-progress", "--out", out],
                           check=True, env=env, cwd=ROOT)
            wall = time.perf_counter() - t0
            ok = subprocess.run([sys.executable, "-m", "torchplan", "dataset", "--verify", out], env=env,
                                cwd=ROOT).returncode == 0
            shard_walls = [s["wall_time"] for s in read_meta(out)["shards"].values()]
            rows.append(dict(n=n, shard_size=k, executor=executor, load_before=load, wall=wall, problems_per_s=n / wall,
                             shard_solve_min=min(shard_walls), shard_solve_max=max(shard_walls),
                             shard_solve_sum=sum(shard_walls), verify_ok=ok))
            dirs[executor] = out
            print(rows[-1], flush=True)
        rows[-1]["same_table_as_local"] = same(read_dataset(dirs["local"]), read_dataset(dirs["ray"]))
    print(write_json("dataset_throughput", dict(seed=args.seed, cpu_count=os.cpu_count(), rows=rows)))


if __name__ == "__main__":
    main()
