"""The container ship of Ratajczak, Karpinska and Tchon (Son & Nomoto, via Fossen).

State ``x = (n, e, phi, u, v, r)`` (north, east [m], heading [rad], surge,
sway [m/s], yaw rate [rad/s]); controls ``(Gamma [N], delta [rad])``; output
``y = (n, e, phi)``.  Kinematics ``eta' = R(phi) nu``; dynamics in the prime
system with the state-dependent speed ``U = sqrt(u^2 + v^2)`` (``docs/method.md``)::

    (m'+m'_x) L/U^2 u_dot = X'_uu |u'| u' + (m'+m'_y) v' r' + 2(1-t_d) Gamma/(rho U^2 L^2)
    (m'+m'_y) L/U^2 v_dot = Y'_v v' + (Y'_r + s (m'+m'_x) u') r' + Y'_delta delta
    (I'_z+J'_z) L^2/U^2 r_dot = N'_v v' + N'_r r' + N'_delta delta

with ``u' = u/U``, ``v' = v/U``, ``r' = r L/U``.  Multiplying out, ``U`` only
appears as ``U`` and ``U^2``; the form below is algebraically identical and
is what :meth:`ContainerShip.rhs` writes, once; every derivative is generated
from it (:mod:`torchplan.systems.symbolic`).

``variant="paper"`` uses ``s = +1`` (the sign printed in the paper),
``variant="son-nomoto"`` uses ``s = -1`` (Fossen's container.m).  Both put
``Y'_delta`` in the sway row (the paper's ``N'_delta`` there is a misprint).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from .base import AffineSystem

__all__ = ["ShipParameters", "ShipCoefficients", "ship_coefficients", "ContainerShip", "VARIANTS"]

VARIANTS = {"paper": 1.0, "son-nomoto": -1.0}


@dataclass(frozen=True)
class ShipParameters:
    """Non-dimensional (prime-system) coefficients, Table I of the paper."""

    m: float = 0.00792
    m_x: float = 0.000238
    m_y: float = 0.007049
    I_z: float = 0.000456
    J_z: float = 0.000419
    X_uu: float = -0.0004226
    Y_v: float = -0.0116
    Y_r: float = 0.00242
    Y_delta: float = -0.002578
    N_v: float = -0.0038545
    N_r: float = -0.00222
    N_delta: float = 0.00126
    t_d: float = 0.175
    rho: float = 1000.0
    L: float = 175.0


@dataclass(frozen=True)
class ShipCoefficients:
    """Dimensional coefficients of the expanded equations (module docstring), from :class:`ShipParameters`.

    With ``mx = m' + m'_x``, ``my = m' + m'_y``, ``iz = I'_z + J'_z``:
    ``u_dot = uu |u| u + uvr v r + uG Gamma``,
    ``v_dot = U (vv v + vr r) + vur u r + vd U^2 delta``,
    ``r_dot = U (rv v + rr r) + rd U^2 delta``.
    """

    uu: float
    uvr: float
    uG: float
    vv: float
    vr: float
    vur: float
    vd: float
    rv: float
    rr: float
    rd: float


def ship_coefficients(p: ShipParameters, variant: str) -> ShipCoefficients:
    """The :class:`ShipCoefficients` of parameters ``p`` and a sign ``variant`` (``"paper"``: s = +1)."""
    s = VARIANTS[variant]
    L = p.L
    mx, my, iz = p.m + p.m_x, p.m + p.m_y, p.I_z + p.J_z
    return ShipCoefficients(
        uu=p.X_uu / (mx * L), uvr=my / mx, uG=2.0 * (1.0 - p.t_d) / (p.rho * L**3 * mx),
        vv=p.Y_v / (my * L), vr=p.Y_r / my, vur=s * mx / my, vd=p.Y_delta / (my * L),
        rv=p.N_v / (iz * L * L), rr=p.N_r / (iz * L), rd=p.N_delta / (iz * L * L),
    )


class ContainerShip(AffineSystem):
    """Batched container ship; see the module docstring for the equations.

    Parameters
    ----------
    variant:
        ``"paper"`` (``s = +1``) or ``"son-nomoto"`` (``s = -1``).
    params:
        :class:`ShipParameters`; Table I by default.
    min_speed:
        initial states with ``U = sqrt(u^2+v^2) <= min_speed`` are rejected by
        :meth:`check_state` (the model is singular at ``U = 0``).
    """

    n, m, r = 6, 2, 3
    params_class = ShipParameters
    state_names = ("n", "e", "phi", "u", "v", "r")
    control_names = ("Gamma", "delta")
    output_names = ("n", "e", "phi")
    planar_pose = (0, 1, 2)

    def __init__(self, variant: str = "paper", params: ShipParameters | None = None, *, min_speed: float = 1e-6):
        if variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {sorted(VARIANTS)}, got {variant!r}")
        self.variant = variant
        self.params = params or ShipParameters()
        self.min_speed = float(min_speed)
        self.coefficients = ship_coefficients(self.params, variant)

    def __repr__(self) -> str:
        return f"ContainerShip(variant={self.variant!r})"

    def symbolic_key(self) -> tuple:
        return ("ContainerShip", self.variant, self.params)

    def spec(self) -> dict:
        return {"type": "ContainerShip", "variant": self.variant, "params": dataclasses.asdict(self.params),
                "min_speed": self.min_speed}


    def rhs(self, x, u, ops):
        """``F = f(x) + G(x) u`` component by component (the equations of the module docstring)."""
        c = self.coefficients
        _, _, phi, su, sv, yr = x  # surge u, sway v, yaw rate r
        gamma, delta = u
        U2 = su * su + sv * sv
        U = ops.sqrt(U2)
        cp, sp = ops.cos(phi), ops.sin(phi)
        return (
            su * cp - sv * sp,
            su * sp + sv * cp,
            yr,
            c.uu * ops.abs(su) * su + c.uvr * sv * yr + c.uG * gamma,
            U * (c.vv * sv + c.vr * yr) + c.vur * su * yr + c.vd * U2 * delta,
            U * (c.rv * sv + c.rr * yr) + c.rd * U2 * delta,
        )

    def h(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, :3]

    def output_selection(self):
        return self._own_selection(ContainerShip, (0, 1, 2))

    def output_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        C = torch.zeros(x.shape[0], 3, 6, dtype=x.dtype, device=x.device)
        C[:, 0, 0] = 1.0
        C[:, 1, 1] = 1.0
        C[:, 2, 2] = 1.0
        return C

    def check_state(self, x: torch.Tensor, name: str = "x0") -> None:
        speed = torch.sqrt(x[:, 3] ** 2 + x[:, 4] ** 2)
        bad = torch.nonzero(~(speed > self.min_speed)).flatten().tolist()
        if bad:
            raise ValueError(
                f"{name}: the ship model is singular at zero speed U = sqrt(u^2 + v^2); "
                f"samples {bad[:10]}{'...' if len(bad) > 10 else ''} have U <= {self.min_speed:g}. "
                "Give a non-zero initial surge or sway speed (e.g. u = 2 m/s)."
            )

