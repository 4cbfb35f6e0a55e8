"""The generated reverse-mode kernel: build (cached on disk) and call the C++ ``tp_adj``
(:mod:`~torchplan.integrate.kernel.codegen_reverse`) on CPU tensors, its Triton twin
(:func:`~torchplan.integrate.kernel.triton.triton_reverse`) on CUDA tensors (and on CPU tensors under Triton's
interpreter, :func:`~torchplan.integrate.kernel.cpu.triton_on_cpu`).

:func:`kernel_reverse_unsupported` says why a request cannot run on it (the forward kernel's conditions, a fixed
step, the backend ``auto`` or ``kernel``); :func:`kernel_reverse` runs it.
"""
from __future__ import annotations

import ctypes
import os

import torch

from ..backend import BackendUnavailable, RolloutRequest
from . import build as _build
from .codegen_reverse import MAX_COTANGENTS, reverse_source

__all__ = ["kernel_reverse", "kernel_reverse_unsupported"]

_FUNCS: dict = {}  # (symbolic key, owner, method, compiler settings) -> the loaded tp_adj
_ARGTYPES = [ctypes.c_int64, ctypes.c_int64] + [ctypes.c_void_p] * 4 + [ctypes.c_int64] + [ctypes.c_void_p] * 4 + [
    ctypes.c_int64]


def kernel_reverse_unsupported(req: RolloutRequest) -> str | None:
    """Why the reverse kernel cannot serve ``req`` (a state-only request), or ``None``: the forward kernel's
    conditions, CPU tensors, a fixed step, and ``backend`` ``"auto"`` or ``"kernel"`` (a rollout asked of another
    backend is differentiated on that backend's discretisation by autograd, or by the evaluations' route)."""
    from .cpu import KernelBackend

    if req.integrator.requested_backend not in ("auto", "kernel"):
        return f"backend {req.integrator.requested_backend!r} asked for"
    why = KernelBackend().unsupported(req)  # CUDA tensors: triton there (checked by it)
    if why:
        return why
    if not req.integrator.fixed_step:
        return "needs a fixed-step method"
    return None


def _library(system, owner, method: str):
    """The loaded ``tp_adj`` for ``system``, ``owner`` and ``method`` (generated, compiled or taken from the disk
    cache, as the forward kernel's: :func:`~torchplan.integrate.kernel.cpu.kernel_library`)."""
    from ...systems.symbolic import trace
    from . import cpu

    env = tuple(os.environ.get(k) for k in ("TORCHPLAN_CXX", "CXX", "TORCHPLAN_CACHE_DIR", "XDG_CACHE_HOME",
                                            "TORCHPLAN_KERNEL_MARCH"))
    key = (system.symbolic_key(), tuple(owner), method) + env
    fn = _FUNCS.get(key)
    if fn is None:
        skey = (system.symbolic_key(), tuple(owner), method, "reverse")  # the source's key on disk
        src = cpu._stored_source(system, skey) or cpu._store_source(system, skey,
                                                                    reverse_source(trace(system), owner, method))
        fn = _build.build(src).lib.tp_adj
        fn.argtypes, fn.restype = _ARGTYPES, ctypes.c_int
        _FUNCS[key] = fn
    return fn


def kernel_reverse(req: RolloutRequest, cot: torch.Tensor):
    """``(x_T (B, n), lam_bar (B, R, d), x0_bar (B, R, n))`` of the state-only request ``req`` (the CPU kernel
    serves it: :func:`kernel_reverse_unsupported`) for the cotangents ``cot (B, R, n)`` of ``x(T)``."""
    from .cpu import _ptr, kernel_threads, step_tables, triton_on_cpu

    system, basis, method = req.system, req.basis, req.integrator.method
    x0, lam = req.x0.detach().contiguous(), req.lam.detach().contiguous()
    B, n = x0.shape
    d, R = lam.shape[1], cot.shape[1]
    _, phi, dts = step_tables(basis, req.T, float(req.integrator.step_size), x0.dtype, x0.device, method)
    cot = cot.detach().to(dtype=x0.dtype, device=x0.device).contiguous()
    if x0.device.type == "cuda" or triton_on_cpu():  # the Triton twin (CPU tensors: under its interpreter)
        from .triton import triton_reverse

        def call(c):
            return triton_reverse(system, basis.owner, x0, lam, phi, dts, c, method)
    else:
        fn, threads = _library(system, basis.owner, method), kernel_threads()

        def call(c):
            k = c.shape[1]
            xT, gl, gx = torch.empty(B, n, dtype=x0.dtype), torch.empty(B, k, d, dtype=x0.dtype), \
                torch.empty(B, k, n, dtype=x0.dtype)
            rc = fn(B, dts.shape[0], _ptr(dts), _ptr(phi), _ptr(x0), _ptr(lam), k, _ptr(c), _ptr(xT), _ptr(gl),
                    _ptr(gx), threads) if B else 0
            if rc == 2:
                raise BackendUnavailable(f"the reverse kernel could not allocate its {dts.shape[0] * n * 8:,} bytes of "
                                         "states per sample and lane")
            if rc != 0:  # pragma: no cover - the chunking keeps k <= MAX_COTANGENTS
                raise RuntimeError(f"tp_adj returned {rc}")
            return xT, gl, gx
    # R > MAX_COTANGENTS: the sweeps again for the next cotangents
    parts = [call(cot[:, r0:r0 + MAX_COTANGENTS].contiguous()) for r0 in range(0, R, MAX_COTANGENTS)]
    if len(parts) == 1:
        return parts[0]
    return parts[0][0], torch.cat([p[1] for p in parts], 1), torch.cat([p[2] for p in parts], 1)
