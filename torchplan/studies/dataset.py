"""Sharded, resumable warm-start datasets of solved ship problems.

``torchplan dataset --n N --seed S --shard-size K --out DIR`` writes
``DIR/shard-00000.parquet``, ``shard-00001.parquet``, ... (the columns of the
results table, :data:`torchplan.ship.batch.COLUMNS`) and ``DIR/meta.json``.

- Shard ``k`` holds problems ``k K ... min(N, (k+1) K) - 1`` and is a pure
  function of ``(config, k)`` (``batch_wall_time`` aside), see
  :mod:`torchplan.studies.sampling`.
- Each shard is written to a temporary file (``.shard-0000k.parquet.*.tmp``) and renamed atomically;
  ``meta.json`` (also written by temp + rename) then records its row count,
  byte size and sha256.  A rerun skips complete shards, so an interrupted run
  (Ctrl-C, ``kill -9``) resumes where it stopped and loses nothing finished.
- ``DIR/.lock`` is held with ``flock`` while a process writes: a second process
  refuses with a clear message; the kernel drops the lock when its holder
  dies, so a killed run never leaves a stale lock.
- ``torchplan dataset --verify DIR`` checks every shard (present, readable,
  row count, schema, checksum) and exits 1 listing missing or corrupt ones;
  a rerun of the writing command regenerates exactly those.

Executors: ``local`` (shards one after another in this process) or ``ray``
(one Ray task per shard, ``num_gpus=1`` when the device is CUDA; the driver
writes the files, so a cluster needs no shared file system).  Both write the
same tables.
"""
from __future__ import annotations

import datetime as _dt
import errno
import hashlib
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..atomic import atomic_write_bytes, atomic_write_text
from ..ship.batch import SolveConfig, solve_batch, table_schema
from .sampling import SamplerConfig, problem_ids_of_shard, sample_problems

__all__ = ["DatasetSpec", "build", "verify", "shard_paths", "shard_name", "DatasetLock", "LockedError",
           "read_dataset", "solve_shard"]

FORMAT_VERSION = 1


@dataclass(frozen=True)
class DatasetSpec:
    """Everything a shard depends on: sampler, solver, seed, ``n`` problems, ``shard_size``."""

    sampler: SamplerConfig
    solver: SolveConfig
    seed: int
    n: int
    shard_size: int

    def __post_init__(self):
        for name in ("n", "shard_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {self.seed!r}")

    @property
    def n_shards(self) -> int:
        return math.ceil(self.n / self.shard_size)

    def rows_of_shard(self, k: int) -> int:
        return (min(self.n, (k + 1) * self.shard_size) - k * self.shard_size) * len(self.solver.modes)

    def to_dict(self) -> dict:
        return dict(sampler=self.sampler.to_dict(), solver=self.solver.to_dict(), seed=self.seed, n=self.n,
                    shard_size=self.shard_size)

    @classmethod
    def from_dict(cls, d: dict) -> "DatasetSpec":
        return cls(sampler=SamplerConfig.from_dict(d["sampler"]), solver=SolveConfig.from_dict(d["solver"]),
                   seed=d["seed"], n=d["n"], shard_size=d["shard_size"])


def shard_name(k: int) -> str:
    return f"shard-{k:05d}.parquet"


def shard_paths(out, n_shards: int) -> list[Path]:
    return [Path(out) / shard_name(k) for k in range(n_shards)]


def _sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _table_bytes(table) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def _schema_json() -> list:
    return [[f.name, str(f.type)] for f in table_schema()]


def solve_shard(sampler: SamplerConfig, solver: SolveConfig, *, seed: int, n: int, shard_size: int,
                shard_index: int, threads: int | None = 1, on_batch=None, progress: bool = False):
    """The table of shard ``shard_index``: a pure function of its arguments
    (``batch_wall_time`` aside).  ``threads``: torch intra-op threads (None: leave)."""
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    ids = problem_ids_of_shard(shard_index, shard_size, n)
    return solve_batch(sample_problems(sampler, seed, ids), solver, seed=seed, on_batch=on_batch,
                       progress=progress).table


# ----------------------------------------------------------------------------- lock
class LockedError(RuntimeError):
    """Another process holds the dataset directory's lock."""


class DatasetLock:
    """An exclusive ``flock`` on ``DIR/.lock`` (released by the kernel if the holder dies)."""

    def __init__(self, out):
        self.path = Path(out) / ".lock"
        self.fh = None

    def __enter__(self):
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.path, "a+")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            fh.seek(0)
            holder = fh.read().strip() or "unknown"
            fh.close()
            raise LockedError(f"{self.path.parent} is being written by another process ({holder}); wait for it "
                              "to finish or use another --out directory") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} on {platform.node()}\n")
        fh.flush()
        self.fh = fh
        return self

    def __exit__(self, *exc):
        import fcntl

        if self.fh is not None:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_UN)
            self.fh.close()
            self.fh = None


# ----------------------------------------------------------------------------- meta
def _versions() -> dict:
    import numpy
    import pyarrow
    import torch

    from .._version import __version__

    return dict(torchplan=__version__, torch=torch.__version__, numpy=numpy.__version__,
                pyarrow=pyarrow.__version__, python=platform.python_version())


def _new_meta(spec: DatasetSpec) -> dict:
    return dict(format_version=FORMAT_VERSION, config=spec.to_dict(), n_shards=spec.n_shards,
                versions=_versions(), dtype="float64", device=spec.solver.device,
                created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                columns=_schema_json(), shards={})


def read_meta(out) -> dict | None:
    p = Path(out) / "meta.json"
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"out: {p} is unreadable ({exc}); remove it to start over") from None


def _check_shard(path, expected_rows: int, record: dict | None) -> str | None:
    """``None`` if the shard file is complete, else what is wrong with it."""
    import pyarrow.parquet as pq


    if not path.exists():
        return "missing"
    if record is not None:
        if path.stat().st_size != record.get("bytes"):
            return f"size {path.stat().st_size} != {record.get('bytes')} bytes in meta.json"
        if _sha256(path) != record.get("sha256"):
            return "sha256 does not match meta.json"
    try:
        t = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001  (any pyarrow error means unreadable)
        return f"unreadable ({type(exc).__name__}: {str(exc).splitlines()[0][:80]})"
    if not t.schema.equals(table_schema()):
        return "schema differs from the expected columns"
    if t.num_rows != expected_rows:
        return f"{t.num_rows} rows, expected {expected_rows}"
    return None


# ----------------------------------------------------------------------------- executors
def _shard_job(spec_dict: dict, k: int, threads: int | None, progress: bool = False):
    """Solve shard ``k``; returns ``(parquet bytes, n_converged, wall seconds)`` (runs in Ray workers too)."""
    spec = DatasetSpec.from_dict(spec_dict)
    t0 = time.perf_counter()
    table = solve_shard(spec.sampler, spec.solver, seed=spec.seed, n=spec.n, shard_size=spec.shard_size,
                        shard_index=k, threads=threads, progress=progress)
    conv = sum(1 for s in table.column("status").to_pylist() if s == "converged")
    return _table_bytes(table), conv, time.perf_counter() - t0


def _run_local(spec, todo, threads, deliver, progress):
    for k in todo:
        deliver(k, *_shard_job(spec.to_dict(), k, threads, progress))


def _run_ray(spec, todo, threads, deliver, address):
    try:
        import ray
    except ImportError:
        raise ValueError("executor: ray is not installed; pip install 'torchplan[dist]' (or pip install ray)") from None
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        gpus = 1 if str(spec.solver.device).startswith("cuda") else 0
        job = ray.remote(num_cpus=1, num_gpus=gpus, max_retries=2)(_shard_job)
        refs = {job.remote(spec.to_dict(), k, threads): k for k in todo}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for r in done:
                deliver(refs[r], *ray.get(r))
    finally:
        if started:
            ray.shutdown()


def build(spec: DatasetSpec, out, *, executor: str = "local", address: str | None = None, threads: int | None = 1,
          progress: bool = True) -> dict:
    """Write every missing or corrupt shard of ``spec`` into ``out``; returns the final meta dict.

    Raises :class:`LockedError` if another process writes ``out`` and
    ``ValueError`` if ``out`` holds a dataset of another config.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with DatasetLock(out):
        meta = read_meta(out)
        if meta is not None and meta.get("config") != spec.to_dict():
            raise ValueError(f"out: {out} holds a dataset of another config (seed/n/shard size/sampler/solver); "
                             "use a new directory or the same options")
        if meta is None:
            meta = _new_meta(spec)
            atomic_write_text(out / "meta.json", json.dumps(meta, indent=1))
        todo, n_done, conv_done = [], 0, 0
        for k, path in enumerate(shard_paths(out, spec.n_shards)):
            rec = meta["shards"].get(str(k))
            problem = _check_shard(path, spec.rows_of_shard(k), rec)
            if problem is None and rec is None:  # renamed but killed before meta was updated: adopt it
                rec = dict(rows=spec.rows_of_shard(k), bytes=path.stat().st_size, sha256=_sha256(path),
                           wall_time=float("nan"), converged=None)
                meta["shards"][str(k)] = rec
            if problem is None:
                n_done += spec.rows_of_shard(k) // len(spec.solver.modes)
                conv_done += rec.get("converged") or 0
            else:
                meta["shards"].pop(str(k), None)
                todo.append(k)
        atomic_write_text(out / "meta.json", json.dumps(meta, indent=1))
        bar = None
        if progress and todo:
            from tqdm.auto import tqdm

            bar = tqdm(total=spec.n, initial=n_done, desc=f"{executor} shards", unit="problem",
                       dynamic_ncols=True, file=sys.stderr)
        # postfix: share of the (problem, mode) solves that converged, so it reads right whatever the bar counts
        known = [r for r in meta["shards"].values() if r.get("converged") is not None]
        state = dict(conv=conv_done, solves=sum(r["rows"] for r in known))

        def converged_share():
            return f"{100 * state['conv'] / state['solves']:.0f}% of solves" if state["solves"] else "-"

        if bar is not None:
            bar.set_postfix(converged=converged_share())

        def deliver(k, data, conv, wall):
            path = out / shard_name(k)
            atomic_write_bytes(path, data)
            meta["shards"][str(k)] = dict(rows=spec.rows_of_shard(k), bytes=len(data),
                                          sha256=hashlib.sha256(data).hexdigest(), wall_time=wall, converged=conv)
            atomic_write_text(out / "meta.json", json.dumps(meta, indent=1))
            state["conv"] += conv
            state["solves"] += spec.rows_of_shard(k)
            if bar is not None:
                bar.update(spec.rows_of_shard(k) // len(spec.solver.modes))
                bar.set_postfix(converged=converged_share())

        try:
            if executor == "local":
                _run_local(spec, todo, threads, deliver, progress)
            elif executor == "ray":
                _run_ray(spec, todo, threads, deliver, address)
            else:
                raise ValueError(f"executor: expected 'local' or 'ray', got {executor!r}")
        finally:
            if bar is not None:
                bar.close()
        meta["completed"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        atomic_write_text(out / "meta.json", json.dumps(meta, indent=1))
        return meta


def verify(out) -> list[str]:
    """Problems found in dataset ``out`` (empty list: every shard complete and intact)."""
    out = Path(out)
    meta = read_meta(out)
    if meta is None:
        return [f"{out}/meta.json: missing (not a dataset directory)"]
    spec = DatasetSpec.from_dict(meta["config"])
    problems = []
    if meta.get("columns") != _schema_json():
        problems.append("meta.json: column schema differs from this torchplan's")
    for k, path in enumerate(shard_paths(out, spec.n_shards)):
        rec = meta["shards"].get(str(k))
        what = _check_shard(path, spec.rows_of_shard(k), rec)
        if what is None and rec is None:
            what = "not recorded in meta.json (no checksum)"
        if what is not None:
            problems.append(f"{path.name}: {what}")
    return problems


def read_dataset(out):
    """All shards of dataset ``out`` as one ``pyarrow.Table`` (raises if any shard is missing)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    meta = read_meta(out)
    if meta is None:
        raise ValueError(f"data: {out} has no meta.json; build it with `torchplan dataset --out {out} ...`")
    return pa.concat_tables([pq.read_table(p) for p in shard_paths(out, meta["n_shards"])])
