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
