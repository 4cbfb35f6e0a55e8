"""``solve_batch``'s results: the plain ``columns`` and the lazily built ``pyarrow`` ``table`` hold the same rows."""
import json
import subprocess
import sys

import pytest
from torchplan.ship.batch import COLUMNS, BatchSolution, ProblemSet, SolveConfig, solve_batch, table_schema

# two horizons (two planner batches), both modes, a few iterations: rows in (problem_id, mode) order
ROWS = [dict(x0=[0, 0, 0, 2, 0, 0], target=[991.5, 20, 0.02], T=300, lam0=[300000, 0, 0.05, 0, 0]),
        dict(x0=[0, 0, 0, 2, 0, 0], target=[780, 10, 0.01], T=250, lam0=[300000, 0, 0.05, 0, 0]),
        dict(x0=[0, 0, 0, 2.5, 0, 0], target=[991.5, 20, 0.02], T=300, lam0=[300000, 0, 0.05, 0, 0])]
CONFIG = SolveConfig(max_iter=3, dt=5.0, modes=("single", "priority"))


@pytest.fixture(scope="module")
def solution() -> BatchSolution:
    return solve_batch(ProblemSet.from_rows(ROWS), CONFIG, seed=7)


def test_columns_are_what_the_table_reads_back(solution):
    assert list(solution.columns) == list(COLUMNS)
    assert "_table" not in solution.__dict__  # nothing built before the first read of .table
    table = solution.table
    assert table.schema == table_schema() and table.num_rows == 2 * len(ROWS)
    # the same Python objects, types included (JSON text: NaN and ints vs floats compared too)
    assert json.dumps(table.to_pydict()) == json.dumps(solution.columns)
    assert solution.table is table  # built once
    assert solution.columns["problem_id"] == [0, 0, 1, 1, 2, 2]
    assert solution.columns["mode"] == ["single", "priority"] * 3 and solution.columns["seed"] == [7] * 6
    assert all(isinstance(v, float) for c in ("T", "error_norm", "batch_wall_time") for v in solution.columns[c])


def test_reading_the_columns_imports_no_pyarrow():
    """A fresh process that solves and reads ``columns`` has not imported pyarrow (nor pandas); ``table`` does."""
    code = ("import sys\n"
            "from torchplan.ship.batch import ProblemSet, SolveConfig, solve_batch\n"
            "rows = [dict(x0=[0, 0, 0, 2, 0, 0], target=[991.5, 20, 0.02], T=300, lam0=[300000, 0, 0.05, 0, 0])]\n"
            "s = solve_batch(ProblemSet.from_rows(rows), SolveConfig(max_iter=1, dt=5.0, modes=('priority',)))\n"
            "assert s.columns['status'], s.columns\n"
            "before = sorted(m for m in ('pyarrow', 'pandas') if m in sys.modules)\n"
            "s.table\n"
            "print(before, 'pyarrow' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["[]", "True"]


def test_the_sensitivity_column_holds_each_converged_plans_sensitivity():
    """``SolveConfig(sensitivity=True)`` adds the column ``sensitivity`` last: per converged row ``dlam*/d y_d``
    row-major, the null-space sensitivity (``hessian=False``) of the plan, within 1e-5 relative of the
    full-Hessian one (``res.sensitivity()``, central differences); null where a plan did not converge; the
    config's dict and dataset hash are those of before unless it is on."""
    import numpy as np
    import torch
    from torchplan.ship.batch import SENSITIVITY_COLUMN
    from torchplan.studies.sampling import SamplerConfig, sample_problems

    problems = sample_problems(SamplerConfig(), 2026, [0, 1])
    config = SolveConfig(variant="son-nomoto", sensitivity=True)
    sol = solve_batch(problems, config)
    assert list(sol.columns) == list(COLUMNS) + [SENSITIVITY_COLUMN]
    table = sol.table
    assert table.schema == table_schema(sensitivity=True)
    assert json.dumps(table.to_pydict()) == json.dumps(sol.columns)
    (group,) = sol.groups
    res = group.result
    full = res.sensitivity(wrt=("target",))
    n = len(problems)
    for row, (pid, mode) in enumerate(zip(sol.columns["problem_id"], sol.columns["mode"])):
        j = config.modes.index(mode) * n + pid
        assert sol.columns["status"][row] == "converged" and bool(full.valid[j]), (row, res.status_labels())
        S = torch.tensor(sol.columns[SENSITIVITY_COLUMN][row]).reshape(full.target.shape[1:])
        err = (S - full.target[j]).norm() / full.target[j].norm()
        assert err <= 1e-5, (row, float(err))
    unconverged = solve_batch(problems, SolveConfig(variant="son-nomoto", max_iter=1, sensitivity=True))
    assert "converged" not in unconverged.columns["status"]
    assert unconverged.columns[SENSITIVITY_COLUMN] == [None] * 4
    assert "sensitivity" not in SolveConfig().to_dict() and config.to_dict()["sensitivity"] is True
    assert SolveConfig.from_dict(config.to_dict()) == config
    assert np.isfinite(table[SENSITIVITY_COLUMN].to_pylist()[0]).all()
    with pytest.raises(ValueError, match="sensitivity: expected True or False"):
        SolveConfig(sensitivity="yes")
