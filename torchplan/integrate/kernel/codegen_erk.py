"""C++ source of the generated rollout kernel for an explicit Runge-Kutta tableau on fixed steps (``"dop853"``).

The same translation unit as :func:`~torchplan.integrate.kernel.codegen.cpp_source` writes for RK4 (its
prelude, lane types, right-hand sides, output table and entry points ``tp_sens``/``tp_state`` with the same
ABI), with the steps of a :class:`~torchplan.integrate.tableau.Tableau` of ``S`` stages instead of
torchdiffeq's RK4: stage ``i`` at ``t0 + c_i dt`` on ``y0 + dt * (sum_j a_ij k_j)``, the step's end
``y0 + dt * (sum_i b_i k_i)``, each sum left to right over the non-zero coefficients
(``k_j0 * a_j0 + k_j1 * a_j1 + ...``): the operation order of
:func:`~torchplan.integrate.rhs.erk_step`, so the results agree with it to rounding (fused
multiply-adds aside).  The feature table ``phi`` is ``(steps, S, d)``: the basis at the ``S`` stage
times of every step (:func:`~torchplan.integrate.kernel.cpu.stage_features`).

``tp_sens`` has the split structure of the RK4 kernel (``codegen._rk4_block_split``):
each step runs the ``S`` stages of the state (keeping every stage's ``A`` and ``G`` values, ``ag[S * Q]``),
then every column of ``xi`` (``n`` numbers) through its ``S`` stages, one column after the other; the
wide (``W`` samples) and the one-lane block run the same statements, so a sample's bits do not depend on
the batch (tested).  In the one-lane block the columns of one control whose rows have no constant-``G``
or empty term run side by side, ``CL`` in the lanes of ``vc`` (as for RK4: the same operations lane by
lane, the same bits).  Trajectories: outputs at step ends or starts (mode 0/1; the caller puts the
output times on the step grid, :func:`~torchplan.integrate.kernel.cpu.union_grid`), or torchdiffeq's
linear interpolation (mode 2) as for RK4.
"""
from __future__ import annotations

from functools import partial

from ..tableau import tableau as _tableau
from .codegen import KERNEL_ABI, _entry, cpp_source
from .printer import _rhs_body, _split_parts
from .templates import _BLOCK_START, _PRELUDE, CL, block_end, sensitivity_block_end

__all__ = ["erk_source", "kernel_source"]

_DT_RK4 = ", dt3 = dt * ONE_THIRD, dt8 = dt * 0.125"
assert _DT_RK4 in _BLOCK_START and "phi + st * 4 * D" in _BLOCK_START
#: the block start of the RK4 templates with ``S`` feature rows per step (and no thirds and eighths)
_ERK_BLOCK_START = _BLOCK_START.replace(_DT_RK4, "").replace("phi + st * 4 * D", "phi + st * S * D")


def _terms(coeffs) -> list[tuple[int, float]]:
    terms = [(j, float(a)) for j, a in enumerate(coeffs) if a != 0.0]
    if not terms:
        raise ValueError("tableau: a stage combination without a non-zero coefficient")
    return terms


def _chain(tab, count: int, y0: str, rhs, final: str, sep: str) -> str:
    """The statements of one step of ``count`` values ``y0`` (the state, or a column of ``xi``): ``rhs(s, src)``
    writes stage ``s`` (``ks[s]``) from ``src``; the step's end goes to ``final``.

    Stage ``s`` starts at ``yy[i] = y0[i] + dt * (ks[j0][i] * a_j0 + ks[j1][i] * a_j1 + ...)``, the non-zero
    ``a_sj`` left to right (:func:`~torchplan.integrate.rhs.erk_step`'s order), the end at the same sum of
    ``b``.  (Computing the terms of the stages before ``s - 1`` ahead, off the dependency chain between
    two stages, gave the same bits, 1-2% at B = 1 and 5% more time at B = 1024: not done.)"""
    def combo(dst, coeffs):
        terms = _terms(coeffs)
        return sep.join(f"{dst}[{i}] = {y0}[{i}] + dt * (" + " + ".join(f"ks[{j}][{i}] * {a!r}" for j, a in terms)
                        + ");" for i in range(count))

    out = [rhs(0, y0)]
    for s in range(1, tab.stages):
        out += [combo("yy", tab.a[s]), rhs(s, "yy")]
    return sep.join(out + [combo(final, tab.b)])


def _erk_block(name: str, model, owner, *, sensitivity: bool, tab) -> str:
    """The state-only block ``name`` (placeholder types, see :func:`~torchplan.integrate.kernel.templates._typed`)."""
    assert not sensitivity, "tp_sens is written by _erk_block_split"
    n, d, S = model.n, len(owner), tab.stages
    rhs = "\n        ".join(_rhs_body(model, owner, sensitivity=False))
    body = _chain(tab, n, "y0", lambda s, src: f"{{ const VEC_T* y = {src}; VEC_T* k = ks[{s}]; const double* ph = "
                  f"ph_ + {s} * D;\n        {rhs}\n    }}", "y1", "\n        ")
    return f"""
static void {name}(int64_t base, int64_t B, int64_t steps, const double* dts, const double* phi, const double* x0,
                   const double* lamv, double* xT, double* xiT, const Outputs& out) {{
    constexpr int N_X = {n}, NN = {n}, D = {d}, S = {S};
    VEC_T y0[NN], y1[NN], ks[S][NN], yy[NN], lam[D];
{_ERK_BLOCK_START}        {body}
{block_end("NN")}"""


def _column_chunks(model, tab, js, xi_terms, slot) -> str | None:
    """The columns ``js`` (one owner) of the one-sample ``tp_sens``, ``CL`` at a time in the lanes of ``vc``;
    ``None`` where a row's expression would not be a lane-wise copy of the wide version's (a constant ``G``
    times a feature, or no term: see :func:`~torchplan.integrate.kernel.codegen._column_chunks`)."""
    n, S = model.n, tab.stages
    probe = [xi_terms(i, js[0], lambda l: "Y", lambda a: "AG", lambda jj: "PH") for i in range(n)]
    if any("VCONST" in e or e.count("PH") != e.count("AG*PH") for e in probe):
        return None
    sep = "\n                "

    def stage(s, src):
        return sep.join(f"ks[{s}][{i}] = " + xi_terms(i, js[0], lambda l: f"{src}[{l}]",
                                                       lambda a: f"vbc(ag[{s} * Q + {slot[a]}])",
                                                       lambda jj: f"phc[{s}]") + ";" for i in range(n))

    out = []
    for c in range(0, len(js), CL):
        part = js[c:c + CL]
        cols = part + [part[-1]] * (CL - len(part))  # a short chunk repeats its last column (not stored)
        stmts = [f"constexpr int J[CL] = {{{', '.join(map(str, cols))}}};",
                 "vc c0[N_X], c1[N_X], ks[S][N_X], yy[N_X], phc[S];",
                 "for (int l = 0; l < CL; ++l) {",
                 "    for (int i = 0; i < N_X; ++i) c0[i][l] = y0[N_X + i * D + J[l]][0];",
                 "    for (int s = 0; s < S; ++s) phc[s][l] = ph_[s * D + J[l]];",
                 "}", _chain(tab, n, "c0", stage, "c1", sep), f"for (int l = 0; l < {len(part)}; ++l)",
                 "    for (int i = 0; i < N_X; ++i) y0[N_X + i * D + J[l]][0] = c1[i][l];"]
        head = f"{{  // coefficients {', '.join(map(str, part))}, side by side"
        out.append(f"{head}{sep}{sep.join(stmts)}\n            }}")
    return "\n        ".join(out)


def _erk_block_split(name: str, model, owner, lanes: str = "w", *, tab) -> str:
    """The ``tp_sens`` block ``name``: per step the ``S`` stages of the state (keeping each stage's ``A`` and
    ``G``), then each column of ``xi`` through its ``S`` stages (``lanes="1"``: the columns of a control
    ``CL`` at a time where :func:`_column_chunks` allows it)."""
    n, d, S = model.n, len(owner), tab.stages
    N = n + n * d
    state, ag_names, xi_terms = _split_parts(model, owner)
    Q = len(ag_names)
    slot = {a: q for q, a in enumerate(ag_names)}
    state_txt = "\n        ".join(state)

    def stage(s, src):
        save = "\n        ".join(f"ag[{s} * Q + {q}] = {a};" for q, a in enumerate(ag_names))
        return (f"{{ const VEC_T* y = {src}; VEC_T* k = ks[{s}]; const double* ph = ph_ + {s} * D;\n"
                f"        {state_txt}\n        {save}\n    }}")

    body = _chain(tab, n, "y0", stage, "y1", "\n        ")
    sep = "\n            "

    def col_stage(s, src, j):
        return sep.join(f"ks[{s}][{i}] = " + xi_terms(i, j, lambda l: f"{src}[{l}]",
                                                      lambda a: f"ag[{s} * Q + {slot[a]}]",
                                                      lambda jj: f"ph_[{s} * D + j]") + ";" for i in range(n))

    groups: dict = {}
    for j, o in enumerate(owner):
        groups.setdefault(o, []).append(j)
    cols = []
    for o, js in groups.items():
        j0 = js[0]  # the expressions of a column depend on its owner only: written for the group's first one
        if lanes == "1" and len(js) > 1:
            chunk = _column_chunks(model, tab, js, xi_terms, slot)
            if chunk is not None:
                cols.append(chunk)
                continue
        stmts = ["for (int i = 0; i < N_X; ++i) c0[i] = y0[N_X + i * D + j];",
                 _chain(tab, n, "c0", lambda s, src, j0=j0: col_stage(s, src, j0), "c1", sep),
                 "for (int i = 0; i < N_X; ++i) y0[N_X + i * D + j] = c1[i];"]
        cols.append(f"for (int j : {{{', '.join(map(str, js))}}}) {{  // coefficients of control {o}{sep}"
                    f"{sep.join(stmts)}\n        }}")
    cols_txt = "\n        ".join(cols)
    return f"""
static void {name}(int64_t base, int64_t B, int64_t steps, const double* dts, const double* phi, const double* x0,
                   const double* lamv, double* xT, double* xiT, const Outputs& out) {{
    constexpr int N_X = {n}, NN = {N}, D = {d}, Q = {max(Q, 1)}, S = {S};
    VEC_T y0[NN], y1[N_X], ks[S][N_X], yy[N_X], lam[D], ag[S * Q];
{_ERK_BLOCK_START}        {body}
{sensitivity_block_end(cols_txt)}"""


def kernel_source(model, owner, *, width: int = 8, method: str = "rk4") -> str:
    """The C++ translation unit of ``method``: ``"rk4"`` (:func:`~torchplan.integrate.kernel.codegen.cpp_source`,
    torchdiffeq's operation order) or a tableau method such as ``"dop853"`` (:func:`erk_source`)."""
    if method == "rk4":
        return cpp_source(model, owner, width=width)
    return erk_source(model, owner, method, width=width)


def erk_source(model, owner, method: str, *, width: int = 8) -> str:
    """The C++ translation unit of :func:`~torchplan.integrate.kernel.codegen.cpp_source` for the tableau
    ``method`` (``"dop853"``): ``tp_sens`` and ``tp_state`` with the RK4 kernel's ABI, ``phi (steps, S, d)``."""
    tab = _tableau(method)
    owner = tuple(int(o) for o in owner)
    if any(not 0 <= o < model.m for o in owner):
        raise ValueError(f"owner: coefficient owners must be controls 0..{model.m - 1}, got {owner}")
    kw = dict(model=model, owner=owner, split=partial(_erk_block_split, tab=tab), block=partial(_erk_block, tab=tab))
    head = _PRELUDE % dict(width=width, cl=CL)
    body = _entry("tp_sens", sensitivity=True, **kw) + _entry("tp_state", sensitivity=False, **kw)
    return (f"// torchplan kernel ABI {KERNEL_ABI}; method={tab.name} stages={tab.stages}; n={model.n} m={model.m} "
            f"d={len(owner)} owner={owner}\n" + head + body)
