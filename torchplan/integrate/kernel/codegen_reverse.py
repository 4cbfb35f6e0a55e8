"""C++ source of the reverse-mode (discrete adjoint) rollout kernel ``tp_adj``.

For cotangents ``w_r`` of the end state (``R`` of them per sample) the kernel returns the gradients of the
scalars ``w_r^T x(T)`` with respect to the coefficients and the start, ``lam_bar (B, R, d)`` and ``x0_bar (B,
R, n)``: the vector-Jacobian products ``xi_T^T w`` and ``Phi(T, 0)^T w`` of the *discrete* end-point map (the
explicit Runge-Kutta steps of :mod:`~torchplan.integrate.tableau` on the step grid), exact to rounding, at the
cost of about two state-only rollouts instead of the ``d`` columns of the variational equations.

A step ``y1 = y0 + dt sum_s b_s k_s`` with ``k_s = F(Y_s, u_s)``, ``Y_s = y0 + dt sum_{j<s} a_sj k_j`` and
``u_s = sum_j lam_j phi_j(t0 + c_s dt)`` is reversed, for the adjoint ``mu = dL/dy1``, stage by stage from the
last::

    k_bar_s = dt (b_s mu + sum_{t>s} a_ts Y_bar_t),   Y_bar_s = A_s^T k_bar_s,
    lam_bar_j += (G_s^T k_bar_s)_{owner(j)} phi_j(t0 + c_s dt),
    dL/dy0 = mu + sum_s Y_bar_s

with ``A_s = dF/dx`` and ``G_s = dF/du`` at stage ``s`` (the very entries the forward kernel computes:
``printer._split_parts``).  The forward sweep stores the state at the start
of every step (``steps n`` doubles per sample); the reverse sweep recomputes each step's stages from it, so
the cost is two state rollouts and the adjoint products.  RK4 is the 3/8 rule's tableau (torchdiffeq's
operation order is not kept: the end state agrees with the forward kernel's to rounding, not to the bit).

The blocks run ``W`` samples in the lanes of the vector type (:data:`REVERSE_WIDTH`) and the rest one at a time,
as the forward kernel (:mod:`~torchplan.integrate.kernel.codegen`), split over ``threads`` workers.  Each step's
three parts (the stages, the stages keeping ``A`` and ``G``, the adjoint of one cotangent) are functions of
their own: written inline in one block function, their size kept gcc from inlining the stages' ``sin`` and
``cos`` (three times the time).
"""
from __future__ import annotations

from ..tableau import tableau as _tableau
from .printer import _reduced_jacobians, _split_parts, _vec
from .templates import _PRELUDE, CL, _typed

__all__ = ["reverse_source", "adjoint_step", "REVERSE_ABI", "MAX_COTANGENTS", "REVERSE_WIDTH"]

#: bumped whenever the calling convention of ``tp_adj`` changes
REVERSE_ABI = 1
#: cotangents per call of ``tp_adj`` (more are passed in chunks by the caller)
MAX_COTANGENTS = 4


def _entries(model, owner, ag_names):
    """``(A, G)``: the structurally non-zero entries of ``A = dF/dx`` and of the columns of ``G = dF/du`` that a
    coefficient drives, as ``{(i, l): value}`` with ``value`` a float (a constant entry) or the entry's name in
    the stage's saved values (``A_i_l``, ``G_i_k``, in ``ag_names``)."""
    A, G = _reduced_jacobians(model, owner)

    def value(e, name):
        if e.is_Number:
            return float(e)
        assert name in ag_names, name
        return name

    return ({(i, l): value(e, f"A_{i}_{l}") for (i, l), e in A.items()},
            {(i, k): value(e, f"G_{i}_{k}") for (i, k), e in G.items()})


def adjoint_step(A, G, owner, tab, n: int) -> list[tuple]:
    """The reverse of one step's stages for one cotangent (the module docstring's recursion), stage by stage from
    the last, as statements for the C++ and the Triton emitters to print (``A``, ``G``: ``_entries``):

    * ``("kb", s, i, terms)``: ``k_bar_s[i] = dt * sum(c * x)`` over ``terms`` ``(c, ("mu", i))`` or ``(c, ("Yb",
      t, i))`` (``c`` a tableau coefficient; no terms: zero);
    * ``("Yb", s, l, terms)``: ``Y_bar_s[l] = sum(v * k_bar_s[i])`` over ``terms`` ``(v, i)`` (``v`` an entry of
      ``A``: a float or a name; no terms: zero);
    * ``("gl", s, terms, js)``: ``gu = sum(v * k_bar_s[i])`` over the entries of ``G`` of one control, then
      ``lam_bar[j] += gu phi_j(stage s)`` for its coefficients ``js``;
    * ``("mu", i)``: ``mu[i] += sum_s Y_bar_s[i]`` (after every stage)."""
    S = tab.stages
    out = []
    for s in reversed(range(S)):
        for i in range(n):
            terms = [(float(tab.b[s]), ("mu", i))] if tab.b[s] != 0.0 else []
            terms += [(float(tab.a[t][s]), ("Yb", t, i)) for t in range(s + 1, S) if tab.a[t][s] != 0.0]
            out.append(("kb", s, i, terms))
        for l in range(n):
            out.append(("Yb", s, l, [(v, i) for (i, ll), v in A.items() if ll == l]))
        for k in sorted(set(owner)):
            terms = [(v, i) for (i, kk), v in G.items() if kk == k]
            if terms:
                out.append(("gl", s, terms, [j for j, o in enumerate(owner) if o == k]))
    out += [("mu", i) for i in range(n)]
    return out


def _sum(terms) -> str:
    return _vec(" + ".join(terms)) if terms else "VCONST(0.0)"


def _reverse_block(name: str, model, owner, tab) -> str:
    """The block function ``name`` on the placeholder types (:func:`~torchplan.integrate.kernel.templates._typed`)."""
    n, d, S = model.n, len(owner), tab.stages
    state, ag_names, _ = _split_parts(model, owner)
    Q = len(ag_names)
    slot = {a: q for q, a in enumerate(ag_names)}
    A, G = _entries(model, owner, ag_names)
    state_txt = "\n        ".join(state)
    sep = "\n        "

    def stage(s, src, save):
        keep = sep.join(f"ag[{s} * Q + {q}] = {a};" for q, a in enumerate(ag_names)) if save else ""
        return f"{{ const VEC_T* y = {src}; VEC_T* k = ks[{s}]; const double* ph = ph_ + {s} * D;{sep}{state_txt}{sep}{keep}\n    }}"

    def combo(dst, coeffs):
        terms = [(j, float(a)) for j, a in enumerate(coeffs) if a != 0.0]
        return sep.join(f"{dst}[{i}] = y0[{i}] + dt * (" + " + ".join(f"ks[{j}][{i}] * {a!r}" for j, a in terms) + ");"
                        for i in range(n))

    def sweep(save):  # the stages of one step from y0 (the end in y1)
        out = [stage(0, "y0", save)]
        for s in range(1, S):
            out += [combo("yy", tab.a[s]), stage(s, "yy", save)]
        return sep.join(out + [combo("y1", tab.b)])

    def entry(v, s):
        return repr(v) if isinstance(v, float) else f"ag[{s} * Q + {slot[v]}]"

    def product(v, s, i):
        return f"kb[{s}][{i}]" if v == 1.0 else f"{entry(v, s)} * kb[{s}][{i}]"

    rev = []  # one step reversed for one cotangent (kb: k_bar, Yb: Y_bar)
    for st in adjoint_step(A, G, owner, tab, n):
        if st[0] == "kb":
            _, s, i, terms = st
            xs = [f"{c!r} * mu[{x[1]}]" if x[0] == "mu" else f"{c!r} * Yb[{x[1]}][{x[2]}]" for c, x in terms]
            rev.append(f"kb[{s}][{i}] = dt * ({_sum(xs)});" if xs else f"kb[{s}][{i}] = VCONST(0.0);")
        elif st[0] == "Yb":
            _, s, l, terms = st
            rev.append(f"Yb[{s}][{l}] = {_sum([product(v, s, i) for v, i in terms])};")
        elif st[0] == "gl":
            _, s, terms, js = st
            rev.append(f"{{ const VEC_T gu = {_sum([product(v, s, i) for v, i in terms])};")
            rev += [f"  gl[{j}] += gu * ph_[{s} * D + {j}];" for j in js]
            rev.append("}")
        else:
            i = st[1]
            rev.append(f"mu[{i}] += " + " + ".join(f"Yb[{s}][{i}]" for s in range(S)) + ";")
    rev_txt = "\n    ".join(rev)
    return f"""
// The three parts of a step, functions of their own (noinline): in one function their size kept gcc from inlining
// the stages' sin and cos (3x the time).  The stages from y0 (the end in y1; with ag: every stage's A and G kept).
static __attribute__((noinline, flatten)) void {name}_stages(const VEC_T* y0, const VEC_T* lam, const double* ph_, double dt,
                                                    VEC_T* y1) {{
    constexpr int D = {d}, S = {S};
    VEC_T ks[S][{n}], yy[{n}];
    {sweep(False)}
}}

static __attribute__((noinline, flatten)) void {name}_stages_kept(const VEC_T* y0, const VEC_T* lam, const double* ph_,
                                                         double dt, VEC_T* y1, VEC_T* ag) {{
    constexpr int D = {d}, Q = {max(Q, 1)}, S = {S};
    VEC_T ks[S][{n}], yy[{n}];
    {sweep(True)}
}}

// One step reversed for one cotangent: mu (N_X) from the step's end to its start, gl (D) accumulated.
static __attribute__((noinline)) void {name}_adjoint(const VEC_T* ag, const double* ph_, double dt, VEC_T* mu,
                                                     VEC_T* gl) {{
    constexpr int N_X = {n}, D = {d}, Q = {max(Q, 1)}, S = {S};
    VEC_T kb[S][N_X], Yb[S][N_X];
    {rev_txt}
}}

static void {name}(int64_t base, int64_t B, int64_t steps, const double* dts, const double* phi, const double* x0,
                   const double* lamv, int64_t R, const double* cot, double* xT, double* glam, double* gx0,
                   double* xs) {{
    constexpr int N_X = {n}, D = {d}, Q = {max(Q, 1)}, S = {S}, RM = {MAX_COTANGENTS};
    VEC_T y0[N_X], y1[N_X], lam[D], ag[S * Q], mu[RM][N_X], gl[RM][D];
    for (int l = 0; l < LANES; ++l) {{
        const int64_t s = base + l < B ? base + l : B - 1;  // pad a partial block with the last sample
        for (int i = 0; i < N_X; ++i) y0[i][l] = x0[s * N_X + i];
        for (int j = 0; j < D; ++j) lam[j][l] = lamv[s * D + j];
        for (int r = 0; r < R; ++r) {{
            for (int i = 0; i < N_X; ++i) mu[r][i][l] = cot[(s * R + r) * N_X + i];
            for (int j = 0; j < D; ++j) gl[r][j][l] = 0.0;
        }}
    }}
    // xs: the state at the start of every step (steps N_X LANES doubles, the caller's scratch)
    for (int64_t st = 0; st < steps; ++st) {{
        __builtin_memcpy(&xs[(size_t)st * N_X * LANES], y0, sizeof(y0));
        {name}_stages(y0, lam, phi + st * S * D, dts[st], y1);
        for (int i = 0; i < N_X; ++i) y0[i] = y1[i];
    }}
    for (int l = 0; l < LANES && base + l < B; ++l)
        for (int i = 0; i < N_X; ++i) xT[(base + l) * N_X + i] = y0[i][l];
    for (int64_t st = steps - 1; st >= 0; --st) {{
        __builtin_memcpy(y0, &xs[(size_t)st * N_X * LANES], sizeof(y0));
        {name}_stages_kept(y0, lam, phi + st * S * D, dts[st], y1, ag);
        for (int r = 0; r < R; ++r) {name}_adjoint(ag, phi + st * S * D, dts[st], mu[r], gl[r]);
    }}
    for (int l = 0; l < LANES && base + l < B; ++l) {{
        const int64_t s = base + l;
        for (int r = 0; r < R; ++r) {{
            for (int j = 0; j < D; ++j) glam[(s * R + r) * D + j] = gl[r][j][l];
            for (int i = 0; i < N_X; ++i) gx0[(s * R + r) * N_X + i] = mu[r][i][l];
        }}
    }}
}}
"""


#: lanes of the wide blocks: 4 (one AVX2 register of doubles), not the forward kernel's 8.  The reverse sweep keeps
#: every stage's ``A`` and ``G`` (``S Q`` values, 204 on the ship), and at 8 lanes its passes took twice the
#: time on an AVX2 machine (AMD EPYC: 27.7 ms against 14.1 ms for the two sweeps of 1,024 ship rollouts of 100
#: DOP853 steps, 33.6 against 20.3 ms with one cotangent; measured while writing it, not a committed result)
REVERSE_WIDTH = 4


def reverse_source(model, owner, method: str = "dop853", *, width: int = REVERSE_WIDTH) -> str:
    """The C++ translation unit of ``tp_adj`` for ``model`` (a ``SymbolicModel``), the basis ownership ``owner``
    and the fixed-step ``method`` (``"rk4"``: the 3/8 rule; ``"dop853"``).

    ``tp_adj(B, steps, dts, phi, x0, lam, R, cot, xT, glam, gx0, threads)``: ``phi (steps, S, d)`` the stage
    features, ``cot (B, R, n)`` (``R <= MAX_COTANGENTS``) the cotangents of ``x(T)``; writes ``xT (B, n)``,
    ``glam (B, R, d)`` and ``gx0 (B, R, n)``."""
    tab = _tableau(method)
    owner = tuple(int(o) for o in owner)
    if any(not 0 <= o < model.m for o in owner):
        raise ValueError(f"owner: coefficient owners must be controls 0..{model.m - 1}, got {owner}")
    block = _reverse_block("BLOCK", model, owner, tab)
    wide, one = _typed(block.replace("BLOCK", "tp_adj_w"), "w"), _typed(block.replace("BLOCK", "tp_adj_1"), "1")
    entry = """
// All full W-blocks (split over `threads` workers), then the remaining B % W samples one at a time.  Returns 0, or
// 1 for more cotangents than RMAX, 2 when the scratch of the states (steps N_X W doubles per worker) cannot be had.
extern "C" int tp_adj(int64_t B, int64_t steps, const double* dts, const double* phi, const double* x0,
                      const double* lam, int64_t R, const double* cot, double* xT, double* glam, double* gx0,
                      int64_t threads) {
    if (R < 0 || R > RMAX) return 1;
    const int64_t blocks = B / W;
    if (threads > blocks) threads = blocks;
    if (threads < 1) threads = 1;
    const size_t per = (size_t)steps * NSTATE * W;
    std::vector<double> work;
    try { work.resize(per * (size_t)threads); } catch (...) { return 2; }
    double* scratch = work.data();
    if (threads <= 1) {
        for (int64_t b = 0; b < blocks; ++b)
            tp_adj_w(b * W, B, steps, dts, phi, x0, lam, R, cot, xT, glam, gx0, scratch);
    } else {
        std::vector<std::thread> pool;
        for (int64_t t = 0; t < threads; ++t) {
            const int64_t lo = blocks * t / threads, hi = blocks * (t + 1) / threads;
            double* xs = scratch + per * (size_t)t;
            pool.emplace_back([=] {
                for (int64_t b = lo; b < hi; ++b) tp_adj_w(b * W, B, steps, dts, phi, x0, lam, R, cot, xT, glam, gx0, xs);
            });
        }
        for (auto& th : pool) th.join();
    }
    for (int64_t s = blocks * W; s < B; ++s) tp_adj_1(s, B, steps, dts, phi, x0, lam, R, cot, xT, glam, gx0, scratch);
    return 0;
}
""".replace("RMAX", str(MAX_COTANGENTS)).replace("NSTATE", str(model.n))
    head = _PRELUDE % dict(width=width, cl=CL)
    return (f"// torchplan reverse kernel ABI {REVERSE_ABI}; method={tab.name} stages={tab.stages}; n={model.n} "
            f"m={model.m} d={len(owner)} owner={owner}\n" + head + wide + one + entry)
