"""The closed-loop right-hand sides every backend integrates, and the RK4 step.

With ``u = Psi(t) lam`` the state obeys ``x' = F(x, u) = f(x) + G(x) u`` and
the sensitivity ``xi = dx/dlam`` the variational equations
``xi' = A xi + G Psi`` (``A = dF/dx``, ``xi(0) = 0``); see ``docs/method.md``.
For explicit Runge-Kutta methods integrating both together gives exactly the
derivative of the discrete end-point map.
"""
from __future__ import annotations

import torch

__all__ = ["controls", "state_rhs", "variational_rhs", "pointwise_variational_rhs", "rk38_step", "erk_step"]

_ONE_THIRD = 1.0 / 3.0
_TWO_THIRDS = 2.0 / 3.0


def controls(basis, mask: torch.Tensor, lam: torch.Tensor, t):
    """``(Psi (m, d), u (B, m))`` at time ``t``.

    ``u`` is summed row by row (not by a matrix product), so a sample's
    control is bit-identical whatever the batch composition.
    """
    P = basis.features(t) * mask
    return P, (lam.unsqueeze(1) * P).sum(-1)


def state_rhs(system, basis, mask, lam):
    """``rhs(t, x) = F(x, Psi(t) lam)`` for ``x (B, n)``."""
    def rhs(t, x):
        return system.dynamics(x, controls(basis, mask, lam, t)[1])

    return rhs


def variational_rhs(system, basis, mask, lam):
    """``rhs(t, (x, xi)) = (F, A xi + G Psi)`` for ``x (B, n)``, ``xi (B, n, d)`` (matrix layout)."""
    def rhs(t, y):
        x, xi = y
        P, u = controls(basis, mask, lam, t)
        F, A, Gx = system.linearize(x, u)
        return F, torch.baddbmm(Gx @ P, A, xi)

    return rhs


def pointwise_variational_rhs(system, basis, mask, lamT):
    """The variational right-hand side in the pointwise layout, batch last.

    ``y`` holds ``n`` state rows ``(1, B)`` then ``n`` sensitivity blocks
    ``(d, B)`` (block ``i`` is ``d x_i / d lam``); ``lamT (d, B)``.  Uses the
    system's :meth:`~torchplan.systems.base.AffineSystem.variational_pointwise`.
    """
    n, m = system.n, mask.shape[0]

    def rhs(t, y):
        P = basis.features(t) * mask  # (m, d)
        rows = tuple(P[k].unsqueeze(1) for k in range(m))  # (d, 1)
        u = tuple((lamT * rows[k]).sum(0, keepdim=True) for k in range(m))  # (1, B)
        F, dxi = system.variational_pointwise(y[:n], y[n:], u, rows)
        return tuple(F) + tuple(dxi)

    return rhs


def rk38_step(rhs, t0, dt, t1, y0):
    """One 3/8-rule RK4 step of ``rhs(t, y)`` in exactly torchdiffeq's operation order.

    ``y0`` is a tensor or a tuple of tensors (combined element by element).
    """
    if isinstance(y0, torch.Tensor):
        k1 = rhs(t0, y0)
        k2 = rhs(t0 + dt * _ONE_THIRD, y0 + dt * k1 * _ONE_THIRD)
        k3 = rhs(t0 + dt * _TWO_THIRDS, y0 + dt * (k2 - k1 * _ONE_THIRD))
        k4 = rhs(t1, y0 + dt * (k1 - k2 + k3))
        return y0 + (k1 + 3 * (k2 + k3) + k4) * dt * 0.125
    k1 = rhs(t0, y0)
    k2 = rhs(t0 + dt * _ONE_THIRD, tuple(y + dt * a * _ONE_THIRD for y, a in zip(y0, k1)))
    k3 = rhs(t0 + dt * _TWO_THIRDS, tuple(y + dt * (b - a * _ONE_THIRD) for y, a, b in zip(y0, k1, k2)))
    k4 = rhs(t1, tuple(y + dt * (a - b + c) for y, a, b, c in zip(y0, k1, k2, k3)))
    return tuple(y + (a + 3 * (b + c) + e) * dt * 0.125 for y, a, b, c, e in zip(y0, k1, k2, k3, k4))


def _lincomb(coeffs, ks):
    """``sum_j coeffs[j] ks[j]`` over the non-zero coefficients, left to right (the kernels' order)."""
    acc = None
    for a, k in zip(coeffs, ks):
        if a == 0.0:
            continue
        acc = k * a if acc is None else acc + k * a
    return acc


def erk_step(rhs, tab, t0, dt, y0):
    """One step of the explicit Runge-Kutta method ``tab`` (:class:`~torchplan.integrate.tableau.Tableau`).

    Stage ``i`` is evaluated at ``t0 + c_i dt`` on ``y0 + dt * (sum_j a_ij k_j)`` and the step ends at
    ``y0 + dt * (sum_i b_i k_i)``, the sums left to right over the non-zero coefficients: the operation
    order of the generated kernels.  ``y0`` is a tensor or a tuple of tensors (element by element).
    """
    single = isinstance(y0, torch.Tensor)
    ys = (y0,) if single else tuple(y0)
    f = (lambda t, y: (rhs(t, y[0]),)) if single else (lambda t, y: tuple(rhs(t, y)))
    ks = []
    for i in range(tab.stages):
        if i == 0:
            yi = ys
        else:
            yi = tuple(y + dt * _lincomb(tab.a[i], [k[q] for k in ks]) for q, y in enumerate(ys))
        ks.append(f(t0 + dt * tab.c[i], yi))
    out = tuple(y + dt * _lincomb(tab.b, [k[q] for k in ks]) for q, y in enumerate(ys))
    return out[0] if single else out
