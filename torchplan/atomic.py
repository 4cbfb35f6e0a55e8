"""Atomic file writes: write a temporary file in the target's folder, fsync, rename.

An interruption (Ctrl-C, kill -9, a full disk) therefore leaves either the
old file or the complete new one, never a truncated file.  Temporary files
are named ``.<name>.<random>.tmp`` and removed when the write fails.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Callable

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_savefig"]


def atomic_write(path, write: Callable[[str], None]) -> None:
    """Create ``path`` atomically; ``write(tmp)`` writes the content to the file name ``tmp``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp creates 0600 files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path, data: bytes) -> None:
    def write(tmp):
        with open(tmp, "wb") as fh:
            fh.write(data)

    atomic_write(path, write)


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj, *, indent: int = 1) -> None:
    atomic_write_text(path, json.dumps(obj, indent=indent) + "\n")


def atomic_savefig(fig, path, **kwargs) -> None:
    """``fig.savefig`` (PNG) to ``path`` atomically."""
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", **kwargs))
