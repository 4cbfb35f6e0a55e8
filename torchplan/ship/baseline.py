"""A compiled per-problem CasADi baseline of the ship planner (``bench`` extra).

The same algorithm as :func:`torchplan.plan` on :class:`~torchplan.ship.problem.ShipProblem`,
one problem at a time, built from the same definitions (the ship's
:meth:`~torchplan.systems.ship.ContainerShip.rhs` and the basis's
:meth:`~torchplan.basis.ControlBasis.feature_list` on CasADi symbols):

* end-point map ``y_T = h(x(T; x0, lam))`` with torchdiffeq's 3/8-rule RK4
  on the same grid (``t_k = k*dt``, last point ``T``); the steps are one
  CasADi ``mapaccum`` of a single RK4 step;
* its Jacobian ``dy_T/dlam`` by ``casadi.jacobian`` of that expression;
* both as ONE ``casadi.Function`` (optionally JIT-compiled to C), called in a
  plain Python loop with the same task-priority update in NumPy.

``casadi`` is imported when a baseline is built, never at import of torchplan.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["CasadiShipPlanner", "BaselineRun", "rk4_38_step"]


def rk4_38_step(rhs, x, h):
    """One step of torchdiffeq's 3/8-rule RK4 on CasADi expressions: ``(x_next, k1)``.

    ``rhs(stage, x)`` is ``x'`` at ``stage`` 0, 1, 2, 3, the stage times
    ``t0, t0 + h/3, t0 + 2h/3, t0 + h`` (the caller supplies the controls
    there); ``h`` the step.  Only ``+ - * /`` on ``x`` and ``h``, so the step
    also runs on floats and arrays.
    """
    k1 = rhs(0, x)
    k2 = rhs(1, x + h * k1 / 3)
    k3 = rhs(2, x + h * (k2 - k1 / 3))
    k4 = rhs(3, x + h * (k1 - k2 + k3))
    return x + (k1 + 3 * (k2 + k3) + k4) * h / 8, k1


@dataclass
class BaselineRun:
    """One problem: ``lam (d,)``, ``iterations``, ``error_norm``, ``converged``, wall and CPU seconds."""

    lam: np.ndarray
    iterations: int
    error_norm: float
    converged: bool
    wall_time: float
    cpu_time: float


class CasadiShipPlanner:
    """Per-problem CasADi planner for the container ship with the paper's basis.

    Parameters
    ----------
    system: a pointwise system (:meth:`~torchplan.systems.base.AffineSystem.rhs`), e.g.
        :class:`~torchplan.systems.ship.ContainerShip`.
    basis: a basis with :meth:`~torchplan.basis.ControlBasis.feature_list`, e.g. :class:`~torchplan.basis.ShipBasis`.
    T, step_size: horizon and RK4 step (the grid of :func:`torchplan.integrate.time_grid`).
    jit: compile the function to C with the system compiler (``"shell"``);
        falls back to CasADi's virtual machine if that fails (see ``self.compiled``).
    """

    def __init__(self, system, basis, T: float, step_size: float = 2.0, *, jit: bool = True):
        import casadi as ca
        import torch

        from ..integrate import time_grid
        from ..systems.symbolic import casadi_ops

        self.T, self.step_size = float(T), float(step_size)
        grid = time_grid(T, step_size, dtype=torch.float64).numpy()
        self.steps = len(grid) - 1
        ops = casadi_ops()
        n, m, d = system.n, system.m, basis.d
        x = ca.SX.sym("x", n)
        lam = ca.SX.sym("lam", d)
        tdt = ca.SX.sym("tdt", 2)  # (t0, dt)

        def rhs(t, x):
            phi = basis.feature_list(t, ops)
            u = [sum(phi[j] * lam[j] for j in range(d) if basis.owner[j] == k) for k in range(m)]
            return ca.vertcat(*system.rhs([x[i] for i in range(n)], u, ops))

        t0, dt = tdt[0], tdt[1]
        stage_t = (t0, t0 + dt / 3, t0 + 2 * dt / 3, t0 + dt)
        x_next, _ = rk4_38_step(lambda j, xs: rhs(stage_t[j], xs), x, dt)
        step = ca.Function("rk4_38", [x, tdt, lam], [x_next])
        acc = step.mapaccum("rollout", self.steps)

        X0 = ca.MX.sym("x0", n)
        LAM = ca.MX.sym("lam", d)
        TDT = ca.DM(np.stack([grid[:-1], np.diff(grid)]))  # (2, steps)
        XS = acc(X0, TDT, ca.repmat(LAM, 1, self.steps))
        yT = XS[:3, -1]
        J = ca.jacobian(yT, LAM)
        opts = {}
        self.compiled = False
        if jit:  # generated C and objects go to a private temporary directory, not the cwd
            import tempfile

            # CasADi removes its files when the function is freed; the (then empty) directory stays
            self.jit_dir = tempfile.mkdtemp(prefix="torchplan_casadi_")
            opts = {"jit": True, "compiler": "shell", "jit_name": "endpoint_jacobian",
                    "jit_options": {"flags": ["-O2"], "verbose": False, "directory": self.jit_dir + os.sep}}
        t_build = time.perf_counter()
        try:
            self.fn = ca.Function("endpoint_and_jacobian", [X0, LAM], [yT, J], opts)
            self.fn(np.ones(n), np.zeros(d))  # trigger the JIT
            self.compiled = bool(jit)
        except Exception:  # no working C compiler: CasADi's VM
            self.fn = ca.Function("endpoint_and_jacobian", [X0, LAM], [yT, J])
        self.build_time = time.perf_counter() - t_build
        self.Q = basis.gram((0.0, 1.0), T, dtype=torch.float64).numpy()

    def endpoint_jacobian(self, x0, lam):
        """``(y_T (3,), J (3, 5))`` for one problem."""
        y, J = self.fn(np.asarray(x0, float), np.asarray(lam, float))
        return np.asarray(y).ravel(), np.asarray(J)

    def update(self, lam, y, J, target, gains):
        """One task-priority step (end point > rudder energy; ``gains[1] = 0``: single task)."""
        e1 = y - target
        Jp1 = J.T @ np.linalg.solve(J @ J.T, np.eye(3))
        step = gains[0] * (Jp1 @ e1)
        if len(gains) > 1 and gains[1] != 0.0:
            q = self.Q @ lam
            e2 = 0.5 * lam @ q
            nq = q @ q
            if nq > 0:
                term = q * (e2 / nq)  # J2# e2 with J2 = q^T
                step = step + gains[1] * (term - Jp1 @ (J @ term))
        return lam - step

    def solve(self, x0, target, lam0, gains, *, tol: float = 1e-6, max_iter: int = 1000) -> BaselineRun:
        """Iterate until ``||e1|| <= tol`` or ``max_iter`` updates (the planner's rule)."""
        w0, c0 = time.perf_counter(), time.process_time()
        lam = np.array(lam0, float)
        target = np.asarray(target, float)
        it = 0
        while True:
            y, J = self.endpoint_jacobian(x0, lam)
            err = float(np.linalg.norm(y - target))
            if not np.isfinite(err) or err <= tol or it == max_iter:
                break
            lam = self.update(lam, y, J, target, gains)
            it += 1
        return BaselineRun(lam=lam, iterations=it, error_norm=err, converged=bool(err <= tol),
                           wall_time=time.perf_counter() - w0, cpu_time=time.process_time() - c0)
