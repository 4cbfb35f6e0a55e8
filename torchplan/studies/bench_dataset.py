"""Dataset throughput, local against Ray: ``torchplan dataset`` on short problems with each executor.

:func:`measure_throughput` runs, per size ``(N, shard size)``, the command :func:`dataset_command` (short
problems: :data:`SHORT`, T = 300 s near the free-run end point, dt = 5 s, tol 2 m, max_iter 40, both
modes) once per executor in a fresh folder, checks each folder with ``torchplan dataset --verify`` and that
every executor's table equals the first's (:func:`same_table`, ``batch_wall_time`` aside), and records
the wall time of each whole command (Ray: starting and stopping the local instance included), the
per-shard solve times of the index (:func:`shard_times`) and the load average before each run.  Run by
``experiments/dataset_throughput.py`` (``experiments/results/dataset_throughput.json``).
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time

__all__ = ["SHORT", "dataset_command", "measure_throughput", "same_table", "shard_times"]

#: the short problems of the study (``torchplan dataset`` flags)
SHORT = ["--T", "300", "--r-min", "0", "--r-max", "2000", "--box-n", "950", "1030", "--box-e", "-30", "70",
         "--heading", "-0.2", "0.2", "--dt", "5", "--tol", "2", "--max-iter", "40"]


def dataset_command(n: int, shard_size: int, *, seed: int, executor: str, out: str) -> list[str]:
    """The arguments of ``python -m torchplan`` that build the study's dataset of ``n`` problems in ``out``."""
    return ["dataset", "--n", str(n), "--seed", str(seed), "--shard-size", str(shard_size), *SHORT,
            "--executor", executor, "--no-progress", "--out", out]


def same_table(a, b) -> bool:
    """Whether two dataset tables (``pyarrow.Table``) hold the same values, column ``batch_wall_time`` aside and
    NaN equal to NaN (the errors of diverged rows)."""
    def fix(v):
        if isinstance(v, float) and math.isnan(v):
            return "nan"
        return [fix(x) for x in v] if isinstance(v, list) else v

    da, db = (t.drop_columns(["batch_wall_time"]).to_pydict() for t in (a, b))
    return {k: fix(v) for k, v in da.items()} == {k: fix(v) for k, v in db.items()}


def shard_times(out) -> dict:
    """``shard_solve_min``, ``shard_solve_max`` and ``shard_solve_sum``: the shards' solve wall times [s]
    from the dataset index of ``out``."""
    from .dataset_files import read_meta

    walls = [s["wall_time"] for s in read_meta(out)["shards"].values()]
    return dict(shard_solve_min=min(walls), shard_solve_max=max(walls), shard_solve_sum=sum(walls))


def measure_throughput(sizes, *, seed: int = 7, out: str, executors=("local", "ray"), root: str | None = None,
                       log=print) -> list[dict]:
    """One row per size and executor: ``n``, ``shard_size``, ``executor``, ``load_before``, ``wall`` [s] of the
    whole command, ``problems_per_s``, :func:`shard_times` and ``verify_ok``; the last executor's row of each
    size also ``same_table_as_local`` (its table against the first executor's).

    ``sizes``: ``(N, shard size)`` pairs; ``out``: the folder of the datasets (``n{N}_k{K}_{executor}``,
    replaced); ``root``: the tree whose torchplan the commands run (``PYTHONPATH``; default: this one).
    """
    from .dataset_files import read_dataset

    root = root or os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, PYTHONPATH=root, OMP_NUM_THREADS="1")
    rows = []
    for n, k in sizes:
        dirs = {}
        for executor in executors:
            folder = os.path.join(out, f"n{n}_k{k}_{executor}")
            shutil.rmtree(folder, ignore_errors=True)
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "torchplan", *dataset_command(n, k, seed=seed, executor=executor,
                                                                                out=folder)],
                           check=True, env=env, cwd=root)
            wall = time.perf_counter() - t0
            ok = subprocess.run([sys.executable, "-m", "torchplan", "dataset", "--verify", folder], env=env,
                                cwd=root).returncode == 0
            rows.append(dict(n=n, shard_size=k, executor=executor, load_before=load, wall=wall, problems_per_s=n / wall,
                             **shard_times(folder), verify_ok=ok))
            dirs[executor] = folder
            log(rows[-1])
        first = executors[0]
        rows[-1]["same_table_as_local"] = same_table(read_dataset(dirs[first]), read_dataset(dirs[executors[-1]]))
    return rows
