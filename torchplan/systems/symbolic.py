"""One pointwise definition of a system, many evaluators.

A system that implements :meth:`~torchplan.systems.base.AffineSystem.rhs`
writes ``F(x, u) = f(x) + G(x) u`` once, component by component, against a
small math namespace ``ops`` (``ops.sin``, ``ops.cos``, ``ops.sqrt``,
``ops.abs``).  The same function then runs on

* torch tensors (:data:`TORCH`): the batched ``dynamics``;
* sympy symbols (:func:`sympy_ops`): :func:`trace` differentiates it
  symbolically, ``A = dF/dx`` and ``G = dF/du``, removes common
  subexpressions and :func:`linearization` emits one torch function that
  returns ``F``, the non-zero entries of ``A`` and of ``G`` (the variational
  equations of ``docs/method.md`` need exactly these);
* CasADi symbols (:func:`casadi_ops`): the CasADi baseline and the IPOPT
  experiment build their models from it;
* plain floats (:data:`MATH`): reference evaluations in tests.

Code generators for other targets (the C++ kernel) start from the
:class:`SymbolicModel` returned by :func:`trace`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Callable

import torch

__all__ = ["TORCH", "MATH", "sympy_ops", "casadi_ops", "SymbolicModel", "trace", "linearization", "python_source"]

#: elementwise torch functions (tensors of any broadcastable shape)
TORCH = SimpleNamespace(name="torch", sin=torch.sin, cos=torch.cos, sqrt=torch.sqrt, abs=torch.abs)
#: Python floats
MATH = SimpleNamespace(name="math", sin=math.sin, cos=math.cos, sqrt=math.sqrt, abs=abs)


def sympy_ops():
    """The namespace for sympy symbols.

    Besides the four functions it carries ``satguard``, the overflow guard ``z / (1 + |z| / Z)`` of
    :func:`~torchplan.systems.bounded.saturate` as one opaque function: sympy would otherwise rewrite
    ``(z / D)^2`` as ``z^2 / D^2``, whose ``z^2`` overflows.  Its derivative is ``1 / (1 + |z| / Z)^2``;
    the torch and C++ printers write it out (``SATGUARD_INV_Z``: ``1 / Z``).
    """
    import sympy

    return SimpleNamespace(name="sympy", sin=sympy.sin, cos=sympy.cos, sqrt=sympy.sqrt, abs=sympy.Abs,
                           satguard=_sympy_satguard())


#: ``1 / Z`` of the saturation's overflow guard in generated code (float64)
SATGUARD_INV_Z = 2.0 ** -511
_SATGUARD: list = []


def _sympy_satguard():
    """The sympy function ``satguard(z) = z / (1 + |z| / Z)`` (created once, on first use of sympy)."""
    if not _SATGUARD:
        import sympy

        class satguard(sympy.Function):
            nargs = 1

            def fdiff(self, argindex=1):
                return 1 / (1 + SATGUARD_INV_Z * sympy.Abs(self.args[0])) ** 2

        _SATGUARD.append(satguard)
    return _SATGUARD[0]


def casadi_ops():
    """The namespace for CasADi ``SX``/``MX`` symbols."""
    import casadi

    return SimpleNamespace(name="casadi", sin=casadi.sin, cos=casadi.cos, sqrt=casadi.sqrt, abs=casadi.fabs)


@dataclass(frozen=True)
class SymbolicModel:
    """``F = f(x) + G(x) u`` of a system and its derivatives as sympy expressions.

    (For a system declared ``control_affine = False``, such as
    :class:`~torchplan.systems.bounded.BoundedInputs`, ``F(x, u)`` is any
    smooth function and ``G = dF/du`` depends on ``u`` too.)

    x ``(n,)`` and u ``(m,)`` symbols; F ``(n,)``; A ``(n, n)`` = dF/dx and
    G ``(n, m)`` = dF/du as nested tuples (zeros included).
    """

    x: tuple
    u: tuple
    F: tuple
    A: tuple
    G: tuple

    @property
    def n(self) -> int:
        return len(self.x)

    @property
    def m(self) -> int:
        return len(self.u)

    def nonzeros(self, M) -> tuple[tuple[int, int], ...]:
        """``(i, j)`` of the structurally non-zero entries of ``M`` (``self.A`` or ``self.G``), row major."""
        return tuple((i, j) for i, row in enumerate(M) for j, e in enumerate(row) if e != 0)


def trace(system) -> SymbolicModel:
    """Evaluate ``system.rhs`` on sympy symbols and differentiate it.

    The result is cached per system :meth:`~torchplan.systems.base.AffineSystem.symbolic_key`.
    """
    key = system.symbolic_key()
    if key not in _TRACES:
        _TRACES[key] = _trace(system)
    return _TRACES[key]


# Caches keyed by value (system type and parameters), holding immutable results.
_TRACES: dict = {}
_LINEARIZATIONS: dict = {}


def _trace(system) -> SymbolicModel:
    import sympy

    x = tuple(sympy.Symbol(f"x{i}", real=True) for i in range(system.n))
    u = tuple(sympy.Symbol(f"u{k}", real=True) for k in range(system.m))
    F = tuple(sympy.sympify(e) for e in system.rhs(x, u, sympy_ops()))
    if len(F) != system.n:
        raise ValueError(f"rhs: {type(system).__name__}.rhs returned {len(F)} components, expected n = {system.n}")
    A = tuple(tuple(sympy.diff(Fi, xj) for xj in x) for Fi in F)
    G = tuple(tuple(sympy.diff(Fi, uk) for uk in u) for Fi in F)
    bad = [(i, k) for i, row in enumerate(G) for k, e in enumerate(row) if any(s in e.free_symbols for s in u)]
    if bad and getattr(system, "control_affine", True):
        raise ValueError(f"rhs: {type(system).__name__} is not control-affine (dF/du depends on u at {bad[:4]})")
    return SymbolicModel(x=x, u=u, F=F, A=A, G=G)


def _printer():
    from sympy.printing.pycode import PythonCodePrinter

    class TorchPrinter(PythonCodePrinter):
        """Python source in which every function is elementwise torch; floats print exactly."""

        def _print_Float(self, expr):
            return repr(float(expr))

        def _print_Rational(self, expr):
            return repr(float(expr))

        def _print_Integer(self, expr):
            return repr(float(expr))

        def _print_Function(self, expr):
            name = type(expr).__name__
            if name in ("sin", "cos"):
                return f"{name}({self._print(expr.args[0])})"
            return super()._print_Function(expr)

        def _print_sign(self, expr):
            return f"sign({self._print(expr.args[0])})"

        def _print_satguard(self, expr):
            a = self._print(expr.args[0])
            return f"(({a})/(1.0 + {SATGUARD_INV_Z!r}*abs({a})))"

        def _print_Abs(self, expr):
            return f"abs({self._print(expr.args[0])})"

        def _hprint_Pow(self, expr, rational=False, sqrt="sqrt"):
            return super()._hprint_Pow(expr, rational=rational, sqrt="sqrt")

        def _print_Pow(self, expr, rational=False):
            b, e = expr.args
            if e == 2:
                s = self.parenthesize(b, 100)
                return f"({s}*{s})"
            return self._hprint_Pow(expr, rational=rational, sqrt="sqrt")

    return TorchPrinter({"fully_qualified_modules": False, "standard": "python3"})


def python_source(model: SymbolicModel, *, name: str = "linearization") -> str:
    """Source of ``name(x0, ..., u0, ...) -> (F, A_nz, G_nz)`` after common-subexpression elimination.

    ``A_nz``/``G_nz`` hold the entries listed by ``model.nonzeros(model.A)``
    and ``model.nonzeros(model.G)``; an entry that is a constant is returned
    as a Python float.
    """
    import sympy

    a_nz, g_nz = model.nonzeros(model.A), model.nonzeros(model.G)
    exprs = list(model.F) + [model.A[i][j] for i, j in a_nz] + [model.G[i][k] for i, k in g_nz]
    subs, reduced = sympy.cse(exprs, symbols=sympy.numbered_symbols("c_"), optimizations="basic")
    pr = _printer()
    args = ", ".join(str(s) for s in model.x + model.u)
    lines = [f"def {name}({args}):"]
    lines += [f"    {s} = {pr.doprint(e)}" for s, e in subs]
    out = [pr.doprint(e) for e in reduced]
    n, na = model.n, len(a_nz)
    lines.append(f"    return ({', '.join(out[:n])},), ({', '.join(out[n:n + na])}{',' if na else ''}), "
                 f"({', '.join(out[n + na:])}{',' if len(out) > n + na else ''})")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Linearization:
    """A generated evaluator of ``F``, the non-zeros of ``A`` and of ``G`` (see :func:`linearization`)."""

    fn: Callable
    a_nz: tuple
    g_nz: tuple
    source: str


def linearization(system) -> Linearization:
    """The torch evaluator generated from ``system.rhs`` (cached per ``symbolic_key``).

    ``fn(*x, *u)`` takes ``n`` state and ``m`` control components of one
    broadcastable shape (columns ``(B, 1)`` or rows ``(1, B)``) and returns
    ``(F, A_nz, G_nz)`` as tuples of tensors (or floats for constant entries).
    """
    key = system.symbolic_key()
    if key not in _LINEARIZATIONS:
        _LINEARIZATIONS[key] = _generate(system, key)
    return _LINEARIZATIONS[key]


def _generate(system, key) -> Linearization:
    model = trace(system)
    src = python_source(model)
    env = dict(sin=torch.sin, cos=torch.cos, sqrt=torch.sqrt, sign=torch.sign, abs=abs)
    exec(compile(src, f"<torchplan generated linearization of {key!r}>", "exec"), env)  # noqa: S102
    return Linearization(fn=env["linearization"], a_nz=model.nonzeros(model.A), g_nz=model.nonzeros(model.G),
                         source=src)
