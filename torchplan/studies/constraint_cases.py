"""The cases of the constraints study (``docs/constraints.md``) and the independent check of a plan.

A *case* is a JSON-safe dict: the ship variant, the control basis (``"paper"`` or a number of rudder
harmonics), the thrust (``"fixed"`` at 300 kN or ``"free"`` in :data:`THRUST_RANGE`), a rudder bound
[rad] or a disc (``obstacle = dict(center=(n, e), radius=r)`` [m]), the target, the paper case's start
and horizon, the RK4 step ``dt`` of the discrete problem and the constraint grid (1 s).  Three
generators give the case sets of the study: :func:`table_cases` (the paper case, 36 cases),
:func:`mc_cases` (random targets of the Monte Carlo distribution) and :func:`obstacle_cases` (discs on
the straight start-target segment).

:func:`verify` checks any solver's plan ``lam (d,)`` with torchplan's own rollout (independently of
CasADi): the end-point error on the case's RK4 grid, ``max |delta|`` on the 1 s and a 0.1 s grid, the
thrust, the rudder energy ``1/2 lam^T Q lam`` and, for a disc, the least distance of the route
(rollout at dt = 1 s) to its edge.

The result files of the study are ``constraints_oracle*.json``; a run split into parts writes
``<name>_partLO-HI.json``, merged by :func:`load_groups`.
"""
from __future__ import annotations

import json
import os
import re

import numpy as np
import torch

from ..integrate import Integrator, rollout
from ..jacobian import endpoint_map
from ..ship.problem import PAPER, paper_problem

__all__ = ["make_case", "table_cases", "mc_cases", "obstacle_cases", "problem_of", "convert_lam", "fine_times",
           "verify", "random_starts", "lam0_of", "cases_as_generated", "result_files", "load_groups"]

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
#: the result files of the priority rule's runs: ``<source group>_priority.json``
STEP_SUFFIX = "_priority"


def make_case(kind, *, variant="son-nomoto", basis="paper", thrust="free", bound=None, target=PAPER["target"],
              obstacle=None, index=None, dt=5.0, T=PAPER["T"]) -> dict:
    """A JSON-safe case: ``kind`` "bound" (paper case table), "mc" (random target) or "obstacle".

    ``basis``: ``"paper"`` or a number of rudder harmonics; ``thrust``: ``"fixed"`` (300 kN) or
    ``"free"`` (in ``THRUST_RANGE``); ``bound`` [rad] or None; ``obstacle``: ``dict(center=(n, e),
    radius=r)`` [m] or None; ``target (3,)``: ``(n, e, psi)``.  Start: the paper case's; horizon ``T``
    [s] (the paper's 1500 s for every case of the study).
    """
    return dict(kind=kind, variant=variant, basis=basis, thrust=thrust,
                thrust_value=FIXED_THRUST if thrust == "fixed" else None,
                thrust_range=list(THRUST_RANGE) if thrust == "free" else None,
                bound=bound, obstacle=obstacle, index=index, target=[float(v) for v in target],
                x0=list(PAPER["x0"]), T=T, dt=dt, grid=GRID)


def table_cases(*, dt=5.0) -> list[dict]:
    """The paper-case table: variants x thrust x bases x bounds (36 cases, in that order)."""
    return [make_case("bound", variant=v, basis=b, thrust=th, bound=bd, dt=dt)
            for v in VARIANTS for th in THRUSTS for b in BASES for bd in BOUNDS]


def mc_cases(n, *, basis="paper", seed=0, bound=0.1, dt=5.0, thrust="free") -> list[dict]:
    """``n`` random targets of the Monte Carlo distribution (``SamplerConfig()``, ``seed``), son-nomoto."""
    from .sampling import SamplerConfig, sample_problems

    ps = sample_problems(SamplerConfig(), seed, np.arange(n))
    return [make_case("mc", variant="son-nomoto", basis=basis, thrust=thrust, bound=bound, target=ps.target[i],
                      index=int(ps.problem_id[i]), dt=dt) for i in range(n)]


def obstacle_cases(n, *, basis="paper", thrust="free", seed=13, dt=5.0) -> list[dict]:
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
    """The :class:`~torchplan.ship.problem.ShipProblem` of a case (paper ``lam0`` embedded in its basis, the
    basis' frequency ``2 pi / T``)."""
    return paper_problem(case["variant"], target=tuple(case["target"]), T=float(case["T"]),
                         harmonics=None if case["basis"] == "paper" else int(case["basis"]))


def convert_lam(lam, src, dst) -> np.ndarray:
    """Coefficients ``lam (d_src,)`` in basis ``src`` as coefficients ``(d_dst,)`` in the larger basis
    ``dst`` (the same controls)."""
    lam = np.asarray(lam, dtype=float)
    if src == dst:
        return lam
    if src == "paper":
        return problem_of(make_case("bound", basis=dst)).basis.embed(torch.as_tensor(lam)).numpy()
    if dst == "paper" or int(dst) < int(src):
        raise ValueError(f"dst: basis {dst!r} does not contain basis {src!r}")
    return np.r_[lam, np.zeros(2 * (int(dst) - int(src)))]


def fine_times(case) -> torch.Tensor:
    """The constraint grid ``0, grid, .., T`` of a case, ``(M,)``."""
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
    y = endpoint_map(ship, basis, x0, L, T, integrator=Integrator(step_size=case["dt"]))[0]
    e = (y - torch.tensor(case["target"], dtype=torch.float64)).abs().max().item()
    t = fine_times(case)
    delta = basis.controls(L, t)[0, :, 1]
    tt = torch.linspace(0.0, T, int(round(T / 0.1)) + 1, dtype=torch.float64)
    Q = basis.gram((0.0, 1.0), T)
    out = dict(endpoint_error=e, max_abs_delta=delta.abs().max().item(),
               max_abs_delta_fine=basis.controls(L, tt)[0, :, 1].abs().max().item(),
               thrust=float(L[0, 0]), energy=float(0.5 * L[0] @ Q @ L[0]))
    if case.get("obstacle"):
        tr = rollout(ship, basis, x0, L, T, integrator=Integrator(step_size=case["grid"]), times=t)
        p = tr.x[0, :, :2].numpy()
        c, r = np.asarray(case["obstacle"]["center"]), case["obstacle"]["radius"]
        out["min_clearance"] = float(np.linalg.norm(p - c, axis=1).min() - r)
    return out


def random_starts(case, d, rng, *, k) -> list[tuple]:
    """``k`` random starts ``("random", lam (d,))``: thrust uniform in the range (or the fixed value), rudder
    coefficients N(0, 0.05^2) rad (``rng``: a NumPy generator)."""
    out = []
    for _ in range(k):
        th = FIXED_THRUST if case["thrust"] == "fixed" else rng.uniform(*THRUST_RANGE)
        out.append(("random", np.r_[th, 0.05 * rng.standard_normal(d - 1)]))
    return out


def lam0_of(case) -> np.ndarray:
    """The paper's ``lam0`` in the case's basis, ``(d,)``."""
    return problem_of(case).initial_lam().numpy()


def cases_as_generated(data) -> bool:
    """Whether a result group's cases are exactly what the case generators give now (so the IPOPT verdicts
    stored with them belong to the problems the planner is run on)."""
    m, cases = data["meta"], [row["case"] for row in data["rows"]]
    kind, first = cases[0]["kind"], cases[0]
    if kind == "bound":
        fresh = table_cases(dt=m["dt"])
    elif kind == "mc":
        fresh = mc_cases(len(cases), basis=first["basis"], seed=m["sampler_seed"], bound=m["bound"], dt=m["dt"],
                         thrust=first["thrust"])
    else:
        fresh = obstacle_cases(len(cases), basis=first["basis"], thrust=first["thrust"], seed=m["placement_seed"],
                               dt=m["dt"])
    return [json.dumps(c, sort_keys=True) for c in cases] == [json.dumps(c, sort_keys=True) for c in fresh]


def result_files(folder) -> list[str]:
    """The oracle's result files in ``folder`` (names without ``.json``; not the checks, not the
    ``*_priority`` files of the priority rule's runs), sorted."""
    return sorted(f[:-5] for f in os.listdir(folder)
                  if f.startswith("constraints_oracle") and f.endswith(".json") and "checks" not in f
                  and not f[:-5].endswith(STEP_SUFFIX))


def load_groups(folder, prefix) -> dict:
    """The oracle's result files of ``folder`` starting with ``prefix``, the parts ``<name>_partLO-HI`` merged
    into ``<name>`` (rows by case index; the unsuffixed file's row first): ``{name: data}``, each ``data`` with
    ``files``, the names merged."""
    groups: dict = {}
    for name in result_files(folder):
        if name.startswith(prefix):
            groups.setdefault(re.sub(r"_part\d+-\d+$", "", name), []).append(name)
    out = {}
    for base, names in sorted(groups.items()):
        parts = []
        for n in sorted(names, key=lambda n: (n != base, n)):
            with open(os.path.join(folder, n + ".json"), encoding="utf-8") as fh:
                parts.append(json.load(fh))
        rows: dict = {}
        for part in parts:
            for r in part["rows"]:
                rows.setdefault(r["case"]["index"], r)
        out[base] = dict(parts[0], rows=[rows[k] for k in sorted(rows)], files=sorted(names))
    return out
