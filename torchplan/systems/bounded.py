"""Bounded inputs by a smooth saturation of the control map.

:class:`BoundedInputs` wraps a pointwise system ``x' = F(x, u)`` and feeds
it ``u = sat(v)`` instead of ``u``, where ``v = Psi(t) lam`` is what the
basis produces (the *virtual* control) and, per bounded control ``k`` with
bounds ``lo_k < hi_k``::

    sat_k(v) = c + h z / sqrt(1 + z^2),   z = (v - c) / h,
    c = (lo + hi) / 2,  h = (hi - lo) / 2

(the algebraic sigmoid: ``lo < sat_k(v) < hi`` in exact arithmetic for every
finite ``v``, ``sat_k(c) = c``, slope 1 at ``v = c`` and
``dsat/dv = (1 + z^2)^(-3/2)``).  In floating point only ``lo <= sat_k(v) <= hi``
holds, up to the last rounding: once ``|z|`` exceeds about ``1e8`` (float64)
``z / sqrt(1 + z^2)`` rounds to ``+-1`` and ``sat_k`` returns the bound itself
(thrust 300001.0 N for a box of 300 kN +- 1 N at ``lam0 ~ 3.7e18``), and the
rounding of ``c + h z / sqrt(...)`` can land one spacing of ``max(|lo|, |hi|)``
outside (``-0.06 - 6.9e-18``).  ``z * z`` would overflow for
``|z| > 1.3e154``, so :func:`saturate` first passes ``z`` through
``z / (1 + |z| / Z)`` with ``Z = 2^511`` (float64; ``2^63`` for float32 torch
tensors), which equals ``z`` bit for bit wherever ``|z| < 2^457`` (float64)
and stays below ``Z`` everywhere; on torch tensors and Python floats ``+-inf``
is first clipped to the largest finite value.  So ``sat_k(+-inf)`` and
``sat_k(+-1e200)`` are the bounds, not the box centre.
Every iterate of the planner therefore respects the bounds *by
construction*, at every time, not only on a grid; the end-point Jacobian
contains the saturation's derivative because the wrapped system is traced
symbolically like any other (the generated derivatives, the C++ kernel and
the CasADi models all see ``F(x, sat(v))``).  Only ``sqrt``, ``abs`` and
arithmetic are used, so every backend and every ``ops`` namespace handles
it; the sympy namespace carries the guard as one opaque function
(``satguard``, printed by the torch and C++ code generators), because sympy
would rewrite ``(z / D)^2`` as the overflowing ``z^2 / D^2``.  The generated
torch code holds the float64 constant, so a float32 run of it keeps the
float32 overflow of ``z * z`` above ``|z| ~ 1.8e19``.

The wrapped system is no longer control-affine in ``v``
(``control_affine = False``): the variational equations use
``dF/dv = G(x) diag(dsat/dv)`` evaluated along the trajectory, which the
generated code does.  The applied controls of a plan are
:meth:`BoundedInputs.applied_controls` of the basis' ``Psi lam``
(:meth:`~torchplan.result.PlanResult.controls` returns them).

Costs of the construction (``docs/constraints.md``): a bound that the
problem needs pushes ``v`` into the flat part of ``sat``, where the
Jacobian column of that control shrinks like ``(1 + z^2)^(-3/2)``; a
target that is unreachable within the bounds then ends ``max_iter`` or
``singular`` instead of ``converged``.  Energy tasks act on ``lam`` (the
virtual control), an upper bound of the applied control's energy.
"""
from __future__ import annotations

import math
import sys

import torch

from .base import AffineSystem
from .symbolic import SATGUARD_INV_Z

__all__ = ["BoundedInputs", "saturate", "saturation_boxes"]


def saturate(v, lo: float, hi: float, ops):
    """``sat(v)`` of the module docstring for one control (any ``ops`` namespace).

    Overflow-free: ``z`` is replaced by ``z / (1 + |z| / Z)`` before ``z * z`` (the identity in floating point
    for ``|z| < 2^457`` in float64, bounded by ``Z``), and on torch tensors and floats ``+-inf`` is clipped to the
    largest finite number first, so huge or infinite ``v`` give the bound.  The guard uses only ``abs`` and
    arithmetic, so the symbolic trace, its derivatives and the generated kernels carry it too.
    """
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    z = (v - c) / h
    inv_z = SATGUARD_INV_Z  # float64, floats and symbols: 2^-511
    if isinstance(z, torch.Tensor):
        fi = torch.finfo(z.dtype)
        z = z.clamp(-fi.max, fi.max)  # +-inf -> +-max (NaN stays NaN); the identity, gradient 1, elsewhere
        inv_z = 2.0 ** (1 - math.frexp(fi.max)[1] // 2)  # float64: 2^-511, float32: 2^-63
    elif isinstance(z, float) and math.isinf(z):
        z = math.copysign(sys.float_info.max, z)
    guard = getattr(ops, "satguard", None)  # sympy: one opaque function, so that z*z is never formed
    z = guard(z) if guard is not None else z / (1.0 + inv_z * ops.abs(z))
    return c + h * z / ops.sqrt(1.0 + z * z)


def saturation_boxes(system) -> dict | None:
    """``{control name: [lo, hi]}`` of a :class:`BoundedInputs` (the boxes its controls are saturated into), else
    ``None``: what a result row needs to say so that ``lam`` (the virtual control's coefficients) can be rolled out
    as planned, ``u = sat(Psi lam)``.  Controls without a name are keyed by their index as a string."""
    if not isinstance(system, BoundedInputs):
        return None
    names = tuple(system.control_names)
    return {(names[k] if k < len(names) else str(k)): [lo, hi] for k, (lo, hi) in system.bounds.items()}


class BoundedInputs(AffineSystem):
    """``x' = F(x, sat(v))``: ``system`` with controls saturated into boxes.

    Parameters
    ----------
    system:
        a pointwise system (one that defines ``rhs``).
    bounds:
        ``{control: (lo, hi)}``; ``control`` is an index or a name of
        ``system.control_names`` (ship: ``"delta"``, ``"Gamma"``);
        ``lo < hi`` finite.  Controls not named stay unbounded.
    """

    control_affine = False

    def __init__(self, system: AffineSystem, bounds: dict):
        if not isinstance(system, AffineSystem):
            raise ValueError(f"system: expected an AffineSystem, got {type(system).__name__}")
        if not system.pointwise:
            raise ValueError(f"system: {type(system).__name__} has no pointwise rhs(x, u, ops); BoundedInputs "
                             "saturates the controls inside rhs, so the system must define it")
        if isinstance(system, BoundedInputs):
            raise ValueError("system: already a BoundedInputs; give all bounds in one wrapper")
        if not isinstance(bounds, dict) or not bounds:
            raise ValueError("bounds: expected a non-empty dict {control index or name: (lo, hi)}, "
                             "e.g. {'delta': (-0.06, 0.06)}")
        names = tuple(system.control_names)
        clean = {}
        for key, pair in bounds.items():
            if isinstance(key, str):
                if key not in names:
                    raise ValueError(f"bounds: unknown control {key!r}; the controls are {names or tuple(range(system.m))}")
                k = names.index(key)
            elif isinstance(key, int) and -system.m <= key < system.m:
                k = key % system.m
            else:
                raise ValueError(f"bounds: control {key!r} does not exist, the system has m = {system.m} controls")
            try:
                lo, hi = (float(b) for b in pair)
            except (TypeError, ValueError):
                raise ValueError(f"bounds[{key!r}]: expected a pair (lo, hi), got {pair!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"bounds[{key!r}]: need finite lo < hi, got ({lo}, {hi})")
            if k in clean:
                raise ValueError(f"bounds: control {k} given twice")
            clean[k] = (lo, hi)
        self.system = system
        self.bounds = dict(sorted(clean.items()))
        self.n, self.m, self.r = system.n, system.m, system.r
        self.state_names, self.control_names, self.output_names = (
            system.state_names, system.control_names, system.output_names)
        self.planar_pose = system.planar_pose  # the saturation acts on the controls alone

    def __repr__(self) -> str:
        return f"BoundedInputs({self.system!r}, bounds={self.bounds})"

    def symbolic_key(self) -> tuple:
        return ("BoundedInputs", self.system.symbolic_key(), tuple(self.bounds.items()))

    def rhs(self, x, u, ops):
        """``F(x, sat(u))`` of the wrapped system (``u``: the virtual controls ``v``)."""
        sat = tuple(saturate(uk, *self.bounds[k], ops) if k in self.bounds else uk for k, uk in enumerate(u))
        return self.system.rhs(x, sat, ops)

    def applied_controls(self, v: torch.Tensor) -> torch.Tensor:
        """The controls the system receives, ``sat(v)``, for virtual controls ``v (..., m)``."""
        from .symbolic import TORCH

        cols = [saturate(v[..., k], *self.bounds[k], TORCH) if k in self.bounds else v[..., k] for k in range(self.m)]
        return torch.stack(cols, dim=-1)

    def virtual_controls(self, u: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`applied_controls` for ``lo < u < hi`` (``ValueError`` outside)."""
        cols = []
        for k in range(self.m):
            if k not in self.bounds:
                cols.append(u[..., k])
                continue
            lo, hi = self.bounds[k]
            c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
            s = (u[..., k] - c) / h
            if not bool((s.abs() < 1).all()):
                raise ValueError(f"u: control {k} must lie strictly inside ({lo}, {hi}) to have a virtual control")
            cols.append(c + h * s / torch.sqrt(1.0 - s * s))
        return torch.stack(cols, dim=-1)

    def h(self, x: torch.Tensor) -> torch.Tensor:
        return self.system.h(x)

    def output_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        return self.system.output_jacobian(x)

    def output_selection(self):
        own = self._own_selection(BoundedInputs, ())
        return None if own is None else self.system.output_selection()

    def check_state(self, x: torch.Tensor, name: str = "x0") -> None:
        self.system.check_state(x, name)

    def spec(self) -> dict | None:
        inner = self.system.spec()
        if inner is None:
            return None
        return {"type": "BoundedInputs", "system": inner, "bounds": [[k, lo, hi] for k, (lo, hi) in self.bounds.items()]}

    @classmethod
    def from_spec(cls, spec: dict) -> "BoundedInputs":
        from .hovercraft import Hovercraft
        from .ship import ContainerShip
        from .unicycle import Unicycle

        known = {c.__name__: c for c in (ContainerShip, Hovercraft, Unicycle)}
        if spec.get("type") != cls.__name__:
            raise ValueError(f"spec: expected type {cls.__name__!r}, got {spec.get('type')!r}")
        inner = spec["system"]
        inner_cls = known.get(inner.get("type")) if isinstance(inner, dict) else None
        if inner_cls is None:
            raise ValueError(f"spec: unknown wrapped system {inner!r}")
        return cls(inner_cls.from_spec(inner), {int(k): (lo, hi) for k, lo, hi in spec["bounds"]})
