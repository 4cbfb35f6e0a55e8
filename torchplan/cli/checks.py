"""The command line's error type, the checks of output paths, and library errors as flag messages."""
from __future__ import annotations

import os
import tempfile

__all__ = ["CLIError", "check_output_dir", "check_output_file", "flag_message"]


class CLIError(Exception):
    """Bad input detected by a command: printed as one line, exit code 2."""


def _first_line(exc: OSError) -> str:
    return exc.strerror or str(exc).splitlines()[0]


def _check_writable(flag: str, folder: str, what: str, *, create: bool = False) -> None:
    """``CLIError`` ("give a writable ``what``") unless a file can be created in ``folder`` (made first if ``create``)."""
    try:
        if create:
            os.makedirs(folder, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise CLIError(f"{flag}: cannot write into {folder!r} ({_first_line(exc)}); give a writable {what}") from None


def check_output_dir(flag: str, path) -> None:
    """``CLIError`` unless ``path`` is (or can be made) a folder we can write into; creates it."""
    path = os.fspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise CLIError(f"{flag}: {path!r} exists and is not a folder; give a folder (new or existing)")
    _check_writable(flag, path, "folder", create=True)


def check_output_file(flag: str, path) -> None:
    """``CLIError`` unless a file can be written at ``path`` (its folder must exist and be writable)."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise CLIError(f"{flag}: {path!r} is a folder; give a file name")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise CLIError(f"{flag}: folder {parent!r} does not exist; create it first")
    _check_writable(flag, parent, "path")


#: library argument names -> the flag that sets them
_FLAGS = {"obstacles": "--obstacle", "harmonics": "--harmonics", "rudder_bound": "--rudder-bound", "thrust_range": "--thrust-range",
          "bound_method": "--bound-method", "clearance": "--clearance", "T_range": "--T", "T_step": "--T", "T": "--T", "box_n": "--box-n", "box_e": "--box-e",
          "r_min": "--r-min", "r_max": "--r-max", "r_min, r_max": "--r-min/--r-max", "heading": "--heading", "lam0_spread": "--lam0-spread",
          "lam0": "--lam0", "x0": "--x0", "target": "--target", "max_iter": "--max-iter",
          "extra_iterations": "--extra-iterations", "dt": "--dt", "method": "--integrator", "tol": "--tol", "gains": "--gains",
          "omega": "--omega", "variant": "--variant", "jacobian": "--jacobian", "modes": "--mode",
          "device": "--device", "out": "--out", "executor": "--executor", "n": "--n", "seed": "--seed",
          "refine": "--refine", "discretisation_tol": "--discretisation-tol"}


def flag_message(exc: Exception) -> str:
    """The first line of a library ``ValueError``, its leading argument name replaced by the flag."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    name, sep, rest = text.partition(":")
    return f"{_FLAGS[name]}:{rest}" if sep and name in _FLAGS else text
