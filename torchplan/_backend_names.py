"""The built-in integration backends' names, in the order ``backend="auto"`` tries them.

A leaf module (no torch), so that the command line's ``--backend`` choices
(:mod:`torchplan.cli.defaults`, which answers ``--help`` without importing
torch) and :func:`~torchplan.integrate.auto_order` read one list.  Each name
is the ``name`` of one backend module in ``torchplan/integrate/``.
"""
from __future__ import annotations

__all__ = ["BUILTIN_BACKENDS", "AUTO_ORDER", "AUTO_ORDER_COMPILE"]

#: ``backend="auto"`` with ``compile=True``: the generated kernel, the compiled and the eager fused RK4, torchdiffeq
AUTO_ORDER_COMPILE = ("kernel", "compiled", "fused", "torchdiffeq")

#: ``backend="auto"`` otherwise: the generated kernel, then torchdiffeq (the reference, which serves every request)
AUTO_ORDER = ("kernel", "torchdiffeq")

#: every built-in backend (each is tried by ``"auto"`` with ``compile=True``)
BUILTIN_BACKENDS = AUTO_ORDER_COMPILE
