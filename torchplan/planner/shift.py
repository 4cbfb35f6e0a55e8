"""A plan on the remaining horizon: the time shift of a plan's coefficients (receding-horizon replanning).

A plan ``lam`` on ``[0, T]`` applied up to the time ``tau`` leaves ``u(t + tau) = Psi(t + tau) lam`` for the
rest, ``t`` in ``[0, T - tau]``.  When the basis is closed under time shifts (a Fourier series with every
``sin`` paired with its ``cos``, polynomials), that rest is a plan of the same basis in local time,
``Psi(t) lam'`` with ``lam'_i = A_i(tau) lam_i`` per control ``i`` (for a Fourier series ``A_i`` rotates
each harmonic's pair by ``k omega tau``).  :func:`shift_coefficients` finds ``A_i`` by least squares on
Gauss-Legendre nodes of ``[0, T - tau]`` and refuses a basis that is not closed (the paper's ship basis,
whose ``sin 2wt`` has no ``cos 2wt``) with the fix.  Replanning from a measured state at ``tau`` then starts
from ``lam'`` on the horizon ``T - tau`` (``docs/sensitivity.md``, "Replanning along the way").
"""
from __future__ import annotations

import torch

from ..basis import ControlBasis, gauss_legendre_panels

__all__ = ["shift_coefficients", "shift_matrix"]


def shift_matrix(basis: ControlBasis, tau: float, T: float, *, rtol: float = 1e-9, dtype=torch.float64,
                 device=None) -> torch.Tensor:
    """``(d, d)``: the block-diagonal (per control) ``A`` with ``Psi(t) (A lam) = Psi(t + tau) lam`` on
    ``[0, T - tau]`` for every ``lam``; ``ValueError`` where the basis is not closed under that shift (the
    least-squares residual above ``rtol`` relative)."""
    tau, T = float(tau), float(T)
    if not (0.0 < tau < T):
        raise ValueError(f"tau: the shift must lie in (0, T) = (0, {T:g}), got {tau:g}")
    t, _ = gauss_legendre_panels(T - tau, max(8, basis.quadrature_panels(T)), dtype=dtype, device=device)
    P0, P1 = basis.psi(t), basis.psi(t + tau)  # (K, m, d)
    A = torch.zeros(basis.d, basis.d, dtype=dtype, device=device)
    owner = torch.as_tensor(basis.owner, device=device)
    for i in range(basis.m):
        cols = torch.nonzero(owner == i).flatten()
        F0, F1 = P0[:, i, cols], P1[:, i, cols]  # control i's features at t and t + tau
        a = torch.linalg.lstsq(F0, F1, driver="gelsd").solution
        res = float((F0 @ a - F1).norm() / F1.norm().clamp_min(1e-300))
        if not res <= rtol:
            raise ValueError(
                f"basis: {basis!r} is not closed under a time shift by tau = {tau:g} (control {i}: the features at "
                f"t + tau are no combination of those at t, relative residual {res:.2g})"
                + ("; the paper's ship basis has sin 2wt without cos 2wt: use ShipBasis(omega=..., harmonics=2)"
                   if getattr(basis, "harmonics", 0) is None else "; a FourierBasis is closed under every shift"))
        A[cols[:, None], cols[None, :]] = a  # F0 (a lam) = F1 lam
    return A


def shift_coefficients(basis: ControlBasis, lam: torch.Tensor, tau: float, T: float, *, rtol: float = 1e-9) -> torch.Tensor:
    """``(B, d)`` (or ``(d,)``): the coefficients of the plans ``lam`` (on ``[0, T]``) after ``tau``, in local time:
    ``Psi(t) lam' = Psi(t + tau) lam`` for ``t`` in ``[0, T - tau]`` (``shift_matrix``)."""
    lam = torch.as_tensor(lam)
    A = shift_matrix(basis, tau, T, rtol=rtol, dtype=lam.dtype, device=lam.device)
    return lam @ A.T
