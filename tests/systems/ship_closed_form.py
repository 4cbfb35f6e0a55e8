"""The container ship's hand-derived linearisation as it stood before the derivatives were generated.

Kept as a regression reference for the generated ``linearize`` (``torchplan.systems.symbolic``);
``c`` holds the coefficients of :class:`torchplan.systems.ship.ShipCoefficients` as a dict.
"""
import torch


def closed_form_linearize(c: dict, x: torch.Tensor, u_ctl: torch.Tensor):
    """``(F, A, Gx)`` of the expanded ship equations, written out by hand."""
    # Written with (B, 1) columns and a single cat per matrix: at small B
    # the cost is the number of torch calls, not arithmetic.
    # c: the coefficients (a dict)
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
