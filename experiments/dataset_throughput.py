"""Dataset throughput, local vs Ray executor (docs/montecarlo.md, "Dataset throughput").

Runs ``torchplan dataset`` on short problems (T = 300 s near the free-run end point, dt = 5 s,
tol 2 m, max_iter 40, both modes) with each executor, checks both with ``--verify`` and that
they hold the same table (``batch_wall_time`` aside), and writes the wall time of each command
(Ray: including starting and stopping the local instance), the per-shard solve times from the
index and the load average to ``experiments/results/dataset_throughput.json``.

    PYTHONPATH=. python experiments/dataset_throughput.py [--sizes 32:8 128:16] [--out runs/throughput]
    PYTHONPATH=. python experiments/dataset_throughput.py --doc     # docs/montecarlo.md's blocks from the result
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


def _result() -> dict:
    from _common import load_result

    return load_result("dataset_throughput")


def table(res) -> str:
    """The table of "Dataset throughput, local vs Ray"."""
    lines = ["| N, shard size | load average before | executor | wall [s] | problems/s | shard solve [s] min–max (sum) |",
             "|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['n']}, {r['shard_size']} | {r['load_before']:.1f} | {r['executor']} | {r['wall']:.1f} | "
                     f"{r['problems_per_s']:.2f} | {r['shard_solve_min']:.1f}–{r['shard_solve_max']:.1f} "
                     f"({r['shard_solve_sum']:.1f}) |")
    return "\n".join(lines)


def prose(res) -> str:
    """The paragraph under the table: verification and the local/Ray comparison per size."""
    rows = res["rows"]
    ok = all(r["verify_ok"] for r in rows)
    same_all = all(r.get("same_table_as_local", True) for r in rows if r["executor"] == "ray")
    loads = [r["load_before"] for r in rows]
    by = {(r["n"], r["executor"]): r for r in rows}
    sizes = sorted({r["n"] for r in rows})
    out = [("Every run passes `--verify`" if ok else "Not every run passes `--verify`")
           + (", and each Ray run holds the same table as the local" if same_all else
              "; not every Ray run holds the same table as the local"),
           "one (`batch_wall_time` aside; NaN errors of diverged rows compared as equal).",
           f"The machine was shared with other jobs ({res['cpu_count']} cores, load average "
           f"{min(loads):.0f}–{max(loads):.0f} before each run), so these wall",
           "times are several times what an idle machine gives."]
    for n in sizes:
        lo, ra = by[(n, "local")], by[(n, "ray")]
        shards = n // lo["shard_size"]
        if ra["wall"] >= lo["wall"]:
            out.append(f"At N = {n} ({shards} shards) Ray's start-up and shutdown eat the gain of running two shards "
                       f"at a time ({ra['wall']:.0f} vs {lo['wall']:.0f} s);")
        else:
            out.append(f"at N = {n} ({shards} shards) its two workers finish in {ra['wall']:.0f} s against "
                       f"{lo['wall']:.0f} s locally: on a busy machine two processes simply get a larger share of "
                       "the two cores.")
    return "\n".join(out)


def doc_table():
    print(table(_result()))


def doc_prose():
    print(prose(_result()))


def doc_prose_paragraph():
    """``doc_prose`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    doc_prose()
    print("An earlier series on a less loaded machine (not committed as a result\nfile, so its times are not quoted) had Ray level with local at N = 128. The executor\npays off on a cluster with idle cores or GPUs: shards are independent, so\nthroughput scales with workers until the driver's Parquet writes dominate.")


if __name__ == "__main__":
    if sys.argv[1:] == ["--doc"]:
        from _common import fill_docs

        print(", ".join(fill_docs("dataset_throughput", globals())))
    else:
        main()
