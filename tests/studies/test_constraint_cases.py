"""The cases of the constraints study and the independent check of a plan (``torchplan/studies/constraint_cases.py``)
against scipy's integration of the ship, quadrature of the rudder energy and the geometry of the discs."""
import json

import numpy as np
import pytest
import torch
from scipy.integrate import quad, solve_ivp

from torchplan.ship.problem import PAPER
from torchplan.studies import constraint_cases as cc


def test_the_case_sets_have_the_documented_sizes_and_discs_on_the_straight_segment():
    table = cc.table_cases()
    assert len(table) == 36 and len({json.dumps(c, sort_keys=True) for c in table}) == 36
    assert {c["thrust_value"] for c in table if c["thrust"] == "fixed"} == {3e5}
    obs = cc.obstacle_cases(20)
    p1 = np.asarray(PAPER["target"][:2])
    for c in obs:
        o = c["obstacle"]
        assert 0.3 <= o["fraction"] <= 0.7 and 50.0 <= o["radius"] <= 150.0
        assert np.abs(np.asarray(o["center"]) - o["fraction"] * p1).max() <= 1e-9  # on the segment from (0, 0)
    mc = cc.mc_cases(3)
    assert [c["index"] for c in mc] == [0, 1, 2] and all(c["bound"] == 0.1 for c in mc)


@pytest.mark.parametrize("src,dst", [("paper", 2), ("paper", 4), (2, 4)])
def test_convert_lam_gives_the_same_controls_in_the_larger_basis(src, dst):
    rng = np.random.default_rng(1)
    b_src = cc.problem_of(cc.make_case("bound", basis=src)).basis
    b_dst = cc.problem_of(cc.make_case("bound", basis=dst)).basis
    lam = np.r_[3e5, 0.05 * rng.standard_normal(b_src.d - 1)]
    t = torch.linspace(0.0, PAPER["T"], 301, dtype=torch.float64)
    u_src = b_src.controls(torch.as_tensor(lam).view(1, -1), t)
    u_dst = b_dst.controls(torch.as_tensor(cc.convert_lam(lam, src, dst)).view(1, -1), t)
    assert (u_src - u_dst).abs().max().item() <= 1e-9
    with pytest.raises(ValueError, match="does not contain"):
        cc.convert_lam(np.zeros(b_dst.d), dst, src)


def test_verify_against_scipy_integration_quadrature_and_the_disc():
    """``verify`` of a plan whose target is its own RK4 end point, near a disc across its route: the end-point
    error (RK4 at dt = 5 s, rounding) and DOP853's miss on the continuous system (RK4's error, < 1e-4 m);
    the energy against ``quad`` of 1/2 delta^2; max |delta| against a dense grid; the clearance against the
    DOP853 route on the 1 s grid."""
    import torchplan as tp

    base = cc.make_case("obstacle")
    prob = cc.problem_of(base)
    ship, basis, T = prob.system, prob.basis, base["T"]
    lam = cc.lam0_of(base) + np.r_[0.0, 0.01, -0.02, 0.01, 0.005]
    L = torch.as_tensor(lam).view(1, -1)
    x0 = torch.tensor([base["x0"]], dtype=torch.float64)
    y = tp.endpoint_map(ship, basis, x0, L, T, integrator=tp.Integrator(step_size=5.0))[0]

    def f(t, x):
        u = basis.controls(L, torch.tensor([t], dtype=torch.float64))[0]
        return ship.dynamics(torch.as_tensor(x).view(1, -1), u)[0].numpy()

    sol = solve_ivp(f, (0.0, T), np.asarray(base["x0"]), method="DOP853", rtol=1e-11, atol=1e-9, dense_output=True)
    centre = sol.sol(700.0)[:2] + np.array([30.0, 0.0])  # a 50 m disc 30 m north of the route at t = 700 s
    case = cc.make_case("obstacle", target=y.tolist(), obstacle=dict(center=centre.tolist(), radius=50.0, fraction=None))
    out = cc.verify(case, lam)
    assert out["endpoint_error"] <= 1e-9
    assert np.abs(sol.y[:3, -1] - np.asarray(case["target"])).max() <= 1e-4

    def delta(t):
        return float(basis.controls(L, torch.tensor([t], dtype=torch.float64))[0, 0, 1])

    energy = quad(lambda t: 0.5 * delta(t) ** 2, 0.0, T, limit=200)[0]
    assert abs(out["energy"] - energy) <= 1e-9 * energy
    dense = basis.controls(L, torch.linspace(0.0, T, 30001, dtype=torch.float64))[0, :, 1].abs().max().item()
    assert out["max_abs_delta"] <= out["max_abs_delta_fine"] <= dense + 1e-12
    assert abs(out["max_abs_delta_fine"] - dense) <= 1e-5
    p = sol.sol(np.arange(0.0, T + 1e-9, 1.0))[:2].T
    clearance = np.linalg.norm(p - centre, axis=1).min() - 50.0
    assert -50.0 < clearance < -10.0 and abs(out["min_clearance"] - clearance) <= 1e-4


def test_load_groups_merges_the_parts_and_result_files_skips_checks_and_priority_files(tmp_path):
    def write(name, indices, tag):
        rows = [dict(case=dict(index=i), tag=tag) for i in indices]
        (tmp_path / f"{name}.json").write_text(json.dumps(dict(meta=dict(dt=5.0), rows=rows)))

    write("constraints_oracle_obstacles_fixed", [0, 1], "base")
    write("constraints_oracle_obstacles_fixed_part1-4", [1, 2, 3], "part")
    write("constraints_oracle_obstacles", [5], "free")
    write("constraints_oracle_checks", [], "checks")
    write("constraints_oracle_mc_priority", [0], "priority")
    assert cc.result_files(tmp_path) == ["constraints_oracle_obstacles", "constraints_oracle_obstacles_fixed",
                                         "constraints_oracle_obstacles_fixed_part1-4"]
    groups = cc.load_groups(tmp_path, "constraints_oracle_obstacles")
    assert sorted(groups) == ["constraints_oracle_obstacles", "constraints_oracle_obstacles_fixed"]
    fixed = groups["constraints_oracle_obstacles_fixed"]
    assert [(r["case"]["index"], r["tag"]) for r in fixed["rows"]] == [(0, "base"), (1, "base"), (2, "part"), (3, "part")]
    assert fixed["files"] == ["constraints_oracle_obstacles_fixed", "constraints_oracle_obstacles_fixed_part1-4"]
    assert fixed["meta"] == dict(dt=5.0)


def test_cases_as_generated_sees_a_changed_case():
    data = dict(meta=dict(dt=5.0, placement_seed=13), rows=[dict(case=c) for c in cc.obstacle_cases(3, thrust="fixed")])
    assert cc.cases_as_generated(data)
    data["rows"][1]["case"] = dict(data["rows"][1]["case"], target=[2000.0, 3500.0, 0.0])
    assert not cc.cases_as_generated(data)
