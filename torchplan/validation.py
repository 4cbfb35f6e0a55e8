"""Input checks that name the argument, the sample indices and the fix."""
from __future__ import annotations

import math

import torch

__all__ = ["as_batched", "batch_size_of", "infer_dtype_device", "check_positive", "check_finite_rows"]


def _fmt(idx: list[int]) -> str:
    return f"{idx[:10]}{'...' if len(idx) > 10 else ''}"


def infer_dtype_device(**values):
    """dtype and device of the tensor arguments (float64/CPU when none is a tensor).

    Raises ``ValueError`` when tensor arguments disagree in floating dtype or
    device: torchplan does not promote silently.
    """
    dtypes, devices = {}, {}
    for name, v in values.items():
        if isinstance(v, torch.Tensor):
            if v.is_floating_point():
                dtypes[name] = v.dtype
            devices[name] = v.device
    if len(set(dtypes.values())) > 1:
        desc = ", ".join(f"{k}: {v}" for k, v in dtypes.items())
        raise ValueError(f"dtype: tensor arguments disagree ({desc}); convert them to one dtype, e.g. .double()")
    if len(set(devices.values())) > 1:
        desc = ", ".join(f"{k}: {v}" for k, v in devices.items())
        raise ValueError(f"device: tensor arguments are on different devices ({desc}); move them with .to(device)")
    dtype = next(iter(dtypes.values()), torch.float64)
    device = next(iter(devices.values()), torch.device("cpu"))
    return dtype, device


def batch_size_of(**values) -> int:
    """The common batch size of arguments that are ``(B, k)`` (1-D ones broadcast)."""
    sizes = {}
    for name, v in values.items():
        t = torch.as_tensor(v) if not isinstance(v, torch.Tensor) else v
        if t.dim() == 2 and t.shape[0] != 1:
            sizes[name] = t.shape[0]
    if len(set(sizes.values())) > 1:
        desc = ", ".join(f"{k}: {v}" for k, v in sizes.items())
        raise ValueError(f"batch size: arguments disagree ({desc}); give (B, k) with one B, or (k,) to broadcast")
    return next(iter(sizes.values()), 1)


def check_finite_rows(name: str, t: torch.Tensor) -> None:
    bad = torch.nonzero(~torch.isfinite(t).reshape(t.shape[0], -1).all(dim=1)).flatten().tolist()
    if bad:
        raise ValueError(f"{name}: non-finite values (NaN or inf) in samples {_fmt(bad)}; replace them with finite numbers")


def as_batched(name: str, value, batch_size: int, *, width: int | None = None, dtype=torch.float64, device=None) -> torch.Tensor:
    """``value`` as a ``(batch_size, width)`` tensor, or ``(width,)`` if 1-D (shared).

    Accepts ``(k,)``, ``(1, k)`` and ``(B, k)``; checks the width, the batch
    size and finiteness, naming ``name`` and the bad sample indices.
    """
    try:
        t = torch.as_tensor(value, dtype=dtype, device=device)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{name}: cannot be read as a numeric array ({exc})") from None
    if t.dim() not in (1, 2):
        raise ValueError(f"{name}: expected shape ({width or 'k'},) or (B, {width or 'k'}), got {tuple(t.shape)}")
    if width is not None and t.shape[-1] != width:
        raise ValueError(f"{name}: expected {width} entries per sample, got shape {tuple(t.shape)}")
    if t.dim() == 2:
        if t.shape[0] == 1 and batch_size != 1:
            t = t[0]
        elif t.shape[0] != batch_size:
            raise ValueError(f"{name}: batch size {t.shape[0]} does not match the batch size {batch_size} of the other inputs")
    check_finite_rows(name, t.reshape(1, -1) if t.dim() == 1 else t)
    return t


def check_positive(name: str, value, *, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    ok = (v >= 0 if allow_zero else v > 0) and math.isfinite(v)
    if not ok:
        raise ValueError(f"{name}: must be {'non-negative' if allow_zero else 'positive'} and finite, got {value!r}")
    return v
