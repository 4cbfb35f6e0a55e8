"""torchplan's side of the constraints study (``torchplan/studies/constraint_planner.py``): plans of two random
targets checked against scipy's integration and quadrature of the applied (saturated) controls, the verdict
``respects``, the refused rows, the priority rows' assembly and the choices' summary against Wilson's formula."""
import math

import numpy as np
import pytest
import torch
from scipy.integrate import quad, solve_ivp

from torchplan.studies import constraint_cases as cc
from torchplan.studies import constraint_planner as cp


def _applied(prob, lam, t):
    return prob.system.applied_controls(prob.basis.controls(torch.as_tensor(lam).view(1, -1),
                                                            torch.as_tensor([t], dtype=torch.float64)))[0, 0]


def test_planned_rows_against_scipy_on_the_saturated_system():
    """Two random targets (bound 0.1 rad, thrust free), saturation, single task: each row's plan, rolled out by
    DOP853 on the saturated ship, ends within RK4's error of the target; its applied rudder stays in the bound
    and its thrust in the range on a dense grid; its energy is ``quad`` of 1/2 delta^2 (the row's trapezoid)."""
    cases = cc.mc_cases(2)
    rows = cp.torchplan_cases(cases, mode="single")
    targets = torch.tensor([c["target"] for c in cases], dtype=torch.float64)
    prob, _ = cp.case_problem(cases[0], "saturation", targets, torch.zeros(2, 5, dtype=torch.float64))
    for case, row in zip(cases, rows):
        assert row["status"] == "converged" and row["batch_size"] == 2 and row["method"] == "saturation"
        assert cp.respects(case, row) and row["endpoint_error"] <= 1e-6
        lam = np.asarray(row["lam"])

        def f(t, x):  # the saturated ship of virtual controls v = Psi(t) lam
            v = prob.basis.controls(torch.as_tensor(lam).view(1, -1), torch.as_tensor([t], dtype=torch.float64))[0]
            return prob.system.dynamics(torch.as_tensor(x).view(1, -1), v)[0].numpy()

        sol = solve_ivp(f, (0.0, case["T"]), np.asarray(case["x0"]), method="DOP853", rtol=1e-10, atol=1e-8)
        assert np.abs(sol.y[:3, -1] - np.asarray(case["target"])).max() <= 1e-3
        t = torch.linspace(0.0, case["T"], 15001, dtype=torch.float64)
        u = prob.system.applied_controls(prob.basis.controls(torch.as_tensor(lam).view(1, -1), t))[0]
        assert u[:, 1].abs().max().item() <= case["bound"] and abs(u[:, 1].abs().max().item() - row["max_abs_delta"]) <= 1e-6
        assert case["thrust_range"][0] <= u[:, 0].min().item() <= u[:, 0].max().item() <= case["thrust_range"][1]
        energy = quad(lambda s: 0.5 * float(_applied(prob, lam, s)[1]) ** 2, 0.0, case["T"], limit=400)[0]
        assert abs(row["energy"] - energy) <= 1e-6 * energy


def test_respects_names_each_failed_check():
    case = dict(thrust="free", thrust_range=[1e5, 1.5e6], bound=0.1, obstacle=None)
    good = dict(status="converged", endpoint_error=1e-7, max_abs_delta=0.1, thrust_min=1e5, thrust_max=1.5e6)
    assert cp.respects(case, good)
    for change in (dict(status="max_iter"), dict(endpoint_error=2e-6), dict(max_abs_delta=0.1 + 2e-9),
                   dict(thrust_min=1e5 - 1e-5), dict(thrust_max=1.5e6 + 1e-5)):
        assert not cp.respects(case, dict(good, **change)), change
    disc = dict(case, bound=None, obstacle=dict(center=[0, 0], radius=1.0))
    assert cp.respects(disc, dict(good, min_clearance=0.0)) and not cp.respects(disc, dict(good, min_clearance=-1e-3))
    assert cp.respects(disc, dict(good, min_clearance=-1e-3), clear_tol=1e-2)


def test_a_refused_group_gives_refused_rows(monkeypatch):
    def refuse(*args, **kwargs):
        raise ValueError("no room in the primary's null space")

    monkeypatch.setattr(cp, "plan", refuse)
    rows = cp.torchplan_cases(cc.mc_cases(2), step="priority")
    assert [r["status"] for r in rows] == ["refused", "refused"]
    assert rows[0]["error"] == "no room in the primary's null space" and rows[0]["step"] == "priority"
    with pytest.raises(ValueError, match="method"):
        cp.torchplan_cases(cc.mc_cases(1), method="rows")


def test_priority_rows_copy_the_ipopt_fields_and_the_committed_adaptive_run(monkeypatch):
    calls = []

    def fake(cases, *, method, mode, step, refine):
        calls.append((method, mode, step, refine))
        return [dict(status="converged", case=c["index"], step=step) for c in cases]

    monkeypatch.setattr(cp, "torchplan_cases", fake)
    cases = cc.mc_cases(2)
    adaptive = dict(status="converged", lam=[1.0], energy=2.0)
    data = dict(rows=[dict(case=c, ipopt=dict(verdict="feasible", energy=1.5, runs=[1, 2], check={}),
                           torchplan=dict(runs={"saturation/priority": adaptive})) for c in cases])
    rules = {"priority": "priority", "rows": "rule-rows", "rows-free": "rule-free"}
    rows, walls = cp.priority_rows(data, rules)
    assert [c[0] for c in calls] == [m for _, m, _ in cp.PRIORITY_RUNS] and {c[1:] for c in calls} >= {("priority", "priority", 0)}
    assert calls[2] == ("saturation", "priority", "rule-rows", 0) and set(walls) == {r[0] for r in cp.PRIORITY_RUNS}
    assert rows[1]["ipopt"] == dict(verdict="feasible", energy=1.5) and rows[1]["adaptive"] == dict(status="converged", energy=2.0)
    assert rows[1]["torchplan"]["saturation/priority-rows-free"] == dict(status="converged", case=1, step="rule-free")


def test_choices_summary_against_wilsons_formula():
    """Five plans: three converged on the target, one converged 1 m off it (not respected), one max_iter."""
    case = dict(thrust="fixed", bound=None, obstacle=None)
    rows = [dict(status="converged", endpoint_error=1e-8, evaluations=e) for e in (10, 20, 30)]
    rows += [dict(status="converged", endpoint_error=1.0, evaluations=40), dict(status="max_iter", endpoint_error=1.0,
                                                                              evaluations=500)]
    out = cp.choices_summary([case] * 5, rows, 1.5)
    k, n, z = 3, 5, 1.959963984540054
    centre, half = (k + z * z / 2) / (n + z * z), z / (n + z * z) * math.sqrt(k * (n - k) / n + z * z / 4)
    assert out["n"] == 5 and out["success"] == 3 and out["statuses"] == {"converged": 4, "max_iter": 1}
    assert np.allclose(out["wilson95"], [centre - half, centre + half], atol=1e-12)
    assert out["evaluations_median"] == 30.0 and abs(out["evaluations_p90"] - (40 + 0.6 * 460)) <= 1e-9
    assert out["wall_time"] == 1.5
