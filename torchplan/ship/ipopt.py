"""Minimum rudder energy by CasADi + IPOPT on the planner's discrete ship problem (``bench`` extra).

:class:`MultipleShootingIpopt` solves, one problem at a time::

    min_{lam, X}  1/2 lam^T Q lam
    s.t.          X_{k+1} = Phi(X_k, u(lam) at the stages of step k, h_k),   k = 0 .. N-1,  X_0 = x0
                  h(X_N) = y_d
                  lam_j = c_j  for the coefficients that Q does not weight (the thrust)

by direct multiple shooting: the node states ``X_1 .. X_N`` are variables next to ``lam``.  ``Phi`` is
torchdiffeq's 3/8-rule RK4 step (:func:`~torchplan.ship.baseline.rk4_38_step`) on the planner's grid
(:func:`torchplan.integrate.time_grid`: ``t_k = k dt``, last point ``T``), the controls evaluated from the
torch basis at the four stage times of every step, the ship's right-hand side from its one definition
(:meth:`~torchplan.systems.ship.ContainerShip.rhs` on CasADi symbols): the same discrete problem as
:func:`torchplan.plan`, so an IPOPT optimum is the minimum the task-priority plans are measured
against (``docs/benchmarks.md``, "Time to solution").

The NLP is built once for ``(system, basis, T, dt, sigma)``, with the start and the target as
parameters, optionally JIT-compiled to C; :meth:`MultipleShootingIpopt.solve` starts IPOPT from
``lam0`` and the nodes of the route that ``lam0`` drives.

``casadi`` is imported when the solver is built, never at import of torchplan.
"""
from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["MultipleShootingIpopt", "IpoptRun", "casadi_ship_rhs", "stage_psi", "rk4_step_function",
           "IPOPT_OPTIONS"]

#: IPOPT options of :class:`MultipleShootingIpopt` (``ipopt.`` prefix left out).  ``tol`` and
#: ``constr_viol_tol`` as in ``experiments/optimality_gap.py``.  ``mumps_pivot_order = 5`` (METIS):
#: with MUMPS's automatic choice the factorisations of this KKT system took most of IPOPT's time
#: (~1 s per iteration against ~30 ms, measured on the Monte Carlo problems while building this).
IPOPT_OPTIONS = {"tol": 1e-10, "constr_viol_tol": 1e-8, "max_iter": 500, "print_level": 0, "mumps_pivot_order": 5}


def casadi_ship_rhs(system):
    """``x' = f(x) + G(x) u`` as a CasADi ``SX`` function of ``(x (n,), u (m,))``, from ``system.rhs``."""
    import casadi as ca

    from ..systems.symbolic import casadi_ops

    x = ca.SX.sym("x", system.n)
    u = ca.SX.sym("u", system.m)
    dx = ca.vertcat(*system.rhs([x[i] for i in range(system.n)], [u[k] for k in range(system.m)], casadi_ops()))
    return ca.Function("rhs", [x, u], [dx])


def stage_psi(basis, T: float, dt: float):
    """``(Psi, h)``: ``Psi (N, 4, m, d)`` at the RK4 (3/8 rule) stage times ``t0, t0+h/3, t0+2h/3, t1``
    of each step, ``h (N,)`` the step lengths.

    The grid is torchdiffeq's: ``t_k = k dt``, last point ``T``; ``T / dt`` must be an integer.
    """
    import torch

    N = int(round(T / dt))
    if N < 1 or abs(N * dt - T) > 1e-9 * T:
        raise ValueError(f"dt: T / dt must be a positive integer, got T={T}, dt={dt}")
    t0 = torch.arange(N, dtype=torch.float64) * dt
    t1 = torch.cat([t0[1:], torch.tensor([T], dtype=torch.float64)])
    h = t1 - t0
    ts = torch.stack([t0, t0 + h / 3.0, t0 + h * (2.0 / 3.0), t1], dim=1)  # (N, 4)
    return basis.psi(ts).numpy(), h.numpy()


def rk4_step_function(rhs, n: int, m: int):
    """One 3/8-rule RK4 step as an ``SX`` function ``(x (n,), [u at the 4 stages (4m,); h]) -> (x_next, k1)``.

    ``rhs``: a CasADi function of ``(x, u)`` (:func:`casadi_ship_rhs`).
    """
    import casadi as ca

    from .baseline import rk4_38_step

    xk = ca.SX.sym("x", n)
    uk = ca.SX.sym("u", 4 * m)
    hk = ca.SX.sym("h")
    U = [uk[m * j: m * (j + 1)] for j in range(4)]
    x_next, k1 = rk4_38_step(lambda j, x: rhs(x, U[j]), xk, hk)
    return ca.Function("step", [xk, ca.vertcat(uk, hk)], [x_next, k1])


@dataclass
class IpoptRun:
    """One IPOPT solve: ``lam (d,)``, ``energy = 1/2 lam^T Q lam``, ``success`` (IPOPT's own verdict),
    ``status`` (IPOPT's return status), ``iterations``, ``constraint_violation`` (max ``|g|`` of the
    NLP: continuity in the scaled states and the end point in m / rad), wall and CPU seconds (the
    initial route included)."""

    lam: np.ndarray
    energy: float
    success: bool
    status: str
    iterations: int
    constraint_violation: float
    wall_time: float
    cpu_time: float

    def to_dict(self) -> dict:
        """JSON-ready fields (``lam`` as a list)."""
        return dict(lam=[float(v) for v in self.lam], energy=self.energy, success=self.success, status=self.status,
                    iterations=self.iterations, constraint_violation=self.constraint_violation,
                    wall_time=self.wall_time, cpu_time=self.cpu_time)


class MultipleShootingIpopt:
    """Minimum rudder energy to an end point, direct multiple shooting, CasADi + IPOPT (module docstring).

    Parameters
    ----------
    system: a pointwise system with :meth:`rhs` (e.g. :class:`~torchplan.systems.ship.ContainerShip`);
        the end point is its first ``r = 3`` states (``(n, e, phi)`` for the ship).
    basis: a basis with :meth:`~torchplan.basis.ControlBasis.psi` (e.g. :class:`~torchplan.basis.ShipBasis`).
    T, dt: horizon and RK4 step [s] (``T / dt`` an integer: the planner's grid).
    sigma: the energy weights (``Q = basis.gram(sigma, T)``); coefficients with a zero row of ``Q``
        (the thrust) are held, not optimised.
    jit: compile the NLP's functions to C with the system compiler; if that fails, CasADi's virtual
        machine runs them (``self.compiled`` says which).
    lam_scale ``(d,)``: IPOPT works on ``lam / lam_scale`` (default: 3e5 for the held coefficients,
        0.1 for the others, the paper's magnitudes).
    x_scale ``(n,)``: node states and continuity rows are divided by it (default ones: on the Monte Carlo
        problems 0, 1, 3-8, ``(1e3, 1e3, 1, 1, 1, 1e-2)`` for the ship's ``(n, e, phi, u, v, r)`` solved 2, ones 3,
        in a check while building this).
    ipopt_options: replace entries of :data:`IPOPT_OPTIONS`.
    """

    def __init__(self, system, basis, T: float, dt: float, *, sigma, jit: bool = True, lam_scale=None,
                 x_scale=None, ipopt_options: dict | None = None, r: int = 3):
        import casadi as ca

        self.T, self.dt = float(T), float(dt)
        n, m, d = system.n, system.m, basis.d
        self.n, self.d, self.r = n, d, r
        Psi, h = stage_psi(basis, self.T, self.dt)
        N = self.steps = Psi.shape[0]
        self.Q = basis.gram(sigma, self.T).numpy()
        self.held = np.flatnonzero(np.abs(self.Q).sum(1) == 0)  # the unweighted coefficients (the thrust)
        if lam_scale is None:
            lam_scale = np.full(d, 0.1)
            lam_scale[self.held] = 3e5
        self.lam_scale = np.asarray(lam_scale, dtype=float)
        if x_scale is None:
            x_scale = np.ones(n)
        self.x_scale = np.asarray(x_scale, dtype=float)
        if self.lam_scale.shape != (d,) or self.x_scale.shape != (n,) or (self.lam_scale <= 0).any() or (self.x_scale <= 0).any():
            raise ValueError(f"lam_scale, x_scale: expected positive ({d},) and ({n},), got "
                             f"{self.lam_scale.shape}, {self.x_scale.shape}")
        step = rk4_step_function(casadi_ship_rhs(system), n, m)
        A = ca.DM(Psi.reshape(N * 4 * m, d))  # row k*4m + stage*m + control (step slowest)
        H = ca.DM(h).T

        zl = ca.MX.sym("zl", d)
        zx = ca.MX.sym("zx", n, N)
        p = ca.MX.sym("p", n + r)  # (x0, target)
        xs = ca.DM(self.x_scale)
        lam = zl * ca.DM(self.lam_scale)
        X = zx * ca.repmat(xs, 1, N)
        U = ca.reshape(ca.mtimes(A, lam), 4 * m, N)
        X_next, _ = step.map(N)(ca.horzcat(p[:n], X[:, :-1]), ca.vertcat(U, H))
        g = ca.vertcat(ca.vec((X_next - X) / ca.repmat(xs, 1, N)), X[:r, -1] - p[n:])
        f = 0.5 * ca.mtimes([lam.T, ca.DM(self.Q), lam])
        nlp = {"x": ca.vertcat(zl, ca.vec(zx)), "f": f, "g": g, "p": p}
        self.ipopt_options = dict(IPOPT_OPTIONS, **(ipopt_options or {}))
        opts = {"print_time": False, "show_eval_warnings": False,
                **{f"ipopt.{k}": v for k, v in self.ipopt_options.items()}}
        self.compiled = False
        self.jit_dir = None
        t_build = time.perf_counter()
        if jit:  # generated C and objects in a private temporary directory, not the cwd
            self.jit_dir = tempfile.mkdtemp(prefix="torchplan_ipopt_")
            jopts = dict(opts, jit=True, compiler="shell",
                         jit_options={"flags": ["-O2"], "verbose": False, "directory": self.jit_dir + os.sep})
            cwd = os.getcwd()
            try:  # nlpsol writes its generated C file into the working directory whatever "directory" says
                os.chdir(self.jit_dir)
                self.solver = ca.nlpsol("ipopt_min_energy", "ipopt", nlp, jopts)
                self.compiled = True
            except Exception as exc:  # no working C compiler: CasADi's VM
                self.jit_error = f"{type(exc).__name__}: {exc}"
            finally:
                os.chdir(cwd)  # CasADi removes its files when the solver is freed; the (then empty) directory stays
        if not self.compiled:
            self.solver = ca.nlpsol("ipopt_min_energy", "ipopt", nlp, opts)
        self.build_time = time.perf_counter() - t_build

        x0 = ca.MX.sym("x0", n)
        lam_r = ca.MX.sym("lam", d)
        XR, _ = step.mapaccum("route", N)(x0, ca.vertcat(ca.reshape(ca.mtimes(A, lam_r), 4 * m, N), H))
        self._route = ca.Function("route", [x0, lam_r], [XR])  # (n, N): X_1 .. X_N at lam

    def energy(self, lam) -> float:
        """``1/2 lam^T Q lam`` of ``lam (d,)``."""
        lam = np.asarray(lam, dtype=float)
        return float(0.5 * lam @ self.Q @ lam)

    def solve(self, x0, target, lam0, *, held=None) -> IpoptRun:
        """One problem: start ``x0 (n,)``, end point ``target (r,)``, start of the search ``lam0 (d,)``.

        held: the values of the held coefficients (the thrust; shape ``(k,)`` or a float for
        ``k = 1``); ``None``: ``lam0``'s.  IPOPT starts from ``lam0`` with the held entries replaced,
        and from the route that this ``lam`` drives.
        """
        w0, c0 = time.perf_counter(), time.process_time()
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        target = np.asarray(target, dtype=float).reshape(-1)
        lam0 = np.array(lam0, dtype=float).reshape(-1)
        if x0.shape != (self.n,) or target.shape != (self.r,) or lam0.shape != (self.d,):
            raise ValueError(f"x0, target, lam0: expected ({self.n},), ({self.r},), ({self.d},), got "
                             f"{x0.shape}, {target.shape}, {lam0.shape}")
        if held is not None:
            lam0[self.held] = np.broadcast_to(np.asarray(held, dtype=float), self.held.shape)
        X = np.asarray(self._route(x0, lam0))  # (n, N)
        z0 = np.concatenate([lam0 / self.lam_scale, (X / self.x_scale[:, None]).T.ravel()])
        lbx, ubx = np.full(z0.size, -np.inf), np.full(z0.size, np.inf)
        lbx[self.held] = ubx[self.held] = z0[self.held]
        sol = self.solver(x0=z0, p=np.concatenate([x0, target]), lbg=0.0, ubg=0.0, lbx=lbx, ubx=ubx)
        st = self.solver.stats()
        lam = np.asarray(sol["x"]).ravel()[: self.d] * self.lam_scale
        lam[self.held] = lam0[self.held]  # exactly, not through the scaling
        g = np.asarray(sol["g"]).ravel()
        return IpoptRun(lam=lam, energy=self.energy(lam), success=bool(st["success"]), status=str(st["return_status"]),
                        iterations=int(st["iter_count"]), constraint_violation=float(np.abs(g).max()),
                        wall_time=time.perf_counter() - w0, cpu_time=time.process_time() - c0)
