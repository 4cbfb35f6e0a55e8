"""Sharded, resumable warm-start datasets of solved ship problems.

``torchplan dataset --n N --seed S --shard-size K --out DIR`` writes
``DIR/shard-00000.parquet``, ``shard-00001.parquet``, ... (the columns of the
results table, :data:`torchplan.ship.batch.COLUMNS`) and the index
``DIR/_meta.json``.  Parquet readers skip names that start with ``_`` or ``.``,
so ``pandas.read_parquet(DIR)`` and ``pyarrow.dataset.dataset(DIR)`` open the
whole table; :func:`read_dataset` does too and checks that no shard is missing.
Folders written before the index was renamed (``DIR/meta.json``) are still read.

- Shard ``k`` holds problems ``k K ... min(N, (k+1) K) - 1`` and is a pure
  function of ``(config, k)`` (``batch_wall_time`` aside), see
  :mod:`torchplan.studies.sampling`.
- Each shard carries, in its Parquet key-value metadata (key
  ``b"torchplan.dataset"``), its index ``k`` and the sha256 of its config
  (:func:`config_hash`: sampler, solver, seed, ``n``, shard size, format
  version), so a shard of another dataset is recognised even without the index.
- Each shard is written to a temporary file (``.shard-0000k.parquet.*.tmp``) and renamed atomically;
  ``_meta.json`` (also written by temp + rename) then records its row count,
  byte size and sha256.  A rerun skips complete shards, so an interrupted run
  (Ctrl-C, ``kill -9``) resumes where it stopped and loses nothing finished.
  A shard on disk that the index does not record (killed between the rename and
  the index update, or the index was deleted) is adopted only if its config
  hash, shard index, ``problem_id``/``mode`` rows and ``seed`` column are those
  this config writes; a shard written for another config stops the run (it is
  not overwritten: remove it or use another directory).
- ``DIR/.lock`` is held with ``flock`` while a process writes: a second process
  refuses with a clear message; the kernel drops the lock when its holder
  dies, so a killed run never leaves a stale lock.  (``filelock`` is not used:
  its behaviour differs between releases -- 4.x falls back to a marker-file lock
  where ``flock`` is missing, whose owner must be judged stale -- and this
  guarantee is the one resuming rests on.)
- ``torchplan dataset --verify DIR`` checks every shard (present, readable,
  schema, row count, checksum, config hash, shard index, ``problem_id``/``mode``
  rows, ``seed``) and exits 1 listing missing, corrupt or foreign ones; a rerun
  of the writing command regenerates the missing and corrupt ones.

Executors: ``local`` (shards one after another in this process) or ``ray``
(one Ray task per shard, ``num_gpus=1`` when the device is CUDA; the driver
writes the files, so a cluster needs no shared file system).  Both write the
same tables.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import sys
import time
from pathlib import Path

from ..atomic import atomic_write_bytes
from ..ship.batch import SolveConfig, solve_batch
# the folder's files (torchplan/studies/dataset_files.py); every name stays importable from here
from .dataset_files import (FORMAT_VERSION, LEGACY_META_NAME, META_NAME, SHARD_METADATA_KEY,  # noqa: F401
                            DatasetLock, DatasetSpec, ForeignShardError, LockedError, _check_shard, _new_meta,
                            _schema_json, _sha256, _shard_tag, _table_bytes, _versions, _write_meta, config_hash,
                            meta_path, read_dataset, read_meta, shard_name, shard_paths, verify)
from .sampling import SamplerConfig, problem_ids_of_shard, sample_problems

__all__ = ["DatasetSpec", "build", "verify", "shard_paths", "shard_name", "DatasetLock", "LockedError",
           "read_dataset", "read_meta", "meta_path", "solve_shard", "config_hash", "META_NAME"]


def solve_shard(sampler: SamplerConfig, solver: SolveConfig, *, seed: int, n: int, shard_size: int,
                shard_index: int, threads: int | None = 1, on_batch=None, progress: bool = False):
    """The table of shard ``shard_index``: a pure function of its arguments
    (``batch_wall_time`` aside).  ``threads``: torch intra-op threads while it solves (None: leave;
    the caller's setting is restored afterwards)."""
    import torch

    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        ids = problem_ids_of_shard(shard_index, shard_size, n)
        return solve_batch(sample_problems(sampler, seed, ids), solver, seed=seed, on_batch=on_batch,
                           progress=progress).table
    finally:
        if threads is not None:
            torch.set_num_threads(before)


# ----------------------------------------------------------------------------- executors
def _shard_job(spec_dict: dict, k: int, threads: int | None, progress: bool = False):
    """Solve shard ``k``; returns ``(parquet bytes, n_converged, wall seconds)`` (runs in Ray workers too)."""
    spec = DatasetSpec.from_dict(spec_dict)
    t0 = time.perf_counter()
    table = solve_shard(spec.sampler, spec.solver, seed=spec.seed, n=spec.n, shard_size=spec.shard_size,
                        shard_index=k, threads=threads, progress=progress)
    conv = sum(1 for s in table.column("status").to_pylist() if s == "converged")
    return _table_bytes(table, _shard_tag(spec, k)), conv, time.perf_counter() - t0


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
        legacy = meta.get("format_version", 1) < 2
        todo, n_done, conv_done, foreign = [], 0, 0, []
        for k, path in enumerate(shard_paths(out, spec.n_shards)):
            rec = meta["shards"].get(str(k))
            problem = _check_shard(path, spec, k, rec, legacy=legacy)
            if problem is not None and problem.startswith("foreign"):
                foreign.append(f"{path.name}: {problem}")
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
        if foreign:
            raise ForeignShardError(f"out: {out} holds shards of another dataset ({'; '.join(foreign[:3])}"
                                    f"{'; ...' if len(foreign) > 3 else ''}); use a new directory, or delete "
                                    "those shards to have them regenerated")
        _write_meta(out, meta)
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
            _write_meta(out, meta)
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
        _write_meta(out, meta)
        return meta
