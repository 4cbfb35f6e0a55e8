"""CasADi models of the planner's discrete ship problem, shared by the IPOPT experiments.

``experiments/optimality_gap.py`` (minimum energy) and ``experiments/constraints.py``
(feasibility oracle with rudder bounds and obstacles) build the same discrete
end-point map as the planner: the ship's one definition (``ship.rhs`` on
CasADi symbols via ``casadi_ops()``), the torch basis evaluated at the four
stage times of every step, torchdiffeq's 3/8-rule RK4 on its fixed grid
(``t_k = k dt``, last point ``T``), single shooting (one step function folded
``N`` times with ``mapaccum``).  ``casadi`` is an optional dependency
(``pip install casadi``).
"""
from __future__ import annotations

import numpy as np
import torch

import torchplan as tp
# the step, the right-hand side and the stage controls live in the package (the time-to-solution benchmark's
# multiple-shooting IPOPT, torchplan/ship/ipopt.py, builds the same model); the old names stay importable here
from torchplan.ship.ipopt import casadi_ship_rhs, stage_psi  # noqa: F401
from torchplan.ship.ipopt import rk4_step_function as _rk4_step


def casadi_route(ship, basis, x0, T, dt):
    """The rollout as CasADi expressions of ``lam`` (MX): ``(lam, X, Xdot)``.

    ``X (n, N+1)``: the states at the grid nodes ``t_0 = 0 .. t_N = T``
    (``X[:, 0] = x0``); ``Xdot (n, N+1)``: ``x'`` there (the first stage of
    each step, and the right-hand side at ``T`` for the last node), for
    Hermite interpolation between nodes (:func:`hermite_matrices`).
    """
    import casadi as ca

    rhs = casadi_ship_rhs(ship)
    n, m, d = ship.n, ship.m, basis.d
    Psi, h = stage_psi(basis, T, dt)
    N = Psi.shape[0]
    F = _rk4_step(rhs, n, m).mapaccum("F", N)
    lam = ca.MX.sym("lam", d)
    Abig = Psi.reshape(N * 4 * m, d)  # row k*4m + stage*m + control (step slowest)
    Umat = ca.reshape(ca.mtimes(ca.DM(Abig), lam), 4 * m, N)
    x0 = ca.DM(np.asarray(x0, dtype=float))
    Xs, K1 = F(x0, ca.vertcat(Umat, ca.DM(h).T))
    X = ca.horzcat(x0, Xs)
    uT = ca.mtimes(ca.DM(Psi[-1, 3]), lam)  # controls at T (last stage of the last step)
    Xdot = ca.horzcat(K1, rhs(Xs[:, -1], uT))
    return lam, X, Xdot


def casadi_endpoint(ship, basis, x0, T, dt):
    """CasADi function ``lam -> h(x_N)`` (MX, one step function folded ``N`` times)."""
    import casadi as ca

    lam, X, _ = casadi_route(ship, basis, x0, T, dt)
    return ca.Function("endpoint", [lam], [X[:3, -1]]), lam


def hermite_matrices(h: np.ndarray, sub: int):
    """Cubic Hermite interpolation of a route on ``sub`` equal sub-intervals of every step.

    ``h (N,)``: step lengths.  Returns ``(A, B, s)`` with ``A, B (N+1, M)`` so
    that the values at the fine times are ``P @ A + Pdot @ B`` for node values
    ``P (k, N+1)`` and node derivatives ``Pdot (k, N+1)``; the fine times
    ``s (M,)`` are every node and ``sub - 1`` points inside each step
    (``M = N sub + 1``).  The error is ``O(h^4)`` (exact for cubics).
    """
    N = len(h)
    t_nodes = np.concatenate([[0.0], np.cumsum(h)])
    M = N * sub + 1
    A = np.zeros((N + 1, M))
    B = np.zeros((N + 1, M))
    s = np.zeros(M)
    for k in range(N):
        for j in range(sub):
            c = k * sub + j
            tau = j / sub
            s[c] = t_nodes[k] + tau * h[k]
            h00 = 2 * tau ** 3 - 3 * tau ** 2 + 1
            h10 = tau ** 3 - 2 * tau ** 2 + tau
            h01 = -2 * tau ** 3 + 3 * tau ** 2
            h11 = tau ** 3 - tau ** 2
            A[k, c] += h00
            A[k + 1, c] += h01
            B[k, c] += h10 * h[k]
            B[k + 1, c] += h11 * h[k]
    A[N, M - 1] = 1.0
    s[M - 1] = t_nodes[N]
    return A, B, s


def check_discretisation(ship, basis, x0, T, dt, lam):
    """Max |CasADi end point - torch end point| at ``lam`` (should be rounding)."""
    endpoint, _ = casadi_endpoint(ship, basis, x0, T, dt)
    y_ca = np.asarray(endpoint(np.asarray(lam, dtype=float))).flatten()
    y_t = tp.endpoint_map(ship, basis, torch.tensor([x0], dtype=torch.float64), torch.tensor([lam], dtype=torch.float64),
                          T, integrator=tp.Integrator(step_size=dt))[0].numpy()
    return float(np.abs(y_ca - y_t).max())
