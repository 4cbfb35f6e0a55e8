"""Control parametrisations ``u(t) = Psi(t) lam``.

All bases here are *separable*: coefficient ``lam_j`` multiplies one scalar
feature ``phi_j(t)`` and drives one control ``owner[j]``, so
``Psi(t)[i, j] = phi_j(t) if owner[j] == i else 0``.  That covers the Fourier
basis, the paper's ship basis, Legendre and piecewise-constant
bases.

Shapes: ``features(t)`` maps ``t`` of any shape ``S`` to ``S + (d,)``;
``psi(t)`` to ``S + (m, d)``; :meth:`ControlBasis.controls` maps ``lam (B, d)``
and times ``(K,)`` to ``(B, K, m)``.
"""
from __future__ import annotations

import math
from abc import ABC
from typing import Sequence

import numpy as np
import torch

__all__ = ["ControlBasis", "FourierBasis", "ShipBasis", "LegendreBasis", "PiecewiseConstantBasis", "gauss_legendre_panels"]


def gauss_legendre_panels(T: float, panels: int, order: int = 8, *, dtype=torch.float64, device=None):
    """Nodes ``(panels*order,)`` and weights of composite Gauss-Legendre on ``[0, T]``."""
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, T, panels + 1)
    half = 0.5 * np.diff(edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    nodes = (mid[:, None] + half[:, None] * x[None, :]).ravel()
    weights = (half[:, None] * w[None, :]).ravel()
    return (torch.as_tensor(nodes, dtype=dtype, device=device), torch.as_tensor(weights, dtype=dtype, device=device))


class ControlBasis(ABC):
    """A separable control basis with ``m`` controls and ``d`` coefficients."""

    m: int
    owner: tuple[int, ...]

    @property
    def d(self) -> int:
        return len(self.owner)

    def features(self, t: torch.Tensor) -> torch.Tensor:
        """``phi(t)``: shape ``t.shape + (d,)`` (default: :meth:`feature_list` on tensors, stacked)."""
        from .systems.symbolic import TORCH

        return torch.stack([f if isinstance(f, torch.Tensor) else torch.full_like(t, f)
                            for f in self.feature_list(t, TORCH)], dim=-1)

    def feature_list(self, t, ops) -> list:
        """The ``d`` features ``phi_j(t)`` written against a math namespace ``ops``
        (see :mod:`torchplan.systems.symbolic`): the same definition serves
        torch tensors, CasADi and sympy symbols.  Bases that cannot be written
        so (piecewise-constant) override :meth:`features` instead."""
        raise NotImplementedError(f"{type(self).__name__} has no pointwise feature definition")

    def mask(self, *, dtype=torch.float64, device=None) -> torch.Tensor:
        """``(m, d)`` 0/1 matrix with ``mask[i, j] = (owner[j] == i)``."""
        M = torch.zeros(self.m, self.d, dtype=dtype, device=device)
        M[list(self.owner), list(range(self.d))] = 1.0
        return M

    def psi(self, t: torch.Tensor) -> torch.Tensor:
        """``Psi(t)``: shape ``t.shape + (m, d)``."""
        phi = self.features(t)
        return phi.unsqueeze(-2) * self.mask(dtype=phi.dtype, device=phi.device)

    def controls(self, lam: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """``u(t) = Psi(t) lam`` for ``lam (B, d)`` and ``t (K,)``: ``(B, K, m)``."""
        t = torch.as_tensor(t, dtype=lam.dtype, device=lam.device)
        P = self.psi(t)  # (K, m, d)
        return torch.einsum("kmd,bd->bkm", P, lam)

    def spec(self) -> dict | None:
        """A JSON-safe description ``{"type": ClassName, ...}`` that :meth:`from_spec`
        rebuilds the basis from (used by ``PlanResult.save``); ``None``: not describable."""
        return None

    @classmethod
    def from_spec(cls, spec: dict) -> "ControlBasis":
        """The basis of :meth:`spec` (the spec's other keys as keyword arguments)."""
        if spec.get("type") != cls.__name__:
            raise ValueError(f"spec: expected type {cls.__name__!r}, got {spec.get('type')!r}")
        return cls(**{k: v for k, v in spec.items() if k != "type"})

    def quadrature_panels(self, T: float) -> int:
        """Panels of composite Gauss-Legendre used by :meth:`gram`."""
        return 256

    def gram(self, sigma, T: float, *, dtype=torch.float64, device=None) -> torch.Tensor:
        """``Q = int_0^T Psi(t)^T sigma Psi(t) dt`` of shape ``(d, d)``.

        ``sigma`` is ``(m, m)`` or the diagonal ``(m,)``.  Composite
        Gauss-Legendre (8 nodes per panel) is exact to rounding for the
        polynomial and trigonometric features used here.
        """
        sigma = torch.as_tensor(sigma, dtype=dtype, device=device)
        if sigma.dim() == 1:
            sigma = torch.diag(sigma)
        if sigma.shape != (self.m, self.m):
            raise ValueError(f"sigma: expected shape ({self.m}, {self.m}) or ({self.m},), got {tuple(sigma.shape)}")
        # bases are immutable: the last few Gram matrices are kept (every plan with an energy task binds one)
        key = (tuple(sigma.flatten().tolist()), float(T), dtype, str(device))
        memo = self.__dict__.setdefault("_grams", {})
        if key not in memo:
            if len(memo) >= 8:
                memo.clear()
            memo[key] = self._gram(sigma, T, dtype=dtype, device=device)
        return memo[key].clone()

    def _gram(self, sigma, T, *, dtype, device):
        t, w = gauss_legendre_panels(float(T), self.quadrature_panels(float(T)), dtype=dtype, device=device)
        phi = self.features(t)  # (K, d)
        F = (phi * w[:, None]).T @ phi  # (d, d)
        own = torch.as_tensor(self.owner, device=device)
        S = sigma[own][:, own]
        return S * F


class FourierBasis(ControlBasis):
    """Per control: a constant and ``k`` harmonics of ``omega``.

    Coefficients of control ``i`` are ordered
    ``(c, s_1, c_1, ..., s_k, c_k)`` multiplying
    ``(1, sin w t, cos w t, ..., sin k w t, cos k w t)``.

    Parameters
    ----------
    m: number of controls.
    harmonics: ``k`` for every control, or one ``k`` per control.
    omega: base frequency [rad/s]; use ``2*pi/T`` for a horizon ``T``
        (see :meth:`for_horizon`).
    """

    def __init__(self, m: int, harmonics: int | Sequence[int], *, omega: float):
        if isinstance(harmonics, int):
            harmonics = [harmonics] * m
        harmonics = list(harmonics)
        if len(harmonics) != m or any(k < 0 for k in harmonics):
            raise ValueError(f"harmonics: expected {m} non-negative integers, got {harmonics}")
        if not (omega > 0 and math.isfinite(omega)):
            raise ValueError(f"omega: must be a positive finite frequency, got {omega}")
        self.m = m
        self.harmonics = tuple(harmonics)
        self.omega = float(omega)
        owner, kind = [], []  # kind: (0, 0) const, (k, 0) sin, (k, 1) cos
        for i, k in enumerate(harmonics):
            owner.append(i)
            kind.append((0, 1))
            for j in range(1, k + 1):
                owner += [i, i]
                kind += [(j, 0), (j, 1)]
        self.owner = tuple(owner)
        self._kind = tuple(kind)

    @classmethod
    def for_horizon(cls, m: int, harmonics, T: float) -> "FourierBasis":
        """Basis with ``omega = 2 pi / T``."""
        return cls(m, harmonics, omega=2.0 * math.pi / T)

    def feature_list(self, t, ops) -> list:
        kmax = max(self.harmonics)
        wt = self.omega * t
        cols = {(0, 1): 1.0}
        for j in range(1, kmax + 1):
            cols[(j, 0)] = ops.sin(j * wt)
            cols[(j, 1)] = ops.cos(j * wt)
        return [cols[k] for k in self._kind]

    def quadrature_panels(self, T: float) -> int:
        cycles = self.omega * T / (2 * math.pi) * max(1, max(self.harmonics))
        return max(64, int(math.ceil(16 * cycles)))

    def spec(self) -> dict:
        return {"type": "FourierBasis", "m": self.m, "harmonics": list(self.harmonics), "omega": self.omega}

    def __repr__(self) -> str:
        return f"FourierBasis(m={self.m}, harmonics={self.harmonics}, omega={self.omega:g})"


class ShipBasis(ControlBasis):
    """The ship bases: a constant thrust ``Gamma = lam_1`` and a rudder series.

    ``harmonics=None`` (default) is the paper's basis (d = 5)::

        delta = lam_2 + lam_3 sin wt + lam_4 cos wt + lam_5 sin 2wt

    ``harmonics=K`` (``K >= 1``) is the full rudder series of ``K``
    harmonics (d = 2 + 2K)::

        delta = lam_2 + sum_{k=1..K} (lam_{2k+1} sin kwt + lam_{2k+2} cos kwt)

    :meth:`embed` maps a paper-basis ``lam (B, 5)`` into it (same controls
    when ``K >= 2``).
    """

    m = 2

    def __init__(self, *, omega: float, harmonics: int | None = None):
        if not (omega > 0 and math.isfinite(omega)):
            raise ValueError(f"omega: must be a positive finite frequency, got {omega}")
        if harmonics is not None and not (isinstance(harmonics, int) and not isinstance(harmonics, bool)
                                          and harmonics >= 1):
            raise ValueError(f"harmonics: expected None (the paper's basis) or an integer >= 1, got {harmonics!r}")
        self.omega = float(omega)
        self.harmonics = harmonics
        self.owner = (0, 1, 1, 1, 1) if harmonics is None else (0,) + (1,) * (1 + 2 * harmonics)

    @classmethod
    def for_horizon(cls, T: float, *, harmonics: int | None = None) -> "ShipBasis":
        """Basis with the default ``omega = 2 pi / T``."""
        return cls(omega=2.0 * math.pi / T, harmonics=harmonics)

    def feature_list(self, t, ops) -> list:
        wt = self.omega * t
        if self.harmonics is None:
            return [1.0, 1.0, ops.sin(wt), ops.cos(wt), ops.sin(2.0 * wt)]
        out = [1.0, 1.0]
        for k in range(1, self.harmonics + 1):
            out += [ops.sin(k * wt), ops.cos(k * wt)]
        return out

    def embed(self, lam) -> torch.Tensor:
        """Paper-basis coefficients ``lam (B, 5)`` or ``(5,)`` as coefficients of this basis.

        The paper's ``sin 2wt`` term is dropped when ``harmonics == 1``
        (the only case where the controls change).
        """
        lam = torch.as_tensor(lam, dtype=torch.float64) if not isinstance(lam, torch.Tensor) else lam
        if lam.shape[-1] != 5:
            raise ValueError(f"lam: expected 5 paper-basis coefficients per sample, got shape {tuple(lam.shape)}")
        if self.harmonics is None:
            return lam.clone()
        out = lam.new_zeros(lam.shape[:-1] + (self.d,))
        out[..., :4] = lam[..., :4]
        if self.harmonics >= 2:
            out[..., 4] = lam[..., 4]
        return out

    def quadrature_panels(self, T: float) -> int:
        k = 2 if self.harmonics is None else max(2, self.harmonics)
        return max(64, int(math.ceil(16 * k * self.omega * T / (2 * math.pi))))

    def spec(self) -> dict:
        out = {"type": "ShipBasis", "omega": self.omega}
        if self.harmonics is not None:
            out["harmonics"] = self.harmonics
        return out

    def __repr__(self) -> str:
        h = "" if self.harmonics is None else f", harmonics={self.harmonics}"
        return f"ShipBasis(omega={self.omega:g}{h})"


def _per_control(name: str, value, m: int, *, minimum: int) -> tuple[int, ...]:
    vals = [value] * m if isinstance(value, int) else list(value)
    if len(vals) != m or any((not isinstance(k, int)) or k < minimum for k in vals):
        raise ValueError(f"{name}: expected {m} integers >= {minimum} (one per control), got {value!r}")
    return tuple(vals)


def _check_horizon(T) -> float:
    T = float(T)
    if not (T > 0 and math.isfinite(T)):
        raise ValueError(f"T: must be a positive finite horizon, got {T}")
    return T


class LegendreBasis(ControlBasis):
    """Per control: Legendre polynomials ``P_0 .. P_k`` of ``s = 2 t / T - 1``.

    Coefficients of control ``i`` are ``(c_0, ..., c_k)``; ``T`` is the
    horizon the basis is scaled to (use the planning horizon).  The features
    are orthogonal: ``int_0^T P_j P_k dt = T / (2k + 1) delta_jk``, so
    ``gram(sigma, T)`` is block diagonal per control pair.  :meth:`gram`
    uses one Gauss-Legendre panel with ``max(8, k_max + 1)`` nodes on the
    basis horizon (exact for the degree ``2 k_max`` products); for another
    ``T`` it falls back to the composite 8-node rule.
    """

    def __init__(self, m: int, degree: int | Sequence[int], *, T: float):
        self.m = int(m)
        self.degree = _per_control("degree", degree, self.m, minimum=0)
        self.T = _check_horizon(T)
        owner, order = [], []
        for i, k in enumerate(self.degree):
            owner += [i] * (k + 1)
            order += list(range(k + 1))
        self.owner = tuple(owner)
        self._order = tuple(order)

    def feature_list(self, t, ops) -> list:
        s = 2.0 * t / self.T - 1.0
        P = [1.0, s]
        for k in range(1, max(self.degree)):  # Bonnet: (k+1) P_{k+1} = (2k+1) s P_k - k P_{k-1}
            P.append(((2 * k + 1) * s * P[k] - k * P[k - 1]) / (k + 1))
        return [P[k] for k in self._order]

    def quadrature_panels(self, T: float) -> int:
        return max(1, int(math.ceil(max(self.degree) / 7)))  # 8 nodes: degree 15 per panel

    def gram(self, sigma, T: float, *, dtype=torch.float64, device=None) -> torch.Tensor:
        if float(T) != self.T:
            return super().gram(sigma, T, dtype=dtype, device=device)
        sigma = torch.as_tensor(sigma, dtype=dtype, device=device)
        if sigma.dim() == 1:
            sigma = torch.diag(sigma)
        if sigma.shape != (self.m, self.m):
            raise ValueError(f"sigma: expected shape ({self.m}, {self.m}) or ({self.m},), got {tuple(sigma.shape)}")
        t, w = gauss_legendre_panels(self.T, 1, order=max(8, max(self.degree) + 1), dtype=dtype, device=device)
        phi = self.features(t)
        F = (phi * w[:, None]).T @ phi
        own = torch.as_tensor(self.owner, device=device)
        return sigma[own][:, own] * F

    def spec(self) -> dict:
        return {"type": "LegendreBasis", "m": self.m, "degree": list(self.degree), "T": self.T}

    def __repr__(self) -> str:
        return f"LegendreBasis(m={self.m}, degree={self.degree}, T={self.T:g})"


class PiecewiseConstantBasis(ControlBasis):
    """Per control: ``N`` equal pieces on ``[0, T]``, ``u_i(t) = c_{i,k}`` on piece ``k``.

    Piece ``k`` is ``[k T/N, (k+1) T/N)`` (the last one includes ``T``); a time
    within ``1e-9`` of a piece boundary (relative to the piece length) counts
    as the later piece, so that fixed-step integrators whose grid contains
    the boundaries switch exactly there.  Align the boundaries with the step
    grid (``T / (N dt)`` integer) for an accurate rollout.  The Gram matrix
    is ``T/N`` times the identity pattern; :meth:`quadrature_panels` puts one
    Gauss panel per piece (nodes strictly inside), which makes it exact.
    """

    def __init__(self, m: int, pieces: int, *, T: float):
        self.m = int(m)
        if not (isinstance(pieces, int) and pieces >= 1):
            raise ValueError(f"pieces: expected an integer >= 1, got {pieces!r}")
        self.pieces = pieces
        self.T = _check_horizon(T)
        self.owner = tuple(i for i in range(self.m) for _ in range(pieces))

    def piece_index(self, t: torch.Tensor) -> torch.Tensor:
        """Index ``k`` of the piece holding ``t`` (long, same shape)."""
        k = torch.floor(t * (self.pieces / self.T) + 1e-9)
        return k.clamp(0, self.pieces - 1).long()

    def features(self, t: torch.Tensor) -> torch.Tensor:
        oh = torch.nn.functional.one_hot(self.piece_index(t), self.pieces).to(t.dtype)
        return oh.repeat(*([1] * t.dim()), self.m)

    def quadrature_panels(self, T: float) -> int:
        if float(T) != self.T:
            raise ValueError(f"T: the piecewise-constant basis is defined on [0, {self.T:g}], got T = {T}")
        return self.pieces

    def spec(self) -> dict:
        return {"type": "PiecewiseConstantBasis", "m": self.m, "pieces": self.pieces, "T": self.T}

    def __repr__(self) -> str:
        return f"PiecewiseConstantBasis(m={self.m}, pieces={self.pieces}, T={self.T:g})"
