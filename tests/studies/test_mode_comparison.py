"""torchplan.studies.mode_comparison on a six-problem table whose every figure is counted by hand."""
import math

import pytest

from torchplan.studies.mode_comparison import HEADING_BINS, compare_modes

#            problem:  0       1           2          3         4        5
DN_DE = [(100, 10), (-100, -50), (-50, 30), (200, -20), (50, 50), (-10, -10)]
HEADING = [-3.0, -2.0, -0.5, 0.5, 2.0, 3.0]  # one problem in each bin of HEADING_BINS
SINGLE = dict(status=["converged", "diverged", "max_iter", "converged", "converged", "singular"],
              iterations=[10, 5, 50, 0, 7, 3], energy=[2.0, 9.0, 9.0, 4.0, 1.0, 1.0],
              max_abs_rudder=[0.5, 1.0, 1.0, 0.2, 0.3, 0.3], thrust=[300000.5, 3e5, 3e5, 3e5, 3e5, 3e5])
PRIORITY = dict(status=["converged", "converged", "max_iter", "converged", "max_iter", "converged"],
                iterations=[20, 30, 60, 4, 8, 9], energy=[1.0, 9.0, 9.0, 5.0, 1.0, 1.0],
                max_abs_rudder=[0.1, 1.0, 1.0, 0.1, 0.3, 0.3], thrust=[299998.0, 3e5, 3e5, 3e5, 3e5, 3e5])


def table():
    """The twelve rows, priority first and in reverse problem order (the pairing must not rely on row order)."""
    cols = {k: [] for k in ("mode", "problem_id", "status", "target", "x0", "iterations", "energy", "max_abs_rudder",
                            "thrust", "backend")}
    for mode, rows in (("priority", PRIORITY), ("single", SINGLE)):
        for p in reversed(range(6)):
            cols["mode"].append(mode)
            cols["problem_id"].append(p)
            cols["target"].append([float(DN_DE[p][0]) + 7.0, float(DN_DE[p][1]) - 3.0, HEADING[p]])
            cols["x0"].append([7.0, -3.0, 0.0, 2.0, 0.0, 0.0])  # the start shifted: dn, de are differences
            cols["backend"].append("kernel" if p else "torchdiffeq")
            for k in ("status", "iterations", "energy", "max_abs_rudder", "thrust"):
                cols[k].append(rows[k][p])
    return cols


def test_the_comparison_of_the_two_modes_by_hand():
    out = compare_modes(table())
    assert out["rows"] == 12 and out["backend"] == ["kernel", "torchdiffeq"]
    # single-task failures: problems 1, 2, 5, all behind the ship (dn < 0), 1 and 5 also west (de < 0)
    assert out["single_failures"] == dict(n=3, behind_ship_dn_lt_0=3, behind_and_west_de_lt_0=2,
                                          statuses={"diverged": 1, "max_iter": 1, "singular": 1})
    by_heading = out["priority_success_by_heading"]
    assert [b["heading"] for b in by_heading] == [list(b) for b in HEADING_BINS]
    assert [b["n"] for b in by_heading] == [1] * 6
    assert [b["success"] for b in by_heading] == [1.0, 1.0, 0.0, 1.0, 0.0, 1.0]
    # converged in both modes: problems 0 and 3
    b = out["both_converged"]
    assert b["n"] == 2
    assert b["priority_lower_energy"] == 0.5  # 1 < 2, 5 > 4
    assert b["energy_ratio_median"] == pytest.approx((1.0 / 2.0 + 5.0 / 4.0) / 2, rel=1e-15)
    assert b["priority_lower_max_abs_rudder"] == 1.0
    assert b["max_abs_rudder_ratio_median"] == pytest.approx((0.1 / 0.5 + 0.1 / 0.2) / 2, rel=1e-15)
    assert b["iterations_ratio_of_sums"] == pytest.approx((20 + 4) / (10 + 0), rel=1e-15)
    # a single-task plan with 0 iterations counts 1 in the median ratio
    assert b["iterations_ratio_median"] == pytest.approx((20 / 10 + 4 / 1) / 2, rel=1e-15)
    assert b["max_thrust_deviation_N"] == 2.0
    assert (b["within_0175_single"], b["within_0175_priority"]) == (0, 2)
    total = sum(SINGLE["iterations"]) + sum(PRIORITY["iterations"])
    assert out["sample_iterations"] == dict(sum_of_iterations=total, updates_plus_final_evaluation=total + 12)


def test_a_heading_on_a_bin_edge_counts_in_the_upper_bin():
    cols = table()
    for i, p in enumerate(cols["problem_id"]):
        if p == 3:
            cols["target"][i][2] = 1.0  # the edge between (0, 1) and (1, 2.5)
    by_heading = compare_modes(cols)["priority_success_by_heading"]
    assert [b["n"] for b in by_heading] == [1, 1, 1, 0, 2, 1]
    assert math.isnan(by_heading[3]["success"]) and by_heading[4]["success"] == 0.5
