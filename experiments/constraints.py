"""A feasibility oracle for bounded rudders and obstacles: CasADi + IPOPT on the planner's discrete problem.

For a ship problem (variant, basis, thrust, bound or obstacle) IPOPT solves::

    min_lam  1/2 lam^T Q lam                         (rudder energy, Q = basis.gram((0, 1), T))
    s.t.     h(x_N(lam)) = y_d                        (end point, the planner's RK4 3/8 map)
             -b <= delta(t_k) <= b,  t_k = 0, 1, .., T s   (rudder bound: linear in lam)
             |p(t_k) - c| >= r,      t_k = 0, 1, .., T s   (obstacle: route outside the disc)
             Gamma = 300 kN  or  100 kN <= Gamma <= 1.5 MN   (thrust fixed / free)

with the *same* end-point map as the planner (``experiments/_casadi.py``: the
ship's ``rhs`` on CasADi symbols, the torch basis at the RK4 stage times, the
3/8-rule RK4 on torchdiffeq's grid, single shooting).  The route between the
RK4 nodes (dt = 5 s) is the cubic Hermite interpolant of the node states and
their derivatives ``x' = F(x, u)`` (exact to O(dt^4)), sampled on the 1 s grid.
Variables are scaled (``Gamma / 1e5``, rudder coefficients / 0.1).  The
problem is non-convex: IPOPT runs from several starts (the paper's ``lam0``
embedded in the basis, random starts from a fixed seed, and the best plans of
the nested cases -- a looser bound, fixed thrust, a smaller basis -- which are
feasible points of the case at hand when they are feasible there).  A start
counts as *feasible* when IPOPT reports success, the end point is met to 1e-6
and the rudder (or clearance) constraint holds on the 1 s grid to 1e-7 rad
(1e-6 m).  "not found" means no start succeeded: IPOPT is a local solver, so
that is evidence of infeasibility in the basis, not a proof.

Every row of the result tables has a case (``case``), IPOPT's verdict
(``ipopt``) and a ``torchplan`` sub-dict filled by :func:`torchplan_case`
(``None`` until that is implemented).

Commands (``PYTHONPATH=$PWD OMP_NUM_THREADS=1 nice python experiments/constraints.py ...``):

    table       the paper case: variants x bounds x thrust x bases -> results/constraints_oracle.json
    mc          random targets (studies/sampling.py), son-nomoto, bound 0.1 rad, thrust free
                -> results/constraints_oracle_mc[_h<K>].json
    obstacles   discs on the straight start-target segment, son-nomoto, paper case
                -> results/constraints_oracle_obstacles[_h<K>].json
    check       the CasADi model against torchplan's rollouts -> results/constraints_oracle_checks.json
    minimax     add the smallest reachable max |delta| per case to results/constraints_oracle.json (run by table)
    torchplan   fill the ``torchplan`` sub-dicts of the result files with :func:`torchplan_case`
                (``--step priority``: the priority rule's runs, ``PRIORITY_RUNS``, into new files
                results/<group>_priority.json; the oracle's files are not touched)
    choices     the planner's ways of imposing the constraints on the mc and obstacle cases
                (saturation vs ControlBound rows, rows stacked from the start or after convergence)
                -> results/constraints_choices.json
    figures     docs/figures/constraints_rudder.png, constraints_obstacles.png, constraints_torchplan.png
    doc PATH    replace the <!-- BEGIN name --> ... <!-- END name --> blocks of PATH by tables
"""
from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time

import numpy as np
import torch

from _casadi import casadi_route, hermite_matrices
import _common
from _common import RESULTS, pyplot, save_figure, setup, write_json
import torchplan as tp
from torchplan.ship.problem import PAPER, paper_problem
from torchplan.studies.summary import percentile, wilson_interval

VARIANTS = ("paper", "son-nomoto")
BOUNDS = (0.175, 0.1, 0.06)
THRUSTS = ("fixed", "free")
BASES = ("paper", 2, 4)  # "paper": the paper's basis (d = 5); K: ShipBasis(harmonics=K), d = 2 + 2K
FIXED_THRUST = PAPER["lam0"][0]  # 300 kN
THRUST_RANGE = (1e5, 1.5e6)
GRID = 1.0  # [s] spacing of the constraint grid
SCALE_THRUST, SCALE_RUDDER = 1e5, 0.1
MINIMAX_REG = 1e-4  # weight of the rudder energy added to the minimax objective
END_TOL, BOUND_TOL, CLEAR_TOL = 1e-6, 1e-7, 1e-6  # feasibility: end point [m, rad], rudder [rad], clearance [m]


# --------------------------------------------------------------------------- cases

def make_case(kind, *, variant="son-nomoto", basis="paper", thrust="free", bound=None, target=PAPER["target"],
              obstacle=None, index=None, dt=5.0):
    """A JSON-safe case: ``kind`` "bound" (paper case table), "mc" (random target) or "obstacle".

    ``basis``: ``"paper"`` or a number of rudder harmonics; ``thrust``: ``"fixed"`` (300 kN) or
    ``"free"`` (in ``THRUST_RANGE``); ``bound`` [rad] or None; ``obstacle``: ``dict(center=(n, e),
    radius=r)`` [m] or None.  Start, horizon: the paper case's.
    """
    return dict(kind=kind, variant=variant, basis=basis, thrust=thrust,
                thrust_value=FIXED_THRUST if thrust == "fixed" else None,
                thrust_range=list(THRUST_RANGE) if thrust == "free" else None,
                bound=bound, obstacle=obstacle, index=index, target=[float(v) for v in target],
                x0=list(PAPER["x0"]), T=PAPER["T"], dt=dt, grid=GRID)


def table_cases(dt=5.0):
    """The paper-case table: variants x bounds x thrust x bases (36 cases)."""
    return [make_case("bound", variant=v, basis=b, thrust=th, bound=bd, dt=dt)
            for v in VARIANTS for th in THRUSTS for b in BASES for bd in BOUNDS]


def mc_cases(n, *, basis="paper", seed=0, bound=0.1, dt=5.0, thrust="free"):
    """``n`` random targets of the Monte Carlo distribution (``SamplerConfig()``, ``seed``), son-nomoto."""
    from torchplan.studies.sampling import SamplerConfig, sample_problems

    ps = sample_problems(SamplerConfig(), seed, np.arange(n))
    return [make_case("mc", variant="son-nomoto", basis=basis, thrust=thrust, bound=bound, target=ps.target[i],
                      index=int(ps.problem_id[i]), dt=dt) for i in range(n)]


def obstacle_cases(n, *, basis="paper", thrust="free", seed=13, dt=5.0):
    """``n`` discs centred at a random fraction 0.3-0.7 of the straight start-target segment, radius 50-150 m."""
    rng = np.random.default_rng(seed)
    p0, p1 = np.asarray(PAPER["x0"][:2]), np.asarray(PAPER["target"][:2])
    out = []
    for i in range(n):
        f, r = rng.uniform(0.3, 0.7), rng.uniform(50.0, 150.0)
        c = p0 + f * (p1 - p0)
        out.append(make_case("obstacle", variant="son-nomoto", basis=basis, thrust=thrust, index=i, dt=dt,
                             obstacle=dict(center=[float(c[0]), float(c[1])], radius=float(r), fraction=float(f))))
    return out


def problem_of(case):
    """The :class:`~torchplan.ship.problem.ShipProblem` of a case (paper ``lam0`` embedded in its basis)."""
    return paper_problem(case["variant"], target=tuple(case["target"]),
                         harmonics=None if case["basis"] == "paper" else int(case["basis"]))


def convert_lam(lam, src, dst):
    """Coefficients in basis ``src`` as coefficients in the larger basis ``dst`` (same controls)."""
    lam = np.asarray(lam, dtype=float)
    if src == dst:
        return lam
    if src == "paper":
        return problem_of(make_case("bound", basis=dst)).basis.embed(torch.as_tensor(lam)).numpy()
    if dst == "paper" or int(dst) < int(src):
        raise ValueError(f"dst: basis {dst!r} does not contain basis {src!r}")
    return np.r_[lam, np.zeros(2 * (int(dst) - int(src)))]


# --------------------------------------------------------------------------- verification (torch, independent of CasADi)

def fine_times(case):
    return torch.arange(0.0, case["T"] + 1e-9, case["grid"], dtype=torch.float64)


def verify(case, lam) -> dict:
    """Check a plan ``lam (d,)`` with torchplan's own rollout (any solver's plan: IPOPT's or the planner's).

    Returns end-point error (max abs, RK4 dt of the case), max |delta| on the 1 s grid and on a
    0.1 s grid, thrust, rudder energy, and for obstacles the minimum distance of the route
    to the disc edge (torch rollout at dt = 1 s, nodes on the 1 s grid).
    """
    prob = problem_of(case)
    ship, basis, T = prob.system, prob.basis, case["T"]
    L = torch.as_tensor(np.asarray(lam, dtype=float)).view(1, -1)
    x0 = torch.tensor([case["x0"]], dtype=torch.float64)
    y = tp.endpoint_map(ship, basis, x0, L, T, integrator=tp.Integrator(step_size=case["dt"]))[0]
    e = (y - torch.tensor(case["target"], dtype=torch.float64)).abs().max().item()
    t = fine_times(case)
    delta = basis.controls(L, t)[0, :, 1]
    tt = torch.linspace(0.0, T, int(round(T / 0.1)) + 1, dtype=torch.float64)
    Q = basis.gram((0.0, 1.0), T)
    out = dict(endpoint_error=e, max_abs_delta=delta.abs().max().item(),
               max_abs_delta_fine=basis.controls(L, tt)[0, :, 1].abs().max().item(),
               thrust=float(L[0, 0]), energy=float(0.5 * L[0] @ Q @ L[0]))
    if case.get("obstacle"):
        tr = tp.rollout(ship, basis, x0, L, T, integrator=tp.Integrator(step_size=case["grid"]), times=t)
        p = tr.x[0, :, :2].numpy()
        c, r = np.asarray(case["obstacle"]["center"]), case["obstacle"]["radius"]
        out["min_clearance"] = float(np.linalg.norm(p - c, axis=1).min() - r)
    return out


# --------------------------------------------------------------------------- the IPOPT oracle

class Oracle:
    """One IPOPT solver per (variant, basis, constraint kind); target, bound, thrust and disc are
    bounds or parameters of the NLP, so one solver serves every case of its kind."""

    def __init__(self, variant, basis, kind, *, dt=5.0, max_iter=300, jit=True):
        import casadi as ca

        self.case0 = make_case(kind, variant=variant, basis=basis, dt=dt)
        prob = problem_of(self.case0)
        ship, self.basis, T = prob.system, prob.basis, PAPER["T"]
        self.kind, self.d = kind, self.basis.d
        self.scale = np.array([SCALE_THRUST] + [SCALE_RUDDER] * (self.d - 1))
        lam, X, Xdot = casadi_route(ship, self.basis, PAPER["x0"], T, dt)
        z = ca.MX.sym("z", self.d)
        route = ca.Function("route", [lam], [X, Xdot])
        Xz, Xdz = route(z * ca.DM(self.scale))
        L = z * ca.DM(self.scale)
        self.Q = self.basis.gram((0.0, 1.0), T).numpy()
        f = 0.5 * ca.mtimes([L.T, ca.DM(self.Q), L])
        self.t = fine_times(self.case0).numpy()
        p = ca.MX.sym("p", 0)
        x = z
        self.extra = 0
        if kind == "obstacle":
            h = np.diff(np.r_[np.arange(0.0, T, dt), T])
            sub = int(round(dt / GRID))
            A, B, s = hermite_matrices(h, sub)
            if sub * GRID != dt or np.abs(s - self.t).max() > 1e-9:
                raise ValueError(f"dt: must be a multiple of the {GRID} s grid, got {dt}")
            from scipy.sparse import csc_matrix  # A, B have 2 non-zeros per column: keep them sparse

            P = ca.mtimes(Xz[:2, :], ca.DM(csc_matrix(A))) + ca.mtimes(Xdz[:2, :], ca.DM(csc_matrix(B)))  # (2, M) on the 1 s grid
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
        self.compiled, self.jit_dir = False, None
        t0 = time.perf_counter()
        if jit:
            self.jit_dir = tempfile.mkdtemp(prefix="constraints_oracle_")
            cwd = os.getcwd()
            try:
                os.chdir(self.jit_dir)  # CasADi writes its jit_tmp*.c sources to the working directory
                self.solver = ca.nlpsol("S", "ipopt", {"x": x, "f": f, "g": g, "p": p},
                                        dict(opts, jit=True, compiler="shell",
                                             jit_options={"flags": ["-O1"], "verbose": False,
                                                          "directory": self.jit_dir + os.sep}))
                self.compiled = True
            except Exception as exc:  # no working C compiler: CasADi's virtual machine
                print("JIT failed, using the CasADi VM:", exc, file=sys.stderr)
            finally:
                os.chdir(cwd)
        if not self.compiled:
            self.solver = ca.nlpsol("S", "ipopt", {"x": x, "f": f, "g": g, "p": p}, opts)
        self.build_time = time.perf_counter() - t0

    def close(self):
        self.solver = None  # frees the compiled code before its directory goes
        if self.jit_dir:
            shutil.rmtree(self.jit_dir, ignore_errors=True)

    def _bounds(self, case):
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

    def clip_start(self, case, lam):
        lam = np.array(lam, dtype=float)
        if case["thrust"] == "fixed":
            lam[0] = case["thrust_value"]
        else:
            lam[0] = np.clip(lam[0], *case["thrust_range"])
        return lam

    def solve(self, case, starts):
        """IPOPT from each ``(origin, lam)`` of ``starts``; returns ``dict(runs=[...], best=run or None)``."""
        lbx, ubx, lbg, ubg, par = self._bounds(case)
        M = len(self.t)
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
                P = np.asarray(self.route_fine(lam / self.scale))
                rec["min_clearance"] = float(np.sqrt(((P.T - par) ** 2).sum(1)).min() - case["obstacle"]["radius"])
                ok = ok and rec["min_clearance"] >= -CLEAR_TOL
            elif case["bound"] is not None:
                ok = ok and rec["max_abs_delta"] <= case["bound"] + BOUND_TOL
            rec["feasible"] = bool(ok)
            runs.append(rec)
        feas = [r for r in runs if r["feasible"]]
        objective = (lambda r: r["max_abs_delta"]) if self.kind == "minimax" else (lambda r: r["energy"])
        best = min(feas, key=objective) if feas else None
        return dict(runs=runs, best=best, constraints=M)


def ipopt_summary(res, case):
    """The ``ipopt`` fields of a table row from :meth:`Oracle.solve`'s result."""
    runs, best = res["runs"], res["best"]
    out = dict(verdict="feasible" if best else "not found", starts=len(runs),
               starts_feasible=sum(r["feasible"] for r in runs), statuses=sorted({r["status"] for r in runs}),
               wall_time=sum(r["wall_time"] for r in runs), runs=runs)
    if best:
        out.update(energy=best["energy"], max_abs_delta=best["max_abs_delta"], thrust=best["thrust"],
                   status=best["status"], lam=best["lam"], best_origin=best["origin"], iterations=best["iterations"])
        out["check"] = verify(case, best["lam"])  # torch rollout of IPOPT's plan
    return out


def random_starts(case, d, rng, k):
    """``k`` random starts: thrust uniform in the range (or the fixed value), rudder coefficients N(0, 0.05^2) rad."""
    out = []
    for _ in range(k):
        th = FIXED_THRUST if case["thrust"] == "fixed" else rng.uniform(*THRUST_RANGE)
        out.append(("random", np.r_[th, 0.05 * rng.standard_normal(d - 1)]))
    return out


def lam0_of(case):
    return problem_of(case).initial_lam().numpy()


# --------------------------------------------------------------------------- the torchplan side

#: the planner runs of every case: (method, mode, refine); the first fills the tables' torchplan columns
TORCHPLAN_RUNS = (("saturation", "priority", 100), ("saturation", "single", 0), ("constraint", "priority", 100),
                  ("constraint", "single", 0))


#: the planner runs of ``torchplan --step priority`` (label, bound method, rule): the priority rule before the
#: active-rows change (the committed result files; ``"priority"`` now runs the changed rule), the rule with the
#: change (``experiments/_priority_rows.py``, the same as ``PriorityStep`` now), and the changed rule with its
#: option that lets the energy move a freed thrust (``secondary_free``, ``reg`` 0.01); no refinement (it follows
#: the adaptive rule only)
PRIORITY_RUNS = (("saturation/priority", "saturation", "priority"),
                 ("constraint/priority", "constraint", "priority"),
                 ("saturation/priority-rows", "saturation", "rows"),
                 ("constraint/priority-rows", "constraint", "rows"),
                 ("saturation/priority-rows-free", "saturation", "rows-free"))
#: the result files of ``torchplan --step priority``: ``<source group>_priority``
STEP_SUFFIX = "_priority"


def priority_rule(kind):
    """The rule of a :data:`PRIORITY_RUNS` entry."""
    if kind == "priority":
        return "priority"
    from _priority_rows import PriorityActiveRows

    if kind == "rows":
        return PriorityActiveRows()
    if kind == "rows-free":
        return PriorityActiveRows(secondary_free=True, reg=0.01)
    raise ValueError(kind)


def torchplan_case(case) -> dict:
    """torchplan's plan for ``case``: the first of :data:`TORCHPLAN_RUNS` (see :func:`torchplan_rows`)."""
    return torchplan_rows([case])[0]


def torchplan_rows(cases, runs=TORCHPLAN_RUNS[:1]) -> list[dict]:
    """The planner on ``cases`` (batched per system and basis, ``experiments/_constraints_planner.py``):
    from the paper's ``lam0`` embedded in the case's basis, adaptive step; one dict per case with the
    first run's fields at the top level and every run under ``runs["method/mode"]``."""
    from _constraints_planner import torchplan_cases

    per_run = {}
    for method, mode, refine in runs:
        per_run[f"{method}/{mode}"] = torchplan_cases(cases, method=method, mode=mode, refine=refine)
    out = []
    for k in range(len(cases)):
        first = dict(per_run[f"{runs[0][0]}/{runs[0][1]}"][k])
        first["runs"] = {name: rows[k] for name, rows in per_run.items()}
        out.append(first)
    return out


def run_torchplan(case):
    try:
        return torchplan_case(case)
    except NotImplementedError:
        return None


# --------------------------------------------------------------------------- commands

def basis_tag(b):
    return "paper basis" if b == "paper" else f"{b} harmonics"


def cmd_table(args):
    cases = table_cases(args.dt)
    if args.variants:
        cases = [c for c in cases if c["variant"] in args.variants]
    oracles, best, rows = {}, {}, []
    t_all = time.perf_counter()
    for i, case in enumerate(cases):
        key = (case["variant"], case["basis"])
        if key not in oracles:
            oracles[key] = Oracle(case["variant"], case["basis"], "bound", dt=args.dt, max_iter=args.max_iter, jit=args.jit)
        orc = oracles[key]
        rng = np.random.default_rng([args.seed, i])
        starts = [("lam0", lam0_of(case))] + random_starts(case, orc.d, rng, args.starts)
        v, th, b, bd = case["variant"], case["thrust"], case["basis"], case["bound"]
        looser = min((x for x in BOUNDS if x > bd), default=None)
        for origin, k in (("looser bound", (v, th, b, looser) if looser else None),
                          ("fixed thrust", (v, "fixed", b, bd) if th == "free" else None),
                          ("smaller basis", (v, th, BASES[BASES.index(b) - 1], bd) if b != "paper" else None)):
            if k is not None and k in best:
                starts.append((origin, convert_lam(best[k][0], best[k][1], b)))
        res = orc.solve(case, starts)
        if res["best"]:
            best[(v, th, b, bd)] = (res["best"]["lam"], b)
        row = dict(case=case, ipopt=ipopt_summary(res, case), torchplan=run_torchplan(case) if args.torchplan else None)
        rows.append(row)
        ip = row["ipopt"]
        print(f"{v:10s} {basis_tag(b):12s} thrust {th:5s} bound {bd:5.3f}: {ip['verdict']:9s} "
              f"{ip['starts_feasible']}/{ip['starts']} E={ip.get('energy', float('nan')):.5g} "
              f"max|d|={ip.get('max_abs_delta', float('nan')):.4f} G={ip.get('thrust', float('nan')):.4g} "
              f"{ip['wall_time']:.1f} s", flush=True)
        write_json("constraints_oracle", dict(meta=meta(args, oracles, time.perf_counter() - t_all), rows=rows))
    for o in oracles.values():
        o.close()
    add_minimax(args)


def add_minimax(args):
    """The smallest max |delta| on the 1 s grid that reaches the target, per (variant, thrust, basis)
    (IPOPT on ``min s s.t. end point, |delta(t_k)| <= s``), added to every row of constraints_oracle.json
    as ``ipopt.minimax``: a bound below it is infeasible at that local solution."""
    data = load("constraints_oracle")
    rows, t0 = data["rows"], time.perf_counter()
    done = {}
    for v in args.variants or VARIANTS[::-1]:
        for b in BASES:
            group = [r for r in rows if r["case"]["variant"] == v and r["case"]["basis"] == b]
            if not group:
                continue
            orc = Oracle(v, b, "minimax", dt=args.dt, max_iter=args.max_iter, jit=args.jit)
            for th in args.thrusts or THRUSTS:
                case = dict(next(r["case"] for r in group if r["case"]["thrust"] == th), bound=None, kind="minimax")
                rng = np.random.default_rng([args.seed, 7, VARIANTS.index(v), BASES.index(b), THRUSTS.index(th)])
                starts = [("lam0", lam0_of(case))] + random_starts(case, orc.d, rng, args.starts)
                starts += [("bound case", np.asarray(r["ipopt"]["lam"])) for r in group
                           if r["case"]["thrust"] == th and r["ipopt"]["verdict"] == "feasible"]
                for origin, key in (("fixed thrust", (v, b, "fixed") if th == "free" else None),
                                    ("smaller basis", (v, BASES[BASES.index(b) - 1], th) if b != "paper" else None)):
                    if key in done and done[key]["best"]:
                        starts.append((origin, convert_lam(done[key]["best"]["lam"], key[1], b)))
                res = orc.solve(case, starts)
                done[(v, b, th)] = res
                best = res["best"]
                mm = dict(value=best["max_abs_delta"] if best else None, thrust=best["thrust"] if best else None,
                          energy=best["energy"] if best else None, lam=best["lam"] if best else None,
                          status=best["status"] if best else None, starts=len(res["runs"]),
                          starts_succeeded=sum(r["feasible"] for r in res["runs"]),
                          wall_time=sum(r["wall_time"] for r in res["runs"]),
                          runs=[{k: r[k] for k in ("origin", "status", "max_abs_delta", "thrust", "endpoint_error", "wall_time")}
                                for r in res["runs"]])
                for r in group:
                    if r["case"]["thrust"] == th:
                        r["ipopt"]["minimax"] = mm
                write_json("constraints_oracle", data)
                print(f"minimax {v:10s} {basis_tag(b):12s} thrust {th:5s}: smallest max|d| {fmt(mm['value'], '.4f')} "
                      f"(thrust {fmt(mm['thrust'], '.4g')}, {mm['starts_succeeded']}/{mm['starts']} starts) {mm['wall_time']:.1f} s", flush=True)
            orc.close()
    data["meta"]["minimax_wall_time"] = time.perf_counter() - t0
    write_json("constraints_oracle", data)


def meta(args, oracles, wall):
    return dict(dt=args.dt, grid=GRID, max_iter=args.max_iter, random_starts=args.starts, seed=args.seed,
                fixed_thrust=FIXED_THRUST, thrust_range=list(THRUST_RANGE), scale=[SCALE_THRUST, SCALE_RUDDER],
                tolerances=dict(endpoint=END_TOL, bound=BOUND_TOL, clearance=CLEAR_TOL),
                jit={f"{k[0]}/{k[1]}": o.compiled for k, o in oracles.items()},
                build_time={f"{k[0]}/{k[1]}": o.build_time for k, o in oracles.items()}, wall_time=wall,
                casadi=__import__("casadi").__version__)


def cmd_mc(args):
    basis = "paper" if args.basis == "paper" else int(args.basis)
    cases = mc_cases(args.n, basis=basis, seed=args.seed, bound=args.bound, dt=args.dt, thrust=args.thrust)
    orc = Oracle("son-nomoto", basis, "bound", dt=args.dt, max_iter=args.max_iter, jit=args.jit)
    name = "constraints_oracle_mc" + ("" if basis == "paper" else f"_h{basis}") + ("" if args.thrust == "free" else "_fixed")
    rows, t_all = [], time.perf_counter()
    for case in cases:
        rng = np.random.default_rng([args.seed, 1000 + case["index"]])
        res = orc.solve(case, [("lam0", lam0_of(case))] + random_starts(case, orc.d, rng, args.starts))
        if res["best"] is None and args.more_starts:  # none feasible: more random starts before saying "not found"
            more = orc.solve(case, random_starts(case, orc.d, rng, args.more_starts))
            res = dict(runs=res["runs"] + more["runs"], best=more["best"], constraints=res["constraints"])
        rows.append(dict(case=case, ipopt=ipopt_summary(res, case), torchplan=run_torchplan(case) if args.torchplan else None))
        ip = rows[-1]["ipopt"]
        print(case["index"], ip["verdict"], f"{ip['starts_feasible']}/{ip['starts']}", f"E={ip.get('energy', float('nan')):.4g}",
              f"{ip['wall_time']:.1f} s", flush=True)
        if len(rows) % 10 == 0 or len(rows) == len(cases):
            write_json(name, dict(meta=dict(meta(args, {("son-nomoto", basis): orc}, time.perf_counter() - t_all),
                                            sampler="SamplerConfig()", sampler_seed=args.seed, bound=args.bound,
                                            variant="son-nomoto", basis=basis, thrust=args.thrust), rows=rows))
    orc.close()


def cmd_obstacles(args):
    basis = "paper" if args.basis == "paper" else int(args.basis)
    cases = obstacle_cases(args.n, basis=basis, thrust=args.thrust, seed=args.seed, dt=args.dt)
    lo, hi = args.ids if args.ids else (0, args.n)
    cases = cases[lo:hi]
    orc = Oracle("son-nomoto", basis, "obstacle", dt=args.dt, max_iter=args.max_iter, jit=args.jit)
    name = "constraints_oracle_obstacles" + ("" if basis == "paper" else f"_h{basis}") + ("" if args.thrust == "free" else "_fixed")
    if args.ids:  # a part of the placements (merged with the other parts by the report)
        name += f"_part{lo}-{hi}"
    # the unconstrained minimum-energy plan (a disc far off the route): a start, and the route the discs are tested against
    free_case = make_case("obstacle", variant="son-nomoto", basis=basis, thrust=args.thrust, dt=args.dt,
                          obstacle=dict(center=[-1e5, -1e5], radius=1.0, fraction=None))
    rng = np.random.default_rng([args.seed, 0])
    free = orc.solve(free_case, [("lam0", lam0_of(free_case))] + random_starts(free_case, orc.d, rng, 3))
    free_lam = free["best"]["lam"] if free["best"] else None
    print("unconstrained optimum:", free["best"] and {k: free["best"][k] for k in ("energy", "thrust", "max_abs_delta")}, flush=True)
    rows, t_all = [], time.perf_counter()
    for case in cases:
        rng = np.random.default_rng([args.seed, 1000 + case["index"]])
        res = None
        clear = verify(case, free_lam)["min_clearance"] if free_lam else None
        if clear is not None and clear >= CLEAR_TOL:
            # the disc does not block the unconstrained optimum: that plan is feasible, and no feasible plan has a lower
            # energy than the unconstrained minimum, so it is the answer (no IPOPT run: started there, IPOPT can leave
            # the optimum through the barrier and end at a worse point touching the disc)
            P = np.asarray(orc.route_fine(np.asarray(free_lam) / orc.scale))
            c = np.asarray(case["obstacle"]["center"])
            rec = dict({k: free["best"][k] for k in ("lam", "energy", "status", "success", "endpoint_error", "thrust",
                                                     "max_abs_delta", "iterations")},
                       origin="unconstrained optimum (not blocking)", start=list(free_lam), wall_time=0.0, feasible=True,
                       min_clearance=float(np.sqrt(((P.T - c) ** 2).sum(1)).min() - case["obstacle"]["radius"]))
            res = dict(runs=[rec], best=rec, constraints=len(orc.t))
        if res is None or res["best"] is None:
            starts = [("lam0", lam0_of(case))] + ([("unconstrained optimum", free_lam)] if free_lam else [])
            res = orc.solve(case, starts + random_starts(case, orc.d, rng, args.starts))
        row = dict(case=case, ipopt=ipopt_summary(res, case), torchplan=run_torchplan(case) if args.torchplan else None)
        row["ipopt"]["unconstrained_clearance"] = clear
        rows.append(row)
        ip = row["ipopt"]
        print(case["index"], f"r={case['obstacle']['radius']:.0f} f={case['obstacle']['fraction']:.2f}", ip["verdict"],
              f"{ip['starts_feasible']}/{ip['starts']}", f"E={ip.get('energy', float('nan')):.4g}",
              f"free route clearance {fmt(ip['unconstrained_clearance'], '.0f')} m", f"{ip['wall_time']:.1f} s", flush=True)
        if True:  # every placement (a run cut short keeps all finished ones)
            write_json(name, dict(meta=dict(meta(args, {("son-nomoto", basis): orc}, time.perf_counter() - t_all),
                                            variant="son-nomoto", basis=basis, thrust=args.thrust, placement_seed=args.seed,
                                            fraction=[0.3, 0.7], radius=[50.0, 150.0],
                                            constraint="|p(t_k) - c| >= r on the 1 s grid, p between the 5 s RK4 nodes "
                                                       "by cubic Hermite interpolation of the node states and x'",
                                            unconstrained=free["best"]), rows=rows))
    orc.close()


def cmd_check(args):
    """Self-checks of the CasADi model against torchplan (stated tolerances; results/constraints_oracle_checks.json).

    * end point of the CasADi route = torch ``endpoint_map`` (same dt), per variant and basis, at ``lam0`` and a
      random ``lam`` (|difference| <= 1e-8 m);
    * route on the 1 s grid: the Hermite interpolant of the 5 s RK4 nodes against a torch rollout at dt = 1 s
      (|difference| <= 0.01 m; both are 4th-order accurate) and, at the nodes, against a torch rollout at dt = 5 s
      (<= 1e-8 m);
    * the linear rudder rows ``Phi lam`` = ``basis.controls`` on the 1 s grid (<= 1e-14 rad).
    """
    import casadi as ca

    rng = np.random.default_rng(0)
    out, worst = [], dict(endpoint=0.0, route_dt1=0.0, nodes=0.0, rudder=0.0)
    for v in VARIANTS:
        for b in BASES:
            case = make_case("obstacle", variant=v, basis=b, dt=args.dt)
            prob = problem_of(case)
            lam, X, Xdot = casadi_route(prob.system, prob.basis, PAPER["x0"], PAPER["T"], args.dt)
            fn = ca.Function("r", [lam], [X, Xdot])
            h = np.diff(np.r_[np.arange(0.0, PAPER["T"], args.dt), PAPER["T"]])
            A, B, _ = hermite_matrices(h, int(round(args.dt / GRID)))
            t = fine_times(case)
            x0 = torch.tensor([PAPER["x0"]], dtype=torch.float64)
            for name, L in (("lam0", lam0_of(case)), ("random", np.r_[3e5 * (1 + 0.2 * rng.standard_normal()),
                                                                      0.05 * rng.standard_normal(prob.basis.d - 1)])):
                Xn, Xd = (np.asarray(a) for a in fn(L))
                P = Xn[:2] @ A + Xd[:2] @ B
                Lt = torch.tensor([L], dtype=torch.float64)
                y = tp.endpoint_map(prob.system, prob.basis, x0, Lt, PAPER["T"], integrator=tp.Integrator(step_size=args.dt))[0].numpy()
                r1 = tp.rollout(prob.system, prob.basis, x0, Lt, PAPER["T"], integrator=tp.Integrator(step_size=GRID), times=t).x[0].numpy()
                tn = torch.as_tensor(np.r_[0.0, np.cumsum(h)])
                r5 = tp.rollout(prob.system, prob.basis, x0, Lt, PAPER["T"], integrator=tp.Integrator(step_size=args.dt), times=tn).x[0].numpy()
                Phi = prob.basis.psi(t)[:, 1, :].numpy()
                rec = dict(variant=v, basis=b, lam=name, endpoint=float(np.abs(Xn[:3, -1] - y).max()),
                           route_dt1=float(np.abs(P.T - r1[:, :2]).max()), nodes=float(np.abs(Xn.T - r5).max()),
                           rudder=float(np.abs(Phi @ L - prob.basis.controls(Lt, t)[0, :, 1].numpy()).max()))
                out.append(rec)
                for k in worst:
                    worst[k] = max(worst[k], rec[k])
                print(rec, flush=True)
    tol = dict(endpoint=1e-8, route_dt1=0.01, nodes=1e-8, rudder=1e-14)
    ok = all(worst[k] <= tol[k] for k in tol)
    write_json("constraints_oracle_checks", dict(dt=args.dt, worst=worst, tolerances=tol, passed=ok, rows=out))
    print("worst", worst, "PASSED" if ok else "FAILED")
    if not ok:
        sys.exit(1)


def result_files():
    """The oracle's result files (not the checks, not the ``--step priority`` files)."""
    return sorted(f[:-5] for f in os.listdir(RESULTS)
                  if f.startswith("constraints_oracle") and f.endswith(".json") and "checks" not in f
                  and not f[:-5].endswith(STEP_SUFFIX))


load = _common.load_result


def load_groups(prefix):
    """Result files starting with ``prefix``, the parts ``<name>_partLO-HI`` merged into ``<name>`` (rows by case index)."""
    import re

    groups = {}
    for name in result_files():
        if name.startswith(prefix):
            groups.setdefault(re.sub(r"_part\d+-\d+$", "", name), []).append(name)
    out = {}
    for base, names in sorted(groups.items()):
        parts = [load(n) for n in sorted(names, key=lambda n: (n != base, n))]
        rows = {}
        for part in parts:
            for r in part["rows"]:
                rows.setdefault(r["case"]["index"], r)
        out[base] = dict(parts[0], rows=[rows[k] for k in sorted(rows)], files=sorted(names))
    return out


IPOPT_KEYS = ("verdict", "energy", "thrust", "max_abs_delta", "status", "best_origin", "unconstrained_clearance")


def cases_as_generated(data) -> bool:
    """Whether a result group's cases are exactly what the case generators give now (so the IPOPT verdicts
    stored with them belong to the problems the planner is run on)."""
    m, cases = data["meta"], [row["case"] for row in data["rows"]]
    kind, first = cases[0]["kind"], cases[0]
    if kind == "bound":
        fresh = table_cases(m["dt"])
    elif kind == "mc":
        fresh = mc_cases(len(cases), basis=first["basis"], seed=m["sampler_seed"], bound=m["bound"], dt=m["dt"],
                         thrust=first["thrust"])
    else:
        fresh = obstacle_cases(len(cases), basis=first["basis"], thrust=first["thrust"], seed=m["placement_seed"],
                               dt=m["dt"])
    import json

    return [json.dumps(c, sort_keys=True) for c in cases] == [json.dumps(c, sort_keys=True) for c in fresh]


def cmd_torchplan_priority(args):
    """``torchplan --step priority``: the runs of :data:`PRIORITY_RUNS` on the cases of every oracle result
    group (the parts ``_partLO-HI`` merged), written to ``<group>_priority.json``; the oracle's files are not
    touched, and their IPOPT verdicts are copied (``IPOPT_KEYS``) with the case they belong to."""
    import _constraints_planner as cp

    groups = load_groups("constraints_oracle")
    for base in args.files or sorted(groups):
        data = groups[base]
        if len(data["files"]) == 1:  # one file: its rows as they are (the paper-case table has no case index to merge by)
            data = dict(load(base), files=[base])
        cases = [row["case"] for row in data["rows"]]
        t0 = time.perf_counter()
        per_run, walls = {}, {}
        for label, method, kind in PRIORITY_RUNS:
            t1 = time.perf_counter()
            per_run[label] = cp.torchplan_cases(cases, method=method, mode="priority", step=priority_rule(kind),
                                                refine=0)
            walls[label] = time.perf_counter() - t1
            counts = {}
            for r in per_run[label]:
                counts[r["status"]] = counts.get(r["status"], 0) + 1
            print(f"{base} {label}: {counts}, {walls[label]:.0f} s", flush=True)
        rows = []
        for k, row in enumerate(data["rows"]):
            ip = {key: row["ipopt"].get(key) for key in IPOPT_KEYS if key in row["ipopt"]}
            adaptive = (row.get("torchplan") or {}).get("runs", {}).get("saturation/priority")
            if adaptive:  # the committed adaptive run (priority mode, refine 100) beside it
                adaptive = {key: v for key, v in adaptive.items() if key != "lam"}
            rows.append(dict(case=row["case"], ipopt=ip, adaptive=adaptive,
                             torchplan={label: rs[k] for label, rs in per_run.items()}))
        meta = dict(source=data["files"], cases_as_generated=cases_as_generated(data),
                    runs=[list(r) for r in PRIORITY_RUNS], mode="priority", refine=0,
                    max_iter=500, dt=data["meta"].get("dt"), wall_time=walls, discretisation_tol="inf",
                    rules={label: (priority_rule(kind) if isinstance(priority_rule(kind), str)
                                   else {"class": type(priority_rule(kind)).__name__, **priority_rule(kind).spec()})
                           for label, _, kind in PRIORITY_RUNS},
                    torch=torch.__version__, total_wall_time=time.perf_counter() - t0)
        write_json(base + STEP_SUFFIX, dict(meta=meta, rows=rows))
        print(f"{base}{STEP_SUFFIX}: {len(rows)} cases, {time.perf_counter() - t0:.0f} s", flush=True)


def cmd_torchplan(args):
    """Fill the ``torchplan`` sub-dicts of existing result files (IPOPT is not rerun), all runs of
    :data:`TORCHPLAN_RUNS`, every file's cases in batches; ``--step priority``: :func:`cmd_torchplan_priority`."""
    if getattr(args, "step", "adaptive") == "priority":
        return cmd_torchplan_priority(args)
    for name in args.files or result_files():
        data = load(name)
        t0 = time.perf_counter()
        rows = torchplan_rows([row["case"] for row in data["rows"]], runs=TORCHPLAN_RUNS)
        for row, tpr in zip(data["rows"], rows):
            row["torchplan"] = tpr
        data["meta"]["torchplan_runs"] = [list(r) for r in TORCHPLAN_RUNS]
        data["meta"]["torchplan_wall_time"] = time.perf_counter() - t0
        write_json(name, data)
        print(f"{name}: {len(rows)} cases, {time.perf_counter() - t0:.0f} s", flush=True)


# --------------------------------------------------------------------------- tables and figures

def fmt(x, spec=".4g"):
    if x is None:
        return "–"
    if isinstance(x, float):
        return "–" if math.isnan(x) else format(x, spec)
    return str(x)


def tp_cells(tpr, obstacle=False):
    if not tpr:
        return ["–"] * (5 if not obstacle else 4)
    if obstacle:
        return [tpr.get("status"), fmt(tpr.get("min_clearance"), ".1f"), fmt(tpr.get("energy"), ".4g"), fmt(tpr.get("wall_time"), ".1f")]
    return [tpr.get("status"), fmt(tpr.get("max_abs_delta"), ".4f"), fmt(tpr.get("energy"), ".4g"),
            fmt(tpr.get("thrust"), ".4g"), fmt(tpr.get("wall_time"), ".1f")]


def section_table():
    data = load("constraints_oracle")
    if not data:
        return
    m = data["meta"]
    print(f"RK4 3/8, dt = {m['dt']} s, T = {PAPER['T']:g} s; bound on the {m['grid']:g} s grid; IPOPT max_iter {m['max_iter']}, "
          f"starts: lam0 + {m['random_starts']} random (seed {m['seed']}) + the nested cases' plans; "
          f"CasADi {m['casadi']}; all {len(data['rows'])} cases took {m['wall_time']:.0f} s of wall time "
          f"(`experiments/results/constraints_oracle.json`).\n")
    print("| variant | bound [rad] | thrust | basis | IPOPT | feasible starts | energy | max abs delta [rad] | bound active | "
          "thrust [N] | IPOPT status (best) | IPOPT wall [s] | smallest max abs delta [rad] (at thrust [N]) | "
          "torchplan status | max abs delta | energy | thrust [N] | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in data["rows"]:
        c, ip = r["case"], r["ipopt"]
        th = "300 kN" if c["thrust"] == "fixed" else "0.1-1.5 MN"
        status = ip.get("status") or ", ".join(ip["statuses"])
        active = "–" if ip["verdict"] != "feasible" else ("yes" if ip["max_abs_delta"] >= c["bound"] - 1e-6 else "no")
        mm = ip.get("minimax") or {}
        mms = "–" if mm.get("value") is None else f"{mm['value']:.4f} ({mm['thrust']:.3g})"
        cells = [c["variant"], f"{c['bound']:g}", th, basis_tag(c["basis"]), f"**{ip['verdict']}**",
                 f"{ip['starts_feasible']}/{ip['starts']}", fmt(ip.get("energy"), ".4g"), fmt(ip.get("max_abs_delta"), ".4f"),
                 active, fmt(ip.get("thrust"), ".4g"), status, f"{ip['wall_time']:.1f}", mms] + tp_cells(r.get("torchplan"))
        print("| " + " | ".join(str(x) for x in cells) + " |")


def section_mc():
    names = [n for n in result_files() if n.startswith("constraints_oracle_mc")]
    if not names:
        return
    print("| basis | thrust | problems | IPOPT feasible | bound active at the optimum | max abs delta median / max [rad] | thrust at 1.5 MN "
          "| energy median | energy 90 % | IPOPT wall per problem median / max [s] "
          "| torchplan converged within the bound (where IPOPT feasible) | energy ratio torchplan / IPOPT median / max (problem) "
          "| torchplan plans > 10 % above IPOPT |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        data = load(name)
        R, m = data["rows"], data["meta"]
        feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
        E = np.array([r["ipopt"]["energy"] for r in feas])
        at_max = sum(abs(r["ipopt"]["thrust"] - THRUST_RANGE[1]) < 1.0 for r in feas)
        wt = np.array([r["ipopt"]["wall_time"] for r in R])
        tp_ok, ratio, above = "–", "–", "–"
        with_tp = [r for r in feas if r.get("torchplan")]
        if with_tp:
            good = [r for r in with_tp if r["torchplan"].get("status") == "converged"
                    and r["torchplan"]["max_abs_delta"] <= r["case"]["bound"] + 1e-9]
            tp_ok = f"{len(good)}/{len(with_tp)}"
            if good:
                rat = np.array([r["torchplan"]["energy"] / r["ipopt"]["energy"] for r in good])
                worst = good[int(rat.argmax())]["case"]["index"]
                ratio = f"{np.median(rat):.3f} / {rat.max():.1f} (problem {worst})"
                above = f"{int((rat > 1.1).sum())} of {len(good)}"
        dmax = np.array([r["ipopt"]["max_abs_delta"] for r in feas])
        active = sum(r["ipopt"]["max_abs_delta"] >= r["case"]["bound"] - 1e-6 for r in feas)
        dcell = f"{np.median(dmax):.4f} / {dmax.max():.4f}" if dmax.size else "–"
        print(f"| {basis_tag(m['basis'])} | {m.get('thrust', 'free')} | {len(R)} | {len(feas)}/{len(R)} | {active} | {dcell} | {at_max} | "
              f"{fmt(float(np.median(E)) if E.size else None)} | {fmt(float(np.quantile(E, 0.9)) if E.size else None)} | "
              f"{np.median(wt):.1f} / {wt.max():.1f} | {tp_ok} | {ratio} | {above} |")
    print(f"\nson-nomoto, bound {data['meta']['bound']} rad on the 1 s grid, thrust free in [0.1, 1.5] MN or fixed at 300 kN, targets of "
          f"`SamplerConfig()` (seed {data['meta']['sampler_seed']}, T = 1500 s), starts: lam0 + {data['meta']['random_starts']} random "
          f"(`experiments/results/{names[0]}.json`" + "".join(f", `{n}.json`" for n in names[1:]) + ").")


def section_obstacles():
    groups = load_groups("constraints_oracle_obstacles")
    if not groups:
        return
    print("| basis | thrust | placements | blocking the unconstrained optimum | IPOPT feasible | feasible among blocking | "
          "energy median (feasible) | energy median (blocking, feasible) | min clearance of IPOPT's plans, torch dt = 1 s [m] | IPOPT wall per placement median [s] "
          "| torchplan converged with clearance (where IPOPT feasible) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for data in groups.values():
        R, m = data["rows"], data["meta"]
        feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
        block = [r for r in R if (r["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL]
        fb = [r for r in block if r["ipopt"]["verdict"] == "feasible"]
        E = np.array([r["ipopt"]["energy"] for r in feas])
        cl = [r["ipopt"]["check"]["min_clearance"] for r in feas]
        wt = np.array([r["ipopt"]["wall_time"] for r in R])
        with_tp = [r for r in feas if r.get("torchplan")]
        tp_ok = "–"
        if with_tp:
            good = [r for r in with_tp if r["torchplan"].get("status") == "converged" and r["torchplan"]["min_clearance"] >= -1e-9]
            tp_ok = f"{len(good)}/{len(with_tp)}"
        print(f"| {basis_tag(m['basis'])} | {m['thrust']} | {len(R)} | {len(block)} | {len(feas)}/{len(R)} | {len(fb)}/{len(block)} | "
              f"{fmt(float(np.median(E)) if E.size else None)} | "
              f"{fmt(float(np.median([r['ipopt']['energy'] for r in fb])) if fb else None)} | {fmt(min(cl) if cl else None, '.3f')} | {np.median(wt):.1f} | {tp_ok} |")
    un = data["meta"].get("unconstrained") or {}
    print(f"\nson-nomoto, paper case start and target; unconstrained minimum-energy plan of the last row: energy "
          f"{fmt(un.get('energy'))}, thrust {fmt(un.get('thrust'))} N ("
          + ", ".join(f"`experiments/results/{n}.json`" for d in groups.values() for n in d["files"]) + ").")


def fig_rudder():
    data = load("constraints_oracle")
    if not data:
        return None
    plt = pyplot()
    rows = [r for r in data["rows"] if r["case"]["variant"] == "son-nomoto" and r["case"]["bound"] == 0.06]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), sharey=True)
    t = torch.linspace(0, PAPER["T"], 1501, dtype=torch.float64)
    for ax, th in zip(axes, THRUSTS):
        drawn = 0
        for r in rows:
            if r["case"]["thrust"] != th or r["ipopt"]["verdict"] != "feasible":
                continue
            drawn += 1
            basis = problem_of(r["case"]).basis
            u = basis.controls(torch.tensor([r["ipopt"]["lam"]], dtype=torch.float64), t)[0, :, 1]
            ax.plot(t.numpy(), u.numpy(), label=f"{basis_tag(r['case']['basis'])}, thrust {r['ipopt']['thrust'] / 1e6:.2f} MN")
        if not drawn:  # no feasible plan: the plans of the smallest max |delta| that reach the target
            for r in rows:
                mm = r["ipopt"].get("minimax") or {}
                if r["case"]["thrust"] == th and mm.get("lam"):
                    u = problem_of(r["case"]).basis.controls(torch.tensor([mm["lam"]], dtype=torch.float64), t)[0, :, 1]
                    ax.plot(t.numpy(), u.numpy(), "--", label=f"{basis_tag(r['case']['basis'])}: smallest max |delta| "
                            f"reaching the target, {mm['value']:.4f} rad")
                    drawn += 1
        for s in (1, -1):
            ax.axhline(s * 0.06, color="k", ls=":", lw=0.8)
        feasible_here = any(r["case"]["thrust"] == th and r["ipopt"]["verdict"] == "feasible" for r in rows)
        ax.set_title(f"son-nomoto, |delta| <= 0.06 rad, thrust {'300 kN' if th == 'fixed' else 'free in [0.1, 1.5] MN'}"
                     + ("" if feasible_here else "\nIPOPT: no feasible plan; dashed: the least peak rudder reaching the target"),
                     fontsize=9)
        ax.set_xlabel("t [s]")
        if drawn:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "IPOPT: no feasible plan found", transform=ax.transAxes, ha="center")
    axes[0].set_ylabel("delta [rad]")
    fig.tight_layout()
    return save_figure(fig, "constraints_rudder")


def fig_obstacles(name="constraints_oracle_obstacles_fixed", k=6):
    data = load_groups(name).get(name)
    if not data:
        return None
    plt = pyplot()
    R = [r for r in data["rows"] if r["ipopt"]["verdict"] == "feasible" and (r["ipopt"].get("unconstrained_clearance") or 1) < CLEAR_TOL]
    R = sorted(R, key=lambda r: r["case"]["obstacle"]["radius"])
    pick = [R[int(i)] for i in np.linspace(0, len(R) - 1, min(k, len(R)))] if R else []
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    t = fine_times(data["rows"][0]["case"])
    un = data["meta"].get("unconstrained")
    x0 = torch.tensor([PAPER["x0"]], dtype=torch.float64)

    def route(case, lam):
        prob = problem_of(case)
        tr = tp.rollout(prob.system, prob.basis, x0, torch.tensor([lam], dtype=torch.float64), PAPER["T"],
                        integrator=tp.Integrator(step_size=case["dt"]), times=t)
        return tr.x[0].numpy()

    routes = [route(r["case"], r["ipopt"]["lam"]) for r in pick]
    base = route(data["rows"][0]["case"], un["lam"]) if un else None
    tg = PAPER["target"]
    for k, ax in enumerate(axes):
        if base is not None:
            ax.plot(base[:, 1], base[:, 0], "k-", lw=1.5, label="no obstacle (min energy)")
        for i, (r, x) in enumerate(zip(pick, routes)):
            (cn, ce), rad = r["case"]["obstacle"]["center"], r["case"]["obstacle"]["radius"]
            ax.add_patch(plt.Circle((ce, cn), rad, color=f"C{i}", alpha=0.25))
            ax.plot(x[:, 1], x[:, 0], "-", color=f"C{i}", lw=1,
                    label=f"r = {rad:.0f} m at {r['case']['obstacle']['fraction']:.2f}, energy {r['ipopt']['energy']:.4f}")
        ax.plot([0, tg[1]], [0, tg[0]], "k--", lw=0.8, label="straight line")
        ax.plot(0, 0, "ko")
        ax.plot(tg[1], tg[0], "k*", ms=10)
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.set_aspect("equal")
        if k == 1 and pick:  # zoom on the discs
            c = np.array([r["case"]["obstacle"]["center"] for r in pick])
            ax.set_xlim(c[:, 1].min() - 350, c[:, 1].max() + 350)
            ax.set_ylim(c[:, 0].min() - 250, c[:, 0].max() + 250)
            ax.set_title("zoom on the discs", fontsize=9)
            ax.legend(fontsize=7, loc="best")
        else:
            ax.set_title(f"IPOPT routes around blocking discs ({basis_tag(data['meta']['basis'])}, "
                         f"thrust {data['meta']['thrust']})", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, "constraints_obstacles")


# --------------------------------------------------------------------------- planner choices
def choices_summary(cases, rows, wall):
    import _constraints_planner as cp

    ok = [cp.respects(c, r) for c, r in zip(cases, rows)]
    st: dict = {}
    for r in rows:
        st[r["status"]] = st.get(r["status"], 0) + 1
    lo, hi = wilson_interval(sum(ok), len(ok))
    return dict(n=len(ok), success=int(sum(ok)), wilson95=[lo, hi], statuses=st,
                evaluations_median=percentile([r["evaluations"] for r in rows], 50),
                evaluations_p90=percentile([r["evaluations"] for r in rows], 90), wall_time=wall)


def choices_run(cases, **kw):
    import _constraints_planner as cp

    t0 = time.perf_counter()
    rows = cp.torchplan_cases(cases, mode="single", **kw)
    return choices_summary(cases, rows, time.perf_counter() - t0)


def choices_table(data) -> str:
    """The markdown table of ``results/constraints_choices.json``."""
    rows = [("random targets, bound 0.1 rad, thrust free", "saturation (BoundedInputs)", data["mc"]["saturation"]),
            ("random targets, bound 0.1 rad, thrust free", "ControlBound rows from the start", data["mc"]["constraint/always"]),
            ("random targets, bound 0.1 rad, thrust free", "ControlBound rows after convergence", data["mc"]["constraint/after"]),
            ("200 discs on the straight route, 300 kN", "obstacle rows after convergence", data["obstacles"]["after"]),
            ("200 discs on the straight route, 300 kN", "obstacle rows from the start", data["obstacles"]["always"])]
    out = ["| cases | constraint imposed by | reached and respected | Wilson 95 % | statuses | evaluations median / p90 | wall [s] |",
           "|---|---|---|---|---|---|---|"]
    for case, how, r in rows:
        st = ", ".join(f"{k} {v}" for k, v in sorted(r["statuses"].items()))
        out.append(f"| {case} | {how} | {r['success']}/{r['n']} | {r['wilson95'][0]:.3f}-{r['wilson95'][1]:.3f} | {st} | "
                   f"{r['evaluations_median']:.0f} / {r['evaluations_p90']:.0f} | {r['wall_time']:.0f} |")
    out.append("")
    out.append("Adaptive step, single task, from the paper's lam0, dt = 5 s, max_iter 500; a case counts when the plan "
               "converged and the independent checks hold (`experiments/results/constraints_choices.json`).")
    return "\n".join(out)


def cmd_choices(args):
    """Why torchplan saturates bounded inputs and stacks obstacle rows late: the planner (adaptive step,
    single task, from the paper's ``lam0``) on the 200 random targets (son-nomoto, bound 0.1 rad, thrust
    free) with the bound by saturation (``BoundedInputs``) or by a ``ControlBound`` row stacked from the
    first iteration ("always") or after a first convergence ("after"), and on the 200 obstacle
    placements (thrust fixed at 300 kN) with the obstacle rows "always" or "after".  A case counts when
    the independent checks of ``_constraints_planner.respects`` pass."""
    import _constraints_planner as cp

    out = dict(mc=dict(), obstacles=dict())
    mc = mc_cases(200)
    out["mc"]["saturation"] = choices_run(mc, method="saturation")
    print("mc saturation", out["mc"]["saturation"], flush=True)
    for phase in ("always", "after"):
        cp.CONSTRAINT_PHASE = phase
        out["mc"][f"constraint/{phase}"] = choices_run(mc, method="constraint")
        print("mc constraint", phase, out["mc"][f"constraint/{phase}"], flush=True)
    obs = obstacle_cases(200, thrust="fixed")
    for phase in ("after", "always"):
        cp.CONSTRAINT_PHASE = phase
        out["obstacles"][phase] = choices_run(obs)
        print("obstacles", phase, out["obstacles"][phase], flush=True)
    cp.CONSTRAINT_PHASE = None
    out["setup"] = dict(step="adaptive", mode="single", dt=5.0, max_iter=500, clearance=cp.CLEARANCE,
                        mc="son-nomoto, SamplerConfig() seed 0, ids 0-199, bound 0.1 rad, thrust free",
                        obstacles="son-nomoto, paper case, seed 13, 200 discs (fraction 0.3-0.7, radius 50-150 m), "
                                  "thrust fixed at 300 kN +- 1 N")
    write_json("constraints_choices", out)



def section_choices():
    print(choices_table(_common.load_result("constraints_choices")))


def section_mc_prose():
    """The first bullet under the random-target table (``constraints_oracle_mc.json``, thrust free)."""
    data = load("constraints_oracle_mc")
    if not data:
        return
    R = data["rows"]
    feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
    active = [r for r in feas if r["ipopt"]["max_abs_delta"] >= r["case"]["bound"] - 1e-6]
    at_max = [r for r in feas if abs(r["ipopt"]["thrust"] - THRUST_RANGE[1]) < 1.0]
    rest = [r["ipopt"]["thrust"] for r in feas if abs(r["ipopt"]["thrust"] - THRUST_RANGE[1]) >= 1.0]
    dmax = np.array([r["ipopt"]["max_abs_delta"] for r in feas])
    bound = R[0]["case"]["bound"]
    origins = {}
    for r in feas:
        origins[r["ipopt"]["best_origin"]] = origins.get(r["ipopt"]["best_origin"], 0) + 1
    end = max(r["ipopt"]["check"]["endpoint_error"] for r in feas)
    over = max(r["ipopt"]["check"]["max_abs_delta_fine"] - r["ipopt"]["check"]["max_abs_delta"] for r in feas)
    words = {1: "one", 2: "two", 3: "three", 4: "four"}
    lines = [f"* **Thrust free: {len(feas)} of {len(R)} targets are feasible, and the bound binds on "
             + ("only one.**" if len(active) == 1 else f"{len(active)}.**")
             + f" At",
             f"  the minimum-energy plan the thrust sits at its {THRUST_RANGE[1] / 1e6:g} MN limit for {len(at_max)} targets."]
    if rest:
        lines.append(f"  Near targets want less: {len(rest)} plans use {min(rest) / 1e6:.2f}–{max(rest) / 1e6:.2f} MN.")
    lines.append(f"  The rudder stays small: max |δ| has a median of {np.median(dmax):.3f} rad; "
                 + ("only the one active case reaches" if len(active) == 1 else f"{len(active)} active cases reach")
                 + f" the {bound:g} rad bound.")
    for r in R:
        if r["ipopt"]["verdict"] == "feasible":
            continue
        c, ip = r["case"], r["ipopt"]
        dn, de = c["target"][0] - c["x0"][0], c["target"][1] - c["x0"][1]
        lines.append(f"  IPOPT did not reach problem {c['index']} ({dn:.0f}, {de:.0f}) m with heading "
                     f"{c['target'][2]:.2f} rad: {', '.join(f'`{x}`' for x in ip['statuses'])} from all "
                     f"{words.get(ip['starts'], ip['starts'])} starts.".replace("heading -", "heading −"))
    lines.append(f"  Of the {len(feas)} best plans, " + " and ".join(
        f"{n} came from {'`lam0`' if o == 'lam0' else 'the ' + o + ' start'}" for o, n in sorted(origins.items())) + ".")
    lines.append(f"  The torchplan rollout of every best plan meets the end point to {end:.1e}. Between the "
                 f"{data['meta']['grid']:g} s grid points")
    lines.append(f"  its max |δ| exceeds the grid value by at most {over:.1e} rad.")
    print("\n".join(lines).replace("e-10", "e-10").replace("e-07", "e-7"))


def _tp_good(r) -> bool:
    """torchplan's first run on this case converged and respects the case's bound or disc (the tables' rule)."""
    t = r.get("torchplan") or {}
    if t.get("status") != "converged":
        return False
    if r["case"].get("obstacle"):
        return t.get("min_clearance") is not None and t["min_clearance"] >= -1e-9
    return r["case"].get("bound") is None or t["max_abs_delta"] <= r["case"]["bound"] + 1e-9


def section_versus():
    """The table of "torchplan against the oracle": per case set, IPOPT's feasible cases and torchplan's plans on them."""
    sets = [("paper case, {n} cases", "constraints_oracle", load("constraints_oracle"), "`constraints_oracle.json`")]
    mc = load("constraints_oracle_mc")
    if mc:
        sets.append((f"{len(mc['rows'])} random targets, bound {mc['meta']['bound']:g} rad, thrust free", None, mc,
                     "`constraints_oracle_mc.json`"))
    groups = load_groups("constraints_oracle_obstacles")
    for base, label, files in (("constraints_oracle_obstacles_fixed", "300 kN", "`constraints_oracle_obstacles_fixed*.json`"),
                               ("constraints_oracle_obstacles", "thrust free", "`constraints_oracle_obstacles.json`")):
        if base in groups:
            sets.append((f"{len(groups[base]['rows'])} discs on the straight route, {label}", None, groups[base], files))
    print("| case set | IPOPT feasible | torchplan reached and respected, among them | energy torchplan / IPOPT, median (max) "
          "| result file |")
    print("|---|---|---|---|---|")
    for label, _, data, files in sets:
        R = data["rows"]
        feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
        good = [r for r in feas if _tp_good(r)]
        rat = np.array([r["torchplan"]["energy"] / r["ipopt"]["energy"] for r in good])
        cell_f, cell_g = f"{len(feas)}", f"{len(good)}/{len(feas)}"
        if R and R[0]["case"].get("obstacle"):
            block = [r for r in R if (r["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL]
            fb = [r for r in block if r["ipopt"]["verdict"] == "feasible"]
            gb = [r for r in fb if _tp_good(r)]
            cell_f += f" ({len(fb)} of the {len(block)} blocking)" if block else " (none blocking)"
            cell_g += f" ({len(gb)}/{len(fb)} blocking)" if block else ""
        ratio = "–" if not rat.size else f"{np.median(rat):.3f} ({rat.max():.3g})"
        print(f"| {label.format(n=len(R))} | {cell_f} | {cell_g} | {ratio} | {files} |")


#: the case sets of the priority-rule table: (result group, label)
PRIORITY_SETS = (("constraints_oracle", "paper case, 36 cases"),
                 ("constraints_oracle_mc", "200 random targets, bound 0.1 rad, thrust free"),
                 ("constraints_oracle_obstacles_fixed", "200 discs on the straight route, 300 kN"),
                 ("constraints_oracle_obstacles", "200 discs on the straight route, thrust free"))
PRIORITY_LABELS = {"adaptive": "adaptive, refine 100 (the runs above)",
                   "saturation/priority": "priority before the active-rows change, saturation",
                   "constraint/priority": "priority before the active-rows change, ControlBound rows",
                   "saturation/priority-rows": "priority with the active-rows change, saturation",
                   "constraint/priority-rows": "priority with the active-rows change, ControlBound rows",
                   "saturation/priority-rows-free": "priority with the change, secondary moves a freed thrust (reg 0.01), saturation"}


def _blocking(row) -> bool:
    return row["case"].get("obstacle") is not None and (row["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL


def priority_stats(rows, label) -> dict:
    """The priority-rule table's numbers for one run (``label``; ``"adaptive"``: the committed adaptive run) over
    the rows of one ``*_priority.json``: statuses, reached-and-respected (independent checks) among IPOPT's
    feasible cases, evaluations and energy ratio over those plans, the share within 1 % of IPOPT's energy
    counted over *all* IPOPT-feasible cases."""
    import _constraints_planner as cp

    get = (lambda r: r["adaptive"]) if label == "adaptive" else (lambda r: r["torchplan"][label])
    statuses = {}
    for r in rows:
        statuses[get(r)["status"]] = statuses.get(get(r)["status"], 0) + 1
    feas = [r for r in rows if r["ipopt"]["verdict"] == "feasible"]
    good = [r for r in feas if cp.respects(r["case"], get(r))]
    rat = np.array([get(r)["energy"] / r["ipopt"]["energy"] for r in good])
    ev = [get(r)["evaluations"] for r in good]
    fb = [r for r in feas if _blocking(r)]
    return dict(n=len(rows), feasible=len(feas), statuses=statuses, good=len(good),
                blocking=len(fb), good_blocking=sum(cp.respects(r["case"], get(r)) for r in fb),
                ev_median=percentile(ev, 50), ev_p90=percentile(ev, 90),
                ratio_median=float(np.median(rat)) if rat.size else None, within=int((rat <= 1.01).sum()),
                worst=float(rat.max()) if rat.size else None,
                thrust_median=percentile([get(r)["thrust"] for r in good], 50))


def section_priority():
    """The priority rule on the oracle's case sets (``results/constraints_oracle*_priority.json``)."""
    print("| case set | run | statuses (all cases) | reached and respected (IPOPT feasible) | evaluations median / p90 "
          "| energy / IPOPT median | within 1 % of IPOPT (of IPOPT feasible) | worst | thrust median [MN] |")
    print("|---|---|---|---|---|---|---|---|---|")
    files = []
    for base, set_label in PRIORITY_SETS:
        data = load(base + STEP_SUFFIX)
        if not data:
            continue
        files.append(base + STEP_SUFFIX)
        for label in ("adaptive",) + tuple(r[0] for r in PRIORITY_RUNS):
            if label != "adaptive" and label not in data["rows"][0]["torchplan"]:
                continue
            q = priority_stats(data["rows"], label)
            st = ", ".join(f"{k} {v}" for k, v in sorted(q["statuses"].items()))
            good = f"{q['good']}/{q['feasible']}" + (f" ({q['good_blocking']}/{q['blocking']} blocking)" if q["blocking"] else "")
            ev = "–" if q["ev_median"] is None else f"{q['ev_median']:.0f} / {q['ev_p90']:.0f}"
            th = "–" if q["thrust_median"] is None else f"{q['thrust_median'] / 1e6:.2f}"
            print(f"| {set_label} | {PRIORITY_LABELS[label]} | {st} | {good} | {ev} | {fmt(q['ratio_median'], '.3f')} | "
                  f"{q['within']}/{q['feasible']} ({100 * q['within'] / max(q['feasible'], 1):.0f} %) | {fmt(q['worst'], '.3g')} | {th} |")
    print()
    print("From the paper's `lam0` (embedded in the case's basis), priority mode (end point > rudder energy, gains "
          "0.08, 0.04), dt = 5 s, no refinement (it follows the adaptive rule only), the discrete problem as IPOPT "
          "solves it (`discretisation_tol=inf`); the cases and IPOPT's verdicts are those of the tables above "
          "(regenerated cases identical). For the discs, \"saturation\" / \"ControlBound rows\" is how the thrust range "
          "is kept (the 300 kN thrust is a saturation into 300 kN ± 1 N in both). A plan counts when it is `converged` "
          "and the independent checks hold (`experiments/_constraints_planner.py`); the share within 1 % counts ratios "
          "≤ 1.01 (a saturated plan is outside IPOPT's search space and can be lower) among all IPOPT-feasible cases ("
          + ", ".join(f"`experiments/results/{f}.json`" for f in files) + ").")


def section_priority_findings():
    """The bullets under the priority-rule table (``results/constraints_oracle*_priority.json``)."""
    import _constraints_planner as cp

    mc, fx = load("constraints_oracle_mc" + STEP_SUFFIX), load("constraints_oracle_obstacles_fixed" + STEP_SUFFIX)
    paper = load("constraints_oracle" + STEP_SUFFIX)
    if not (mc and fx and paper):
        return
    R = mc["rows"]
    feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
    q, qa, qf = (priority_stats(R, k) for k in ("saturation/priority", "adaptive", "saturation/priority-rows-free"))
    at_max = sum(abs(r["ipopt"]["thrust"] - THRUST_RANGE[1]) < 1.0 for r in feas)
    sat = [r["torchplan"]["saturation/priority"] for r in feas if cp.respects(r["case"], r["torchplan"]["saturation/priority"])]
    held = sum(not t["freed"] for t in sat)
    at_lim = sum(t["thrust"] >= THRUST_RANGE[1] - 1.0 for t in sat)
    refused = {r["torchplan"]["constraint/priority"]["error"] for r in R if r["torchplan"]["constraint/priority"]["status"] == "refused"}
    n_ref_paper = sum(r["torchplan"]["constraint/priority"]["status"] == "refused" for r in paper["rows"])
    # ControlBound rows with the patch: converged plans on the bound, stationarity, the samples that never leave lam0
    rows_c = [r["torchplan"]["constraint/priority-rows"] for r in R]
    conv_c = [t for t in rows_c if t["status"] == "converged"]
    on_bound = sum(t["max_abs_delta"] >= R[0]["case"]["bound"] - 2e-4 for t in conv_c)
    zero_stat = sum(t["stationarity"] == 0.0 for t in conv_c)
    rudder0 = list(PAPER["lam0"][1:])  # the paper basis: lam0's rudder coefficients
    stuck = [t for t in rows_c if t["status"] != "converged" and t["lam"][1:] == rudder0]
    qc = priority_stats(R, "constraint/priority-rows")
    # discs at 300 kN with the patch: the blocking placements
    F = fx["rows"]
    blk = [r for r in F if _blocking(r) and r["ipopt"]["verdict"] == "feasible"]
    tb = [r["torchplan"]["saturation/priority-rows"] for r in blk]
    qx = priority_stats(F, "saturation/priority-rows")
    nb = [r for r in F if not _blocking(r)]
    nb_bad = [r for r in nb if r["torchplan"]["saturation/priority-rows"]["status"] != "converged"]
    evs = sorted({t["evaluations"] for t in tb})
    err_b = np.array([t["endpoint_error"] for t in tb])
    rat_b = np.array([t["energy"] / r["ipopt"]["energy"] for t, r in zip(tb, blk)])
    stat_b = np.array([t["stationarity"] for t in tb])
    print("\n".join([
        f"* **The issue's target is missed on the {len(R)} random targets.** Energy within 1 % of IPOPT's on "
        f"{q['within']} of the {len(feas)} IPOPT-feasible",
        f"  problems ({100 * q['within'] / len(feas):.0f} %; target ≥ 90 %), worst {q['worst']:.1f}x (target ≤ 1.5x), "
        f"median {q['ratio_median']:.2f}x, although the rule reaches and respects {q['good']} of them in "
        f"{q['ev_median']:.0f} / {q['ev_p90']:.0f} evaluations",
        f"  (median / p90; the adaptive rule with the refinement: {qa['ev_median']:.0f} / {qa['ev_p90']:.0f}, "
        f"{qa['within']} within 1 %). The gap is the thrust: IPOPT's optimum has it at "
        f"{THRUST_RANGE[1] / 1e6:g} MN on {at_max} of the {len(feas)}, and",
        "  the priority rule never moves it to lower the energy: the rudder energy does not weigh the thrust, so the "
        "thrust is held",
        f"  ({held} of the {q['good']} plans keep 300 kN) or, once freed, moves only as far as the primary step needs "
        f"(median {q['thrust_median'] / 1e6:.2f} MN; {at_lim} plans at {THRUST_RANGE[1] / 1e6:g} MN).",
        f"  Letting the energy move a freed thrust (`secondary_free`, `reg` 0.01) gives {qf['within']} within 1 % "
        f"(median {qf['ratio_median']:.2f}x): the",
        f"  regularisation towards `lam0`'s 300 kN holds the thrust at a median {qf['thrust_median'] / 1e6:.2f} MN.",
        "* **Constraint rows were refused** (the rows `.../priority`: the rule before the active-rows change). With "
        "`ControlBound` rows every random target was refused "
        f"({'; '.join(sorted(refused))}),",
        f"  so is every disc (phase 2: 3 end-point rows + 1 disc row against the 4 rudder coefficients), and "
        f"{n_ref_paper} of the {len(paper['rows'])} paper cases. The rule counts every",
        "  stacked row as one that takes a dimension of the null space; a set-based row is zero wherever its "
        "constraint holds. Where",
        "  it does not refuse, the same count makes the null space too small when a row is inactive (the rule keeps "
        "`|S| − r`",
        "  directions, `r` with the inactive rows), so it can call a non-stationary plan converged "
        "(`tests/planner/test_priority_systems.py`). The",
        "  *active-rows patch* (measured as a subclass, `experiments/_priority_rows.py`; now in the rule itself, "
        "`torchplan/planner/rules/priority.py`) counts only the end point's rows in the check and the",
        "  non-zero rows in the null space (all these runs predate the rule's restarts of a stalled freed search, "
        "`fallback`).",
        f"* **With the patch, ControlBound rows on the random targets:** {qc['good']} of {len(feas)} converge, "
        f"{on_bound} of the {len(conv_c)} converged plans on the bound,",
        f"  {zero_stat} with stationarity exactly 0: 3 end-point rows and the active bound row use up the 4 rudder "
        "coefficients (the thrust",
        "  held), so the second level is empty and the plan is the first point found on the bound "
        f"(median {qc['ratio_median']:.1f}x IPOPT's energy). {len(stuck)} of the",
        f"  {len(rows_c) - len(conv_c)} unconverged samples end with `lam0`'s rudder coefficients: its rudder "
        "amplitude is the bound (0.1 rad), the row is",
        "  active from the start, and every trial that moves the rudder fails the model test down to `alpha_min`, "
        "held and freed.",
        f"* **With the patch, discs at 300 kN:** {qx['good']} of {len(F) - 1} converge, all of them at IPOPT's energy; "
        f"they are the placements that do not block the route (all but {len(nb_bad)} of the {len(nb)}).",
        f"  None of the {len(blk)} blocking placements converges: each stops at the evaluation budget "
        f"({'–'.join(str(e) for e in evs)} evaluations, both phases) with an end-point error of "
        f"{np.median(err_b):.0e} (median, at most {err_b.max():.0e}; tol 1e-6),",
        f"  the disc kept (clearance ≥ {min(t['min_clearance'] for t in tb):.1f} m; planning margin 5 m), energy "
        f"{np.median(rat_b):.3f}x IPOPT's (median; at most {rat_b.max():.3f}x), but stationarity "
        f"{stat_b.min():.0e} to {stat_b.max():.2f}:",
        "  the disc row is active (4 rows for 4 rudder coefficients: no null space) or inactive (the tangent "
        "step leads back into the",
        "  disc). The two-level test is that of an equality-constrained problem: an inequality that binds at the "
        "optimum passes it",
        "  only from the violating side, with `ρ ≤ tol` and no null space left, and the rule has no multiplier sign "
        "to stop it",
        "  walking back in from the other side.",
    ]).replace("e-0", "e-"))


def section_obstacles_prose():
    """The bullets under the obstacle table: the fixed-thrust run, then the free-thrust one."""
    groups = load_groups("constraints_oracle_obstacles")
    fixed, free = groups.get("constraints_oracle_obstacles_fixed"), groups.get("constraints_oracle_obstacles")
    if not fixed or not free:
        return
    R, m = fixed["rows"], fixed["meta"]
    un = m["unconstrained"]
    block = [r for r in R if (r["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL]
    fb = [r for r in block if r["ipopt"]["verdict"] == "feasible"]
    lost = [r for r in block if r["ipopt"]["verdict"] != "feasible"]
    fr = [r["case"]["obstacle"]["fraction"] for r in block]
    rise = np.array([r["ipopt"]["energy"] / un["energy"] - 1 for r in fb])
    torch_cl = min(r["ipopt"]["check"]["min_clearance"] for r in fb)
    origins = {}
    for r in fb:
        origins[r["ipopt"]["best_origin"]] = origins.get(r["ipopt"]["best_origin"], 0) + 1
    name = {"unconstrained optimum": "the unobstructed optimum", "random": "the random start", "lam0": "`lam0`"}
    order = sorted(origins.items(), key=lambda t: -t[1])
    parts = [f"{n} from {name.get(o, o)}" for o, n in order]
    parts[0] = parts[0].replace(" from ", " came from ", 1)
    starts = ", ".join(parts[:-1]) + " and " + parts[-1] if len(parts) > 1 else parts[0]
    lam0_limit = sum(any(x["origin"] == "lam0" and x["status"] == "Maximum_Iterations_Exceeded" for x in r["ipopt"]["runs"])
                     for r in block)
    wb = np.median([r["ipopt"]["wall_time"] for r in block])
    wn = np.median([r["ipopt"]["wall_time"] for r in R if r not in block])
    lines = [
        f"* **Most discs are not in the way.** The minimum-energy route (energy {un['energy']:.4f}, the",
        "  task-priority plan's) is an S-curve. It crosses the straight line once. Only the discs centred at fractions",
        f"  {min(fr):.2f}–{max(fr):.2f} of the segment block it ({len(block)} of the {len(R)}",
        "  placements). For the other discs the unobstructed plan is already the answer. So a",
        "  planner passes them without doing anything, and only the blocking placements test",
        "  obstacle avoidance.",
        f"* **Blocking discs: IPOPT finds a route round {len(fb)} of the {len(block)}.**"]
    for r in lost:
        o, ip = r["case"]["obstacle"], r["ipopt"]
        why = ("all three starts hit the iteration limit" if len(ip["runs"]) == 3 and set(ip["statuses"]) == {"Maximum_Iterations_Exceeded"}
               else ", ".join(f"`{x}`" for x in ip["statuses"]))
        lines.append(f"  It fails on a {o['radius']:.0f} m disc at {o['fraction']:.2f} of the segment, which the unobstructed "
                     f"route enters {-ip['unconstrained_clearance']:.0f} m deep ({why}).")
    lines += [
        f"  The energy rises by {100 * np.median(rise):.1f} % (median) and at most {100 * rise.max():.1f} %. The IPOPT plans",
        f"  touch the disc edge on the {m['grid']:g} s grid (clearance ≥ −{_common_e(m['tolerances']['clearance'])} m). "
        "A torchplan rollout at",
        f"  dt = 1 s puts them at ≥ {_common_e(torch_cl, '.1e').replace('-', '−', 1)} m. The route dodges by sliding the "
        "crossing point along",
        "  the line. With the thrust fixed, the paper basis leaves a one-parameter family of plans",
        "  that reach the target, and that freedom is enough here.",
        f"* **Starts matter.** Of the {len(fb)} routes found, {starts}. From `lam0` IPOPT ran into its",
        f"  {m['max_iter']}-iteration limit on {lam0_limit} of the {len(block)} blocking discs. A blocking placement cost "
        f"about {wb:.0f} s of wall time (median, three starts),",
        f"  a non-blocking one about {wn:.0f} s."]
    fun = free["meta"]["unconstrained"]
    cl = np.array([r["ipopt"]["unconstrained_clearance"] for r in free["rows"]])
    fblock = int((cl < CLEAR_TOL).sum())
    lines += [
        ("* **With thrust free, no disc blocks.**" if fblock == 0 else f"* **With thrust free, {fblock} discs block.**")
        + f" The minimum-energy plan (energy {fun['energy']:.4f}, thrust",
        f"  {fun['thrust'] / 1e6:.1f} MN) runs on a wide loop and stays at least {cl.min():.0f} m from every disc edge "
        f"(median",
        f"  {np.median(cl):.0f} m). So the free-thrust placements do not test obstacle avoidance at all."]
    print("\n".join(lines))


def _common_e(v, spec=".0e"):
    return format(v, spec).replace("e-0", "e-")


def section_table_prose():
    """The bullets under the paper-case table (``constraints_oracle.json``)."""
    data = load("constraints_oracle")
    if not data:
        return
    R = data["rows"]
    order = sorted({basis_tag(r["case"]["basis"]) for r in R}, key=lambda t: (t != "paper basis", t))
    km = lambda v: f"{v:.0f} m" if v < 1000 else f"{v / 1e3:.1f} km"  # noqa: E731
    P = [r for r in R if r["case"]["variant"] == "paper"]
    runs = [(r, x) for r in P for x in r["ipopt"]["runs"]]
    resp = [(r, x) for r, x in runs if x["max_abs_delta"] <= r["case"]["bound"] + 1e-3]
    brk = [(r, x) for r, x in runs if x["max_abs_delta"] > r["case"]["bound"] + 1e-3]
    thr = [x["thrust"] for r, x in resp if r["case"]["thrust"] == "free"]
    st = {}
    for _, x in runs:
        st[x["status"]] = st.get(x["status"], 0) + 1
    main = max(st, key=st.get)
    rest = "; " + ", ".join(f"{'one' if n == 1 else n} `{k}`" for k, n in st.items() if k != main) if len(st) > 1 else ""
    mm = lambda rows, th: " / ".join(  # noqa: E731
        f"{next(r['ipopt']['minimax']['value'] for r in rows if basis_tag(r['case']['basis']) == b and r['case']['thrust'] == th):.2f}"
        for b in order)
    feas_p = sum(r["ipopt"]["verdict"] == "feasible" for r in P)
    lines = [
        f"* **Variant `paper`: " + ("no feasible plan in any" if feas_p == 0 else f"{feas_p} feasible plans in") + f" of the {len(P)} cases.**"
        f" That includes bound",
        f"  {max(r['case']['bound'] for r in P):g} rad with {order[-1]} and thrust free up to "
        f"{THRUST_RANGE[1] / 1e6:g} MN. Every start ends in",
        f"  IPOPT's local-infeasibility exit (`{main}`{rest}).",
        f"  Of the {len(runs)} runs, {len(resp)} stop at points that respect the bound (to 1e-3 rad) and miss the target",
        f"  by {km(min(x['endpoint_error'] for _, x in resp))} to {km(max(x['endpoint_error'] for _, x in resp))}; "
        f"in the free-thrust ones among them the thrust has drifted down to",
        f"  {min(thr) / 1e6:.2f}–{max(thr) / 1e6:.2f} MN. The other {len(brk)} break the bound, while they miss the "
        "target by between",
        f"  {min(x['endpoint_error'] for _, x in brk):.2f} m and {km(max(x['endpoint_error'] for _, x in brk))}. "
        "The least peak rudder that IPOPT finds reaching the target is",
        f"  {mm(P, 'fixed')} rad at 300 kN and {mm(P, 'free')} rad with thrust free ("
        + " / ".join(o.replace(" harmonics", "") for o in order) + " harmonics).",
        f"  All of these are above {max(r['case']['bound'] for r in P):g} rad. More thrust and more",
        "  harmonics lower the peak, but not far enough."]
    S = [r for r in R if r["case"]["variant"] == "son-nomoto"]
    fixed = [r for r in S if r["case"]["thrust"] == "fixed"]
    loose = max(r["case"]["bound"] for r in S)
    tight = min(r["case"]["bound"] for r in S)
    binds = sorted({r["case"]["bound"] for r in fixed if r["ipopt"]["verdict"] == "feasible"}, reverse=True)
    row = lambda rows, b, bound: next(r for r in rows if basis_tag(r["case"]["basis"]) == b and r["case"]["bound"] == bound)  # noqa: E731
    lo = [row(fixed, b, loose)["ipopt"] for b in order]
    stuck = [row(fixed, b, tight)["ipopt"] for b in order]
    best_runs = [min(ip["runs"], key=lambda x: x["endpoint_error"]) for ip in stuck]
    minimax = [row(fixed, b, tight)["ipopt"]["minimax"]["value"] for b in order]
    found = [r for r in fixed if r["case"]["bound"] == tight and r["ipopt"]["verdict"] == "feasible"]
    short = order
    lines += [
        f"* **Variant `son-nomoto`, thrust fixed at 300 kN: the bounds {' and '.join(f'{b:g}' for b in binds)} rad do not bind,",
        f"  and {tight:g} rad is " + ("not found in any basis.**" if not found else "found in some bases.**")
        + f" The minimum-energy plans have max |δ| {lo[0]['max_abs_delta']:.4f}",
        f"  ({short[0]}, energy {lo[0]['energy']:.4f}, the task-priority plan's energy), "
        f"{lo[1]['max_abs_delta']:.4f} ({short[1]},",
        f"  {lo[1]['energy']:.4f}) and {lo[2]['max_abs_delta']:.4f} ({short[2]}, {lo[2]['energy']:.4f}). "
        "A richer basis lowers the energy but *raises*",
        f"  the peak rudder. At {tight:g} rad, IPOPT's closest stopping point in each basis (max |δ| "
        + ", ".join(f"{x['max_abs_delta']:.4f}" for x in best_runs) + ")",
        "  misses the target by " + ", ".join(f"{x['endpoint_error']:.2f}" for x in best_runs[:-1])
        + f" and {best_runs[-1]['endpoint_error']:.2f} (largest component of the end-point error, m or rad). The",
        "  \"smallest max abs δ\" column gives the least peak rudder that still reaches the target at",
        f"  300 kN: {minimax[0]:.4f} rad ({short[0]}), {minimax[1]:.4f} ({short[1]}) and {minimax[2]:.4f} ({short[2]}), all",
        f"  above {tight:g}. These are the dashed curves in the figure."]
    free = [row([r for r in S if r["case"]["thrust"] == "free"], b, tight)["ipopt"] for b in order]
    all_free = [r for r in S if r["case"]["thrust"] == "free"]
    at_max = all(abs(r["ipopt"]["thrust"] - THRUST_RANGE[1]) < 1.0 for r in all_free if r["ipopt"]["verdict"] == "feasible")
    lines += [
        "* **Variant `son-nomoto`, thrust free: " + ("feasible in every case" if all(r["ipopt"]["verdict"] == "feasible" for r in all_free)
                                                     else "feasible in some cases") + ", and no bound binds.** The",
        "  minimum-energy plan puts the thrust at its upper limit of "
        + (f"{THRUST_RANGE[1] / 1e6:g} MN" if at_max else "the range (not in every case)") + ". Its rudder then stays",
        f"  within {free[0]['max_abs_delta']:.4f} rad ({short[0]}, energy {free[0]['energy']:.4f}), "
        f"{free[1]['max_abs_delta']:.4f} ({short[1]}, {free[1]['energy']:.4f}) or {free[2]['max_abs_delta']:.4f}",
        f"  ({short[2]}, {free[2]['energy']:.4f}). All three bounds are far above that. So for this variant a bounded",
        "  rudder is a question of *thrust*, not of the bound or the basis. A planner that keeps",
        f"  300 kN cannot meet {tight:g} rad; one that may raise the thrust meets it with the rudder used",
        "  well below the bound."]
    feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
    end = max(r["ipopt"]["check"]["endpoint_error"] for r in feas)
    over = max(r["ipopt"]["check"]["max_abs_delta_fine"] - r["ipopt"]["check"]["max_abs_delta"] for r in feas)
    lines += [
        "* Every feasible IPOPT plan was rolled out again by torchplan: the end-point error is",
        f"  ≤ {_common_e(end, '.1e')}, and max |δ| on a 0.1 s grid exceeds the {data['meta']['grid']:g} s-grid value by "
        f"at most {_common_e(over, '.1e')} rad",
        f"  (`ipopt.check`). A bound imposed on the {data['meta']['grid']:g} s grid can therefore be overshot between grid",
        "  points by that much."]
    print("\n".join(lines))


def section_which_prose():
    """"When the rows enter" and "Which to use": ``constraints_choices.json`` and the per-method runs of
    ``constraints_oracle.json`` (``torchplan.runs``)."""
    ch = load("constraints_choices")
    data = load("constraints_oracle")
    groups = load_groups("constraints_oracle_obstacles")
    if not ch or not data:
        return
    fixed = groups.get("constraints_oracle_obstacles_fixed")
    nonblock = sum((r["ipopt"].get("unconstrained_clearance") or 1.0) >= CLEAR_TOL for r in fixed["rows"]) if fixed else None
    oa, ob = ch["obstacles"]["after"], ch["obstacles"]["always"]
    ma, mb, ms = ch["mc"]["constraint/after"], ch["mc"]["constraint/always"], ch["mc"]["saturation"]
    feas = [r for r in data["rows"] if r["ipopt"]["verdict"] == "feasible"]

    def method(key):
        good = [r for r in feas if (r["torchplan"]["runs"].get(key) or {}).get("status") == "converged"
                and r["torchplan"]["runs"][key]["max_abs_delta"] <= r["case"]["bound"] + 1e-9]
        rat = np.array([r["torchplan"]["runs"][key]["energy"] / r["ipopt"]["energy"] for r in good])
        return len(good), rat

    sat_n, sat_r = method("saturation/priority")
    con_n, con_r = method("constraint/priority")
    cmp = lambda a, b: "better" if a > b else ("worse" if a < b else "the same")  # noqa: E731
    print("\n".join([
        "**When the rows enter.** A control bound's rows are stacked from the first iteration; an",
        "obstacle's only after the sample has converged on the tasks alone (`constraint_phase`,",
        "per constraint by default). The first iterates' routes sweep across discs that the final",
        f"route misses ({nonblock} of the {len(fixed['rows'])} discs below do not block the final route at all), and a stack",
        f"that includes them from the start follows those transients: {ob['success']} instead of {oa['success']} of "
        f"{oa['n']}",
        f"placements, p90 {ob['evaluations_p90']:.0f} instead of {oa['evaluations_p90']:.0f} evaluations (table below). "
        "A bound on the controls has no",
        f"such transient; stacked from the start it did marginally {cmp(mb['success'], ma['success'])} "
        f"({mb['success']} against {ma['success']} of {ma['n']}).",
        "",
        "**Which to use.** Measured on the oracle's case sets (single task, table below): on the "
        f"{ms['n']}",
        f"random targets with bound 0.1 rad, saturation reaches and respects "
        + ("every target" if ms["success"] == ms["n"] else f"{ms['success']} targets") + " in a median",
        f"{ms['evaluations_median']:.0f} evaluations, the set-based rows {mb['success']} in {mb['evaluations_median']:.0f}. "
        "On the paper-case table (priority mode,",
        "`experiments/results/constraints_oracle.json`, `torchplan.runs`) saturation with the",
        f"refinement converges within the bound on {sat_n} of the {len(feas)} cases where IPOPT finds a plan, at a median",
        f"{np.median(sat_r):.3f}x IPOPT's energy (at most {sat_r.max():.3f}x), because the refinement may move a "
        "saturated thrust up",
        f"to its {THRUST_RANGE[1] / 1e6:g} MN limit as IPOPT does; the set-based rows converge on {con_n} of "
        f"{len(feas)} at a median {np.median(con_r):.1f}x",
        "(the thrust, held only by constraint rows, is not moved by the refinement). So `torchplan",
        "solve` saturates bounds by default (`--bound-method saturation`); the set-based rows remain",
        "for plans that must stay in the basis' span, and they are the only way to keep a route out of",
        "a disc.",
    ]))


def section_meaning():
    """"What this means for the planner": the figures of the three result sets above, once more."""
    data, mc = load("constraints_oracle"), load("constraints_oracle_mc")
    groups = load_groups("constraints_oracle_obstacles")
    fixed, free = groups.get("constraints_oracle_obstacles_fixed"), groups.get("constraints_oracle_obstacles")
    if not (data and mc and fixed and free):
        return
    R = data["rows"]
    order = sorted({basis_tag(r["case"]["basis"]) for r in R}, key=lambda t: (t != "paper basis", t))
    S = [r for r in R if r["case"]["variant"] == "son-nomoto"]
    tight = min(r["case"]["bound"] for r in S)
    at = lambda th: [r for r in S if r["case"]["bound"] == tight and r["case"]["thrust"] == th]  # noqa: E731
    none_fixed = all(r["ipopt"]["verdict"] != "feasible" for r in at("fixed"))
    mm = " / ".join(f"{next(r for r in at('fixed') if basis_tag(r['case']['basis']) == b)['ipopt']['minimax']['value']:.4f}"
                    for b in order)
    fd = [r["ipopt"]["max_abs_delta"] for r in at("free") if r["ipopt"]["verdict"] == "feasible"]
    P = [r for r in R if r["case"]["variant"] == "paper"]
    mf = [r for r in mc["rows"] if r["ipopt"]["verdict"] == "feasible"]
    active = sum(r["ipopt"]["max_abs_delta"] >= r["case"]["bound"] - 1e-6 for r in mf)
    block = [r for r in fixed["rows"] if (r["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL]
    fb = [r for r in block if r["ipopt"]["verdict"] == "feasible"]
    rise = max(r["ipopt"]["energy"] / fixed["meta"]["unconstrained"]["energy"] - 1 for r in fb)
    fblock = sum((r["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL for r in free["rows"])
    print("\n".join([
        f"* `--variant son-nomoto --rudder-bound {tight:g}` has " + ("no plan" if none_fixed else "plans in some bases")
        + " at the paper's 300 kN in any of",
        f"  the {len(order)} bases. The least peak rudder that reaches the target there is {mm} rad.",
        "  A planner that returns `converged` for this case at 300 kN is wrong. With",
        f"  thrust free up to {THRUST_RANGE[1] / 1e6:g} MN, every basis has a plan with max |δ| ≈ "
        f"{min(fd):.3f}–{max(fd):.3f} rad, well",
        "  inside the bound. The planner must move the thrust to get there.",
        "* `--variant paper` had " + ("no feasible plan in any case" if all(r["ipopt"]["verdict"] != "feasible" for r in P)
                                      else "feasible plans in some cases") + " of the table, so",
        "  \"infeasible in this basis\" (a non-`converged` status) is the answer IPOPT supports.",
        f"* The random-target Monte Carlo with thrust free is feasible for {len(mf)} of {len(mc['rows'])} targets, and",
        "  the bound is active at the optimum on " + ("only one" if active == 1 else f"{active}")
        + ". So its ≥ 95 % target measures whether the",
        "  planner finds the high-thrust solutions, more than whether it enforces a bound.",
        f"* Of the {len(fixed['rows'])} obstacle placements, only {len(block)} (thrust 300 kN) block the unobstructed",
        "  minimum-energy route. " + ("None block" if fblock == 0 else f"{fblock} block") + " it with thrust free. "
        f"IPOPT routes round {len(fb)} of the {len(block)} at",
        f"  an energy cost of ≤ {100 * rise:.1f} %. A clearance score over all {len(fixed['rows'])} placements is "
        "dominated by",
        f"  discs that are not in the way; the {len(block)} blocking ones are the real test.",
    ]))


def section_nonblocking():
    """How the fixed-thrust run settled the non-blocking discs (``constraints_oracle_obstacles_fixed*.json``)."""
    fixed = load_groups("constraints_oracle_obstacles").get("constraints_oracle_obstacles_fixed")
    if not fixed:
        return
    un = fixed["meta"]["unconstrained"]["energy"]
    nb = [r for r in fixed["rows"] if (r["ipopt"].get("unconstrained_clearance") or 1.0) >= CLEAR_TOL]
    same = [r for r in nb if r["ipopt"].get("best_origin") == "unconstrained optimum"
            and abs(r["ipopt"]["energy"] - un) <= 5e-11 * un]
    print("* **Thrust fixed** (the first run, `constraints_oracle_obstacles_fixed*.json`): one IPOPT\n"
          "  run starts from the unobstructed plan. It returned that plan in "
          + (f"all {len(nb)}" if len(same) == len(nb) else f"{len(same)} of the {len(nb)}") + " non-blocking\n"
          f"  cases (energy {un:.10f} to 11 digits).")


def _e(x: float) -> str:
    """``x`` as ``3.7e18`` / ``6.9e-18`` (two significant digits, no ``+`` or leading zeros in the exponent)."""
    m, e = f"{x:.1e}".split("e")
    return f"{m}e{int(e)}"


def section_sat_rounding():
    """Section (a): the largest thrust coefficient of the oracle runs' saturated plans and what it reads
    (``constraints_oracle.json``), and one float64 spacing of the rudder bound (arithmetic, not a run)."""
    data = load("constraints_oracle")
    if not data:
        return
    rows = [r for r in data["rows"] if r["case"]["thrust"] == "fixed" and r.get("torchplan")]
    r = max(rows, key=lambda r: r["torchplan"]["lam"][0])
    bound = min(c["case"]["bound"] for c in data["rows"])
    print("about 1e8, `z / sqrt(1 + z²)` rounds to ±1 and `u` *is* the bound (the oracle runs' thrust,\n"
          f"boxed into {r['case']['thrust_value'] / 1e3:.0f} kN ± 1 N, reads {r['torchplan']['thrust']:.1f} N at "
          f"λ₀ ≈ {_e(r['torchplan']['lam'][0])} in `constraints_oracle.json`), and the last rounding of\n"
          "`c + h z / sqrt(1 + z²)` can put `u` one spacing of max(|lo|, |hi|) outside "
          f"(−{bound:g} − {_e(np.spacing(bound))}\n"
          "rad for the bound of the table), far below the 1e-9 tolerance of the checks.")


def section_saturated_plans():
    """The cases where IPOPT found no plan in the basis and torchplan's saturated plans converged
    (``constraints_oracle.json``)."""
    data = load("constraints_oracle")
    if not data:
        return
    rows = [r for r in data["rows"] if r["ipopt"]["verdict"] != "feasible"
            and (r.get("torchplan") or {}).get("status") == "converged"]
    if not rows:
        return
    groups = sorted({(r["case"]["variant"], r["case"]["thrust"], r["case"]["bound"]) for r in rows})
    bases = sorted({r["case"]["basis"] for r in rows}, key=str)
    deltas = [r["torchplan"]["max_abs_delta"] for r in rows]
    where = "; ".join(f"{v}, {'300 kN' if th == 'fixed' else 'free thrust'}, bound {b:g} rad" for v, th, b in groups)
    tags = " or ".join(str(b) if b != "paper" else "the paper basis" for b in bases)
    dl = f"{max(deltas):.4f}" if f"{min(deltas):.4f}" == f"{max(deltas):.4f}" else f"{min(deltas):.4f}-{max(deltas):.4f}"
    words = {1: "One", 2: "Two", 3: "Three", 4: "Four"}
    print(f"above are the measurements on the ship. {words.get(len(rows), len(rows))} cases go the other way: {where} with {tags}\n"
          f"harmonics, where IPOPT finds no plan, torchplan's saturated plans converge with max |δ|\n"
          f"{dl} rad (`constraints_oracle.json`).")


def section_torchplan_caption():
    """The caption of ``constraints_torchplan.png`` (the rows that ``_constraints_planner.figure`` draws)."""
    data = load("constraints_oracle")
    if not data:
        return
    free = [r["torchplan"]["max_abs_delta"] for r in data["rows"] if r["case"]["variant"] == "son-nomoto"
            and r["case"]["bound"] == 0.06 and r["case"]["thrust"] == "free" and r.get("torchplan")]
    thrust = {r["torchplan"]["thrust"] for r in data["rows"] if r["case"]["variant"] == "son-nomoto"
              and r["case"]["bound"] == 0.06 and r["case"]["thrust"] == "free" and r.get("torchplan")}
    ip = [r["ipopt"]["max_abs_delta"] for r in data["rows"] if r["case"]["variant"] == "son-nomoto"
          and r["case"]["bound"] == 0.06 and r["case"]["thrust"] == "free" and r["ipopt"]["verdict"] == "feasible"]
    # the rows of both files, as _constraints_planner.figure reads them
    both = [r for name in ("constraints_oracle_obstacles_fixed", "constraints_oracle_obstacles_fixed_part100-200")
            for r in (load(name) or {}).get("rows", [])]
    obs = sorted((r for r in both if (r["ipopt"].get("unconstrained_clearance") or 1) < 0 and r.get("torchplan")),
                 key=lambda r: r["case"]["obstacle"]["radius"])
    pick = [obs[int(i)] for i in np.linspace(0, len(obs) - 1, min(6, len(obs)))] if obs else []
    clear = min(r["torchplan"]["min_clearance"] for r in pick)
    th = " / ".join(f"{t / 1e6:.1f} MN" for t in sorted(thrust))
    print("Left: with the thrust free, torchplan's plans (priority with refinement) go to " + th + " and\n"
          f"keep the rudder within {min(free):.3f}-{max(free):.3f} rad (IPOPT: {min(ip):.3f}-{max(ip):.3f} rad); at 300 kN "
          "the saturated rudder rides the\n"
          "bound for most of the horizon (the 2- and 4-harmonic plans converge, the paper basis stops\n"
          f"at its budget). Right: {len(pick)} of the {len(obs)} blocking discs at 300 kN (IPOPT routed around "
          f"{sum(r['ipopt']['verdict'] == 'feasible' for r in obs)}), each route keeping >= "
          f"{clear:.1f} m\n"
          "of clearance (the figure's legend; 5 m planning clearance) on the 1 s grid (`python experiments/constraints.py\n"
          "figures`).")


def section_checks_endpoint():
    """The CasADi model against torchplan's rollouts: end points (``constraints_oracle_checks.json``)."""
    c = load("constraints_oracle_checks")
    if not c:
        return
    variants = sorted({r["variant"] for r in c["rows"]})
    bases = {str(r["basis"]) for r in c["rows"]}
    print("  (`experiments/results/constraints_oracle_checks.json`): the end points agree to\n"
          f"  {_e(c['worst']['endpoint'])} m for " + ("both variants" if len(variants) == 2 else ", ".join(variants))
          + f" and all {dict(enumerate(('zero', 'one', 'two', 'three', 'four'))).get(len(bases), len(bases))} bases.")


def section_checks_route():
    """The Hermite-interpolated route against a dt = 1 s rollout (``constraints_oracle_checks.json``)."""
    c = load("constraints_oracle_checks")
    if not c:
        return
    print(f"  agree to {_e(c['worst']['route_dt1'])} m.")


def fill_doc(path=None):
    """Rewrite the generated blocks of ``docs/constraints.md`` (``_common.DOC_BLOCKS``) with fresh tables."""
    _common.fill_docs("constraints", globals(), only=path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(p, starts, seed):
        p.add_argument("--dt", type=float, default=5.0, help="RK4 step [s] (a multiple of the 1 s grid)")
        p.add_argument("--starts", type=int, default=starts, help="random IPOPT starts besides lam0 (and the nested plans)")
        p.add_argument("--seed", type=int, default=seed)
        p.add_argument("--max-iter", type=int, default=300)
        p.add_argument("--no-jit", dest="jit", action="store_false", help="CasADi VM instead of generated C")
        p.add_argument("--torchplan", action="store_true", help="also run torchplan_case on every case")

    p = sub.add_parser("table")
    common(p, 3, 0)
    p.add_argument("--variants", nargs="+", choices=VARIANTS)
    p.add_argument("--thrusts", nargs="+", choices=THRUSTS, help="minimax pass only")
    p = sub.add_parser("minimax", help="add the smallest reachable max |delta| to results/constraints_oracle.json")
    common(p, 2, 0)
    p.add_argument("--variants", nargs="+", choices=VARIANTS)
    p.add_argument("--thrusts", nargs="+", choices=THRUSTS)
    p = sub.add_parser("mc")
    common(p, 1, 0)
    p.add_argument("--more-starts", type=int, default=2, help="random starts added when none of the first is feasible")
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--basis", default="paper", help="'paper' or a number of rudder harmonics")
    p.add_argument("--bound", type=float, default=0.1)
    p.add_argument("--thrust", choices=THRUSTS, default="free")
    p = sub.add_parser("obstacles")
    common(p, 1, 13)
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--basis", default="paper")
    p.add_argument("--thrust", choices=THRUSTS, default="free")
    p.add_argument("--ids", type=int, nargs=2, metavar=("LO", "HI"), help="only placements LO..HI-1 (a part)")
    p = sub.add_parser("check", help="the CasADi model against torchplan's rollout")
    p.add_argument("--dt", type=float, default=5.0)
    p = sub.add_parser("torchplan")
    p.add_argument("files", nargs="*", help="result names (default: every results/constraints_oracle*.json; "
                                            "--step priority: the groups, parts merged)")
    p.add_argument("--step", choices=("adaptive", "priority"), default="adaptive",
                   help="adaptive: the runs of TORCHPLAN_RUNS, filled into the files; priority: the runs of "
                        "PRIORITY_RUNS, written to <group>_priority.json")
    sub.add_parser("choices", help="saturation vs constraint rows, early vs late (results/constraints_choices.json)")
    sub.add_parser("figures")
    p = sub.add_parser("doc", help="rewrite the generated blocks of docs/constraints.md from the result files")
    p.add_argument("path", nargs="?")
    args = ap.parse_args(argv)
    setup()
    commands = dict(table=cmd_table, mc=cmd_mc, check=cmd_check, minimax=add_minimax, obstacles=cmd_obstacles,
                    torchplan=cmd_torchplan, choices=cmd_choices,
                    figures=lambda a: print(fig_rudder(), fig_obstacles(), __import__("_constraints_planner").figure()),
                    doc=lambda a: fill_doc(a.path))
    commands[args.cmd](args)


def section_sat_rounding_paragraph():
    """``section_sat_rounding`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    section_sat_rounding()
    print('The formula is evaluated without overflow\n(`z` passes through `z / (1 + |z|/2^511)` first, the identity for |z| < 2^457), so huge or\ninfinite `v` give the bound, not the box centre. The wrapped\nsystem is traced symbolically like any other: the generated derivatives, the C++ kernel and\nthe CasADi models all see `F(x, sat(v))`, and the end-point Jacobian contains\n`dsat/dv = (1 + z²)^(−3/2)` (tests: `tests/systems/test_bounded.py`, kernel and fused\nbackends against torchdiffeq to 1e-12, variational against autograd Jacobian to 1e-9).\nWhat it costs: the applied control is no longer in the basis\' span (a saturated series),\nthe energy task acts on `λ` (the virtual control, an upper bound of the applied energy; a\nresult row\'s `lam` is that virtual control\'s coefficients and its `saturation` field names the\nboxes, `{"Gamma": [lo, hi], "delta": [-b, b]}`, so the row alone reproduces the plan, see\n[cli.md](cli.md)), and\na target that the bounds make unreachable drives `v` into the flat part of `sat`; the plan\nthen ends `max_iter` with a message naming the control that sat at its bound.')


def section_saturated_plans_paragraph():
    """``section_saturated_plans`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    section_saturated_plans()
    print('They are not in IPOPT\'s search space: the applied rudder `sat(Ψ λ)` is not a\nseries of that basis (it is flattened near the bound), so the oracle\'s verdict "not found\nin this basis" and these plans do not contradict each other. On variant `paper` every\ntorchplan run stops unconverged at its iteration budget with the rudder at its bound (the\nmessage says so), as the oracle predicts. The issue\'s command,\n`torchplan solve --variant son-nomoto --rudder-bound 0.06`, is the paper-basis, free-thrust,\n0.06 rad row of the table (the CLI\'s default thrust range is the study\'s), tested in\n`tests/cli/test_constraints_cli.py`.')


if __name__ == "__main__":
    main()
