"""torchplan.studies.summary against closed forms and scipy."""
import math

import numpy as np
import pytest

from torchplan.studies import summary as S


def test_percentile_is_the_linear_order_statistic_of_the_finite_values():
    x = [4.0, float("nan"), 1.0, 3.0, float("inf"), 2.0]  # finite: 1, 2, 3, 4
    assert S.percentile(x, 50) == 2.5
    assert S.percentile(x, 0) == 1.0 and S.percentile(x, 100) == 4.0
    # linear rule: position p/100 * (m - 1) between the sorted values
    assert S.percentile(x, 90) == pytest.approx(3.0 + 0.7 * (4.0 - 3.0), rel=1e-15)
    assert S.percentile(x, 10) == pytest.approx(1.3, rel=1e-15)
    assert S.percentile([], 50) is None and S.percentile([float("nan")], 50) is None


def test_quantiles_match_scipy_mquantiles_with_the_linear_rule():
    stats = pytest.importorskip("scipy.stats.mstats")
    rng = np.random.default_rng(3)
    x = rng.lognormal(size=101)
    qs = (0.0, 0.1, 0.5, 0.9, 0.95, 1.0)
    got = S.quantiles(np.r_[x, np.nan], qs)
    ref = stats.mquantiles(x, prob=qs, alphap=1, betap=1)  # alphap = betap = 1: the linear (type 7) rule
    assert list(got) == list(qs)
    np.testing.assert_allclose(list(got.values()), ref, rtol=1e-13)
    assert S.quantiles([np.inf]) is None


def test_describe_counts_the_dropped_values_and_gives_the_moments():
    d = S.describe([1.0, 2.0, 3.0, 10.0, float("nan"), -float("inf")])
    assert d == dict(count=4, nonfinite=2, mean=4.0, median=2.5, p90=pytest.approx(10.0 - 0.3 * 7.0), min=1.0, max=10.0)
    assert S.describe([float("nan")]) == dict(count=0, nonfinite=1)
    assert S.describe([]) == dict(count=0, nonfinite=0)


def test_share_at_most_and_the_ratio_summary():
    r = np.array([0.5, 1.0, 1.0 + 1e-12, 1.5, 2.0])
    assert S.share_at_most(r, 1.0) == pytest.approx(2 / 5)
    assert S.share_at_most(r, 1.0, rtol=1e-9) == pytest.approx(3 / 5)
    s = S.ratio_summary(r)
    assert s["median"] == pytest.approx(1.0 + 1e-12) and s["fraction_le_1"] == pytest.approx(3 / 5)
    assert s["p10"] == pytest.approx(0.5 + 0.4 * 0.5) and s["p90"] == pytest.approx(1.5 + 0.6 * 0.5)
    assert S.ratio_summary([]) == dict(median=None, p10=None, p90=None, fraction_le_1=None)


def test_paired_ratio_keeps_only_the_problems_ok_in_both_groups():
    pid = [0, 0, 1, 1, 2, 2, 3]
    mode = ["single", "priority"] * 3 + ["single"]
    value = [2.0, 1.0, 4.0, 8.0, 5.0, 5.0, 7.0]
    ok = [True, True, True, True, False, True, True]  # 2: single failed; 3: no priority row
    ids, ratio = S.paired_ratio(pid, mode, value, ok)
    assert ids.tolist() == [0, 1]
    assert ratio.tolist() == [0.5, 2.0]
    ids, ratio = S.paired_ratio(pid, mode, value, ok, numerator="single", denominator="priority")
    assert ratio.tolist() == [2.0, 0.5]
    ids, ratio = S.paired_ratio([], [], [], [])
    assert ids.size == 0 and ratio.size == 0


def test_wilson_interval_is_the_closed_form_and_scipy():
    z = 1.959963984540054
    for k, n in ((0, 4), (3, 10), (37, 50), (50, 50), (183, 200)):
        p = k / n
        mid = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        lo, hi = S.wilson_interval(k, n)
        assert lo == pytest.approx(max(0.0, mid - half), abs=1e-12)
        assert hi == pytest.approx(min(1.0, mid + half), abs=1e-12)
        assert S._wilson_closed_form(k, n, 0.95) == pytest.approx((lo, hi), abs=1e-12)
    stats = pytest.importorskip("scipy.stats")
    ci = stats.binomtest(37, 50).proportion_ci(confidence_level=0.99, method="wilson")
    assert S.wilson_interval(37, 50, confidence=0.99) == pytest.approx((ci.low, ci.high), rel=1e-12)


def test_the_montecarlo_module_uses_these_functions_not_copies():
    from torchplan.studies import montecarlo

    assert montecarlo.wilson_interval is S.wilson_interval
    assert montecarlo.paired_difference_interval is S.paired_difference_interval
    assert montecarlo.describe is S.describe
