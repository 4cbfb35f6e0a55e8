"""The JSON file format of :class:`~torchplan.result.PlanResult` (:meth:`~torchplan.result.PlanResult.save`,
:meth:`~torchplan.result.PlanResult.load`).

Every tensor is stored with its dtype and shape and its values in full
precision (non-finite values as the strings ``"nan"``, ``"inf"``, ``"-inf"``),
so the round trip is bit-exact; systems and bases are stored as their
``spec()`` and rebuilt only from :data:`SPEC_TYPES`, the classes torchplan
defines, so a file cannot make the loader run code; the planner settings are
stored as a dict of their fields.
"""
from __future__ import annotations

import dataclasses
import json
import math

import torch

from .basis import FourierBasis, LegendreBasis, PiecewiseConstantBasis, ShipBasis
from .integrate import Integrator
from .systems import BoundedInputs, ContainerShip, Hovercraft, Unicycle

__all__ = ["FORMAT", "FORMAT_VERSION", "SPEC_TYPES"]

#: ``"format"`` and ``"version"`` of the files :meth:`PlanResult.save` writes
FORMAT = "torchplan.PlanResult"
FORMAT_VERSION = 1
#: the classes a saved ``spec()`` may name (nothing else is ever instantiated by :meth:`PlanResult.load`)
SPEC_TYPES = {cls.__name__: cls for cls in (ContainerShip, Hovercraft, Unicycle, BoundedInputs, ShipBasis, FourierBasis,
                                            LegendreBasis, PiecewiseConstantBasis)}


# ---------------------------------------------------------------------- JSON encoding
_NONFINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}
#: dtypes a saved tensor may have (looked up by name, never by attribute access on torch)
_DTYPES = {str(d).removeprefix("torch."): d for d in (torch.float64, torch.float32, torch.float16, torch.bfloat16,
                                                      torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8,
                                                      torch.bool)}


def _enc_value(v):
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return v


def _dec_value(v):
    return _NONFINITE[v] if isinstance(v, str) and v in _NONFINITE else v


def _enc(t: torch.Tensor) -> dict:
    t = t.detach().cpu()
    if str(t.dtype).removeprefix("torch.") not in _DTYPES:
        raise ValueError(f"tensor: dtype {t.dtype} cannot be saved (supported: {sorted(_DTYPES)}); "
                         "convert it, e.g. to float64")
    data = t.tolist()
    if t.is_floating_point():
        def walk(x):
            return [walk(v) for v in x] if isinstance(x, list) else _enc_value(x)

        data = walk(data)
    return {"__tensor__": str(t.dtype).removeprefix("torch."), "shape": list(t.shape), "data": data}


def _dec(d: dict, device=None) -> torch.Tensor:
    name = d.get("__tensor__") if isinstance(d, dict) else None
    dtype = _DTYPES.get(name) if isinstance(name, str) else None
    if dtype is None:
        raise ValueError(f"tensor: expected {{\"__tensor__\": dtype, \"shape\", \"data\"}}, got {str(d)[:80]}")
    if dtype.is_floating_point:
        def walk(x):
            return [walk(v) for v in x] if isinstance(x, list) else float(_dec_value(x))

        data = walk(d["data"])
    else:
        data = d["data"]
    t = torch.tensor(data, dtype=dtype, device="cpu" if device is None else device)  # the documented default
    return t.reshape(d["shape"])


def _is_tensor_dict(v) -> bool:
    return isinstance(v, dict) and "__tensor__" in v


def _enc_settings(s) -> dict:
    items = {f.name: getattr(s, f.name) for f in dataclasses.fields(s)} if dataclasses.is_dataclass(s) else dict(s)
    out = {}
    for k, v in items.items():
        if isinstance(v, torch.Tensor):
            v = _enc(v)
        elif isinstance(v, Integrator):
            v = dataclasses.asdict(v)
        elif hasattr(v, "spec") and dataclasses.is_dataclass(v):  # a step-rule object: {"rule": name, **fields}
            v = v.spec()
        elif dataclasses.is_dataclass(v):  # e.g. the refinement's tuning
            v = dataclasses.asdict(v)
        elif isinstance(v, tuple):
            v = list(v)
        out[k] = _enc_value(v)  # e.g. discretisation_tol = inf
    return out


def _dec_settings(d: dict) -> dict:
    """The saved planner settings as a dict (the integrator as an :class:`Integrator`, tensors as tensors);
    ``PlannerSettings(**d)`` rebuilds the settings object."""
    out = {}
    for k, v in d.items():
        if k == "integrator" and isinstance(v, dict):
            v = Integrator(**v)
        elif _is_tensor_dict(v):
            v = _dec(v)
        elif k == "gains" and isinstance(v, list):
            v = tuple(v)
        out[k] = _dec_value(v)
    return out


def _enc_info(info: dict, dtype) -> dict:
    out = {}
    for k, v in info.items():
        if k in ("system", "basis"):
            out[k] = None if v is None else v.spec()
        elif k == "settings" and (dataclasses.is_dataclass(v) or isinstance(v, dict)):
            out[k] = {"__settings__": _enc_settings(v)}
        elif k == "target" and v is not None and not isinstance(v, torch.Tensor):
            out[k] = _enc(torch.as_tensor(v, dtype=dtype, device="cpu"))  # encoded on the CPU anyway
        elif isinstance(v, torch.Tensor):
            out[k] = _enc(v)
        else:
            v = _enc_value(v)
            try:
                json.dumps(v, allow_nan=False)
            except (TypeError, ValueError):
                raise ValueError(f"info[{k!r}]: a {type(v).__name__} cannot be saved as JSON; store numbers, "
                                 "strings, lists, dicts or tensors in PlanResult.info") from None
            out[k] = v
    return out


def _from_spec(kind: str, spec):
    if spec is None:
        return None
    cls = SPEC_TYPES.get(spec.get("type")) if isinstance(spec, dict) else None
    if cls is None:
        raise ValueError(f"info[{kind!r}]: unknown type {spec.get('type') if isinstance(spec, dict) else spec!r} "
                         f"(known: {sorted(SPEC_TYPES)}); pass it: PlanResult.load(path, {kind}=...)")
    return cls.from_spec(spec)


def _dec_info(d: dict, device=None) -> dict:
    out = {}
    for k, v in d.items():
        if k in ("system", "basis"):
            out[k] = _from_spec(k, v)
        elif isinstance(v, dict) and "__settings__" in v:
            out[k] = _dec_settings(v["__settings__"])
        elif _is_tensor_dict(v):
            out[k] = _dec(v, device)
        else:
            out[k] = _dec_value(v)
    return out
