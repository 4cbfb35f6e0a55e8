"""Tests of torchplan.studies.dataset: shards, meta, resume after SIGKILL, verify, lock, Ray executor."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from torchplan.ship.batch import COLUMNS, SolveConfig
from torchplan.studies.dataset import (
    SHARD_METADATA_KEY,
    DatasetLock,
    DatasetSpec,
    build,
    config_hash,
    read_dataset,
    shard_name,
    solve_shard,
    verify,
)
from torchplan.studies.sampling import SamplerConfig

from ..helpers import small_sampler, table_without_wall_time

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[2]  # the repository root (tests/studies/ -> .)
SMALL = small_sampler()
PROBLEM_ARGS = ["--T", "300", "--r-min", "0", "--r-max", "2000", "--box-n", "950", "1030", "--box-e", "-30", "70",
                "--heading", "-0.2", "0.2", "--dt", "5", "--tol", "2"]


def spec(n=5, shard_size=2, max_iter=20, seed=5, modes=("single", "priority")):
    return DatasetSpec(sampler=SMALL, solver=SolveConfig(max_iter=max_iter, dt=5.0, tol=2.0, modes=modes),
                       seed=seed, n=n, shard_size=shard_size)


def cli(*args, check=True):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "torchplan", *args], cwd=ROOT, env=env, capture_output=True, text=True)
    if check and r.returncode != 0:
        raise AssertionError(f"exit {r.returncode}: {r.stderr[-2000:]}")
    return r


def test_build_writes_shards_meta_and_verifies(tmp_path):
    s = spec(max_iter=5)
    meta = build(s, tmp_path, progress=False)
    assert sorted(p.name for p in tmp_path.glob("shard-*.parquet")) == [shard_name(k) for k in range(3)]
    on_disk = json.loads((tmp_path / "_meta.json").read_text())
    assert on_disk == meta
    assert on_disk["config"] == s.to_dict() and on_disk["dtype"] == "float64" and on_disk["device"] == "cpu"
    assert {"torchplan", "torch"} <= set(on_disk["versions"]) and on_disk["created"]
    assert [c for c, _ in on_disk["columns"]] == list(COLUMNS)
    assert [on_disk["shards"][str(k)]["rows"] for k in range(3)] == [4, 4, 2]
    assert verify(tmp_path) == []
    # each shard is the pure function of (config, shard index)
    t1 = pq.read_table(tmp_path / shard_name(1))
    assert table_without_wall_time(t1) == table_without_wall_time(solve_shard(SMALL, s.solver, seed=5, n=5, shard_size=2, shard_index=1))
    assert read_dataset(tmp_path).num_rows == 10
    # rerun: nothing to do, files untouched
    mtimes = [p.stat().st_mtime_ns for p in sorted(tmp_path.glob("shard-*"))]
    build(s, tmp_path, progress=False)
    assert [p.stat().st_mtime_ns for p in sorted(tmp_path.glob("shard-*"))] == mtimes
    # another config in the same directory is refused
    with pytest.raises(ValueError, match="another config"):
        build(spec(max_iter=5, seed=6), tmp_path, progress=False)


def test_truncated_and_missing_shards_detected_and_regenerated(tmp_path):
    s = spec(max_iter=5)
    build(s, tmp_path, progress=False)
    before = table_without_wall_time(read_dataset(tmp_path))
    p1 = tmp_path / shard_name(1)
    data = p1.read_bytes()
    p1.write_bytes(data[: len(data) // 2])
    (tmp_path / shard_name(2)).unlink()
    problems = verify(tmp_path)
    assert len(problems) == 2 and problems[0].startswith(shard_name(1)) and "missing" in problems[1]
    r = cli("dataset", "--verify", str(tmp_path), check=False)
    assert r.returncode == 1 and shard_name(1) in r.stdout and shard_name(2) in r.stdout
    build(s, tmp_path, progress=False)
    assert verify(tmp_path) == []
    assert table_without_wall_time(read_dataset(tmp_path)) == before
    # a same-size corruption is caught by the checksum
    data = bytearray(p1.read_bytes())
    data[len(data) // 3] ^= 0xFF
    p1.write_bytes(bytes(data))
    assert any("sha256" in p for p in verify(tmp_path))


@pytest.mark.slow
def test_sigkill_mid_run_then_resume_gives_every_row_once(tmp_path):
    out = tmp_path / "ds"
    n = 8
    args = ["dataset", "--n", str(n), "--seed", "9", "--shard-size", "1", "--max-iter", "15", "--no-progress",
            *PROBLEM_ARGS, "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "torchplan", *args], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if len(list(out.glob("shard-*.parquet"))) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be killed; make the shards slower"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = {p.name: p.read_bytes() for p in out.glob("shard-*.parquet")}
    assert 2 <= len(done_before) < n
    assert verify(out)  # incomplete
    cli(*args)  # resume (the dead process's flock is gone)
    assert cli("dataset", "--verify", str(out)).returncode == 0
    t = read_dataset(out).to_pydict()
    assert sorted(zip(t["problem_id"], t["mode"])) == sorted((i, m) for i in range(n) for m in ("single", "priority"))
    for name, data in done_before.items():  # finished shards were kept, not redone
        assert (out / name).read_bytes() == data


def test_second_writer_is_refused(tmp_path):
    s = spec(n=2, max_iter=1)
    with DatasetLock(tmp_path):
        r = cli("dataset", "--n", "2", "--shard-size", "2", "--seed", "5", "--max-iter", "1", *PROBLEM_ARGS,
                "--out", str(tmp_path), check=False)
        assert r.returncode == 2 and "being written by another process" in r.stderr
        assert f"pid {os.getpid()}" in r.stderr
    build(s, tmp_path, progress=False)  # lock released: works
    assert verify(tmp_path) == []


def test_verify_reports_non_dataset(tmp_path, capsys):
    from torchplan.cli import main

    assert main(["dataset", "--verify", str(tmp_path)]) == 1
    assert "meta.json" in capsys.readouterr().out


@pytest.mark.slow
def test_ray_executor_equals_local(tmp_path):
    pytest.importorskip("ray")
    s = spec(n=4, shard_size=2, max_iter=10)
    build(s, tmp_path / "local", progress=False)
    build(s, tmp_path / "ray", executor="ray", progress=False)  # local Ray instance, num_cpus=2
    assert table_without_wall_time(read_dataset(tmp_path / "ray")) == table_without_wall_time(read_dataset(tmp_path / "local"))
    assert verify(tmp_path / "ray") == []
    m = json.loads((tmp_path / "ray" / "_meta.json").read_text())
    assert m["config"] == s.to_dict() and len(m["shards"]) == 2


def test_failed_write_keeps_finished_shards_valid(tmp_path, monkeypatch):
    """A write that fails mid-run (disk full, read-only folder) loses no finished shard; a rerun completes."""
    import errno

    import torchplan.studies.dataset as ds

    from torchplan.atomic import atomic_write

    real = ds.atomic_write_bytes
    seen = []

    def failing(path, data):
        if Path(path).name != shard_name(1):
            return real(path, data)

        def write_half_then_fail(tmp):  # the second shard's write fails half-way: the disk is full
            with open(tmp, "wb") as fh:
                fh.write(data[: len(data) // 2])
            seen.append(Path(tmp))
            assert Path(tmp).exists() and Path(tmp).name.endswith(".tmp")
            raise OSError(errno.ENOSPC, "No space left on device", str(tmp))

        atomic_write(path, write_half_then_fail)

    s = spec(n=5, shard_size=2, max_iter=5)
    monkeypatch.setattr(ds, "atomic_write_bytes", failing)
    with pytest.raises(OSError):
        build(s, tmp_path / "d", progress=False)
    problems = verify(tmp_path / "d")
    assert any(shard_name(1) in p for p in problems) and not any(shard_name(0) in p for p in problems)
    assert seen and seen[0].parent == tmp_path / "d"  # the fault hit while a temporary file existed ...
    assert not list((tmp_path / "d").glob("*.tmp"))  # ... and no half-written file was left behind
    first = pq.read_table(tmp_path / "d" / shard_name(0))
    monkeypatch.setattr(ds, "atomic_write_bytes", real)
    build(s, tmp_path / "d", progress=False)
    assert verify(tmp_path / "d") == []
    assert pq.read_table(tmp_path / "d" / shard_name(0)).equals(first)  # kept, not rewritten
    assert read_dataset(tmp_path / "d").num_rows == 5 * 2


def _rewrite_shard(out, k, table):
    """Replace shard ``k`` of dataset ``out`` by ``table`` and make the index's size and sha256 match
    it (a tamper that the checksum alone cannot see)."""
    import hashlib

    path = out / shard_name(k)
    pq.write_table(table, path)
    meta = json.loads((out / "_meta.json").read_text())
    data = path.read_bytes()
    meta["shards"][str(k)].update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
    (out / "_meta.json").write_text(json.dumps(meta))


def test_shards_carry_their_config_hash_and_an_unindexed_own_shard_is_adopted(tmp_path):
    s = spec(max_iter=5)
    build(s, tmp_path, progress=False)
    for k in range(3):
        tag = json.loads(pq.read_schema(tmp_path / shard_name(k)).metadata[SHARD_METADATA_KEY])
        assert tag == dict(config_sha256=config_hash(s), shard=k, format_version=2)
    # the hash covers seed, n, shard size, sampler and solver
    others = [spec(max_iter=5, seed=6), spec(max_iter=5, n=6), spec(max_iter=5, shard_size=3), spec(max_iter=6),
              DatasetSpec(sampler=SamplerConfig(r_min=0.0, r_max=2000.0, box_n=(950.0, 1031.0), box_e=(-30.0, 70.0),
                                                heading=(-0.2, 0.2), T_range=(300.0, 300.0)),
                          solver=s.solver, seed=5, n=5, shard_size=2)]
    assert len({config_hash(x) for x in [s, *others]}) == 6
    # index lost (killed between rename and index update, or deleted): own shards are adopted, not redone
    mtimes = [p.stat().st_mtime_ns for p in sorted(tmp_path.glob("shard-*"))]
    (tmp_path / "_meta.json").unlink()
    build(s, tmp_path, progress=False)
    assert [p.stat().st_mtime_ns for p in sorted(tmp_path.glob("shard-*"))] == mtimes
    assert verify(tmp_path) == []


def test_foreign_shards_are_refused_and_verify_catches_tampered_rows(tmp_path):
    """Build with seed 5, delete the index, rebuild with seed 6: the seed-5 shards are not adopted."""
    a, b = tmp_path / "a", tmp_path / "b"
    build(spec(max_iter=5, seed=5), a, progress=False)
    before = {p.name: p.read_bytes() for p in a.glob("shard-*")}
    (a / "_meta.json").unlink()
    with pytest.raises(ValueError, match="shards of another dataset.*shard-00000.parquet: foreign"):
        build(spec(max_iter=5, seed=6), a, progress=False)
    assert {p.name: p.read_bytes() for p in a.glob("shard-*")} == before  # nothing overwritten
    assert not (a / "_meta.json").exists()  # and the folder was not claimed for seed 6
    r = cli("dataset", "--n", "5", "--shard-size", "2", "--seed", "6", "--max-iter", "5", *PROBLEM_ARGS,
            "--out", str(a), check=False)
    errors = [ln for ln in r.stderr.strip().splitlines() if "error:" in ln]  # (info lines may precede it)
    assert r.returncode == 2 and len(errors) == 1 and "another dataset" in errors[0] and "Traceback" not in r.stderr

    s6 = spec(max_iter=5, seed=6)
    build(s6, b, progress=False)
    assert verify(b) == []
    good = {k: pq.read_table(b / shard_name(k)) for k in range(3)}
    # 1. a shard of the seed-5 dataset slipped in, with the index's checksum made to match
    _rewrite_shard(b, 1, pq.read_table(a / shard_name(1)))
    problems = verify(b)
    assert len(problems) == 1 and problems[0].startswith(shard_name(1)) and "another config" in problems[0]
    r = cli("dataset", "--verify", str(b), check=False)
    assert r.returncode == 1 and shard_name(1) in r.stdout and "another config" in r.stdout
    _rewrite_shard(b, 1, good[1])
    assert verify(b) == []
    # 2. this config's tag kept, but the seed column rewritten
    t = good[2]
    _rewrite_shard(b, 2, t.set_column(t.schema.get_field_index("seed"), "seed", pa.array([5] * t.num_rows, pa.int64())))
    assert [p for p in verify(b)] == [f"{shard_name(2)}: foreign rows: seed column holds [5], expected 6"]
    _rewrite_shard(b, 2, good[2])
    # 3. this config's tag kept, problem ids shifted out of the shard's range
    t = good[0]
    _rewrite_shard(b, 0, t.set_column(0, "problem_id", pa.array([i + 2 for i in t.column("problem_id").to_pylist()])))
    (p,) = verify(b)
    assert p.startswith(f"{shard_name(0)}: foreign rows: (problem_id, mode) should be problems 0..1")
    # 4. two shards of this config swapped
    _rewrite_shard(b, 0, good[1].slice(0, 4))
    (p,) = verify(b)
    assert p == f"{shard_name(0)}: foreign: it is shard 1 of this config, not shard 0"
    _rewrite_shard(b, 0, good[0])
    assert verify(b) == []


def test_index_is_invisible_to_parquet_readers(tmp_path):
    """``_meta.json`` is skipped by pyarrow (names starting with ``_``), so readers open the table."""
    import pyarrow.dataset as pads

    s = spec(max_iter=5)
    build(s, tmp_path, progress=False)
    assert (tmp_path / "_meta.json").exists() and not (tmp_path / "meta.json").exists()
    ref = table_without_wall_time(read_dataset(tmp_path))
    t = pads.dataset(tmp_path, format="parquet").to_table()
    assert t.num_rows == 10 and t.column_names == list(COLUMNS)
    assert sorted(zip(t.column("problem_id").to_pylist(), t.column("mode").to_pylist())) == \
        sorted(zip(ref["problem_id"], ref["mode"]))
    assert pq.read_table(tmp_path).num_rows == 10
    pd = pytest.importorskip("pandas")
    df = pd.read_parquet(tmp_path)
    assert len(df) == 10 and list(df.columns) == list(COLUMNS)
    assert sorted(df["problem_id"].tolist()) == sorted(ref["problem_id"])
    # read_dataset refuses a dataset with a missing shard (a plain reader would silently read fewer rows)
    (tmp_path / shard_name(1)).unlink()
    with pytest.raises(ValueError, match="lacks 1 shard"):
        read_dataset(tmp_path)


def test_folder_of_the_old_layout_is_read_verified_and_migrated(tmp_path):
    """A folder indexed by ``meta.json`` (format 1: shards without a config hash) still reads and verifies;
    a rerun moves the index to ``_meta.json``."""
    import hashlib

    s = spec(max_iter=5)
    build(s, tmp_path, progress=False)
    meta = json.loads((tmp_path / "_meta.json").read_text())
    for k in range(3):  # strip the hash as format 1 wrote them
        path = tmp_path / shard_name(k)
        pq.write_table(pq.read_table(path).replace_schema_metadata(None), path)
        data = path.read_bytes()
        meta["shards"][str(k)].update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
    meta["format_version"] = 1
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    (tmp_path / "_meta.json").unlink()
    assert verify(tmp_path) == []
    assert read_dataset(tmp_path).num_rows == 10
    # unrecorded and without a hash: not trusted
    (tmp_path / shard_name(2)).unlink()
    build(s, tmp_path, progress=False)
    assert (tmp_path / "_meta.json").exists() and not (tmp_path / "meta.json").exists()
    assert verify(tmp_path) == []
    assert SHARD_METADATA_KEY in pq.read_schema(tmp_path / shard_name(2)).metadata  # regenerated: hashed
    assert SHARD_METADATA_KEY not in (pq.read_schema(tmp_path / shard_name(0)).metadata or {})  # kept


def test_a_dataset_written_before_the_saturation_and_basis_columns_still_verifies_and_reads(tmp_path):
    """Shards and an index of the older schema (no ``saturation``, ``basis``): verify accepts them, and
    read_dataset gives the current columns, nulls (not recorded) in the old rows next to the new rows' values."""
    from torchplan.ship.batch import ADDED_COLUMNS

    s = spec(max_iter=5)
    build(s, tmp_path, progress=False)
    old = pq.read_table(tmp_path / shard_name(0))
    _rewrite_shard(tmp_path, 0, old.drop_columns(list(ADDED_COLUMNS)))
    meta = json.loads((tmp_path / "_meta.json").read_text())
    meta["columns"] = [c for c in meta["columns"] if c[0] not in ADDED_COLUMNS]
    (tmp_path / "_meta.json").write_text(json.dumps(meta))
    assert verify(tmp_path) == []
    t = read_dataset(tmp_path)
    assert t.column_names == list(COLUMNS) and t.num_rows == 10
    basis = t.column("basis").to_pylist()
    assert basis[:4] == [None] * 4 and all(json.loads(b)["type"] == "ShipBasis" for b in basis[4:])
    assert t.column("saturation").to_pylist() == [None] * 10  # unbounded problems: no saturation


def test_a_dataset_with_the_sensitivity_column_verifies_and_feeds_the_lookup_without_re_solving(tmp_path,
                                                                                              monkeypatch):
    """``torchplan dataset --sensitivity``: the shards hold the column (null on unconverged rows), verify, resume,
    and ``warmstart eval --sensitivity`` reads it instead of re-solving the rows (the re-solving path is made to
    fail here); the stored sensitivities are the re-solved rows' to 1e-5 relative."""
    import numpy as np
    import torchplan.studies.warmstart_nearest as wn
    from torchplan.cli import main
    from torchplan.ship.batch import SENSITIVITY_COLUMN
    from torchplan.studies.warmstart_nearest import NearestNeighbourWarmStart

    out = tmp_path / "ds"
    argv = ["dataset", "--n", "6", "--shard-size", "3", "--seed", "5", "--out", str(out), "--sensitivity", "--mode",
            "both", "--max-iter", "20", *PROBLEM_ARGS]
    assert main(argv) == 0
    assert verify(out) == []
    meta = json.loads((out / "_meta.json").read_text())
    assert meta["config"]["solver"]["sensitivity"] is True and meta["columns"][-1][0] == SENSITIVITY_COLUMN
    table = read_dataset(out)
    d = table.to_pydict()
    conv = [s == "converged" for s in d["status"]]
    assert any(conv) and all((v is not None) == c for v, c in zip(d[SENSITIVITY_COLUMN], conv))
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("shard-*.parquet")}
    assert main(argv) == 0  # resumes: nothing to do
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("shard-*.parquet")} == before

    solver = SolveConfig(max_iter=20, dt=5.0, tol=2.0, modes=("single", "priority"))
    resolved = NearestNeighbourWarmStart.from_table(table.drop([SENSITIVITY_COLUMN]), mode="priority",
                                                    sensitivity=True, solver=solver)

    def no_resolve(*a, **k):
        raise AssertionError("re-solved although the table has the sensitivity column")

    monkeypatch.setattr(wn, "_plan_sensitivities", no_resolve)
    stored = NearestNeighbourWarmStart.from_table(table, mode="priority", sensitivity=True)
    assert len(stored) == len(resolved) > 0
    err = np.linalg.norm(stored.S - resolved.S, axis=(1, 2)) / np.linalg.norm(resolved.S, axis=(1, 2))
    assert err.max() <= 1e-5, err
    report = tmp_path / "eval.json"
    assert main(["warmstart", "eval", "--method", "nearest", "--sensitivity", "--model", str(out), "--mode", "priority",
                 "--n", "2", "--max-iter", "20", *PROBLEM_ARGS, "--json", str(report)]) == 0
    assert json.loads(report.read_text())["model_config"]["sensitivity"] is True
