"""torchplan.studies.paper_grid: the claims by hand, the collection of cells from folders, one tiny cell."""
import json
import math

import numpy as np
import pytest
import torch

from torchplan.integrate import Integrator
from torchplan.jacobian import endpoint_map
from torchplan.ship.problem import PAPER, ShipProblem
from torchplan.studies.paper_grid import BOUND, claims, collect, readings_of, run_cell

torch.set_num_threads(1)


def row(status="converged", first=269, thrust=3e5, rudder=0.5, energy=100.0):
    return dict(status=status, first_convergence=first, thrust=thrust, max_abs_rudder=rudder, energy=energy)


def test_claims_by_hand():
    assert claims([row(rudder=0.67, energy=102.66), row(rudder=0.67, energy=102.63)]) == dict(
        under_500=True, thrust_300kN=True, single_leaves_band=True, priority_inside_band=False,
        priority_less_energy=True)
    # the band's edge counts as inside; a thrust 1 % off is not "about 300 kN"; 500 iterations are not "under 500"
    assert claims([row(rudder=BOUND), row(rudder=BOUND, energy=100.0)]) == dict(
        under_500=True, thrust_300kN=True, single_leaves_band=False, priority_inside_band=True,
        priority_less_energy=False)
    assert claims([row(thrust=3.03e5), row(first=500)])["thrust_300kN"] is False
    assert claims([row(thrust=3.0299e5), row(first=500)]) == dict(
        under_500=False, thrust_300kN=True, single_leaves_band=True, priority_inside_band=False,
        priority_less_energy=False)
    # one run not converged: the rudder and energy claims do not apply
    out = claims([row(), row(status="max_iter", first=None)])
    assert out == dict(under_500=False, thrust_300kN=True, single_leaves_band=None, priority_inside_band=None,
                       priority_less_energy=None)


def _write(path, doc):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


def test_collect_names_and_orders_the_cells_of_grid_and_paper_folders(tmp_path):
    T = PAPER["T"]
    grid = tmp_path / "grid"
    for variant, k, dt, extra in (("paper", 1, 10.0, 0), ("son-nomoto", 2, 10.0, 500), ("paper", 4, 10.0, 0)):
        _write(grid / "cells" / f"{variant}_w{k}piT.json",
               dict(cell=f"{variant}_w{k}piT", variant=variant, omega_k=k, omega=k * math.pi / T, stop=[], final=[],
                    config=dict(dt=dt, extra_iterations=extra), history={"single": {"error_norm": [k]}}))
    _write(grid / "cells" / ".partial.json", dict(cell="never read"))
    (grid / "cells" / "notes.txt").write_text("not a cell")
    paper = tmp_path / "paper"
    rows = [dict(algorithm="single", wall_time=12.5), dict(algorithm="priority", wall_time=12.5)]
    _write(paper / "results.json", dict(config=dict(variant="paper", omega=2 * math.pi / T, T=T, dt=2.0,
                                                    extra_iterations=0),
                                        results=rows, stop_at_primary=None, history={"single": {"error_norm": [0]}}))
    cells, histories = collect([str(grid), str(paper)])
    # omega order 2, 1, 4 (pi / T); within one omega variant paper first, then dt, then the extra iterations
    assert [c["cell"] for c in cells] == ["paper_w2piT_dt2_paper", "son-nomoto_w2piT_dt10_x500", "paper_w1piT_dt10_x0",
                                          "paper_w4piT_dt10_x0"]
    assert histories["son-nomoto_w2piT_dt10_x500"] == {"single": {"error_norm": [2]}}
    assert histories["paper_w2piT_dt2_paper"] == {"single": {"error_norm": [0]}}
    assert all("history" not in c for c in cells)
    p = cells[0]
    assert p["omega_k"] == 2 and p["wall_time"] == 12.5
    assert p["stop"] == p["final"] == rows  # no stop rows in the file: stop = final
    assert [readings_of(c) for c in cells] == [("stop",), ("stop", "final"), ("stop",), ("stop",)]


def test_a_tiny_cell_against_an_independent_rollout_and_quadrature():
    """Three updates of both algorithms at dt = 10 s (150 RK4 steps, as the grid's cells): the cell's rows match a
    fresh end-point rollout of their plans, the thrust is the plan's constant ``lam_1``, and the energy is
    ``1/2 int delta^2 dt`` by the trapezoidal rule on 30,001 points (NumPy)."""
    cell = run_cell("son-nomoto", 2, extra=1, max_iter=3, dt=10.0)
    assert cell["cell"] == "son-nomoto_w2piT" and cell["omega"] == pytest.approx(2 * math.pi / PAPER["T"], rel=1e-15)
    assert [r["algorithm"] for r in cell["final"]] == ["single", "priority"]
    prob = ShipProblem(variant="son-nomoto", omega=cell["omega"])
    lam = torch.tensor([r["lam"] for r in cell["final"]], dtype=torch.float64)
    x0 = torch.tensor([PAPER["x0"]] * 2, dtype=torch.float64)
    y = endpoint_map(prob.system, prob.basis, x0, lam, prob.T, integrator=Integrator(step_size=10.0))
    err = (y - torch.tensor(PAPER["target"], dtype=torch.float64)).norm(dim=1)
    t = np.linspace(0.0, prob.T, 30001)
    delta = prob.basis.controls(lam, torch.from_numpy(t))[:, :, 1].numpy()
    for b, r in enumerate(cell["final"]):
        assert r["iterations"] == 3 and r["status"] == "max_iter" and r["first_convergence"] is None
        assert r["error_norm"] == pytest.approx(float(err[b]), rel=1e-9)
        assert r["thrust"] == pytest.approx(r["lam"][0], rel=1e-12)
        assert r["energy"] == pytest.approx(0.5 * np.trapezoid(delta[b] ** 2, t), rel=1e-6)
        assert r["max_abs_rudder"] == pytest.approx(np.abs(delta[b]).max(), rel=1e-4)
    assert cell["stop"][0]["lam"] == cell["final"][0]["lam"]  # never converged: the stop reading is the end
    assert len(cell["history"]["single"]["error_norm"]) == 4  # lam0 and three updates
