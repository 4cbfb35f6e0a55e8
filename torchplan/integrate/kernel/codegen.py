"""C++ source of the generated rollout kernel, from the system's symbolic trace.

:func:`cpp_source` takes the :class:`~torchplan.systems.symbolic.SymbolicModel`
of a pointwise system (``F``, ``A = dF/dx``, ``G = dF/du`` as sympy
expressions), removes common subexpressions (``sympy.cse``) and writes one
C++ translation unit with two ``extern "C"`` entry points:

* ``tp_sens``: the state ``x`` and the sensitivity ``xi = dx/dlam`` together
  (variational equations ``xi' = A xi + G Psi``, ``xi(0) = 0``);
* ``tp_state``: the state only.

Both integrate torchdiffeq's 3/8-rule RK4 in its operation order on a
given step grid (``dt / 3`` and ``dt / 8`` formed once per step: the same
bits for a power-of-two step, else within rounding), for a block of ``W``
samples at a time held in GCC vector types (``W`` lanes of ``double``; the compiler maps them to SIMD registers),
so every per-sample number (``n + n d`` of them, 36 for the ship) lives in
local variables for the whole horizon: no memory traffic besides reading the
shared feature table and writing the results (and the register spills).
``tp_sens`` runs a step as the four stages of the state ``x`` (keeping each
stage's ``A`` and ``G``), then the four stages of each column of ``xi`` (one
per coefficient, ``n`` numbers; the columns do not depend on each other), one
column after the other: the same expressions as the stages of the whole
``(x, xi)`` and so the same bits, with ``n`` instead of ``n + n d`` values
live at once (fewer spills: 25-30% faster for the ship).  The ``B mod W`` samples
left after the full blocks run one at a time through the same statements on
a one-lane type (``sin``/``cos`` through the same SIMD routine), so a
sample's result is bit-identical whatever the batch size or its position
(tested), and ``B = 1`` costs one sample, not ``W``.  Blocks are split over
``threads`` ``std::thread`` workers (no OpenMP runtime is loaded next to
torch's).

Controls: ``u_k(t) = sum_{j: owner[j] = k} lam_j phi_j(t)`` with the basis
features ``phi (steps, 4, d)`` at the four stage times of every step
*precomputed in torch once per call* and shared by all samples.  This serves
every basis (also the piecewise-constant one, which has no symbolic form)
and costs ``steps * 4 * d`` doubles (120 KiB for the paper's 750 steps), read
from cache; only the ownership pattern ``owner`` (which control each
coefficient drives) is compiled in, so ``G Psi`` has its structural zeros
removed.

Trajectories on a time grid follow torchdiffeq's fixed-grid solver: output
``j`` is produced after the first step ``[t0, t1]`` with ``t1 >= t_j``, as
``y0`` if ``t_j == t0``, ``y1`` if ``t_j == t1``, else
``y0 + s (y1 - y0)`` with ``s = (t_j - t0) / (t1 - t0)`` (linear
interpolation); the table of ``(step, mode, s)`` is built in Python
(:func:`output_table`).

The system-independent C++ text (the prelude with the lane types and the kernel's ``sin``/``cos``, the
pieces shared by the block templates) is in :mod:`~torchplan.integrate.kernel.templates`, the printing of
the sympy expressions as statements in :mod:`~torchplan.integrate.kernel.printer`; this module writes the
RK4 blocks, the entry points and the translation unit (:func:`cpp_source`).
"""
from __future__ import annotations

import hashlib

from .printer import _rhs_body, _split_parts  # noqa: F401  (_rhs_body: also the Triton emitter's, from here)
from .templates import _BLOCK_START, _PRELUDE, _XI_OUT, CL, _typed, block_end, sensitivity_block_end

__all__ = ["cpp_source", "output_table", "KERNEL_ABI"]

#: bumped whenever the calling convention of the generated functions changes
KERNEL_ABI = 1


def _rk4_block(name: str, model, owner, *, sensitivity: bool) -> str:
    """The block function ``name`` on placeholder types (``VEC_T``, ``LANES``; see :func:`_typed`)."""
    n, d = model.n, len(owner)
    N = n + n * d if sensitivity else n
    rhs = "\n        ".join(_rhs_body(model, owner, sensitivity=sensitivity))
    end = block_end("NN", _XI_OUT if sensitivity else "        \n")  # (an empty line kept: the same source bytes)

    def stage(dst, src):
        return f"{{ const VEC_T* y = {src}; VEC_T* k = {dst}; const double* ph = ph_;\n        {rhs}\n    }}"

    def combo(dst, expr):
        return "\n        ".join(f"{dst}[{i}] = " + expr.replace("[i]", f"[{i}]") + ";" for i in range(N))

    # torchdiffeq's rk4_alt_step_func, operation by operation, except that dt / 3 and dt / 8 are formed once
    # per step (72 fewer vector products per step; the same bits when dt is a power of two, as the paper's 2 s)
    y2 = combo("yy", "y0[i] + k1[i] * dt3")
    y3 = combo("yy", "y0[i] + dt * (k2[i] - k1[i] * ONE_THIRD)")
    y4 = combo("yy", "y0[i] + dt * (k1[i] - k2[i] + k3[i])")
    final = combo("y1", "y0[i] + (k1[i] + 3.0 * (k2[i] + k3[i]) + k4[i]) * dt8")
    return f"""
static void {name}(int64_t base, int64_t B, int64_t steps, const double* dts, const double* phi, const double* x0,
                   const double* lamv, double* xT, double* xiT, const Outputs& out) {{
    constexpr int N_X = {n}, NN = {N}, D = {d};
    VEC_T y0[NN], y1[NN], k1[NN], k2[NN], k3[NN], k4[NN], yy[NN], lam[D];
{_BLOCK_START}        {stage("k1", "y0")}
        {y2}
        ph_ += D;
        {stage("k2", "yy")}
        {y3}
        ph_ += D;
        {stage("k3", "yy")}
        {y4}
        ph_ += D;
        {stage("k4", "yy")}
        {final}
{end}"""


def _column_chunks(model, js, xi_terms, slot, combos, combo) -> str | None:
    """The columns ``js`` (one owner) of the one-sample ``tp_sens``, ``CL`` at a time in the lanes of ``vc``;
    ``None`` where a row's expression would not be a lane-wise copy of the wide version's (see
    :func:`_rk4_block_split`)."""
    n = model.n
    y2, y3, y4, final = combos
    probe = [xi_terms(i, js[0], lambda l: "Y", lambda a: "AG", lambda jj: "PH") for i in range(n)]
    if any("VCONST" in e or e.count("PH") != e.count("AG*PH") for e in probe):
        return None

    def stage(s, dst, src):
        return "\n                ".join(
            f"{dst}[{i}] = " + xi_terms(i, js[0], lambda l: f"{src}[{l}]", lambda a: f"vbc(ag[{s} * Q + {slot[a]}])",
                                        lambda jj: f"phc[{s}]") + ";" for i in range(n))

    def cmb(dst, expr, y0):
        return combo(dst, expr, n, y0).replace("\n        ", "\n                ")

    out = []
    for c in range(0, len(js), CL):
        part = js[c:c + CL]
        cols = part + [part[-1]] * (CL - len(part))  # a short chunk repeats its last column (not stored)
        stmts = "\n                ".join([
            f"constexpr int J[CL] = {{{', '.join(map(str, cols))}}};",
            "vc c0[N_X], c1[N_X], k1[N_X], k2[N_X], k3[N_X], k4[N_X], yy[N_X], phc[4];",
            "for (int l = 0; l < CL; ++l) {",
            "    for (int i = 0; i < N_X; ++i) c0[i][l] = y0[N_X + i * D + J[l]][0];",
            "    for (int s = 0; s < 4; ++s) phc[s][l] = ph_[s * D + J[l]];",
            "}",
            stage(0, "k1", "c0"), cmb("yy", y2, "c0"),
            stage(1, "k2", "yy"), cmb("yy", y3, "c0"),
            stage(2, "k3", "yy"), cmb("yy", y4, "c0"),
            stage(3, "k4", "yy"), cmb("c1", final, "c0"),
            f"for (int l = 0; l < {len(part)}; ++l)",
            "    for (int i = 0; i < N_X; ++i) y0[N_X + i * D + J[l]][0] = c1[i][l];"])
        out.append(f"{{  // coefficients {', '.join(map(str, part))}, side by side\n                {stmts}\n            }}")
    return "\n        ".join(out)


def _rk4_block_split(name: str, model, owner, lanes: str = "w") -> str:
    """:func:`_rk4_block` of ``tp_sens`` with the state and the sensitivities integrated one after the other.

    The state ``x`` does not depend on ``xi``, and ``xi``'s columns (one per coefficient) do not depend on
    each other: each step first runs the four stages of ``x`` (keeping every stage's ``A`` and ``G``), then
    the four stages of one column of ``xi`` (``n`` numbers) after the other.  Every number is computed by
    the same expression as in :func:`_rk4_block` (the same bits); what changes is the order, and with it
    how many values are live at once (``n`` per column instead of ``n + n d``): far fewer spills.

    ``lanes="1"`` (the one-sample version): the columns of one control (whose expressions are the same)
    run side by side, ``CL`` (4) of them in the lanes of the column type ``vc`` (``A``, ``G`` broadcast,
    each lane its own column's feature), where none of their rows has a constant ``G`` or no term at all
    (a product of two doubles, or a ``VCONST``, that the wide version does not have); the same
    operations lane by lane, so again the same bits (tested).
    """
    n, d = model.n, len(owner)
    N = n + n * d
    state, ag_names, xi_terms = _split_parts(model, owner)
    Q = len(ag_names)
    slot = {a: q for q, a in enumerate(ag_names)}
    state_txt = "\n        ".join(state)
    save = "\n        ".join(f"ag[AGS * Q + {q}] = {a};" for q, a in enumerate(ag_names))

    def stage(s, dst, src):
        body = state_txt + "\n        " + save.replace("AGS", str(s))
        return (f"{{ const VEC_T* y = {src}; VEC_T* k = {dst}; const double* ph = ph_ + {s} * D;\n        {body}\n    }}")

    def combo(dst, expr, count, y0="y0"):
        return "\n        ".join(f"{dst}[{i}] = " + expr.replace("[i]", f"[{i}]").replace("Y0", y0) + ";"
                               for i in range(count))

    y2, y3, y4 = "Y0[i] + k1[i] * dt3", "Y0[i] + dt * (k2[i] - k1[i] * ONE_THIRD)", "Y0[i] + dt * (k1[i] - k2[i] + k3[i])"
    final = "Y0[i] + (k1[i] + 3.0 * (k2[i] + k3[i]) + k4[i]) * dt8"

    def col_stage(s, dst, src, j):
        lines = [f"{dst}[{i}] = " + xi_terms(i, j, lambda l: f"{src}[{l}]", lambda a: f"ag[{s} * Q + {slot[a]}]",
                                             lambda jj: f"ph_[{s} * D + j]") + ";" for i in range(n)]
        return "\n            ".join(lines)

    groups = {}
    for j, o in enumerate(owner):
        groups.setdefault(o, []).append(j)
    cols = []
    for o, js in groups.items():
        j0 = js[0]  # the expressions of a column depend on its owner only: written for the group's first one
        if lanes == "1" and len(js) > 1:
            chunk = _column_chunks(model, js, xi_terms, slot, (y2, y3, y4, final), combo)
            if chunk is not None:
                cols.append(chunk)
                continue
        stmts = "\n            ".join([
            f"for (int i = 0; i < N_X; ++i) c0[i] = y0[N_X + i * D + j];",
            col_stage(0, "k1", "c0", j0), combo("yy", y2, n, "c0").replace("\n        ", "\n            "),
            col_stage(1, "k2", "yy", j0), combo("yy", y3, n, "c0").replace("\n        ", "\n            "),
            col_stage(2, "k3", "yy", j0), combo("yy", y4, n, "c0").replace("\n        ", "\n            "),
            col_stage(3, "k4", "yy", j0), combo("c1", final, n, "c0").replace("\n        ", "\n            "),
            "for (int i = 0; i < N_X; ++i) y0[N_X + i * D + j] = c1[i];"])
        cols.append(f"for (int j : {{{', '.join(map(str, js))}}}) {{  // coefficients of control {o}\n"
                    f"            {stmts}\n        }}")
    cols_txt = "\n        ".join(cols)
    return f"""
static void {name}(int64_t base, int64_t B, int64_t steps, const double* dts, const double* phi, const double* x0,
                   const double* lamv, double* xT, double* xiT, const Outputs& out) {{
    constexpr int N_X = {n}, NN = {N}, D = {d}, Q = {max(Q, 1)};
    VEC_T y0[NN], y1[N_X], k1[N_X], k2[N_X], k3[N_X], k4[N_X], yy[N_X], lam[D], ag[4 * Q];
{_BLOCK_START}        {stage(0, "k1", "y0")}
        {combo("yy", y2, n)}
        {stage(1, "k2", "yy")}
        {combo("yy", y3, n)}
        {stage(2, "k3", "yy")}
        {combo("yy", y4, n)}
        {stage(3, "k4", "yy")}
        {combo("y1", final, n)}
{sensitivity_block_end(cols_txt)}"""


def _entry(name: str, *, sensitivity: bool, model, owner, split=_rk4_block_split, block=_rk4_block) -> str:
    if sensitivity:  # split, block: the block writers (codegen_erk passes its own)
        wide = _typed(split(f"{name}_w", model, owner, "w"), "w")
        one = _typed(split(f"{name}_1", model, owner, "1"), "1")
    else:
        block = block("BLOCK", model, owner, sensitivity=False)
        wide, one = _typed(block.replace("BLOCK", f"{name}_w"), "w"), _typed(block.replace("BLOCK", f"{name}_1"), "1")
    return wide + one + f"""
// All full W-blocks (split over `threads` workers), then the remaining B % W samples one at a time.
extern "C" int {name}(int64_t B, int64_t steps, const double* dts, const double* phi, const double* x0,
                      const double* lam, double* xT, double* xiT, int64_t K, const int64_t* first,
                      const int64_t* mode, const double* slope, double* traj, int64_t threads) {{
    const Outputs out{{K, first, mode, slope, traj}};
    const int64_t blocks = B / W;
    if (threads > blocks) threads = blocks;
    if (threads <= 1) {{
        for (int64_t b = 0; b < blocks; ++b) {name}_w(b * W, B, steps, dts, phi, x0, lam, xT, xiT, out);
    }} else {{
        std::vector<std::thread> pool;
        for (int64_t t = 0; t < threads; ++t) {{
            const int64_t lo = blocks * t / threads, hi = blocks * (t + 1) / threads;
            pool.emplace_back([=, &out] {{
                for (int64_t b = lo; b < hi; ++b) {name}_w(b * W, B, steps, dts, phi, x0, lam, xT, xiT, out);
            }});
        }}
        for (auto& th : pool) th.join();
    }}
    for (int64_t s = blocks * W; s < B; ++s) {name}_1(s, B, steps, dts, phi, x0, lam, xT, xiT, out);
    return 0;
}}
"""


def cpp_source(model, owner, *, width: int = 8) -> str:
    """The RK4 C++ translation unit for ``model`` (a ``SymbolicModel``) and a basis ownership ``owner`` (d,).

    ``owner[j]`` is the control that coefficient ``j`` drives.  Other methods:
    :func:`~torchplan.integrate.kernel.codegen_erk.kernel_source`.
    """
    owner = tuple(int(o) for o in owner)
    if any(not 0 <= o < model.m for o in owner):
        raise ValueError(f"owner: coefficient owners must be controls 0..{model.m - 1}, got {owner}")
    head = _PRELUDE % dict(width=width, cl=CL)
    body = (_entry("tp_sens", sensitivity=True, model=model, owner=owner)
            + _entry("tp_state", sensitivity=False, model=model, owner=owner))
    return f"// torchplan kernel ABI {KERNEL_ABI}; n={model.n} m={model.m} d={len(owner)} owner={owner}\n" + head + body


def source_hash(source: str) -> str:
    return hashlib.sha256(source.encode()).hexdigest()[:20]


def output_table(grid: list[float], times: list[float]):
    """``(first (steps+1,), mode (K,), slope (K,))`` of torchdiffeq's fixed-grid outputs (see the module docstring).

    ``grid`` are the step grid points and ``times`` the output grid (its first
    point is ``grid[0]`` and is the initial state, mode 0 of no step: it is
    written by the caller; here it gets ``first[0]`` = 1).
    """
    steps = len(grid) - 1
    first = [0] * (steps + 1)
    mode, slope = [0] * len(times), [0.0] * len(times)
    j = 1
    first[0] = 1
    for s in range(steps):
        t0, t1 = grid[s], grid[s + 1]
        while j < len(times) and t1 >= times[j]:
            t = times[j]
            if t == t0:
                mode[j] = 0
            elif t == t1:
                mode[j] = 1
            else:
                mode[j], slope[j] = 2, (t - t0) / (t1 - t0)
            j += 1
        first[s + 1] = j
    return first, mode, slope
