"""torchplan.studies.warmstart_cells: the pick by hand, the initial errors against scipy's DOP853, one tiny cell."""
import numpy as np
import pytest

from torchplan.ship.batch import SolveConfig, solve_batch
from torchplan.ship.problem import ShipProblem
from torchplan.studies.continuous import continuous_endpoints
from torchplan.studies.sampling import sample_problems
from torchplan.studies.warmstart_cells import STARTS, compare_cell, initial_errors, pick_best

from ..helpers import small_sampler

SMALL = small_sampler()
SOLVER = SolveConfig(max_iter=40, dt=5.0, tol=2.0, step="fixed", modes=("single", "priority"),
                     discretisation_tol=float("inf"))


def _start(converged, median):
    return dict(converged=converged, evaluations={} if median is None else dict(median=median))


def test_pick_best_by_hand():
    cells = [
        # the most successes win outright (lam0 is never picked, however good)
        dict(variant="paper", step="fixed", mode="single", starts=dict(
            lam0=_start(99, 1), mlp=_start(50, 10), knn=_start(60, 90), nearest=_start(58, 20))),
        # within one problem of the top (61): mlp and nearest tie (knn, 59, does not), the fewer evaluations win
        dict(variant="paper", step="adaptive", mode="priority", starts=dict(
            lam0=_start(10, 50), mlp=_start(60, 30), knn=_start(59, 20), nearest=_start(61, 40))),
        # equal evaluations: the higher success; no converged problem (no median) counts as infinitely many
        dict(variant="son-nomoto", step="fixed", mode="single", starts=dict(
            lam0=_start(0, None), mlp=_start(0, None), knn=_start(1, 25), nearest=_start(2, 25))),
    ]
    assert pick_best(cells) == {"paper/fixed/single": "knn", "paper/adaptive/priority": "mlp",
                                "son-nomoto/fixed/single": "nearest"}


def test_initial_errors_against_dop853():
    problems = sample_problems(SMALL, 3, range(3))
    lam = problems.lam0 + np.array([0.0, 0.01, -0.02, 0.0, 0.005])
    err = initial_errors(dict(lam0=problems.lam0, moved=lam), problems, SOLVER)
    prob = ShipProblem(variant=SOLVER.variant, T=300.0)
    for name, guess in (("lam0", problems.lam0), ("moved", lam)):
        x_T = continuous_endpoints(prob.system, prob.basis, problems.x0, guess, 300.0, rtol=1e-11, atol=1e-11)
        want = np.linalg.norm(x_T[:, :3] - problems.target, axis=1)
        np.testing.assert_allclose(err[name], want, rtol=1e-4, atol=1e-2)  # RK4 at 5 s against DOP853
    assert not np.allclose(err["lam0"], err["moved"])


def test_one_tiny_cell():
    table = solve_batch(sample_problems(SMALL, 21, range(10)), SOLVER, seed=21).table
    single = sum(m == "single" and s == "converged" for m, s in zip(table["mode"].to_pylist(),
                                                                       table["status"].to_pylist()))
    assert single >= 3
    test = sample_problems(SMALL, 22, range(3))
    cell, rows = compare_cell(table, test, mode="single", step="fixed", train_solver=SOLVER, k=2, epochs=5,
                              seed=22, dataset_build_s=1.5)
    assert (cell["variant"], cell["mode"], cell["step"], cell["training_data_step"]) == ("paper", "single", "fixed",
                                                                                         "fixed")
    assert cell["n_train_rows"] == single and cell["dataset_build_s"] == 1.5
    assert list(cell["starts"]) == list(STARTS) and set(cell["paired"]) == set(STARTS) - {"lam0"}
    assert all(s["n"] == 3 and sum(s["status_counts"].values()) == 3 for s in cell["starts"].values())
    e0 = initial_errors(dict(lam0=test.lam0), test, SOLVER)["lam0"]
    assert cell["starts"]["lam0"]["initial_error"]["median"] == pytest.approx(float(np.median(e0)), rel=1e-12)
    assert rows.num_rows == 15 and rows.column_names == ["variant", "step", "mode", "start", "problem_id", "status",
                                                         "iterations", "evaluations", "energy"]
    d = rows.to_pydict()
    assert sorted(d["problem_id"]) == [0] * 5 + [1] * 5 + [2] * 5 and set(d["start"]) == set(STARTS)
    for name, s in cell["starts"].items():  # the cell's counts are those of its rows
        assert s["converged"] == sum(st == "converged" for st, n in zip(d["status"], d["start"]) if n == name)
