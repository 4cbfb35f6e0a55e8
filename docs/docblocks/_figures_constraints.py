"""The figures of docs/constraints.md from the committed result files (``python experiments/constraints.py
figures`` saves them): ``constraints_rudder.png``, ``constraints_obstacles.png``, ``constraints_torchplan.png``.

Each function takes ``matplotlib.pyplot`` and returns the figure (``None`` without its result file); the
plans of the files are rolled out again with torchplan to draw them (no solving).
"""
from __future__ import annotations

import numpy as np
import torch

import torchplan as tp
from torchplan.ship.problem import PAPER
from torchplan.studies.constraint_cases import CLEAR_TOL, THRUSTS, fine_times, problem_of
from torchplan.studies.constraint_planner import case_problem

from ._constraints import basis_tag, load, load_groups


def rudder(plt):
    """``constraints_rudder.png``: IPOPT's rudder of the son-nomoto 0.06 rad cases (thrust fixed, free), or
    the least peak rudder reaching the target where no plan is feasible."""
    data = load("constraints_oracle")
    if not data:
        return None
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
    return fig


def obstacles(plt, name="constraints_oracle_obstacles_fixed", k=6):
    """``constraints_obstacles.png``: IPOPT's routes round ``k`` blocking discs of the group ``name``."""
    data = load_groups(name).get(name)
    if not data:
        return None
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
    for j, ax in enumerate(axes):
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
        if j == 1 and pick:  # zoom on the discs
            c = np.array([r["case"]["obstacle"]["center"] for r in pick])
            ax.set_xlim(c[:, 1].min() - 350, c[:, 1].max() + 350)
            ax.set_ylim(c[:, 0].min() - 250, c[:, 0].max() + 250)
            ax.set_title("zoom on the discs", fontsize=9)
            ax.legend(fontsize=7, loc="best")
        else:
            ax.set_title(f"IPOPT routes around blocking discs ({basis_tag(data['meta']['basis'])}, "
                         f"thrust {data['meta']['thrust']})", fontsize=9)
    fig.tight_layout()
    return fig


def torchplan_plans(plt):
    """``constraints_torchplan.png``: torchplan's plans of the oracle's cases (the first run): the applied
    rudder of the son-nomoto 0.06 rad cases, and the routes around six blocking discs at 300 kN."""
    def rows(name):
        return (load(name) or {}).get("rows", [])

    def case_prob(c, method):
        return case_problem(c, method, torch.tensor([c["target"]], dtype=torch.float64),
                            torch.tensor([PAPER["lam0"]], dtype=torch.float64))[0]

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.2))
    T = PAPER["T"]
    t = torch.linspace(0.0, T, 1501, dtype=torch.float64)
    for r in rows("constraints_oracle"):
        c = r["case"]
        if c["variant"] != "son-nomoto" or c["bound"] != 0.06 or not r.get("torchplan"):
            continue
        tpr = r["torchplan"]
        prob = case_prob(c, tpr["method"])
        u = prob.system.applied_controls(prob.basis.controls(torch.tensor([tpr["lam"]], dtype=torch.float64), t))[0]
        a1.plot(t.numpy(), u[:, 1].numpy(), "-" if c["thrust"] == "free" else "--",
                label=f"{basis_tag(c['basis'])}, thrust {'free' if c['thrust'] == 'free' else '300 kN'}: {tpr['status']}, "
                      f"{u[:, 0].mean() / 1e6:.2f} MN, energy {tpr['energy']:.4f}")
    for sgn in (1, -1):
        a1.axhline(sgn * 0.06, color="k", ls=":", lw=0.8)
    a1.set_xlabel("t [s]")
    a1.set_ylabel("applied delta [rad]")
    a1.set_title("torchplan, son-nomoto, |delta| <= 0.06 rad by saturation; solid: thrust in [0.1, 1.5] MN, "
                 "dashed: 300 kN", fontsize=9)
    a1.legend(fontsize=7)
    obs = [r for name in ("constraints_oracle_obstacles_fixed", "constraints_oracle_obstacles_fixed_part100-200")
           for r in rows(name) if (r["ipopt"].get("unconstrained_clearance") or 1) < 0 and r.get("torchplan")]
    obs = sorted(obs, key=lambda r: r["case"]["obstacle"]["radius"])
    pick = [obs[int(i)] for i in np.linspace(0, len(obs) - 1, min(6, len(obs)))] if obs else []
    tt = torch.arange(0.0, T + 1e-9, 1.0, dtype=torch.float64)
    for i, r in enumerate(pick):
        c, tpr = r["case"], r["torchplan"]
        prob = case_prob(c, tpr["method"])
        x = tp.rollout(prob.system, prob.basis, torch.tensor([c["x0"]], dtype=torch.float64),
                       torch.tensor([tpr["lam"]], dtype=torch.float64), T, integrator=tp.Integrator(step_size=1.0),
                       times=tt).x[0].numpy()
        (cn, ce), rad = c["obstacle"]["center"], c["obstacle"]["radius"]
        a2.add_patch(plt.Circle((ce, cn), rad, color=f"C{i}", alpha=0.25))
        a2.plot(x[:, 1], x[:, 0], color=f"C{i}", lw=1,
                label=f"r = {rad:.0f} m: {tpr['status']}, clearance {tpr['min_clearance']:.1f} m")
    tg = PAPER["target"]
    a2.plot([0, tg[1]], [0, tg[0]], "k--", lw=0.8)
    a2.plot(tg[1], tg[0], "k*", ms=10)
    a2.set_aspect("equal")
    a2.set_xlabel("east [m]")
    a2.set_ylabel("north [m]")
    a2.set_title("torchplan routes around blocking discs (son-nomoto, 300 kN, 5 m clearance)", fontsize=9)
    a2.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return fig
