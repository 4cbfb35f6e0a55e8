"""CLI `torchplan solve` with bounds, obstacles and richer bases (docs/constraints.md)."""
import json

import pytest
from torchplan.cli import main


def solve_json(capsys, *args, code=0):
    assert main(["solve", *args, "--json"]) == code
    return json.loads(capsys.readouterr().out)


def test_rudder_bound_alone_reaches_the_target_within_the_bound(capsys):
    """The issue's user command: the plan converges and its applied rudder stays within 0.06 rad
    (on the metrics' 6001-point grid); the thrust was free to move in the default range."""
    out = solve_json(capsys, "--variant", "son-nomoto", "--rudder-bound", "0.06")
    (r,) = out["results"]
    assert r["status"] == "converged" and r["error_norm"] <= 1e-6
    assert r["max_abs_rudder"] <= 0.06
    assert r["fraction_outside_bound"] == 0.0
    assert 1e5 < r["thrust"] < 1.5e6 and abs(r["thrust"] - 3e5) > 1e3  # the thrust moved
    cfg = out["config"]
    assert cfg["step"] == "auto" and cfg["thrust_range"] == [1e5, 1.5e6] and cfg["bound_method"] == "saturation"


def test_explicit_step_and_thrust_range_are_respected(capsys):
    out = solve_json(capsys, "--variant", "son-nomoto", "--rudder-bound", "0.06", "--thrust-range", "2e5", "6e5",
                     "--step", "fixed", "--mode", "single", "--max-iter", "3", "--dt", "10", code=3)
    assert out["config"]["step"] == "fixed" and out["config"]["thrust_range"] == [2e5, 6e5]
    (r,) = out["results"]
    assert r["status"] == "max_iter" and 2e5 < r["thrust"] < 6e5 and r["max_abs_rudder"] < 0.06


def test_harmonics_embed_the_paper_guess(capsys):
    """--harmonics 2: the paper's lam0 embeds with its controls unchanged, so the first end point
    (max_iter 0) equals the paper basis' one."""
    a = solve_json(capsys, "--max-iter", "0", "--dt", "10", "--mode", "single", code=3)["results"][0]
    b = solve_json(capsys, "--max-iter", "0", "--dt", "10", "--mode", "single", "--harmonics", "2", code=3)["results"][0]
    assert len(b["lam"]) == 6 and b["lam"][:5] == [300000.0, 0.0, 0.1, 0.0, 0.0]
    assert b["y_T"] == pytest.approx(a["y_T"], rel=1e-12, abs=1e-9)


@pytest.mark.parametrize("args, flag", [
    (["--obstacle", "1", "2", "-3"], "--obstacle: disc 0 must be"),
    (["--thrust-range", "2e6", "1e5"], "--thrust-range: need finite LO < HI"),
    (["--harmonics", "0"], "--harmonics: expected None"),
    (["--rudder-bound", "-0.1"], "--rudder-bound: must be a positive angle"),
    (["--clearance", "-1"], "--clearance:"),
])
def test_bad_constraint_flags_name_the_flag(capsys, args, flag):
    assert main(["solve", *args]) == 2
    err = capsys.readouterr().err
    assert flag in err, err


def test_a_json_row_alone_reproduces_the_bounded_plan(capsys):
    """A bounded plan's row describes itself: ``lam`` are the coefficients of the virtual control v = Psi lam in
    the basis ``basis``, and the applied controls are u = sat(v) into the boxes ``saturation``.  Built from the
    row alone (variant, saturation, basis, x0, T, lam) and integrated by an adaptive solver (dopri5, tolerances
    1e-10, not the planner's RK4), the plan lands on the row's target within 1e-4 m and 1e-7 rad (observed
    3.6e-7 m and 2e-10 rad: the planner's RK4 at dt = 2 s); the same lam rolled out without the saturation misses
    by 1.5 km."""
    import math

    import torch
    import torchplan as tp
    from torchplan.result import SPEC_TYPES

    (row,) = solve_json(capsys, "--variant", "son-nomoto", "--rudder-bound", "0.06")["results"]
    row = json.loads(json.dumps(row))  # exactly what a reader of the JSON has
    assert row["status"] == "converged"
    assert row["saturation"] == {"Gamma": [1e5, 1.5e6], "delta": [-0.06, 0.06]}
    ship = tp.ContainerShip(row["variant"])
    system = tp.BoundedInputs(ship, {name: tuple(box) for name, box in row["saturation"].items()})
    basis = SPEC_TYPES[row["basis"]["type"]].from_spec(row["basis"])
    x0, lam = torch.tensor([row["x0"]], dtype=torch.float64), torch.tensor([row["lam"]], dtype=torch.float64)
    fine = tp.Integrator(method="dopri5", step_size=None, rtol=1e-10, atol=1e-10)
    y = ship.h(tp.rollout(system, basis, x0, lam, row["T"], integrator=fine).x_T)[0]
    target = torch.tensor(row["target"], dtype=torch.float64)
    assert (y[:2] - target[:2]).norm().item() <= 1e-4, (y, target)
    assert abs(y[2].item() - target[2].item()) <= 1e-7
    # the applied thrust is sat(lam[0]) (the paper basis' thrust is the constant lam[0]), as the row says
    c, h = 0.5 * (1e5 + 1.5e6), 0.5 * (1.5e6 - 1e5)
    z = (row["lam"][0] - c) / h
    assert row["thrust"] == pytest.approx(c + h * z / math.sqrt(1 + z * z), rel=1e-12)
    unsaturated = ship.h(tp.rollout(ship, basis, x0, lam, row["T"], integrator=fine).x_T)[0]
    assert (unsaturated[:2] - target[:2]).norm().item() > 1000.0
