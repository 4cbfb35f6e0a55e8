"""CasADi + IPOPT on the planner's discrete problem: the feasibility oracle of ``docs/constraints.md``.

The model is the planner's discrete end-point map, single shooting: the system's one definition
(:meth:`~torchplan.systems.base.AffineSystem.rhs` on CasADi symbols), the torch basis evaluated at the
four stage times of every step, torchdiffeq's 3/8-rule RK4 on its fixed grid (``t_k = k dt``, last
point ``T``), one step function folded ``N`` times with ``mapaccum`` (:func:`casadi_route`).  Between the
RK4 nodes the route is the cubic Hermite interpolant of the node states and their derivatives
(:func:`hermite_matrices`, exact to ``O(dt^4)``).

:class:`Oracle` solves, for a ship case (:mod:`torchplan.studies.constraint_cases`)::

    min_lam  1/2 lam^T Q lam                         (rudder energy, Q = basis.gram((0, 1), T))
    s.t.     h(x_N(lam)) = y_d                        (end point)
             -b <= delta(t_k) <= b,  t_k = 0, 1, .., T s   (rudder bound: linear in lam)
             |p(t_k) - c| >= r,      t_k = 0, 1, .., T s   (obstacle: route outside the disc)
             Gamma = 300 kN  or  100 kN <= Gamma <= 1.5 MN   (thrust fixed / free)

or (``kind="minimax"``) the smallest ``max |delta(t_k)|`` that reaches the target, from several starts;
a start counts as *feasible* when IPOPT reports success, the end point is met to 1e-6 and the rudder
(or clearance) constraint holds on the 1 s grid to 1e-7 rad (1e-6 m).

``casadi`` is an optional dependency (``pip install casadi``), imported inside the functions.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import time
import warnings

import numpy as np
import torch

from ..jacobian import endpoint_map
from ..integrate import Integrator
from ..ship.ipopt import casadi_ship_rhs, rk4_step_function, stage_psi
from ..ship.problem import PAPER

from .constraint_cases import (BOUND_TOL, CLEAR_TOL, END_TOL, GRID, MINIMAX_REG, SCALE_RUDDER, SCALE_THRUST,
                               fine_times, make_case, problem_of, verify)

__all__ = ["casadi_route", "casadi_endpoint", "hermite_matrices", "check_discretisation", "Oracle",
           "ipopt_summary"]


def casadi_route(system, basis, x0, T, dt):
    """The rollout as CasADi expressions of ``lam`` (MX ``(d,)``): ``(lam, X, Xdot)``.

    ``X (n, N+1)``: the states at the grid nodes ``t_0 = 0 .. t_N = T`` (``X[:, 0] = x0 (n,)``);
    ``Xdot (n, N+1)``: ``x'`` there (the first stage of each step, and the right-hand side at ``T`` for
    the last node), for Hermite interpolation between nodes (:func:`hermite_matrices`).
    """
    import casadi as ca

    rhs = casadi_ship_rhs(system)
    n, m, d = system.n, system.m, basis.d
    Psi, h = stage_psi(basis, T, dt)
    N = Psi.shape[0]
    F = rk4_step_function(rhs, n, m).mapaccum("F", N)
    lam = ca.MX.sym("lam", d)
    Abig = Psi.reshape(N * 4 * m, d)  # row k*4m + stage*m + control (step slowest)
    Umat = ca.reshape(ca.mtimes(ca.DM(Abig), lam), 4 * m, N)
    x0 = ca.DM(np.asarray(x0, dtype=float))
    Xs, K1 = F(x0, ca.vertcat(Umat, ca.DM(h).T))
    X = ca.horzcat(x0, Xs)
    uT = ca.mtimes(ca.DM(Psi[-1, 3]), lam)  # controls at T (last stage of the last step)
    Xdot = ca.horzcat(K1, rhs(Xs[:, -1], uT))
    return lam, X, Xdot


def casadi_endpoint(system, basis, x0, T, dt):
    """CasADi function ``lam (d,) -> h(x_N) (r,)`` (MX) and the symbol ``lam``, for systems whose output is
    their first ``r`` states (the ship: ``(n, e, psi)``)."""
    import casadi as ca

    lam, X, _ = casadi_route(system, basis, x0, T, dt)
    return ca.Function("endpoint", [lam], [X[:system.r, -1]]), lam


def hermite_matrices(h: np.ndarray, sub: int):
    """Cubic Hermite interpolation of a route on ``sub`` equal sub-intervals of every step.

    ``h (N,)``: step lengths.  Returns ``(A, B, s)`` with ``A, B (N+1, M)`` so that the values at the
    fine times are ``P @ A + Pdot @ B`` for node values ``P (k, N+1)`` and node derivatives
    ``Pdot (k, N+1)``; the fine times ``s (M,)`` are every node and ``sub - 1`` points inside each step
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
            A[k, c] += 2 * tau ** 3 - 3 * tau ** 2 + 1
            A[k + 1, c] += -2 * tau ** 3 + 3 * tau ** 2
            B[k, c] += (tau ** 3 - 2 * tau ** 2 + tau) * h[k]
            B[k + 1, c] += (tau ** 3 - tau ** 2) * h[k]
    A[N, M - 1] = 1.0
    s[M - 1] = t_nodes[N]
    return A, B, s


def check_discretisation(system, basis, x0, T, dt, lam) -> float:
    """Max |CasADi end point - torch end point| at ``lam (d,)`` from ``x0 (n,)`` (should be rounding)."""
    endpoint, _ = casadi_endpoint(system, basis, x0, T, dt)
    y_ca = np.asarray(endpoint(np.asarray(lam, dtype=float))).flatten()
    y_t = endpoint_map(system, basis, torch.tensor([x0], dtype=torch.float64),
                          torch.tensor([lam], dtype=torch.float64), T, integrator=Integrator(step_size=dt))[0]
    return float(np.abs(y_ca - y_t.numpy()).max())


class Oracle:
    """One IPOPT solver per (variant, basis, constraint kind) of the paper case's start and horizon; the
    target, bound, thrust and disc are bounds or parameters of the NLP, so one solver serves every case of
    its kind.

    ``kind``: ``"bound"`` (rudder rows ``delta(t_k) = Phi lam`` on the 1 s grid), ``"obstacle"`` (a disc,
    its centre a parameter) or ``"minimax"`` (``min s`` s.t. ``|delta(t_k)| <= s``, plus ``MINIMAX_REG``
    times the energy).  Variables are scaled (``Gamma / 1e5``, rudder coefficients / 0.1).  ``jit``:
    compile the NLP to C (falls back to CasADi's virtual machine, with a warning, without a compiler).
    ``T``: the horizon of the cases it serves (the study's: the paper's 1500 s).
    """

    def __init__(self, variant, basis, kind, *, dt=5.0, max_iter=300, jit=True, T=PAPER["T"]):
        import casadi as ca

        self.case0 = make_case(kind, variant=variant, basis=basis, dt=dt, T=T)
        prob = problem_of(self.case0)
        ship, self.basis = prob.system, prob.basis
        self.kind, self.d = kind, self.basis.d
        self.scale = np.array([SCALE_THRUST] + [SCALE_RUDDER] * (self.d - 1))
        lam, X, Xdot = casadi_route(ship, self.basis, PAPER["x0"], T, dt)
        z = ca.MX.sym("z", self.d)
        Xz, Xdz = ca.Function("route", [lam], [X, Xdot])(z * ca.DM(self.scale))
        L = z * ca.DM(self.scale)
        self.Q = self.basis.gram((0.0, 1.0), T).numpy()
        f = 0.5 * ca.mtimes([L.T, ca.DM(self.Q), L])
        self.t = fine_times(self.case0).numpy()
        p, x, self.extra = ca.MX.sym("p", 0), z, 0
        if kind == "obstacle":
            h = np.diff(np.r_[np.arange(0.0, T, dt), T])
            sub = int(round(dt / GRID))
            A, B, s = hermite_matrices(h, sub)
            if sub * GRID != dt or np.abs(s - self.t).max() > 1e-9:
                raise ValueError(f"dt: must be a multiple of the {GRID} s grid, got {dt}")
            from scipy.sparse import csc_matrix  # A, B have 2 non-zeros per column: keep them sparse

            P = ca.mtimes(Xz[:2, :], ca.DM(csc_matrix(A))) + ca.mtimes(Xdz[:2, :], ca.DM(csc_matrix(B)))  # (2, M)
            p = ca.MX.sym("p", 2)  # disc centre (n, e)
            dist2 = (P[0, :] - p[0]) ** 2 + (P[1, :] - p[1]) ** 2
            g = ca.vertcat(Xz[:3, -1], dist2.T)
            self.route_fine = ca.Function("route_fine", [z], [P])
        else:
            self.Phi = self.basis.psi(torch.as_tensor(self.t))[:, 1, :].numpy()  # (M, d): delta(t_k) = Phi lam
            delta = ca.mtimes(ca.DM(self.Phi), L)
            if kind == "minimax":  # min s s.t. end point, -s <= delta(t_k) <= s: the smallest reachable max |delta|
                smax = ca.MX.sym("s")
                # + MINIMAX_REG * energy: curvature for IPOPT's steps (a linear objective alone let it wander off)
                x, f, self.extra = ca.vertcat(z, smax), smax / SCALE_RUDDER + MINIMAX_REG * f, 1
                g = ca.vertcat(Xz[:3, -1], delta - smax, delta + smax)
            else:
                g = ca.vertcat(Xz[:3, -1], delta)
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-8, "ipopt.constr_viol_tol": 1e-9,
                "ipopt.max_iter": max_iter, "ipopt.sb": "yes"}
        nlp = {"x": x, "f": f, "g": g, "p": p}
        self.compiled, self.jit_dir = False, None
        t0 = time.perf_counter()
        if jit:
            self.jit_dir = tempfile.mkdtemp(prefix="constraints_oracle_")
            cwd = os.getcwd()
            try:
                os.chdir(self.jit_dir)  # CasADi writes its jit_tmp*.c sources to the working directory
                self.solver = ca.nlpsol("S", "ipopt", nlp, dict(opts, jit=True, compiler="shell", jit_options={
                    "flags": ["-O1"], "verbose": False, "directory": self.jit_dir + os.sep}))
                self.compiled = True
            except Exception as exc:  # no working C compiler: CasADi's virtual machine
                warnings.warn(f"JIT failed, using the CasADi VM: {exc}", stacklevel=2)
            finally:
                os.chdir(cwd)
        if not self.compiled:
            self.solver = ca.nlpsol("S", "ipopt", nlp, opts)
        self.build_time = time.perf_counter() - t0

    def close(self) -> None:
        """Free the solver and remove its compiled code."""
        self.solver = None  # frees the compiled code before its directory goes
        if self.jit_dir:
            shutil.rmtree(self.jit_dir, ignore_errors=True)

    def bounds(self, case):
        """``(lbx, ubx, lbg, ubg, p)`` of ``case`` (scaled variables; ``p`` the disc centre or empty)."""
        M = len(self.t)
        lbx, ubx = -np.inf * np.ones(self.d), np.inf * np.ones(self.d)
        if case["thrust"] == "fixed":
            lbx[0] = ubx[0] = case["thrust_value"] / SCALE_THRUST
        else:
            lbx[0], ubx[0] = case["thrust_range"][0] / SCALE_THRUST, case["thrust_range"][1] / SCALE_THRUST
        tgt = np.asarray(case["target"], dtype=float)
        par = np.zeros(0)
        if self.kind == "obstacle":
            ob = case["obstacle"]
            par = np.asarray(ob["center"], dtype=float)
            lbg, ubg = np.r_[tgt, ob["radius"] ** 2 * np.ones(M)], np.r_[tgt, np.inf * np.ones(M)]
        elif self.kind == "minimax":  # rudder coefficients boxed to +-1 rad (far outside every plan here)
            lbx[1:], ubx[1:] = -1.0 / SCALE_RUDDER, 1.0 / SCALE_RUDDER
            lbx, ubx = np.r_[lbx, 0.0], np.r_[ubx, np.inf]
            lbg, ubg = np.r_[tgt, -np.inf * np.ones(M), np.zeros(M)], np.r_[tgt, np.zeros(M), np.inf * np.ones(M)]
        else:
            b = np.inf if case["bound"] is None else case["bound"]
            lbg, ubg = np.r_[tgt, -b * np.ones(M)], np.r_[tgt, b * np.ones(M)]
        return lbx, ubx, lbg, ubg, par

    def clip_start(self, case, lam) -> np.ndarray:
        """A start ``lam (d,)`` with its thrust set to the fixed value or clipped into the range."""
        lam = np.array(lam, dtype=float)
        if case["thrust"] == "fixed":
            lam[0] = case["thrust_value"]
        else:
            lam[0] = np.clip(lam[0], *case["thrust_range"])
        return lam

    def solve(self, case, starts) -> dict:
        """IPOPT from each ``(origin, lam (d,))`` of ``starts`` (the same start twice runs once); returns
        ``dict(runs=[...], best=run or None, constraints=M)``, ``best`` the feasible run of least energy
        (minimax: of least max |delta|)."""
        lbx, ubx, lbg, ubg, par = self.bounds(case)
        runs, seen = [], []
        for origin, s in starts:
            s = self.clip_start(case, s)
            if any(np.array_equal(s, q) for q in seen):  # the same start twice (e.g. two nested cases' plan)
                continue
            seen.append(s)
            t0 = time.perf_counter()
            x0 = s / self.scale
            if self.extra:  # minimax: s starts at the start's max |delta| (+1 %: strictly feasible)
                x0 = np.r_[x0, 1.01 * np.abs(self.Phi @ s).max() + 1e-3]
            sol = self.solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=par)
            wall = time.perf_counter() - t0
            st = self.solver.stats()
            lam = np.asarray(sol["x"]).ravel()[:self.d] * self.scale
            g = np.asarray(sol["g"]).ravel()
            end_err = float(np.abs(g[:3] - lbg[:3]).max())
            rec = dict(origin=origin, start=s.tolist(), lam=lam.tolist(), energy=float(0.5 * lam @ self.Q @ lam),
                       status=st["return_status"], success=bool(st["success"]), iterations=int(st["iter_count"]),
                       wall_time=wall, endpoint_error=end_err, thrust=float(lam[0]))
            rec["max_abs_delta"] = self.basis.controls(torch.as_tensor(lam).view(1, -1),
                                                       torch.as_tensor(self.t))[0, :, 1].abs().max().item()
            ok = rec["success"] and np.isfinite(end_err) and end_err <= END_TOL
            if self.kind == "obstacle":
                rec["min_clearance"] = self.clearance(case, lam)
                ok = ok and rec["min_clearance"] >= -CLEAR_TOL
            elif case["bound"] is not None:
                ok = ok and rec["max_abs_delta"] <= case["bound"] + BOUND_TOL
            rec["feasible"] = bool(ok)
            runs.append(rec)
        feas = [r for r in runs if r["feasible"]]
        objective = (lambda r: r["max_abs_delta"]) if self.kind == "minimax" else (lambda r: r["energy"])
        return dict(runs=runs, best=min(feas, key=objective) if feas else None, constraints=len(self.t))

    def clearance(self, case, lam) -> float:
        """Least distance [m] of the Hermite route of ``lam (d,)`` on the 1 s grid to the case's disc edge."""
        P = np.asarray(self.route_fine(np.asarray(lam) / self.scale))
        return float(np.sqrt(((P.T - np.asarray(case["obstacle"]["center"])) ** 2).sum(1)).min()
                     - case["obstacle"]["radius"])


def ipopt_summary(res, case) -> dict:
    """The ``ipopt`` fields of a result row from :meth:`Oracle.solve`'s result: verdict, starts, statuses,
    wall time, the runs and, when a start was feasible, the best plan and its torch check (``check``,
    :func:`~torchplan.studies.constraint_cases.verify`)."""
    runs, best = res["runs"], res["best"]
    out = dict(verdict="feasible" if best else "not found", starts=len(runs),
               starts_feasible=sum(r["feasible"] for r in runs), statuses=sorted({r["status"] for r in runs}),
               wall_time=sum(r["wall_time"] for r in runs), runs=runs)
    if best:
        out.update(energy=best["energy"], max_abs_delta=best["max_abs_delta"], thrust=best["thrust"],
                   status=best["status"], lam=best["lam"], best_origin=best["origin"], iterations=best["iterations"])
        out["check"] = verify(case, best["lam"])  # torch rollout of IPOPT's plan
    return out
