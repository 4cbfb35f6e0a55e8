"""torchplan.studies.bench_dataset: the study's command as the command line parses it, the shard times of an
index by hand, two builds of the same dataset compared, and a local run (the commands run in this process)."""
import json
import math
import subprocess

import pyarrow as pa
import pytest
import torch

from torchplan.cli import build_parser, main
from torchplan.ship.batch import SolveConfig
from torchplan.studies import bench_dataset
from torchplan.studies.bench_dataset import SHORT, dataset_command, measure_throughput, same_table, shard_times
from torchplan.studies.dataset import DatasetSpec, build, read_dataset

from ..helpers import small_sampler

torch.set_num_threads(1)


def test_the_command_is_the_short_problems_of_the_study():
    args = build_parser().parse_args(dataset_command(32, 8, seed=7, executor="ray", out="/x/y"))
    assert (args.n, args.shard_size, args.seed, args.executor, args.out) == (32, 8, 7, "ray", "/x/y")
    assert (args.T, args.dt, args.tol, args.max_iter) == ([300.0], 5.0, 2.0, 40)  # --T takes a range
    assert "--max-iter" in SHORT and dataset_command(2, 1, seed=0, executor="local", out="o")[-2:] == ["--out", "o"]


def test_shard_times_of_an_index_by_hand(tmp_path):
    (tmp_path / "_meta.json").write_text(json.dumps(dict(shards={"0": dict(wall_time=1.5), "1": dict(wall_time=0.5),
                                                                  "2": dict(wall_time=2.0)})))
    assert shard_times(tmp_path) == dict(shard_solve_min=0.5, shard_solve_max=2.0, shard_solve_sum=4.0)


def test_same_table_ignores_the_wall_time_and_matches_nan():
    nan = math.nan
    a = pa.table(dict(batch_wall_time=[1.0, 2.0], error=[nan, 0.5], lam=[[1.0, nan], [2.0, 3.0]]))
    b = pa.table(dict(batch_wall_time=[9.0, 8.0], error=[nan, 0.5], lam=[[1.0, nan], [2.0, 3.0]]))
    c = pa.table(dict(batch_wall_time=[1.0, 2.0], error=[nan, 0.25], lam=[[1.0, nan], [2.0, 3.0]]))
    assert same_table(a, b) and not same_table(a, c)


def test_two_builds_of_one_dataset_hold_the_same_table(tmp_path):
    spec = DatasetSpec(sampler=small_sampler(), solver=SolveConfig(max_iter=3, dt=5.0, tol=2.0), seed=3, n=2,
                       shard_size=1)
    build(spec, tmp_path / "one", progress=False)
    build(spec, tmp_path / "two", progress=False)
    one, two = read_dataset(tmp_path / "one"), read_dataset(tmp_path / "two")
    assert one.num_rows == 4 and same_table(one, two)
    assert not same_table(one, two.set_column(two.schema.get_field_index("seed"), "seed",
                                              pa.array([9] * 4, type=two.schema.field("seed").type)))


def test_a_local_run_with_the_commands_in_process(tmp_path, monkeypatch):
    calls = []

    def run(cmd, *, env, cwd, check=False, **kw):
        calls.append(cmd[3:])
        assert cmd[1:3] == ["-m", "torchplan"] and env["OMP_NUM_THREADS"] == "1"
        code = main(cmd[3:])
        if check and code:
            raise subprocess.CalledProcessError(code, cmd)
        return subprocess.CompletedProcess(cmd, code)

    monkeypatch.setattr(bench_dataset.subprocess, "run", run)
    rows = measure_throughput([(2, 1)], seed=7, out=str(tmp_path), executors=("local",), log=lambda r: None)
    folder = str(tmp_path / "n2_k1_local")
    assert calls == [dataset_command(2, 1, seed=7, executor="local", out=folder), ["dataset", "--verify", folder]]
    (row,) = rows
    assert (row["n"], row["shard_size"], row["executor"], row["verify_ok"]) == (2, 1, "local", True)
    assert row["problems_per_s"] == pytest.approx(2 / row["wall"]) and row["same_table_as_local"]
    assert row == {**row, **shard_times(folder)} and row["shard_solve_sum"] <= row["wall"]
    assert read_dataset(folder).num_rows == 4  # 2 problems, both modes
