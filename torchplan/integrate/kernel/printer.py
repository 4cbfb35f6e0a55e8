"""Sympy expressions printed as the C++ statements of the generated rollout kernel (and of its Triton twin).

* ``_printer``: one expression as C++ on the placeholder lane type ``VEC_T`` (constants as doubles, or
  as ``num`` names them: the Triton emitter's float64 tensors; ``+``, ``-``, ``*``, ``/``, powers,
  ``sin``, ``cos``, ``sqrt``, ``abs``, ``sign`` and the saturation guard);
* ``_rhs_body``: the statements of one right-hand side, ``k[0:n]`` from ``y``, the stage features ``ph``
  and ``lam``: ``F`` after ``sympy.cse`` and, with the sensitivity, the non-constant entries of ``A`` and
  ``G`` and the variational rows ``k[n + i d + j]`` (the structural zeros of ``G Psi`` removed);
* ``_split_parts``: the same statements cut into the state part and the sensitivity rows by column
  (checked to be the very same operations), for the split ``tp_sens`` blocks of
  :mod:`~torchplan.integrate.kernel.codegen` and :mod:`~torchplan.integrate.kernel.codegen_erk`;
* ``_vec``: a bare constant made a broadcast of the lane type.
"""
from __future__ import annotations

__all__: list[str] = []


def _printer(num=repr):
    """A printer of sympy expressions as C++ on the placeholder lane type (constants are doubles).

    ``num(v)`` prints a constant (the Triton emitter replaces them by float64 tensors).
    """
    import sympy

    num_print = num

    def p(e) -> str:
        if e.is_Symbol:
            return str(e)
        if e.is_Number:
            v = float(e)
            return f"VCONST({num_print(v)})" if v < 0 else num_print(v)
        if e.is_Add:
            terms = [p(a) for a in e.args]
            out = terms[0]
            for t in terms[1:]:
                out = f"{out} - {t[1:]}" if t.startswith("-") and not t.startswith("-(") else f"{out} + {t}"
            return f"({out})"
        if e.is_Mul:
            num, den = [], []
            num_ = num_print
            coeff = 1.0
            for a in e.args:
                if a.is_Number:
                    coeff *= float(a)
                elif a.is_Pow and a.exp.is_Number and a.exp < 0:
                    den.append(p(a.base) if a.exp == -1 else p(sympy.Pow(a.base, -a.exp)))
                else:
                    num.append(p(a))
            if coeff == -1.0 and num:
                s = "-" + "*".join(num)
            elif coeff != 1.0 or not num:
                s = "*".join([num_(coeff) if coeff > 0 or num else f"VCONST({num_(coeff)})"] + num)
                if coeff < 0:
                    s = f"({s})"
            else:
                s = "*".join(num)
            if den:
                if not num:  # e.g. 2.0/x: make sure the result is a vector
                    s = f"VCONST({num_(coeff)})" if coeff != 1.0 else f"VCONST({num_(1.0)})"
                s = f"({s})/(" + "*".join(den) + ")"
            return f"({s})" if s.startswith("-") else s
        if e.is_Pow:
            b, x = e.args
            if x == 2:
                return f"({p(b)}*{p(b)})"
            if x == 3:
                return f"({p(b)}*{p(b)}*{p(b)})"
            if x == sympy.Rational(1, 2):
                return f"VSQRT({p(b)})"
            if x == -1:
                return f"(VCONST(1.0)/{p(b)})"
            if x == sympy.Rational(-1, 2):
                return f"(VCONST(1.0)/VSQRT({p(b)}))"
            if x == sympy.Rational(3, 2):
                return f"({p(b)}*VSQRT({p(b)}))"
            if x.is_Number:
                return f"VPOW({p(b)}, {float(x)!r})"
            raise ValueError(f"rhs: power with a symbolic exponent is not supported by the C++ kernel: {e}")
        fn = type(e).__name__
        if fn in ("sin", "cos"):
            return f"v{fn}({p(e.args[0])})"
        if fn == "Abs":
            return f"VABS({p(e.args[0])})"
        if fn == "sign":
            return f"VSIGN({p(e.args[0])})"
        if fn == "satguard":  # torchplan.systems.symbolic.sympy_ops: z / (1 + |z| / Z)
            from ...systems.symbolic import SATGUARD_INV_Z

            a = p(e.args[0])
            return f"(({a})/(VCONST(1.0) + {num_print(SATGUARD_INV_Z)}*VABS({a})))"
        raise ValueError(f"rhs: the C++ kernel cannot emit {fn} (in {e}); use +, -, *, /, powers, sin, cos, sqrt, abs")

    return p


def _rhs_body(model, owner, *, sensitivity: bool, num=repr) -> list[str]:
    """Statements computing ``k[0:n]`` (and ``k[n:n+n*d]``) from ``y``, ``ph`` (d features) and ``lam``."""
    import sympy

    n, m, d = model.n, model.m, len(owner)
    p = _printer(num)
    lines = [f"const VEC_T x{i} = y[{i}];" for i in range(n)]
    for k in range(m):
        terms = [f"lam[{j}]*ph[{j}]" for j in range(d) if owner[j] == k]
        lines.append(f"const VEC_T u{k} = " + (" + ".join(terms) if terms else "VCONST(0.0)") + ";")
    a_nz = model.nonzeros(model.A) if sensitivity else ()
    g_nz = [(i, k) for i, k in model.nonzeros(model.G) if any(o == k for o in owner)] if sensitivity else []
    exprs = list(model.F) + [model.A[i][j] for i, j in a_nz] + [model.G[i][k] for i, k in g_nz]
    subs, reduced = sympy.cse(exprs, symbols=sympy.numbered_symbols("c_"), optimizations="basic")
    for s, e in subs:
        lines.append(f"const VEC_T {s} = {_vec(p(e))};")
    for i in range(n):
        lines.append(f"k[{i}] = {_vec(p(reduced[i]))};")
    if not sensitivity:
        return lines
    na = len(a_nz)
    A = {ij: reduced[n + q] for q, ij in enumerate(a_nz)}
    G = {ik: reduced[n + na + q] for q, ik in enumerate(g_nz)}
    for (i, j), e in A.items():
        if not e.is_Number:
            lines.append(f"const VEC_T A_{i}_{j} = {_vec(p(e))};")
    for (i, k), e in G.items():
        if not e.is_Number:
            lines.append(f"const VEC_T G_{i}_{k} = {_vec(p(e))};")
    for i in range(n):
        for j in range(d):
            terms = []
            for (ii, l), e in A.items():
                if ii != i:
                    continue
                xi = f"y[{n + l * d + j}]"
                if e.is_Number:
                    v = float(e)
                    terms.append(xi if v == 1.0 else f"{num(v)}*{xi}")
                else:
                    terms.append(f"A_{i}_{l}*{xi}")
            k = owner[j]
            scalar = None
            if (i, k) in G:
                e = G[(i, k)]
                if e.is_Number:  # a double: broadcast below unless a vector term joins it
                    scalar = f"{num(float(e))}*ph[{j}]"
                else:
                    terms.append(f"G_{i}_{k}*ph[{j}]")
            if scalar is not None:
                terms.append(scalar if terms else f"VCONST({scalar})")
            lines.append(f"k[{n + i * d + j}] = " + (_vec(" + ".join(terms)) if terms else "VCONST(0.0)") + ";")
    return lines


def _reduced_jacobians(model, owner):
    """``(A, G)``: the structurally non-zero entries of ``A = dF/dx`` and of the columns of ``G = dF/du`` that a
    coefficient drives, ``{(i, l): expression}``, after the ``sympy.cse`` of :func:`_rhs_body` (a constant entry
    is a sympy number; any other is the expression that :func:`_rhs_body` names ``A_i_l`` / ``G_i_k``)."""
    import sympy

    n = model.n
    a_nz = model.nonzeros(model.A)
    g_nz = [(i, k) for i, k in model.nonzeros(model.G) if any(o == k for o in owner)]
    exprs = list(model.F) + [model.A[i][j] for i, j in a_nz] + [model.G[i][k] for i, k in g_nz]
    _, reduced = sympy.cse(exprs, symbols=sympy.numbered_symbols("c_"), optimizations="basic")
    na = len(a_nz)
    return ({ij: reduced[n + q] for q, ij in enumerate(a_nz)}, {ik: reduced[n + na + q] for q, ik in enumerate(g_nz)})


def _split_parts(model, owner, num=repr):
    """The statements of :func:`_rhs_body` (``sensitivity=True``) cut in two: the state part and the
    sensitivity rows by column.

    Returns ``(state_lines, ag_names, xi_terms)``: ``state_lines`` compute ``k[0:n]`` and define the
    non-constant ``A_i_l``/``G_i_k`` (the very statements of :func:`_rhs_body`), ``ag_names`` are those
    names in order, and ``xi_terms(i, j, yc, ag, ph)`` is the expression of ``k[n + i d + j]`` of
    :func:`_rhs_body` (the same terms in the same order) with the column's sensitivities ``yc(l)``, the
    stage's ``A``/``G`` values ``ag(name)`` and the stage feature ``ph(j)`` named by the callers.
    """
    import re

    full = _rhs_body(model, owner, sensitivity=True, num=num)
    n, d = model.n, len(owner)
    state = [ln for ln in full if not ln.startswith(f"k[") or int(ln[2:ln.index("]")]) < n]
    ag_names = [ln.split()[2] for ln in state if ln.startswith(("const VEC_T A_", "const VEC_T G_"))]
    A, G = _reduced_jacobians(model, owner)

    def xi_terms(i, j, yc, ag, ph):
        terms = []
        for (ii, l), e in A.items():
            if ii != i:
                continue
            if e.is_Number:
                v = float(e)
                terms.append(yc(l) if v == 1.0 else f"{num(v)}*{yc(l)}")
            else:
                terms.append(f"{ag(f'A_{i}_{l}')}*{yc(l)}")
        k = owner[j]
        scalar = None
        if (i, k) in G:
            e = G[(i, k)]
            if e.is_Number:
                scalar = f"VKEEP({num(float(e))}*{ph(j)})"  # see vkeep_1 in the prelude
            else:
                terms.append(f"{ag(f'G_{i}_{k}')}*{ph(j)}")
        if scalar is not None:
            terms.append(scalar if terms else f"VCONST({scalar})")
        return _vec(" + ".join(terms)) if terms else "VCONST(0.0)"

    # the same statements as _rhs_body's sensitivity rows (checked: the split must not change an operation)
    for i in range(n):
        for j in range(d):
            line = f"k[{n + i * d + j}] = " + xi_terms(i, j, lambda l, j=j: f"y[{n + l * d + j}]", lambda a: a,
                                                        lambda jj: f"ph[{jj}]") + ";"
            assert re.sub(r"VKEEP\(([^()]*)\)", r"\1", line) in full, (line, full)
    return state, ag_names, xi_terms


def _vec(s: str) -> str:
    """Make sure a printed expression has the vector type (a bare constant becomes a broadcast)."""
    try:
        float(s)
    except ValueError:
        return s
    return f"VCONST({s})"

