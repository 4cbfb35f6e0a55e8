"""Warm starts against the dataset's size (``torchplan/studies/amortized_scaling.py``)."""
from __future__ import annotations

import numpy as np
import pytest

from torchplan.studies.amortized_scaling import contraction, miss_for_evaluations, scaling_study


def test_contraction_recovers_the_constant_of_quadratic_sequences_and_skips_the_rest():
    """Rows ``e_{k+1} = c e_k^2`` give back ``c`` (to rounding) on the passes with ``1e-3 < e_k < 50``; a
    pass from 100 m (not yet quadratic), the passes below 1e-3 (rounding), NaN padding and a stalled row (a
    rejected step repeats its point) give none."""
    def row(c, e0, n):
        e = [e0]
        for _ in range(n - 1):
            e.append(c * e[-1] ** 2)
        return e + [np.nan] * (6 - n)

    rows = np.array([row(2e-4, 20.0, 4),      # 20 -> 0.08 -> 1.3e-6 -> ...: two ratios
                     row(5e-4, 100.0, 5),     # 100 (left out) -> 5 -> 0.0125 -> 7.8e-8 -> ...: two
                     [30.0, 30.0, 30.0, np.nan, np.nan, np.nan],
                     row(1e-4, 10.0, 2)])     # 10 -> 0.01, then NaN: one
    np.testing.assert_allclose(np.sort(contraction(rows)), [1e-4, 2e-4, 2e-4, 5e-4, 5e-4], rtol=1e-12)


def test_miss_for_evaluations_is_the_start_from_which_k_evaluations_just_meet_tol():
    """From the returned miss, ``k - 1`` quadratic steps end at ``tol`` (to rounding); 1 % more misses it."""
    c, tol = 3e-4, 1e-6
    for k in (2, 3, 4):
        e0 = miss_for_evaluations(k, c, tol)
        e = e0
        for _ in range(k - 1):
            e = c * e * e
        assert e == pytest.approx(tol, rel=1e-9)
        e = 1.01 * e0
        for _ in range(k - 1):
            e = c * e * e
        assert e > tol
    assert miss_for_evaluations(2, c, tol) == pytest.approx((tol / c) ** 0.5, rel=1e-12)
    with pytest.raises(ValueError, match="k: at least 2"):
        miss_for_evaluations(1, c, tol)


def test_a_dataset_that_holds_the_held_out_problems_starts_them_at_their_own_plans():
    """Held-out problems drawn with the dataset's seed are its first rows: their nearest plans are their own,
    the start misses by no more than the plans' own miss, and the planner stops at its first evaluation."""
    r = scaling_study("son-nomoto", sizes=(4, 8), n_test=4, seed=0, test_seed=0, modes=("single",), history=4,
                      log=lambda m: None)
    rec = r["modes"]["single"]
    for n in ("4", "8"):
        row = rec["sizes"][n]
        assert row["converged"] == 4 and row["median"] == 1 and row["at_goal"] == 4, row
        assert row["miss_p90"] <= 1e-6, row
    assert rec["dataset"]["converged"] == 8 and rec["goal"] == 2
    c = rec["contraction"]  # every start meets tol at once: no step to measure, nothing to extrapolate
    assert c["history"] == c["primary_met_at_goal"] == c["converged_at_goal"] == 4, c
    assert c["samples"] == 0 and c["miss_for_goal"] is None and c["size_for_goal"] is None
