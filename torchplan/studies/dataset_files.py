"""The files of a dataset folder (:mod:`torchplan.studies.dataset`): its :class:`DatasetSpec` and
config hash, the shard names and Parquet bytes, the index ``_meta.json``, the writer's lock, the
checks of a shard on disk, :func:`verify` and :func:`read_dataset`.
"""
from __future__ import annotations

import datetime as _dt
import errno
import hashlib
import json
import math
import os
import platform
from dataclasses import dataclass
from pathlib import Path

from ..atomic import atomic_write_text
from ..ship.batch import SolveConfig, legacy_table_schema, table_schema, upgrade_table
from .sampling import SamplerConfig, problem_ids_of_shard

__all__ = ["DatasetSpec", "verify", "shard_paths", "shard_name", "DatasetLock", "LockedError", "ForeignShardError",
           "read_dataset", "read_meta", "meta_path", "config_hash", "META_NAME", "FORMAT_VERSION",
           "SHARD_METADATA_KEY"]

#: 2: index ``_meta.json`` (was ``meta.json``), config hash in each shard's Parquet metadata.
FORMAT_VERSION = 2
META_NAME = "_meta.json"
LEGACY_META_NAME = "meta.json"
SHARD_METADATA_KEY = b"torchplan.dataset"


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


def config_hash(spec: DatasetSpec) -> str:
    """sha256 of the canonical JSON of ``spec`` (sampler, solver, seed, n, shard size) and the format version."""
    doc = dict(format_version=FORMAT_VERSION, config=spec.to_dict())
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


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


def _table_bytes(table, tag: dict | None = None) -> bytes:
    """Parquet bytes of ``table``; ``tag`` goes into the schema metadata under :data:`SHARD_METADATA_KEY`."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if tag is not None:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                               SHARD_METADATA_KEY: json.dumps(tag, sort_keys=True).encode()})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def _schema_json(schema=None) -> list:
    return [[f.name, str(f.type)] for f in (schema or table_schema())]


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
                columns=_schema_json(table_schema(sensitivity=spec.solver.sensitivity)), shards={})


def meta_path(out) -> Path | None:
    """The index file of dataset ``out``: ``_meta.json``, or a legacy ``meta.json``; None if neither exists."""
    for name in (META_NAME, LEGACY_META_NAME):
        p = Path(out) / name
        if p.exists():
            return p
    return None


def read_meta(out) -> dict | None:
    """The index of dataset ``out`` (``_meta.json``, or ``meta.json`` of older folders); None if absent."""
    p = meta_path(out)
    if p is None:
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"out: {p} is unreadable ({exc}); remove it (finished shards are kept if they "
                         "belong to the config you rerun with)") from None


def _write_meta(out: Path, meta: dict) -> None:
    atomic_write_text(out / META_NAME, json.dumps(meta, indent=1))
    legacy = out / LEGACY_META_NAME
    if legacy.exists():  # an older folder, now indexed by _meta.json: drop the name pyarrow trips over
        legacy.unlink()


class ForeignShardError(ValueError):
    """A shard in the directory was written for another config."""


def _shard_tag(spec: DatasetSpec, k: int) -> dict:
    return dict(config_sha256=config_hash(spec), shard=k, format_version=FORMAT_VERSION)


def _check_shard(path, spec: DatasetSpec, k: int, record: dict | None, *, legacy: bool = False) -> str | None:
    """``None`` if shard ``k`` of ``spec`` at ``path`` is complete and this config's, else what is wrong.

    ``legacy``: the index is of format 1 (no config hash in its shards); the rows are still checked.
    A message that starts with ``"foreign"`` means the file is a readable shard of another config.
    """
    import pyarrow.parquet as pq

    if not path.exists():
        return "missing"
    if record is not None:
        if path.stat().st_size != record.get("bytes"):
            return f"size {path.stat().st_size} != {record.get('bytes')} bytes in the index"
        if _sha256(path) != record.get("sha256"):
            return "sha256 does not match the index"
    try:
        t = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001  (any pyarrow error means unreadable)
        return f"unreadable ({type(exc).__name__}: {str(exc).splitlines()[0][:80]})"
    if not (t.schema.equals(table_schema(sensitivity=spec.solver.sensitivity))
            or t.schema.equals(legacy_table_schema())):  # older shards lack saturation, basis
        return "schema differs from the expected columns"
    raw = (t.schema.metadata or {}).get(SHARD_METADATA_KEY)
    if raw is None:
        if not (legacy and record is not None):
            return "no torchplan config hash in its Parquet metadata (not written by this config)"
    else:
        try:
            tag = json.loads(raw)
        except ValueError:
            return "unreadable torchplan metadata"
        if tag.get("config_sha256") != config_hash(spec):
            return "foreign: written for another config (config hash differs)"
        if tag.get("shard") != k:
            return f"foreign: it is shard {tag.get('shard')} of this config, not shard {k}"
    if t.num_rows != spec.rows_of_shard(k):
        return f"{t.num_rows} rows, expected {spec.rows_of_shard(k)}"
    ids = problem_ids_of_shard(k, spec.shard_size, spec.n).tolist()
    want = sorted((i, m) for i in ids for m in spec.solver.modes)
    got = sorted(zip(t.column("problem_id").to_pylist(), t.column("mode").to_pylist()))
    if got != want:
        bad = sorted(set(got) ^ set(want))[:3]
        return (f"foreign rows: (problem_id, mode) should be problems {ids[0]}..{ids[-1]} in modes "
                f"{list(spec.solver.modes)}, differs at {bad}")
    seeds = set(t.column("seed").to_pylist())
    if seeds != {spec.seed}:
        return f"foreign rows: seed column holds {sorted(seeds)[:3]}, expected {spec.seed}"
    return None


def verify(out) -> list[str]:
    """Problems found in dataset ``out`` (empty list: every shard complete and intact)."""
    out = Path(out)
    meta = read_meta(out)
    if meta is None:
        return [f"{out}/{META_NAME}: missing (not a dataset directory)"]
    spec = DatasetSpec.from_dict(meta["config"])
    legacy = meta.get("format_version", 1) < 2
    problems = []
    name = meta_path(out).name
    if meta.get("columns") not in (_schema_json(table_schema(sensitivity=spec.solver.sensitivity)),
                                   _schema_json(legacy_table_schema())):  # older: no saturation, basis
        problems.append(f"{name}: column schema differs from this torchplan's")
    for k, path in enumerate(shard_paths(out, spec.n_shards)):
        rec = meta["shards"].get(str(k))
        what = _check_shard(path, spec, k, rec, legacy=legacy)
        if what is None and rec is None:
            what = f"not recorded in {name} (no checksum)"
        if what is not None:
            problems.append(f"{path.name}: {what}")
    return problems


def read_dataset(out):
    """All shards of dataset ``out`` as one ``pyarrow.Table``, in shard order.

    Raises ``ValueError`` if ``out`` has no index or a shard is missing (``pandas.read_parquet(out)``
    reads whatever shards are there; this function makes sure none is missing).  Run :func:`verify`
    (``torchplan dataset --verify``) to check checksums and that every row is this dataset's.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    meta = read_meta(out)
    if meta is None:
        raise ValueError(f"data: {out} has no {META_NAME}; build it with `torchplan dataset --out {out} ...`")
    paths = shard_paths(out, meta["n_shards"])
    missing = [p.name for p in paths if not p.exists()]
    if missing:
        raise ValueError(f"data: {out} lacks {len(missing)} shard(s) ({', '.join(missing[:3])}); rerun the "
                         "writing command to complete it")
    return pa.concat_tables([upgrade_table(pq.read_table(p).replace_schema_metadata(None)) for p in paths])
