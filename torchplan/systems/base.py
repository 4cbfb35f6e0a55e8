"""Batched control-affine systems ``x' = f(x) + G(x) u``, ``y = h(x)``.

Every method takes batch-first tensors and returns tensors of the same dtype
and device:

* ``f(x)``: ``(B, n)``
* ``G(x)``: ``(B, n, m)``
* ``h(x)``: ``(B, r)``

``linearize`` returns the drift-plus-control value and its state Jacobian
``A = d(f + G u)/dx`` (``(B, n, n)``) used by the variational equations; the
default obtains ``A`` by reverse-mode autograd with the batch-sum trick (``n``
backward passes, never ``B``), so any system written in torch operations works.
Systems may override it with a closed form (the container ship and the
unicycle do, and the tests check those against this default).
"""
from __future__ import annotations

from abc import ABC, abstractmethod

import torch

__all__ = ["AffineSystem"]


def _rows_by_autograd(out: torch.Tensor, inp: torch.Tensor) -> torch.Tensor:
    """Per-sample Jacobian ``d out / d inp`` of shape ``(B, k, n)``.

    ``out`` is ``(B, k)`` and depends on ``inp`` ``(B, n)`` sample-wise, so the
    gradient of ``out[:, i].sum()`` holds row ``i`` of every sample.
    """
    rows = []
    for i in range(out.shape[1]):
        (g,) = torch.autograd.grad(out[:, i].sum(), inp, retain_graph=True, allow_unused=True)
        rows.append(torch.zeros_like(inp) if g is None else g)
    return torch.stack(rows, dim=1)


class AffineSystem(ABC):
    """A control-affine system with output, evaluated on batches.

    Subclasses set the integer attributes ``n`` (state), ``m`` (controls) and
    ``r`` (outputs) and implement :meth:`f`, :meth:`G` and :meth:`h`.
    """

    n: int
    m: int
    r: int
    #: names used in tables and plots; subclasses may override
    state_names: tuple[str, ...] = ()
    control_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()

    @abstractmethod
    def f(self, x: torch.Tensor) -> torch.Tensor:
        """Drift ``(B, n) -> (B, n)``."""

    @abstractmethod
    def G(self, x: torch.Tensor) -> torch.Tensor:
        """Input matrix ``(B, n) -> (B, n, m)``."""

    @abstractmethod
    def h(self, x: torch.Tensor) -> torch.Tensor:
        """Output ``(B, n) -> (B, r)``."""

    # ------------------------------------------------------------------
    def dynamics(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``f(x) + G(x) u`` for ``x (B, n)``, ``u (B, m)``; returns ``(B, n)``."""
        return self.f(x) + (self.G(x) @ u.unsqueeze(-1)).squeeze(-1)

    def linearize(self, x: torch.Tensor, u: torch.Tensor):
        """Value and linearisation along ``(x, u)``.

        Returns ``(F, A, Gx)``: ``F = f + G u`` ``(B, n)``, ``A = dF/dx``
        ``(B, n, n)`` and ``Gx = G(x)`` ``(B, n, m)`` (``dF/du``).
        Default: autograd (``n`` backward passes over the batch sum).
        """
        with torch.enable_grad():
            xg = x.detach().requires_grad_(True)
            Gx = self.G(xg)
            F = self.f(xg) + (Gx @ u.detach().unsqueeze(-1)).squeeze(-1)
            A = _rows_by_autograd(F, xg)
        return F.detach(), A.detach(), Gx.detach()

    def variational_pointwise(self, x, xi, u, psi):
        """Optional fast path: the variational right-hand side, component by component.

        ``x``: ``n`` state components; ``xi``: ``n`` sensitivity blocks
        (block ``i`` is ``d x_i / d lam``); ``u``: ``m`` control components;
        ``psi``: the ``m`` rows of ``Psi(t)``.  The fused RK4 backend passes
        them batch last: ``x_i``, ``u_k`` of shape ``(1, B)``, ``xi_i`` of
        shape ``(d, B)`` and ``psi_k`` of shape ``(d, 1)``, so an
        implementation must use elementwise, broadcasting operations only.
        Returns ``(F, dxi)``: ``n`` components ``F_i = (f + G u)_i`` and
        ``n`` blocks ``dxi_i = sum_j A_ij xi_j + sum_k G_ik psi_k``.

        Systems that override it are stepped in this layout by the compiled
        fused RK4 backend (every operation elementwise along the batch,
        which ``torch.compile`` fuses into vectorised loops); the default is
        not implemented and the backend then uses :meth:`linearize` in
        matrix form.
        """
        raise NotImplementedError

    def output_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        """``C = dh/dx`` of shape ``(B, r, n)`` (default: autograd)."""
        with torch.enable_grad():
            xg = x.detach().requires_grad_(True)
            C = _rows_by_autograd(self.h(xg), xg)
        return C.detach()

    def begin_iteration(self, iteration: int, index: torch.Tensor) -> None:
        """Hook called by the planner before each iteration's rollout.

        ``index (B_a,)`` holds the global sample indices of the rows the
        system will see next (the active batch).  The default does nothing;
        wrappers such as :class:`torchplan.faults.FaultInjection` use it.
        """

    def check_state(self, x: torch.Tensor, name: str = "x0") -> None:
        """Raise ``ValueError`` for states where the model is undefined.

        The default accepts every finite state; systems with singular states
        (the ship at zero speed) override it.
        """

    def __repr__(self) -> str:  # pragma: no cover - cosmetic
        return f"{type(self).__name__}(n={self.n}, m={self.m}, r={self.r})"
