"""An independent NumPy model of the container ship (prime-system form, docs/method.md).

Written separately from torchplan.systems.ship so the tests compare two codings.
"""
import math

import numpy as np

P = dict(m=0.00792, mx=0.000238, my=0.007049, Iz=0.000456, Jz=0.000419, Xuu=-0.0004226, Yv=-0.0116, Yr=0.00242,
         Yd=-0.002578, Nv=-0.0038545, Nr=-0.00222, Nd=0.00126, td=0.175, rho=1000.0, L=175.0)


def ship_rhs(t, x, lam, w, s):
    n, e, phi, u, v, r = x
    L = P["L"]
    gamma = lam[0]
    delta = lam[1] + lam[2] * math.sin(w * t) + lam[3] * math.cos(w * t) + lam[4] * math.sin(2 * w * t)
    U = math.hypot(u, v)
    up, vp, rp = u / U, v / U, r * L / U
    m11 = (P["m"] + P["mx"]) * L / U**2
    m22 = (P["m"] + P["my"]) * L / U**2
    m33 = (P["Iz"] + P["Jz"]) * L**2 / U**2
    X = P["Xuu"] * abs(up) * up + (P["m"] + P["my"]) * vp * rp + 2 * (1 - P["td"]) * gamma / (P["rho"] * U**2 * L**2)
    Y = P["Yv"] * vp + (P["Yr"] + s * (P["m"] + P["mx"]) * up) * rp + P["Yd"] * delta
    N = P["Nv"] * vp + P["Nr"] * rp + P["Nd"] * delta
    return np.array([u * math.cos(phi) - v * math.sin(phi), u * math.sin(phi) + v * math.cos(phi), r, X / m11, Y / m22, N / m33])


def integrate(x0, lam, T, w, variant, rtol=1e-11, atol=1e-9):
    from scipy.integrate import solve_ivp

    s = 1.0 if variant == "paper" else -1.0
    sol = solve_ivp(ship_rhs, (0.0, T), np.asarray(x0, float), method="DOP853", rtol=rtol, atol=atol,
                    args=(np.asarray(lam, float), w, s))
    assert sol.success
    return sol.y[:, -1]
