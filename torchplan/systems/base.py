"""Batched control-affine systems ``x' = f(x) + G(x) u``, ``y = h(x)``.

Every method takes batch-first tensors and returns tensors of the same dtype
and device:

* ``f(x)``: ``(B, n)``
* ``G(x)``: ``(B, n, m)``
* ``h(x)``: ``(B, r)``

A system is defined in one of two ways:

* **pointwise** (preferred): implement :meth:`AffineSystem.rhs`, the
  components of ``F(x, u) = f(x) + G(x) u`` written once against a math
  namespace (see :mod:`torchplan.systems.symbolic`).  ``f``, ``G``,
  ``dynamics``, ``linearize`` and ``variational_pointwise`` all follow from
  it; the derivatives are generated symbolically, never written by hand.
  The container ship, the hovercraft and the unicycle are defined so.
* **batched**: implement :meth:`f` and :meth:`G` on ``(B, n)`` tensors;
  ``linearize`` then obtains ``A = d(f + G u)/dx`` (``(B, n, n)``) by
  reverse-mode autograd with the batch-sum trick (``n`` backward passes,
  never ``B``), so any system written in torch operations works.
"""
from __future__ import annotations

from abc import ABC, abstractmethod

import torch

from . import symbolic

__all__ = ["AffineSystem", "batch_jacobian", "linearize_autograd"]


def batch_jacobian(out: torch.Tensor, inp: torch.Tensor, *, retain_graph: bool = False) -> torch.Tensor:
    """Per-sample Jacobian ``d out / d inp`` of shape ``(B, k, n)`` (the batch-sum trick).

    ``out (B, k)`` depends on ``inp (B, n)`` sample by sample (sample ``b``'s
    outputs on sample ``b``'s inputs only), so the gradient of
    ``out[:, i].sum()`` holds row ``i`` of every sample's Jacobian: ``k``
    backward passes, never ``B``.  Rows that do not depend on ``inp`` are
    zero.  The graph is freed after the last pass unless ``retain_graph``.
    """
    k = out.shape[1]
    rows = []
    for i in range(k):
        (g,) = torch.autograd.grad(out[:, i].sum(), inp, retain_graph=retain_graph or i < k - 1, allow_unused=True)
        rows.append(torch.zeros_like(inp) if g is None else g)
    if not rows:
        return inp.new_zeros(inp.shape[0], 0, *inp.shape[1:])
    return torch.stack(rows, dim=1)


def linearize_autograd(system: "AffineSystem", x: torch.Tensor, u: torch.Tensor):
    """``(F, A, Gx)`` of ``system.dynamics`` by reverse-mode autograd (the batch-sum trick).

    ``n`` backward passes for ``A = dF/dx`` and ``m`` for ``Gx = dF/du``, never
    ``B``.  The default ``linearize`` of systems without :meth:`AffineSystem.rhs`,
    and an independent reference for the generated derivatives of those with it.
    """
    with torch.enable_grad():
        xg = x.detach().requires_grad_(True)
        ug = u.detach().requires_grad_(True)
        F = system.dynamics(xg, ug)
        A = batch_jacobian(F, xg, retain_graph=True)
        Gx = batch_jacobian(F, ug)
    return F.detach(), A.detach(), Gx.detach()


class AffineSystem(ABC):
    """A control-affine system with output, evaluated on batches.

    Subclasses set the integer attributes ``n`` (state), ``m`` (controls) and
    ``r`` (outputs), implement :meth:`h` and either :meth:`rhs` (pointwise,
    see the module docstring) or both :meth:`f` and :meth:`G`.
    """

    n: int
    m: int
    r: int
    #: ``F`` is affine in ``u`` (the symbolic trace checks it); wrappers such as
    #: :class:`~torchplan.systems.bounded.BoundedInputs` that are not set it False
    control_affine: bool = True
    #: names used in tables and plots; subclasses may override
    state_names: tuple[str, ...] = ()
    control_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    #: ``(i_x, i_y, i_heading)``: the state's planar pose, for a system whose equations are invariant under the
    #: rigid motions of the plane (a translation of ``(x, y)``, or a rotation of ``(x, y)`` about any point with
    #: the angle added to the heading, maps solutions to solutions; the other components are body-frame
    #: quantities, the controls act in the body frame).  Then the end point's derivatives with respect to the
    #: start's pose are known in closed form (:func:`torchplan.adjoint.plan_vjp` uses them).  ``None`` (the
    #: default): no such symmetry is claimed.  ``tests/systems/test_symmetry.py`` checks the claim.
    planar_pose: tuple[int, int, int] | None = None

    def rhs(self, x: tuple, u: tuple, ops) -> tuple:
        """Pointwise ``F(x, u) = f(x) + G(x) u``: ``n`` components.

        ``x`` holds ``n`` state components and ``u`` ``m`` control components
        (tensors of one broadcastable shape, sympy or CasADi symbols, or
        floats); ``ops`` supplies ``sin``, ``cos``, ``sqrt`` and ``abs`` for
        them.  Use only ``+ - * /``, powers and those functions.  Optional:
        systems without it implement :meth:`f` and :meth:`G`.
        """
        raise NotImplementedError

    @property
    def pointwise(self) -> bool:
        """Whether the system defines :meth:`rhs` (and so can be traced symbolically)."""
        return type(self).rhs is not AffineSystem.rhs

    def symbolic_key(self) -> tuple:
        """Hashable identity of the model for caches of generated code.

        Two systems with the same key must have the same :meth:`rhs`.  The
        default is the type and the public attributes' ``repr``; systems with
        parameters that this misses override it.
        """
        attrs = tuple(sorted((k, repr(v)) for k, v in vars(self).items() if not k.startswith("_")))
        return (type(self).__module__, type(self).__qualname__, attrs)

    def _components(self, x: torch.Tensor, u: torch.Tensor):
        return tuple(x.unbind(-1)), tuple(u.unbind(-1))

    def f(self, x: torch.Tensor) -> torch.Tensor:
        """Drift ``(B, n) -> (B, n)`` (default: :meth:`rhs` at ``u = 0``)."""
        if not self.pointwise:
            raise NotImplementedError(f"{type(self).__name__}: implement rhs(x, u, ops), or f(x) and G(x)")
        return self.dynamics(x, torch.zeros(x.shape[0], self.m, dtype=x.dtype, device=x.device))

    def G(self, x: torch.Tensor) -> torch.Tensor:
        """Input matrix ``(B, n) -> (B, n, m)`` (default: generated ``dF/du``)."""
        if not self.pointwise:
            raise NotImplementedError(f"{type(self).__name__}: implement rhs(x, u, ops), or f(x) and G(x)")
        return self.linearize(x, torch.zeros(x.shape[0], self.m, dtype=x.dtype, device=x.device))[2]

    @abstractmethod
    def h(self, x: torch.Tensor) -> torch.Tensor:
        """Output ``(B, n) -> (B, r)``."""

    def output_selection(self) -> tuple[int, ...] | None:
        """The state components the output selects, ``h(x) = x[:, idx]`` (so ``dh/dx`` is the constant
        selection matrix), or ``None`` (the default: any ``h``).  The planner's small-batch path then
        takes the end point and its Jacobian from the rollout without calling :meth:`h` and
        :meth:`output_jacobian`."""
        return None

    def _own_selection(self, cls, idx) -> tuple[int, ...] | None:
        """``idx`` where ``h`` and ``output_jacobian`` are those of ``cls`` (a subclass that overrides
        either has an output of its own), else ``None``."""
        t = type(self)
        return tuple(idx) if t.h is cls.h and t.output_jacobian is cls.output_jacobian else None

    # ------------------------------------------------------------------
    def dynamics(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``f(x) + G(x) u`` for ``x (B, n)``, ``u (B, m)``; returns ``(B, n)``."""
        if self.pointwise:
            xs, us = self._components(x, u)
            return torch.stack(torch.broadcast_tensors(*self.rhs(xs, us, symbolic.TORCH)), dim=-1)
        return self.f(x) + (self.G(x) @ u.unsqueeze(-1)).squeeze(-1)

    def linearize(self, x: torch.Tensor, u: torch.Tensor):
        """Value and linearisation along ``(x, u)``.

        Returns ``(F, A, Gx)``: ``F = f + G u`` ``(B, n)``, ``A = dF/dx``
        ``(B, n, n)`` and ``Gx = G(x)`` ``(B, n, m)`` (``dF/du``).
        Pointwise systems: the generated derivatives of :meth:`rhs`; others:
        autograd (``n`` backward passes over the batch sum).
        """
        if self.pointwise:
            return self._linearize_generated(x, u)
        return linearize_autograd(self, x, u)

    def generated_linearization(self) -> symbolic.Linearization:
        """The evaluator of ``F`` and the non-zeros of ``A``, ``G`` generated from :meth:`rhs` (cached)."""
        lin = self.__dict__.get("_generated_linearization")
        if lin is None:
            lin = self.__dict__["_generated_linearization"] = symbolic.linearization(self)
        return lin

    def _linearize_generated(self, x: torch.Tensor, u: torch.Tensor):
        # (B, 1) columns and one cat per matrix: at small B the cost is the number of torch calls
        lin = self.generated_linearization()
        B, n, m = x.shape[0], self.n, self.m
        F, a, g = lin.fn(*x.split(1, dim=1), *u.split(1, dim=1))
        z = x.new_zeros(B, 1)

        def dense(entries, nz, cols):
            flat = [z] * (n * cols)
            for (i, j), e in zip(nz, entries):
                flat[i * cols + j] = e if isinstance(e, torch.Tensor) else z + e  # constants: a float
            return torch.cat(flat, dim=1).view(B, n, cols)

        return dense(F, [(i, 0) for i in range(n)], 1).view(B, n), dense(a, lin.a_nz, n), dense(g, lin.g_nz, m)

    def variational_pointwise(self, x, xi, u, psi):
        """The variational right-hand side, component by component.

        ``x``: ``n`` state components; ``xi``: ``n`` sensitivity blocks
        (block ``i`` is ``d x_i / d lam``); ``u``: ``m`` control components;
        ``psi``: the ``m`` rows of ``Psi(t)``.  The fused RK4 backend passes
        them batch last: ``x_i``, ``u_k`` of shape ``(1, B)``, ``xi_i`` of
        shape ``(d, B)`` and ``psi_k`` of shape ``(d, 1)``, so an
        implementation must use elementwise, broadcasting operations only.
        Returns ``(F, dxi)``: ``n`` components ``F_i = (f + G u)_i`` and
        ``n`` blocks ``dxi_i = sum_j A_ij xi_j + sum_k G_ik psi_k``.

        Pointwise systems (those with :meth:`rhs`) get it from the generated
        derivatives, and the compiled fused RK4 backend steps them in this
        layout (every operation elementwise along the batch, which
        ``torch.compile`` fuses into vectorised loops); for the others it is
        not implemented and the backend uses :meth:`linearize` in matrix form.
        """
        if not self.pointwise:
            raise NotImplementedError(f"{type(self).__name__} has no pointwise rhs")
        lin = self.generated_linearization()
        F, a, g = lin.fn(*x, *u)
        dxi: list = [None] * self.n
        for (i, j), Aij in zip(lin.a_nz, a):
            term = xi[j] if isinstance(Aij, float) and Aij == 1.0 else Aij * xi[j]
            dxi[i] = term if dxi[i] is None else dxi[i] + term
        for (i, k), Gik in zip(lin.g_nz, g):
            term = Gik * psi[k]
            dxi[i] = term if dxi[i] is None else dxi[i] + term
        zero = torch.zeros_like(xi[0])
        return tuple(F), tuple(zero if v is None else v for v in dxi)

    def applied_controls(self, u: torch.Tensor) -> torch.Tensor:
        """The controls the system receives for the basis' controls ``u (..., m)`` (default: ``u`` itself)."""
        return u

    def output_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        """``C = dh/dx`` of shape ``(B, r, n)`` (default: autograd)."""
        with torch.enable_grad():
            xg = x.detach().requires_grad_(True)
            C = batch_jacobian(self.h(xg), xg)
        return C.detach()

    def check_state(self, x: torch.Tensor, name: str = "x0") -> None:
        """Raise ``ValueError`` for states where the model is undefined.

        The default accepts every finite state; systems with singular states
        (the ship at zero speed) override it.
        """

    def __getstate__(self) -> dict:
        # pickling (multiprocessing, Ray, a PlanResult that holds the system): the generated code is a cache
        state = dict(self.__dict__)
        state.pop("_generated_linearization", None)
        return state

    def spec(self) -> dict | None:
        """A JSON-safe description ``{"type": ClassName, ...}`` that :meth:`from_spec`
        rebuilds the system from (used by ``PlanResult.save``); ``None``: not
        describable (the default; a saved plan then cannot be rolled out again
        unless the system is passed to ``PlanResult.load``)."""
        return None

    #: dataclass of the ``params`` argument, rebuilt from its dict by :meth:`from_spec`
    params_class: type | None = None

    @classmethod
    def from_spec(cls, spec: dict) -> "AffineSystem":
        """The system of :meth:`spec` (default: the spec's other keys as keyword arguments,
        ``params`` given as a dict rebuilt as :attr:`params_class`)."""
        if spec.get("type") != cls.__name__:
            raise ValueError(f"spec: expected type {cls.__name__!r}, got {spec.get('type')!r}")
        kwargs = {k: v for k, v in spec.items() if k != "type"}
        if cls.params_class is not None and isinstance(kwargs.get("params"), dict):
            kwargs["params"] = cls.params_class(**kwargs["params"])
        return cls(**kwargs)

    def __repr__(self) -> str:  # pragma: no cover - cosmetic
        return f"{type(self).__name__}(n={self.n}, m={self.m}, r={self.r})"
