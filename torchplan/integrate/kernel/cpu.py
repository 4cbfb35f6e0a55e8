"""The ``"kernel"`` backend: a generated C++ (CPU) or Triton (CUDA) kernel runs the whole rollout in one call.

Serves fixed-step ``method="rk4"`` (torchdiffeq's 3/8 rule on
:func:`~torchplan.integrate.settings.time_grid`, last step clamped) and
``method="dop853"`` (the 12-stage 8th-order tableau of :mod:`~torchplan.integrate.tableau`
on the same grid, :mod:`~torchplan.integrate.kernel.codegen_erk`) for
pointwise systems (those with ``rhs`` that do not override ``dynamics``,
``linearize``, ``variational_pointwise``, ``f`` or ``G``: the kernel
integrates the traced ``rhs``), float64, state-only and sensitivity
rollouts, end points and trajectories on a time grid (RK4: torchdiffeq's linear
interpolation off the step grid; dop853: on :func:`~torchplan.integrate.settings.union_grid`, every output time a
step node), any basis (the features are evaluated in
torch at the stage times, see :mod:`~torchplan.integrate.kernel.codegen`).
It is not differentiable by autograd: a request whose ``x0`` or ``lam``
requires grad is left to another backend (the autograd Jacobian
cross-check then runs on the reference).

The CPU call is the custom op ``torchplan::kernel_rollout``
(:func:`torch.library.custom_op` with a fake implementation, so it traces
under ``torch.compile``; eager calls go to its implementation directly);
it splits the batch over :func:`kernel_threads` workers.  Without a working compiler :class:`BackendUnavailable` is raised
and :func:`~torchplan.integrate.rollout` falls back to the reference
``"torchdiffeq"`` (which serves every request the kernel serves), with one
warning and the reason in every :class:`~torchplan.integrate.Trajectory`.

CUDA tensors go to the Triton kernel (:mod:`~torchplan.integrate.kernel.triton`);
CPU tensors too when :func:`triton_on_cpu` (``TORCHPLAN_KERNEL_TRITON=1``
under Triton's interpreter: the GPU path checked without a GPU).
"""
from __future__ import annotations

import ctypes
import os

import torch

from ..backend import Backend, BackendUnavailable, RolloutRequest, register_backend
from ..settings import Integrator, Trajectory, output_grid, time_grid, union_grid
from . import build as _build
from .codegen import cpp_source, output_table
from .codegen_erk import kernel_source

__all__ = ["KernelBackend", "kernel_library", "stage_features", "step_tables", "kernel_threads",
           "kernel_rollout", "triton_on_cpu", "KERNEL_METHODS"]

#: the fixed-step methods the kernel integrates (:mod:`~torchplan.integrate.tableau`)
KERNEL_METHODS = ("rk4", "dop853")

_SOURCES: dict = {}
_FUNCS: dict[str, tuple] = {}  # library path -> (sens fn, state fn)
_LIBS: dict = {}  # (symbolic key, owner, compiler and cache settings) -> library path
_RECENT: list = []  # a few recent (system, owner, env, path); the system is compared by identity
_GRIDS: list = []  # a few recent (key, basis, (grid, phi, dts)); the basis is compared by identity

_ARGTYPES = [ctypes.c_int64, ctypes.c_int64] + [ctypes.c_void_p] * 6 + [ctypes.c_int64] + [ctypes.c_void_p] * 4 + [
    ctypes.c_int64]


def kernel_library(system, owner, method: str = "rk4") -> str:
    """Key of the built library for ``system``, the basis ownership ``owner`` and the fixed-step ``method``
    (:data:`KERNEL_METHODS`; builds or loads it)."""
    from ...systems.symbolic import trace

    env = tuple(os.environ.get(k) for k in ("TORCHPLAN_CXX", "CXX", "TORCHPLAN_CACHE_DIR", "XDG_CACHE_HOME",
                                            "TORCHPLAN_KERNEL_MARCH"))
    for sys_, own, meth, e, path in _RECENT:  # the planner asks for the same system every iteration
        if sys_ is system and own == owner and meth == method and e == env:
            return path
    skey = (system.symbolic_key(), tuple(owner)) + (() if method == "rk4" else (method,))  # rk4: the keys of before
    memo = skey + env
    if memo in _LIBS:
        return _remember(system, owner, method, env, _LIBS[memo])
    src = _SOURCES.get(skey)
    if src is None:
        src = _SOURCES[skey] = _stored_source(system, skey) or _store_source(
            system, skey, kernel_source(trace(system), owner, method=method))
    built = _build.build(src)
    if built.path not in _FUNCS:
        fns = []
        for name in ("tp_sens", "tp_state"):
            fn = getattr(built.lib, name)
            fn.argtypes, fn.restype = _ARGTYPES, ctypes.c_int
            fns.append(fn)
        _FUNCS[built.path] = tuple(fns)
    _LIBS[memo] = built.path
    return _remember(system, owner, method, env, built.path)


def _source_fingerprint(system, skey) -> str | None:
    """Key of the generated source on disk: the symbolic key (with the method, other than rk4, and ``"reverse"``
    for the reverse kernel), the source files of the code generator and of every class the system (and a system
    it wraps) is made of.  Editing
    any of those files changes it; ``None`` where a file cannot be read (no disk index then)."""
    import hashlib
    import inspect

    from ...systems import symbolic
    from . import codegen, printer, templates

    generator = (symbolic, codegen, printer, templates)
    files, todo, seen = {inspect.getsourcefile(m) for m in generator} | {__file__}, [system], set()
    if len(skey) > 2:  # a tableau method: its generator and the coefficients
        from .. import tableau
        from . import codegen_erk

        files |= {inspect.getsourcefile(codegen_erk), inspect.getsourcefile(tableau)}
    if "reverse" in skey[2:]:  # the reverse kernel (kernel.reverse): its generator
        from . import codegen_reverse

        files.add(inspect.getsourcefile(codegen_reverse))
    while todo:
        obj = todo.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        for cls in type(obj).__mro__[:-1]:
            try:
                files.add(inspect.getsourcefile(cls))
            except TypeError:
                return None
        todo += [v for v in vars(obj).values() if hasattr(v, "rhs") and hasattr(v, "symbolic_key")]
    h = hashlib.sha256(repr(skey).encode())
    try:
        for f in sorted(f for f in files if f):
            with open(f, "rb") as fh:
                h.update(fh.read())
    except OSError:
        return None
    return h.hexdigest()[:24]


def _source_path(system, skey) -> str | None:
    fp = _source_fingerprint(system, skey)
    return None if fp is None else os.path.join(_build.cache_dir(), f"source-{fp}.cpp")


def _stored_source(system, skey) -> str | None:
    """The generated source of an earlier process (so a warm start skips the sympy trace), or ``None``."""
    path = _source_path(system, skey)
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.read()
    except (OSError, TypeError):
        return None


def _store_source(system, skey, src: str) -> str:
    path = _source_path(system, skey)
    if path is not None:
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            from ...atomic import atomic_write_text

            atomic_write_text(path, src)
        except OSError:
            pass  # a read-only cache: the next process traces again
    return src


def _remember(system, owner, method, env, path):
    _RECENT.insert(0, (system, owner, method, env, path))
    del _RECENT[4:]
    return path


def stage_features(basis, grid: torch.Tensor, method: str = "rk4") -> torch.Tensor:
    """``phi (steps, S, d)`` at the stage times of every step of ``grid``: for ``"rk4"`` (``S = 4``) torchdiffeq's
    ``t0, t0 + dt/3, t0 + 2 dt/3, t1``; for a tableau (``"dop853"``, ``S = 12``) ``t0 + dt c_i``, exactly
    ``t0`` where ``c_i = 0`` and ``t1`` where ``c_i = 1``.

    Computed on one torch thread: with two, torch's ``sin`` of the table (3,000 values for the paper case)
    came back wrong by up to 7e-9 on the half that its second worker computed, in about one process in 30
    (the first such call of the process; measured with torch 2.13.0+cpu, not understood), and the table is
    reused by every rollout of the process.  One thread gives the values of the good runs, bit for bit."""
    t0, t1 = grid[:-1], grid[1:]
    dt = t1 - t0
    if method == "rk4":
        ts = torch.stack([t0, t0 + dt * (1.0 / 3.0), t0 + dt * (2.0 / 3.0), t1], dim=1)
    else:
        from ..tableau import tableau

        ts = torch.stack([t0 if c == 0.0 else t1 if c == 1.0 else t0 + dt * c for c in tableau(method).c], dim=1)
    n = torch.get_num_threads()
    if n == 1 or ts.device.type != "cpu":
        return basis.features(ts).contiguous()
    torch.set_num_threads(1)
    try:
        return basis.features(ts).contiguous()
    finally:
        torch.set_num_threads(n)


def step_tables(basis, T: float, step_size: float, dtype, device, method: str = "rk4", times=None):
    """``(grid, phi, dts)`` of a request (kept for the last few bases: the planner asks the same every iteration).

    ``grid`` is :func:`~torchplan.integrate.settings.time_grid`, with ``times`` (an output grid) given:
    :func:`~torchplan.integrate.settings.union_grid` of it and ``times``; ``phi (steps, S, d)`` the features at the stage times of
    ``method`` (:func:`stage_features`).  Bases are immutable; a cached entry is used only for the very
    same basis object.
    """
    key = (T, step_size, dtype, str(device), method, None if times is None else tuple(times.tolist()))
    for k, b, val in _GRIDS:
        if k == key and b is basis:
            return val
    grid = time_grid(T, step_size, dtype=dtype, device=device)
    if times is not None:
        grid = union_grid(grid, times, float(grid[-1] - grid[0]))
    val = (grid, stage_features(basis, grid, method), (grid[1:] - grid[:-1]).contiguous())
    _GRIDS.insert(0, (key, basis, val))
    del _GRIDS[8:]
    return val


_EMPTY: dict = {}


def _ptr(t):
    return ctypes.c_void_p(t.data_ptr()) if t is not None and t.numel() else None


def _kernel_rollout_impl(lib: str, x0: torch.Tensor, lam: torch.Tensor, phi: torch.Tensor, dts: torch.Tensor,
                         first: torch.Tensor, mode: torch.Tensor, slope: torch.Tensor, sensitivity: bool,
                         threads: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(x_T (B, n), xi_T (B, n, d) or (0,), x (B, K, n) or (0,))`` from the generated library ``lib``.

    ``phi (steps, S, d)`` stage features (``S`` those of ``lib``'s method), ``dts (steps,)`` step lengths;
    ``first/mode/slope`` the output table of :func:`~torchplan.integrate.kernel.codegen.output_table`
    (``mode`` empty: no trajectory).  All float64 CPU tensors, contiguous.
    """
    B, n = x0.shape
    d = lam.shape[1]
    K = mode.shape[0]
    cpu = dict(dtype=x0.dtype, device=x0.device)  # never the default device: the C++ code writes through these
    xT = torch.empty(B, n, **cpu)
    xiT = torch.empty(B, n, d, **cpu) if sensitivity else x0.new_empty(0)
    traj = torch.empty(B, K, n, **cpu) if K else x0.new_empty(0)
    if K:
        traj[:, 0] = x0
    args = (x0, lam, phi, dts, first, mode, slope, xT, xiT, traj)
    if not all(t.is_cpu for t in args):  # the C++ code would write through a device pointer (~2 us check)
        raise ValueError("kernel_rollout: the C++ kernel takes CPU tensors only, got "
                         f"{sorted({str(t.device) for t in args})}")
    fn = _FUNCS[lib][0 if sensitivity else 1]
    fn(B, dts.shape[0], _ptr(dts), _ptr(phi), _ptr(x0), _ptr(lam), _ptr(xT), _ptr(xiT), K, _ptr(first), _ptr(mode),
       _ptr(slope), _ptr(traj), threads)
    return xT, xiT, traj


kernel_rollout = torch.library.custom_op("torchplan::kernel_rollout", _kernel_rollout_impl, mutates_args=())


@kernel_rollout.register_fake
def _(lib, x0, lam, phi, dts, first, mode, slope, sensitivity, threads):
    B, n = x0.shape
    d = lam.shape[1]
    K = mode.shape[0]
    return (x0.new_empty(B, n), x0.new_empty(B, n, d) if sensitivity else x0.new_empty(0),
            x0.new_empty(B, K, n) if K else x0.new_empty(0))


class KernelBackend(Backend):
    name = "kernel"
    #: serves every request the kernel serves (end points, time grids, state-only)
    fallback = "torchdiffeq"

    def check_settings(self, integrator: Integrator) -> str | None:
        if integrator.method not in KERNEL_METHODS:
            return f"implements method='rk4' only, or method='dop853', got method={integrator.method!r}"
        if integrator.options:
            return f"takes no torchdiffeq options, got {sorted(integrator.options)}"
        return None

    def unsupported(self, req: RolloutRequest) -> str | None:
        why = self.check_settings(req.integrator)
        if why:
            return why
        if not getattr(req.system, "pointwise", False):
            return f"needs a pointwise system (rhs), {type(req.system).__name__} has none"
        over = _overrides(type(req.system))
        if over:
            return (f"integrates the traced rhs only, and {type(req.system).__name__} overrides "
                    f"{', '.join(over)}")
        if req.x0.requires_grad or req.lam.requires_grad:
            return "is not differentiable by autograd (x0 or lam requires grad)"
        if req.x0.dtype != torch.float64 or req.lam.dtype != torch.float64:
            return f"runs float64 only, got {req.x0.dtype}"
        dev = req.x0.device.type
        if dev == "cuda":
            from .triton import triton_available

            if not triton_available():
                return "needs triton on CUDA (pip install triton)"
        elif dev != "cpu":
            return f"runs on CPU and CUDA only, got device {req.x0.device}"
        return None

    def run(self, req: RolloutRequest) -> Trajectory:
        system, basis, x0, lam = req.system, req.basis, req.x0, req.lam
        dtype, device, method = x0.dtype, x0.device, req.integrator.method
        times = None if req.times is None else output_grid(req.times, req.T)
        # rk4: torchdiffeq's grid (linear interpolation off it); a tableau: every output time a step node
        grid, phi, dts = step_tables(basis, req.T, float(req.integrator.step_size), dtype, device, method,
                                     None if method == "rk4" else times)
        i64 = dict(dtype=torch.int64, device=device)
        if times is not None:
            first, mode, slope = output_table(grid.tolist(), times.tolist())
            first, mode, slope = (torch.tensor(first, **i64), torch.tensor(mode, **i64),
                                  torch.tensor(slope, dtype=dtype, device=device))
        else:
            ekey = (dtype, str(device))
            if ekey not in _EMPTY:
                _EMPTY[ekey] = (torch.empty(0, **i64), torch.empty(0, **i64), torch.empty(0, dtype=dtype, device=device))
            first, mode, slope = _EMPTY[ekey]
        x0c, lamc = x0.contiguous(), lam.contiguous()
        if device.type == "cuda" or triton_on_cpu():
            from .triton import triton_rollout

            xT, xiT, traj = triton_rollout(system, basis.owner, x0c, lamc, phi, dts, first, mode, slope,
                                           req.sensitivity, method=method)
        else:
            try:
                lib = kernel_library(system, basis.owner, method)
            except ValueError as exc:  # an expression the emitter cannot write
                raise BackendUnavailable(str(exc)) from exc
            # eager calls skip the dispatcher (~20 us); under torch.compile the custom op is traced
            op = kernel_rollout if torch.compiler.is_compiling() else _kernel_rollout_impl
            xT, xiT, traj = op(lib, x0c, lamc, phi, dts, first, mode, slope, req.sensitivity, kernel_threads())
        out = Trajectory(x_T=xT, xi_T=xiT if req.sensitivity else None, backend=self.name, compiled=True)
        if times is not None:
            out.times, out.x = times, traj
        return out


    def prepare(self, req: RolloutRequest):
        """End points (and sensitivities) on the CPU: the library, its function, the step tables and the
        worker count looked up once; each call is one library call on fresh output tensors (the very
        call :meth:`run` makes, so the results are the same to the bit)."""
        if req.times is not None or req.x0.device.type != "cpu" or self.unsupported(req) or triton_on_cpu():
            return None
        system, basis, sens = req.system, req.basis, req.sensitivity
        dtype, method = req.x0.dtype, req.integrator.method
        _, phi, dts = step_tables(basis, req.T, float(req.integrator.step_size), dtype, req.x0.device, method)
        try:
            lib = kernel_library(system, basis.owner, method)
        except ValueError:
            return None
        fn = _FUNCS[lib][0 if sens else 1]
        steps, p_dts, p_phi, threads = dts.shape[0], _ptr(dts), _ptr(phi), kernel_threads()
        n, d, name = system.n, basis.d, self.name
        tables = (phi, dts)  # kept alive with the pointers

        def run(x0: torch.Tensor, lam: torch.Tensor) -> Trajectory:
            if torch.compiler.is_compiling():  # pragma: no cover - the custom op traces, a ctypes call does not
                return self.run(RolloutRequest(system=system, basis=basis, x0=x0, lam=lam, T=req.T,
                                               integrator=req.integrator, times=None, sensitivity=sens))
            x0c, lamc = x0.contiguous(), lam.contiguous()
            B = x0c.shape[0]
            if B == 0:
                return Trajectory(x_T=x0c.new_empty(0, n), xi_T=x0c.new_empty(0, n, d) if sens else None,
                                  backend=name, compiled=True)
            xT = torch.empty(B, n, dtype=dtype, device=x0c.device)
            xiT = torch.empty(B, n, d, dtype=dtype, device=x0c.device) if sens else None
            fn(B, steps, p_dts, p_phi, x0c.data_ptr(), lamc.data_ptr(), xT.data_ptr(),
               xiT.data_ptr() if sens else None, 0, None, None, None, None, threads)
            return Trajectory(x_T=xT, xi_T=xiT, backend=name, compiled=True)

        run.tables = tables
        return run


def triton_on_cpu() -> bool:
    """Whether the ``"kernel"`` backend runs CPU tensors through the Triton kernel (the CUDA code path).

    ``$TORCHPLAN_KERNEL_TRITON=1`` asks for it: Triton's interpreter
    (``TRITON_INTERPRET=1`` in the environment before triton is first
    imported) runs the Triton kernel on CPU tensors with NumPy, so that the
    GPU path of a rollout -- or of a whole planner solve -- can be checked
    against the C++ kernel without a GPU (``tests/integrate/test_kernel.py``).
    It is a check, not a speed-up: the interpreter takes ~40 us per
    statement and step (~30 s for one sensitivity rollout of the paper case
    at its 2 s step).  Unset or ``0``: the C++ kernel runs CPU tensors.
    Read on every rollout; a value other than ``0``/``1``, or ``1`` without
    the interpreter or without triton, raises ``ValueError``.
    """
    v = os.environ.get("TORCHPLAN_KERNEL_TRITON", "")
    if v in ("", "0"):
        return False
    if v != "1":
        raise ValueError(f"TORCHPLAN_KERNEL_TRITON: expected 0 or 1, got {v!r}")
    if os.environ.get("TRITON_INTERPRET") != "1":
        raise ValueError("TORCHPLAN_KERNEL_TRITON=1: the Triton kernel runs CPU tensors only under Triton's "
                         "interpreter; set TRITON_INTERPRET=1 before triton is imported, or unset "
                         "TORCHPLAN_KERNEL_TRITON")
    from .triton import triton_importable

    if not triton_importable():
        raise ValueError("TORCHPLAN_KERNEL_TRITON=1: triton is not installed (pip install triton)")
    return True


def kernel_threads() -> int:
    """Workers of the C++ kernel: ``$TORCHPLAN_KERNEL_THREADS`` if set, else ``torch.get_num_threads()``.

    By default that is every physical core: torch's intra-op pool defaults to
    the number of physical cores (c10's ``defaultNumThreads``, from cpuinfo)
    unless ``OMP_NUM_THREADS``/``MKL_NUM_THREADS`` or ``torch.set_num_threads``
    say otherwise, and the kernel follows those too (a process pinned to one
    thread is not oversubscribed).  The variable lets the kernel use several
    cores while torch (the planner's small linear algebra) stays on one
    thread.  ``torchplan bench`` pins both and records them per row
    (:mod:`torchplan.studies.bench`).
    """
    v = os.environ.get("TORCHPLAN_KERNEL_THREADS")
    if v:
        try:
            n = int(v)
        except ValueError:
            raise ValueError(f"TORCHPLAN_KERNEL_THREADS: expected a positive integer, got {v!r}") from None
        if n < 1:
            raise ValueError(f"TORCHPLAN_KERNEL_THREADS: expected a positive integer, got {v!r}")
        return n
    return torch.get_num_threads()


#: methods whose override would make the other backends integrate something else than ``rhs``
_RHS_DERIVED = ("dynamics", "linearize", "variational_pointwise", "f", "G")


_OVERRIDES: dict = {}  # system class -> its overrides (classes are not changed after definition)


def _overrides(cls) -> list[str]:
    if cls not in _OVERRIDES:
        from ...systems.base import AffineSystem

        _OVERRIDES[cls] = [m for m in _RHS_DERIVED if getattr(cls, m, None) is not getattr(AffineSystem, m)]
    return _OVERRIDES[cls]


register_backend(KernelBackend())
