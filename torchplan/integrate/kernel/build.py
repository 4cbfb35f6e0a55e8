"""Compile generated C++ into a shared library, cached on disk, and load it with ctypes.

The compiler is ``$TORCHPLAN_CXX``, else ``$CXX``, else ``c++`` (then ``g++``,
``clang++``) on ``PATH``.  Flags: :data:`FLAGS` (``-O3 -march=native``,
``-ffp-contract=fast`` lets the compiler fuse multiply-adds; the results stay
within rounding of torchdiffeq's, see ``tests/integrate/test_kernel.py``).
``sin``/``cos`` are the kernel's own inline routines (``codegen.py``), so no
maths library beyond libm is linked.

Instruction set: ``$TORCHPLAN_KERNEL_MARCH`` (:data:`MARCH_ENV`; default ``native``)
replaces ``native`` in ``-march=native`` (:func:`flags`), e.g. ``x86-64-v3``
(AVX2 and FMA), ``x86-64-v2`` (SSE4.2: no FMA, no AVX) or ``x86-64``.  The last
bits of a rollout follow the instruction set (fused multiply-adds, the SIMD width),
so this builds, on one machine, the kernel of a machine with another instruction set:
``.ci/run`` runs the rounding-sensitive tests a second time with ``x86-64-v2``.  A value that is no
instruction-set name, or one the compiler rejects, raises
:class:`~torchplan.integrate.backend.BackendUnavailable` naming the variable.

Cache: ``$TORCHPLAN_CACHE_DIR``, else ``$XDG_CACHE_HOME/torchplan``, else
``~/.cache/torchplan``; a library is ``kernel-<key>.so`` with ``key`` the
hash of the source, the compiler (resolved path, size, modification time),
the flags (``-march`` included, so each instruction set has its own library)
and the CPU model.  It is built under a
temporary name in the same folder and renamed into place (atomic), so
concurrent processes never load a half-written file.  A second build of the
same source loads the cached file without calling the compiler.

A missing compiler or a failing compile raises
:class:`~torchplan.integrate.backend.BackendUnavailable` naming the tool and
the first error line.  :func:`on_compile` registers a callback run right before
the compiler is invoked (the command line's "building the kernel" note): a
library loaded from the cache calls none.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass

from ..backend import BackendUnavailable

__all__ = ["FLAGS", "MARCH_ENV", "cache_dir", "compiler", "march", "flags", "build", "on_compile", "BuiltLibrary",
           "STATS"]

#: the default flags (``-march=native``; :func:`flags` puts ``$TORCHPLAN_KERNEL_MARCH`` in its place)
FLAGS = ("-O3", "-march=native", "-ffp-contract=fast", "-fno-math-errno", "-std=c++17", "-fPIC", "-shared", "-pthread")

#: the environment variable naming the instruction set of the build (``-march=``; default ``native``)
MARCH_ENV = "TORCHPLAN_KERNEL_MARCH"
_MARCH_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")

#: counters for tests and benchmarks: compiler invocations and the seconds they took
STATS = {"compiles": 0, "compile_seconds": 0.0, "loads": 0}
_LOADED: dict[str, "BuiltLibrary"] = {}
_ON_COMPILE: list = []


@dataclass(frozen=True)
class BuiltLibrary:
    path: str
    lib: ctypes.CDLL
    cached: bool  # loaded from the disk cache (no compiler call)
    seconds: float  # compile seconds (0 when cached)


def cache_dir() -> str:
    d = os.environ.get("TORCHPLAN_CACHE_DIR")
    if not d:
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        d = os.path.join(xdg, "torchplan")
    return d


def compiler() -> str:
    """Absolute path of the C++ compiler; :class:`BackendUnavailable` when none is found."""
    named = os.environ.get("TORCHPLAN_CXX") or os.environ.get("CXX")
    candidates = [named] if named else ["c++", "g++", "clang++"]
    for c in candidates:
        path = shutil.which(c)
        if path:
            return os.path.realpath(path)
    raise BackendUnavailable(f"no C++ compiler: {named!r} not found (set TORCHPLAN_CXX or CXX)" if named else
                             "no C++ compiler found on PATH (c++, g++, clang++; set TORCHPLAN_CXX or CXX)")


def march() -> str:
    """The ``-march`` value of the build: ``$TORCHPLAN_KERNEL_MARCH``, else ``native``;
    :class:`BackendUnavailable` naming the variable where it is no instruction-set name."""
    value = os.environ.get(MARCH_ENV, "").strip()
    if not value:
        return "native"
    if not _MARCH_NAME.fullmatch(value):
        raise BackendUnavailable(f"{MARCH_ENV}={value!r} is not an instruction-set name for -march= "
                                 "(e.g. native, x86-64-v3, x86-64-v2, x86-64)")
    return value


def flags() -> tuple:
    """:data:`FLAGS` with ``-march=`` from :func:`march`."""
    arch = march()
    return tuple(f"-march={arch}" if f == "-march=native" else f for f in FLAGS)


def on_compile(callback):
    """Run ``callback(source)`` right before each compiler invocation (not for a library found in the cache);
    returns a function that removes it again."""
    _ON_COMPILE.append(callback)

    def remove() -> None:
        if callback in _ON_COMPILE:
            _ON_COMPILE.remove(callback)

    return remove


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(("model name", "flags")):
                    return line
    except OSError:
        pass
    import platform

    return platform.machine()


def _compile(cxx: str, src_path: str, out_path: str, flags) -> None:
    cmd = [cxx, *flags, src_path, "-o", out_path]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except OSError as exc:
        raise BackendUnavailable(f"C++ compiler {cxx!r} could not be run: {exc}") from exc
    except subprocess.TimeoutExpired as exc:
        raise BackendUnavailable(f"C++ compiler {cxx!r} timed out") from exc
    if p.returncode != 0:
        first = next((ln for ln in (p.stderr or p.stdout).splitlines() if "error" in ln), (p.stderr or "").strip()[:200])
        arch = next((f[len("-march="):] for f in flags if f.startswith("-march=")), "native")
        named = f" ({MARCH_ENV}={arch!r}: -march={arch})" if arch != "native" else ""
        raise BackendUnavailable(f"C++ compile with {os.path.basename(cxx)} failed: {first[:300]}{named}")


def build(source: str) -> BuiltLibrary:
    """The loaded shared library of ``source`` (built on first use, then from the disk cache)."""
    cxx = compiler()
    folder = cache_dir()
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise BackendUnavailable(f"cache folder {folder!r} cannot be created ({exc}); set TORCHPLAN_CACHE_DIR") from exc
    flags_ = flags()
    ident = "\n".join([source, cxx, str(os.path.getsize(cxx)), str(os.path.getmtime(cxx)), " ".join(flags_), _cpu_model()])
    key = hashlib.sha256(ident.encode()).hexdigest()[:24]
    if key in _LOADED:
        return _LOADED[key]
    path = os.path.join(folder, f"kernel-{key}.so")
    cached, seconds = True, 0.0
    if not os.path.exists(path):
        cached = False
        for callback in list(_ON_COMPILE):  # e.g. the command line's note: the compiler runs now
            callback(source)
        fd, tmp_src = tempfile.mkstemp(suffix=".cpp", prefix=f"kernel-{key}-", dir=folder)
        with os.fdopen(fd, "w") as fh:
            fh.write(source)
        tmp_so = tmp_src[:-4] + ".so"
        t0 = time.perf_counter()
        try:
            _compile(cxx, tmp_src, tmp_so, flags_)
            os.replace(tmp_so, path)  # atomic: readers see the old state or the whole library
        finally:
            for f in (tmp_src, tmp_so):
                if os.path.exists(f):
                    os.remove(f)
        seconds = time.perf_counter() - t0
        STATS["compiles"] += 1
        STATS["compile_seconds"] += seconds
    try:
        lib = ctypes.CDLL(path)
    except OSError as exc:
        raise BackendUnavailable(f"generated library {path!r} cannot be loaded: {exc}") from exc
    STATS["loads"] += 1
    out = _LOADED[key] = BuiltLibrary(path=path, lib=lib, cached=cached, seconds=seconds)
    return out


def forget_loaded() -> None:
    """Drop the in-process table of loaded libraries (the next :func:`build` goes to the disk cache)."""
    _LOADED.clear()
