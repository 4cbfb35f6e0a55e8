"""The container ship of Ratajczak, Karpinska and Tchon (Son & Nomoto, via Fossen).

State ``x = (n, e, phi, u, v, r)`` (north, east [m], heading [rad], surge,
sway [m/s], yaw rate [rad/s]); controls ``(Gamma [N], delta [rad])``; output
``y = (n, e, phi)``.  Kinematics ``eta' = R(phi) nu``; dynamics in the prime
system with the state-dependent speed ``U = sqrt(u^2 + v^2)`` (DESIGN.md §2)::

    (m'+m'_x) L/U^2 u_dot = X'_uu |u'| u' + (m'+m'_y) v' r' + 2(1-t_d) Gamma/(rho U^2 L^2)
    (m'+m'_y) L/U^2 v_dot = Y'_v v' + (Y'_r + s (m'+m'_x) u') r' + Y'_delta delta
    (I'_z+J'_z) L^2/U^2 r_dot = N'_v v' + N'_r r' + N'_delta delta

with ``u' = u/U``, ``v' = v/U``, ``r' = r L/U``.  Multiplying out, ``U`` only
appears as ``U`` and ``U^2``; the form below is algebraically identical and
is what :meth:`ContainerShip.linearize` differentiates in closed form.

``variant="paper"`` uses ``s = +1`` (the sign printed in the paper),
``variant="son-nomoto"`` uses ``s = -1`` (Fossen's container.m).  Both put
``Y'_delta`` in the sway row (the paper's ``N'_delta`` there is a misprint).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .base import AffineSystem

__all__ = ["ShipParameters", "ContainerShip", "VARIANTS"]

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
    state_names = ("n", "e", "phi", "u", "v", "r")
    control_names = ("Gamma", "delta")
    output_names = ("n", "e", "phi")

    def __init__(self, variant: str = "paper", params: ShipParameters | None = None, *, min_speed: float = 1e-6):
        if variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {sorted(VARIANTS)}, got {variant!r}")
        self.variant = variant
        self.params = params or ShipParameters()
        self.min_speed = float(min_speed)
        p = self.params
        s = VARIANTS[variant]
        L = p.L
        mx, my, iz = p.m + p.m_x, p.m + p.m_y, p.I_z + p.J_z
        # dimensional coefficients of the expanded equations
        self._c = dict(
            uu=p.X_uu / (mx * L), uvr=my / mx, uG=2.0 * (1.0 - p.t_d) / (p.rho * L**3 * mx),
            vv=p.Y_v / (my * L), vr=p.Y_r / my, vur=s * mx / my, vd=p.Y_delta / (my * L),
            rv=p.N_v / (iz * L * L), rr=p.N_r / (iz * L), rd=p.N_delta / (iz * L * L),
        )

    def __repr__(self) -> str:
        return f"ContainerShip(variant={self.variant!r})"

    # -- the three maps -------------------------------------------------
    def _parts(self, x):
        c = self._c
        phi, u, v, r = x[:, 2], x[:, 3], x[:, 4], x[:, 5]
        U2 = u * u + v * v
        U = torch.sqrt(U2)
        return c, phi, u, v, r, U, U2

    def f(self, x: torch.Tensor) -> torch.Tensor:
        c, phi, u, v, r, U, U2 = self._parts(x)
        cp, sp = torch.cos(phi), torch.sin(phi)
        return torch.stack([
            u * cp - v * sp,
            u * sp + v * cp,
            r,
            c["uu"] * u.abs() * u + c["uvr"] * v * r,
            c["vv"] * U * v + c["vr"] * U * r + c["vur"] * u * r,
            c["rv"] * U * v + c["rr"] * U * r,
        ], dim=1)

    def G(self, x: torch.Tensor) -> torch.Tensor:
        c, phi, u, v, r, U, U2 = self._parts(x)
        z = torch.zeros_like(u)
        col_delta = torch.stack([z, z, z, z, c["vd"] * U2, c["rd"] * U2], dim=1)
        col_gamma = torch.stack([z, z, z, z + c["uG"], z, z], dim=1)
        return torch.stack([col_gamma, col_delta], dim=2)

    def h(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, :3]

    def dynamics(self, x: torch.Tensor, u_ctl: torch.Tensor) -> torch.Tensor:
        c = self._c
        phi, u, v, r = x[:, 2:3], x[:, 3:4], x[:, 4:5], x[:, 5:6]
        U2 = u * u + v * v
        U = torch.sqrt(U2)
        cp, sp = torch.cos(phi), torch.sin(phi)
        dlt = u_ctl[:, 1:2]
        return torch.cat([
            u * cp - v * sp, u * sp + v * cp, r,
            c["uu"] * u.abs() * u + c["uvr"] * v * r + c["uG"] * u_ctl[:, 0:1],
            U * (c["vv"] * v + c["vr"] * r) + c["vur"] * u * r + c["vd"] * U2 * dlt,
            U * (c["rv"] * v + c["rr"] * r) + c["rd"] * U2 * dlt,
        ], dim=1)

    # -- closed-form linearisation (checked against autograd in the tests)
    def linearize(self, x: torch.Tensor, u_ctl: torch.Tensor):
        # Written with (B, 1) columns and a single cat per matrix: at small B
        # the cost is the number of torch calls, not arithmetic.
        c = self._c
        phi, u, v, r = x[:, 2:3], x[:, 3:4], x[:, 4:5], x[:, 5:6]
        gam, dlt = u_ctl[:, 0:1], u_ctl[:, 1:2]
        U2 = u * u + v * v
        U = torch.sqrt(U2)
        cp, sp = torch.cos(phi), torch.sin(phi)
        au = u.abs()
        uc, vs, us, vc = u * cp, v * sp, u * sp, v * cp
        sv = c["vv"] * v + c["vr"] * r  # sway:  U*sv + k*u*r + g*U^2*delta
        sr = c["rv"] * v + c["rr"] * r  # yaw:   U*sr + g*U^2*delta
        gv, gr = c["vd"] * U2, c["rd"] * U2
        F = torch.cat([uc - vs, us + vc, r, c["uu"] * au * u + c["uvr"] * v * r + c["uG"] * gam,
                       U * sv + c["vur"] * u * r + gv * dlt, U * sr + gr * dlt], dim=1)
        z = torch.zeros_like(u)
        one = torch.ones_like(u)
        Uu, Uv = u / U, v / U  # dU/du, dU/dv
        tv, tr_ = (2.0 * c["vd"]) * dlt, (2.0 * c["rd"]) * dlt
        A = torch.cat([
            z, z, -us - vc, cp, -sp, z,
            z, z, uc - vs, sp, cp, z,
            z, z, z, z, z, one,
            z, z, z, (2.0 * c["uu"]) * au, c["uvr"] * r, c["uvr"] * v,
            z, z, z, Uu * sv + c["vur"] * r + tv * u, Uv * sv + c["vv"] * U + tv * v, c["vr"] * U + c["vur"] * u,
            z, z, z, Uu * sr + tr_ * u, Uv * sr + c["rv"] * U + tr_ * v, c["rr"] * U,
        ], dim=1).view(-1, 6, 6)
        Gx = torch.cat([z, z, z, z, z, z, one * c["uG"], z, z, gv, z, gr], dim=1).view(-1, 6, 2)
        return F, A, Gx

    def variational_pointwise(self, x, xi, u_ctl, psi):
        """:meth:`linearize` and ``A xi + G Psi`` entry by entry (non-zeros only).

        Same expressions as :meth:`linearize`; see
        :meth:`AffineSystem.variational_pointwise` for the layout.
        """
        c = self._c
        _, _, phi, u, v, r = x
        xi_phi, xi_u, xi_v, xi_r = xi[2], xi[3], xi[4], xi[5]
        gam, dlt = u_ctl
        psi_g, psi_d = psi
        U2 = u * u + v * v
        U = torch.sqrt(U2)
        cp, sp = torch.cos(phi), torch.sin(phi)
        au = u.abs()
        uc, vs, us, vc = u * cp, v * sp, u * sp, v * cp
        sv = c["vv"] * v + c["vr"] * r
        sr = c["rv"] * v + c["rr"] * r
        gv, gr = c["vd"] * U2, c["rd"] * U2
        F = (uc - vs, us + vc, r, c["uu"] * au * u + c["uvr"] * v * r + c["uG"] * gam,
             U * sv + c["vur"] * u * r + gv * dlt, U * sr + gr * dlt)
        Uu, Uv = u / U, v / U
        tv, tr_ = (2.0 * c["vd"]) * dlt, (2.0 * c["rd"]) * dlt
        dxi = (
            (-us - vc) * xi_phi + cp * xi_u - sp * xi_v,
            (uc - vs) * xi_phi + sp * xi_u + cp * xi_v,
            xi_r,
            ((2.0 * c["uu"]) * au) * xi_u + (c["uvr"] * r) * xi_v + (c["uvr"] * v) * xi_r + c["uG"] * psi_g,
            (Uu * sv + c["vur"] * r + tv * u) * xi_u + (Uv * sv + c["vv"] * U + tv * v) * xi_v
            + (c["vr"] * U + c["vur"] * u) * xi_r + gv * psi_d,
            (Uu * sr + tr_ * u) * xi_u + (Uv * sr + c["rv"] * U + tr_ * v) * xi_v + (c["rr"] * U) * xi_r + gr * psi_d,
        )
        return F, dxi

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

