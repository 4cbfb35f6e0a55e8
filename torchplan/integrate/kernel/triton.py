"""The same rollout as a Triton kernel for CUDA tensors (one program per block of samples).

Two fixed-step methods: ``"rk4"`` (torchdiffeq's 3/8 rule in its operation order, as the C++
kernel) and ``"dop853"`` (the 12-stage tableau of :mod:`~torchplan.integrate.tableau`, the step of
:func:`~torchplan.integrate.rhs.erk_step` in its operation order: each stage on
``y0 + dt * (k_j0 * a_j0 + k_j1 * a_j1 + ...)`` and the end on ``y0 + dt * (k_1 * b_1 + ...)``, left
to right over the non-zero coefficients, every coefficient a float64 constant).  ``phi`` holds the
features at the method's stage times (``(steps, S, d)``, ``S`` = 4 or 12).

The statements are those of the C++ kernel (``torchplan.integrate.kernel.codegen._rhs_body``:
the system's sympy ``F``, ``A``, ``G`` after ``cse``), written as Triton
Python: every per-sample number is a ``(BLOCK,)`` float64 value carried
through the step loop inside the kernel (750 iterations for the paper
problem, no launch per step), the stage features ``phi`` and step lengths are
read as scalars shared by the block, and every constant is a float64 tensor
(``tl.full``) so that no coefficient is rounded to float32.

The reverse pass of :mod:`~torchplan.integrate.kernel.codegen_reverse` has its twin here too
(:func:`triton_reverse_source`, :func:`triton_reverse`): the forward sweep stores every step's state in a scratch
tensor ``(B, steps, n)`` on the device, the reverse sweep recomputes each step's stages from it (the DOP853 or
3/8-rule tableau, every coefficient a float64 constant) and carries up to four cotangents back through them.

The generated module is written to the kernel cache folder
(:func:`~torchplan.integrate.kernel.build.cache_dir`; Triton reads a jitted
function's source from its file) and imported once per system and basis
ownership.  Under Triton's interpreter (``TRITON_INTERPRET=1`` in the
environment before triton is imported) it runs on CPU tensors: the tests
compare it with the C++ kernel without a GPU, in a subprocess.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import re

import torch

from ..tableau import tableau
from .build import cache_dir
from .codegen import _rhs_body

__all__ = ["triton_importable", "triton_available", "triton_source", "triton_rollout", "stages",
           "triton_reverse_source", "triton_reverse"]

BLOCK = 64
_MODULES: dict = {}


def triton_importable() -> bool:
    try:
        import triton  # noqa: F401
        import triton.language  # noqa: F401
    except Exception:  # ImportError, or a broken install
        return False
    return True


def triton_available() -> bool:
    """Triton importable and a CUDA device present."""
    return torch.cuda.is_available() and triton_importable()


def _lines(model, owner, *, sensitivity, dst, src, ph, consts) -> list[str]:
    def num(v):
        if v not in consts:
            consts[v] = f"F64_{len(consts)}"
        return consts[v]

    out = []
    for ln in _rhs_body(model, owner, sensitivity=sensitivity, num=num):
        ln = ln.rstrip(";")
        ln = re.sub(r"^const VEC_T ", "", ln)
        ln = re.sub(r"^k\[(\d+)\]", lambda m: f"{dst}_{m.group(1)}", ln)
        ln = re.sub(r"\by\[(\d+)\]", lambda m: f"{src}_{m.group(1)}", ln)
        ln = re.sub(r"\blam\[(\d+)\]", lambda m: f"lam_{m.group(1)}", ln)
        ln = re.sub(r"\bph\[(\d+)\]", lambda m: f"{ph}_{m.group(1)}", ln)
        if "VPOW(" in ln:
            raise ValueError("rhs: the Triton kernel supports integer and half powers only")
        for a, b in (("VCONST(", "("), ("VSQRT(", "tl.sqrt("), ("VABS(", "tl.abs("),
                     ("vsin(", "tl.sin("), ("vcos(", "tl.cos(")):
            ln = ln.replace(a, b)
        out.append(_inline_sign(ln))
    return out


def _inline_sign(ln: str) -> str:
    """``VSIGN(a)`` -> ``tl.where(a > 0, 1.0, tl.where(a < 0, -1.0, 0.0))`` (balanced parentheses)."""
    while "VSIGN(" in ln:
        i = ln.index("VSIGN(")
        j, depth = i + 6, 1
        while depth:
            depth += {"(": 1, ")": -1}.get(ln[j], 0)
            j += 1
        a = ln[i + 6:j - 1]
        ln = ln[:i] + f"tl.where(({a}) > 0, 1.0, tl.where(({a}) < 0, -1.0, 0.0))" + ln[j:]
    return ln


def _lincomb(coeffs, names, i) -> str:
    """``k{j}_{i} * C_j + ...`` over the non-zero coefficients, left to right (:func:`~torchplan.integrate.rhs.erk_step`'s
    order: Python evaluates ``a * x + b * y + c * z`` as ``((a*x) + (b*y)) + (c*z)``)."""
    terms = [f"k{j + 1}_{i} * {names[j]}" for j, a in enumerate(coeffs) if a != 0.0]
    if not terms:
        raise ValueError("tableau: a stage or the step end with no non-zero coefficient")
    return " + ".join(terms)


def _tableau_constants(tab) -> tuple[list[str], list[list[str]], list[str]]:
    """``(lines, a_names, b_names)``: the non-zero coefficients of ``tab`` as float64 tensors ``A{s}_{j}``,
    ``B{s}`` (their names per stage, for :func:`_lincomb`)."""
    S = tab.stages
    head = []
    a_names = []
    for s in range(S):
        a_names.append([f"A{s}_{j}" for j in range(s)])
        head += [f"    A{s}_{j} = tl.full([BLOCK], {float(a)!r}, tl.float64)" for j, a in enumerate(tab.a[s]) if a != 0.0]
    b_names = [f"B{s}" for s in range(S)]
    head += [f"    B{s} = tl.full([BLOCK], {float(b)!r}, tl.float64)" for s, b in enumerate(tab.b) if b != 0.0]
    return head, a_names, b_names


def _erk_stages(tab, a_names, count: int, d: int, I: str, stage_lines) -> list[str]:
    """The stages of one step of ``tab`` from ``y0`` (``count`` values): stage ``s`` on ``y0 + dt * (sum_j a_sj
    k_j)`` (``yy``), its features ``ph{s}_j`` loaded, then ``stage_lines(s, src)`` (the right-hand side)."""
    body = []
    for s in range(tab.stages):
        src = "y0"
        if s:
            body += [I + f"yy_{i} = y0_{i} + dt * ({_lincomb(tab.a[s], a_names[s], i)})" for i in range(count)]
            src = "yy"
        body += [I + f"ph{s}_{j} = tl.load(phi_ptr + st * {tab.stages * d} + {s * d + j})" for j in range(d)]
        body += [I + ln for ln in stage_lines(s, src)]
    return body


def _erk_body(model, owner, tab, *, sensitivity, consts, N, d, I) -> tuple[list[str], list[str]]:
    """``(constants, step body)`` of a step of the explicit Runge-Kutta tableau ``tab``: stage ``s`` on
    ``y0 + dt * (sum_j a_sj k_j)``, the step end ``y1 = y0 + dt * (sum_s b_s k_s)``, the sums left to right
    over the non-zero coefficients; the coefficients as float64 tensors ``A{s}_{j}``, ``B{s}``."""
    head, a_names, b_names = _tableau_constants(tab)
    body = _erk_stages(tab, a_names, N, d, I, lambda s, src: _lines(model, owner, sensitivity=sensitivity,
                                                                     dst=f"k{s + 1}", src=src, ph=f"ph{s}",
                                                                     consts=consts))
    body += [I + f"y1_{i} = y0_{i} + dt * ({_lincomb(tab.b, b_names, i)})" for i in range(N)]
    return head, body


def _kernel(name, model, owner, *, sensitivity, consts, method="rk4") -> str:
    n, d = model.n, len(owner)
    N = n + n * d if sensitivity else n
    I = "        "

    def combo(dst, fmt):
        return [I + f"{dst}_{i} = " + fmt.format(i=i) for i in range(N)]

    body = []
    if method == "rk4":  # torchdiffeq's operation order (rhs.rk38_step), not the generic tableau sums
        tab_head = [
            "    ONE_THIRD = tl.full([BLOCK], 1.0 / 3.0, tl.float64)",
            "    THREE = tl.full([BLOCK], 3.0, tl.float64)",
            "    EIGHTH = tl.full([BLOCK], 0.125, tl.float64)",
        ]
        for s, (dst, src) in enumerate((("k1", "y0"), ("k2", "yy"), ("k3", "yy"), ("k4", "yy"))):
            body += [I + f"ph{s}_{j} = tl.load(phi_ptr + st * {4 * d} + {s * d + j})" for j in range(d)]
            body += [I + ln for ln in _lines(model, owner, sensitivity=sensitivity, dst=dst, src=src, ph=f"ph{s}",
                                             consts=consts)]
            if s == 0:
                body += combo("yy", "y0_{i} + dt * k1_{i} * ONE_THIRD")
            elif s == 1:
                body += combo("yy", "y0_{i} + dt * (k2_{i} - k1_{i} * ONE_THIRD)")
            elif s == 2:
                body += combo("yy", "y0_{i} + dt * (k1_{i} - k2_{i} + k3_{i})")
        body += combo("y1", "y0_{i} + (k1_{i} + THREE * (k2_{i} + k3_{i}) + k4_{i}) * dt * EIGHTH")
    else:
        tab_head, body = _erk_body(model, owner, tableau(method), sensitivity=sensitivity, consts=consts, N=N, d=d, I=I)
    body += [I + "jlo = tl.load(first_ptr + st)", I + "jhi = tl.load(first_ptr + st + 1)",
             I + "for j in range(jlo, jhi):", I + "    md = tl.load(mode_ptr + j)", I + "    sl = tl.load(slope_ptr + j)"]
    body += [I + f"    tl.store(traj_ptr + (offs * K + j) * {n} + {i}, tl.where(md == 0, y0_{i}, tl.where(md == 1, "
             f"y1_{i}, y0_{i} + sl * (y1_{i} - y0_{i}))), mask=live)" for i in range(n)]
    body += [I + f"y0_{i} = y1_{i}" for i in range(N)]
    head = [
        "@triton.jit",
        f"def {name}(x0_ptr, lam_ptr, phi_ptr, dts_ptr, xT_ptr, xiT_ptr, first_ptr, mode_ptr, slope_ptr, traj_ptr,",
        "        B, steps, K, BLOCK: tl.constexpr):",
        "    offs = tl.program_id(0) * BLOCK + tl.arange(0, BLOCK)",
        "    live = offs < B",
        "    src = tl.where(live, offs, B - 1)",
        "    zero = tl.full([BLOCK], 0.0, tl.float64)",
        *tab_head,
        "    CONSTS",
    ]
    head += [f"    y0_{i} = tl.load(x0_ptr + src * {n} + {i})" for i in range(n)]
    head += [f"    y0_{i} = zero" for i in range(n, N)]
    head += [f"    lam_{j} = tl.load(lam_ptr + src * {d} + {j})" for j in range(d)]
    head += ["    for st in range(steps):", "        dt = tl.load(dts_ptr + st)"]
    tail = [f"    tl.store(xT_ptr + offs * {n} + {i}, y0_{i}, mask=live)" for i in range(n)]
    if sensitivity:
        tail += [f"    tl.store(xiT_ptr + offs * {N - n} + {q}, y0_{n + q}, mask=live)" for q in range(N - n)]
    return "\n".join(head + body + tail) + "\n"


def stages(method: str) -> int:
    """Stages of ``method`` (the second axis of ``phi``): 4 for ``"rk4"``, 12 for ``"dop853"``."""
    return tableau(method).stages


def triton_source(model, owner, method: str = "rk4") -> str:
    """Python source of a module with ``tp_sens`` and ``tp_state`` Triton kernels for the fixed-step ``method``.

    ``"rk4"``: torchdiffeq's 3/8 rule in its operation order; another method of
    :func:`~torchplan.integrate.tableau.tableau` (``"dop853"``): the generic explicit Runge-Kutta step of
    :func:`~torchplan.integrate.rhs.erk_step`, in its operation order.
    """
    owner = tuple(int(o) for o in owner)
    tableau(method)  # an unknown method raises ValueError here
    ks = []
    for name, sens in (("tp_sens", True), ("tp_state", False)):
        consts: dict = {}
        k = _kernel(name, model, owner, sensitivity=sens, consts=consts, method=method)
        ks.append(k.replace("    CONSTS", "\n".join(f"    {v} = tl.full([BLOCK], {c!r}, tl.float64)"
                                                   for c, v in consts.items()) or "    pass"))
    return ("# Generated by torchplan.integrate.kernel.triton -- do not edit.\n"
            f"# n={model.n} m={model.m} d={len(owner)} owner={owner}\n"
            + ("" if method == "rk4" else f"# method={method} stages={tableau(method).stages}\n")
            + "import triton\nimport triton.language as tl\n\n\n"
            + "\n\n".join(ks))


def _module(system, owner, method="rk4", *, source=None, tag=""):
    """The imported generated module of ``source(model, owner, method)`` (default :func:`triton_source`)."""
    from ...systems.symbolic import trace

    key = (system.symbolic_key(), tuple(owner), method, tag)
    if key in _MODULES:
        return _MODULES[key]
    src = (source or triton_source)(trace(system), owner, method)
    h = hashlib.sha256(src.encode()).hexdigest()[:20]
    folder = cache_dir()
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"triton_{h}.py")
    if not os.path.exists(path):
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "w") as fh:
            fh.write(src)
        os.replace(tmp, path)
    name = f"torchplan_triton_{h}"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    _MODULES[key] = mod
    return mod


def triton_rollout(system, owner, x0, lam, phi, dts, first, mode, slope, sensitivity: bool, method: str = "rk4"):
    """``(x_T, xi_T or (0,), x (B, K, n) or (0,))`` on ``x0``'s device (see :func:`~torchplan.integrate.kernel.cpu.kernel_rollout`).

    ``phi (steps, S, d)``: the features at the stage times ``t0 + c_i dt`` of every step, ``S`` the stages of
    ``method`` (:func:`stages`: 4 for ``"rk4"``, 12 for ``"dop853"``).
    CUDA tensors; CPU tensors only under Triton's interpreter (``TRITON_INTERPRET=1`` set before triton
    is first imported: Triton's own library functions are decorated at import).
    """
    S = stages(method)
    B, n = x0.shape
    d = lam.shape[1]
    steps, K = dts.shape[0], mode.shape[0]
    if tuple(phi.shape) != (steps, S, d):
        raise ValueError(f"triton_rollout: method={method!r} needs phi of shape (steps, {S}, d) = "
                         f"{(steps, S, d)}, got {tuple(phi.shape)}")
    mod = _module(system, owner, method)
    dev, dtype = x0.device, x0.dtype
    xT = torch.empty(B, n, dtype=dtype, device=dev)
    xiT = torch.empty(B, n, d, dtype=dtype, device=dev) if sensitivity else torch.empty(0, dtype=dtype, device=dev)
    if K:
        traj = torch.empty(B, K, n, dtype=dtype, device=dev)
        traj[:, 0] = x0
        first = first.to(dev)
    else:
        traj = torch.empty(1, dtype=dtype, device=dev)
        first = torch.zeros(steps + 1, dtype=torch.int64, device=dev)
    mode = mode.to(dev) if K else torch.zeros(1, dtype=torch.int64, device=dev)
    slope = slope.to(dev) if K else torch.zeros(1, dtype=dtype, device=dev)
    fn = mod.tp_sens if sensitivity else mod.tp_state
    grid = (triton_cdiv(B, BLOCK),)
    fn[grid](x0, lam, phi.contiguous(), dts.contiguous(), xT, xiT if sensitivity else xT, first, mode, slope, traj,
             B, steps, K, BLOCK=BLOCK)
    return xT, xiT, traj if K else torch.empty(0, dtype=dtype, device=dev)


def triton_cdiv(a: int, b: int) -> int:
    return (a + b - 1) // b


def _reverse_kernel(name, model, owner, tab, R: int, consts: dict) -> str:
    """The Triton twin of the C++ ``tp_adj`` (:mod:`~torchplan.integrate.kernel.codegen_reverse`) for ``R``
    cotangents: a forward sweep storing the state at every step in ``xs (B, steps, n)``, then a reverse sweep
    that recomputes each step's stages (keeping every stage's ``A`` and ``G`` as ``A{s}_i_l``, ``G{s}_i_k``) and
    carries the adjoints ``mu{r}`` back through them, accumulating ``gl{r}`` (the coefficients' gradients)."""
    from .codegen_reverse import _entries, adjoint_step
    from .printer import _split_parts

    n, d, S = model.n, len(owner), tab.stages
    _, ag_names, _ = _split_parts(model, owner)
    A, G = _entries(model, owner, ag_names)
    I = "        "

    def stage_lines(s, src, keep):
        lines = _lines(model, owner, sensitivity=keep, dst=f"k{s + 1}", src=src, ph=f"ph{s}", consts=consts)
        if keep:  # the state rows and the entries of A and G, renamed per stage; not the variational rows
            lines = [ln for ln in lines if not re.match(rf"^k{s + 1}_(\d+) =", ln)
                     or int(re.match(rf"^k{s + 1}_(\d+) =", ln).group(1)) < n]
            lines = [re.sub(r"\b([AG])_(\d+)_(\d+)\b", rf"\g<1>{s}_\2_\3", ln) for ln in lines]
        return lines

    def num(v):
        if v not in consts:
            consts[v] = f"F64_{len(consts)}"
        return consts[v]

    def entry(v, s):
        return num(v) if isinstance(v, float) else re.sub(r"^([AG])_", rf"\g<1>{s}_", v)

    def terms_of(ts, s):
        return " + ".join(f"{entry(v, s)} * kb{s}_{i}" for v, i in ts)

    head, a_names, b_names = _tableau_constants(tab)
    rev = []  # one step reversed for each cotangent r (kb: k_bar, Yb: Y_bar)
    for r in range(R):
        for st in adjoint_step(A, G, owner, tab, n):
            if st[0] == "kb":
                _, s, i, ts = st
                xs = [f"{num(c)} * mu{r}_{x[1]}" if x[0] == "mu" else f"{num(c)} * Yb{x[1]}_{x[2]}" for c, x in ts]
                rev.append(f"kb{s}_{i} = dt * ({' + '.join(xs)})" if xs else f"kb{s}_{i} = zero")
            elif st[0] == "Yb":
                _, s, l, ts = st
                rev.append(f"Yb{s}_{l} = " + (terms_of(ts, s) or "zero"))
            elif st[0] == "gl":
                _, s, ts, js = st
                rev.append("gu = " + terms_of(ts, s))
                rev += [f"gl{r}_{j} = gl{r}_{j} + gu * ph{s}_{j}" for j in js]
            else:
                i = st[1]
                rev.append(f"mu{r}_{i} = mu{r}_{i} + " + " + ".join(f"Yb{s}_{i}" for s in range(S)))
    lines = [
        "@triton.jit",
        f"def {name}(x0_ptr, lam_ptr, phi_ptr, dts_ptr, cot_ptr, xT_ptr, glam_ptr, gx0_ptr, xs_ptr, B, steps,",
        "        BLOCK: tl.constexpr):",
        "    offs = tl.program_id(0) * BLOCK + tl.arange(0, BLOCK)",
        "    live = offs < B",
        "    src = tl.where(live, offs, B - 1)",
        "    row = src.to(tl.int64) * steps",
        "    zero = tl.full([BLOCK], 0.0, tl.float64)",
        *head,
        "    CONSTS",
    ]
    lines += [f"    y0_{i} = tl.load(x0_ptr + src * {n} + {i})" for i in range(n)]
    lines += [f"    lam_{j} = tl.load(lam_ptr + src * {d} + {j})" for j in range(d)]
    lines += ["    for st in range(steps):", I + "dt = tl.load(dts_ptr + st)"]
    lines += [I + f"tl.store(xs_ptr + (row + st) * {n} + {i}, y0_{i})" for i in range(n)]
    lines += _erk_stages(tab, a_names, n, d, I, lambda s, src: stage_lines(s, src, False))
    lines += [I + f"y0_{i} = y0_{i} + dt * ({_lincomb(tab.b, b_names, i)})" for i in range(n)]
    lines += [f"    tl.store(xT_ptr + offs * {n} + {i}, y0_{i}, mask=live)" for i in range(n)]
    lines += [f"    mu{r}_{i} = tl.load(cot_ptr + (src * {R} + {r}) * {n} + {i})" for r in range(R) for i in range(n)]
    lines += [f"    gl{r}_{j} = zero" for r in range(R) for j in range(d)]
    lines += ["    for kk in range(steps):", I + "st = steps - 1 - kk", I + "dt = tl.load(dts_ptr + st)"]
    lines += [I + f"y0_{i} = tl.load(xs_ptr + (row + st) * {n} + {i})" for i in range(n)]
    lines += _erk_stages(tab, a_names, n, d, I, lambda s, src: stage_lines(s, src, True))
    lines += [I + ln for ln in rev]
    lines += [f"    tl.store(glam_ptr + (offs * {R} + {r}) * {d} + {j}, gl{r}_{j}, mask=live)"
              for r in range(R) for j in range(d)]
    lines += [f"    tl.store(gx0_ptr + (offs * {R} + {r}) * {n} + {i}, mu{r}_{i}, mask=live)"
              for r in range(R) for i in range(n)]
    return "\n".join(lines) + "\n"


def triton_reverse_source(model, owner, method: str = "dop853") -> str:
    """Python source of a module with ``tp_adj_1`` .. ``tp_adj_4``: ``_reverse_kernel`` for 1 to 4
    cotangents (:data:`~torchplan.integrate.kernel.codegen_reverse.MAX_COTANGENTS`), the tableau of ``method``
    (``"rk4"``: the 3/8 rule's, as the C++ reverse kernel)."""
    from .codegen_reverse import MAX_COTANGENTS

    owner = tuple(int(o) for o in owner)
    tab = tableau(method)
    ks = []
    for R in range(1, MAX_COTANGENTS + 1):
        consts: dict = {}
        k = _reverse_kernel(f"tp_adj_{R}", model, owner, tab, R, consts)
        ks.append(k.replace("    CONSTS", "\n".join(f"    {v} = tl.full([BLOCK], {c!r}, tl.float64)"
                                                   for c, v in consts.items()) or "    pass"))
    return ("# Generated by torchplan.integrate.kernel.triton (reverse) -- do not edit.\n"
            f"# n={model.n} m={model.m} d={len(owner)} owner={owner} method={method}\n"
            "import triton\nimport triton.language as tl\n\n\n" + "\n\n".join(ks))


def triton_reverse(system, owner, x0, lam, phi, dts, cot, method: str = "dop853"):
    """``(x_T (B, n), lam_bar (B, R, d), x0_bar (B, R, n))`` of the reverse pass (``_reverse_kernel``) on
    ``x0``'s device for the cotangents ``cot (B, R, n)`` of ``x(T)``, ``R <= 4`` (CUDA tensors; CPU tensors under
    Triton's interpreter)."""
    from .codegen_reverse import MAX_COTANGENTS

    B, n = x0.shape
    d, R = lam.shape[1], cot.shape[1]
    if not 1 <= R <= MAX_COTANGENTS:
        raise ValueError(f"cot: 1 to {MAX_COTANGENTS} cotangents per call, got {R}")
    mod = _module(system, owner, method, source=triton_reverse_source, tag="reverse")
    dev, dtype = x0.device, x0.dtype
    steps = dts.shape[0]
    xT = torch.empty(B, n, dtype=dtype, device=dev)
    glam = torch.empty(B, R, d, dtype=dtype, device=dev)
    gx0 = torch.empty(B, R, n, dtype=dtype, device=dev)
    xs = torch.empty(max(B, 1), steps, n, dtype=dtype, device=dev)
    if B:
        getattr(mod, f"tp_adj_{R}")[(triton_cdiv(B, BLOCK),)](
            x0.contiguous(), lam.contiguous(), phi.contiguous(), dts.contiguous(), cot.contiguous(), xT, glam, gx0, xs,
            B, steps, BLOCK=BLOCK)
    return xT, glam, gx0
